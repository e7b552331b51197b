"""One run on every core: a population wider than one learner program trains as several learner
processes (system/learners.py says how many and why), run by the local launcher as the shards
of a study, and merged into one run directory.

    summary = jaxlander.study.train(config, out="runs/x")              # the rule decides
    summary = jaxlander.study.train(config, out="runs/x", learners=1)  # one program

A run of K > 1 learners is a study of K shards whose study.json records the plan ("placement");
its merged files have a single run's format, so `evaluate`, `plot`, `export` and `--resume` read
it as one run. A run of one learner is `jaxlander.train`'s, with the plan added to summary.json and
kept in RUN_DIR/placement.json (KeepPlan), so that a resume records the same plan. It lives above
the façade because it launches processes (study/local.py); api/ cannot import study/."""

from __future__ import annotations

import json
import os
from pathlib import Path

from jaxlander.api.training import train as train_run
from jaxlander.config import Config, Execution, members
from jaxlander.config.programs import label, program_config, programs
from jaxlander.runtime.callbacks import Callback
from jaxlander.runtime.runlog import write_summary
from jaxlander.runtime.shards import split
from jaxlander.study.control import run as run_study
from jaxlander.system import cores
from jaxlander.system.learners import LearnerPlan, decide, program_learners
from jaxlander.system.placement import backend

PLAN_FILE = "placement.json"  # a one-learner run's plan, for the summary.json of a resume


def single_because(config: Config, execution: Execution = Execution()) -> str | None:
    """Why a run of `config` keeps one learner (one program, as jaxlander.train runs it) whatever its width, or None."""
    if config.agent_subset:
        return "this config is one shard of a study already"
    if backend() != "cpu":
        return "on a GPU the population is one wide program"
    if config.max_live:
        return "--max-live sets the program's width"
    if execution.track:
        return "a tracker (--track) follows one process"
    if execution.async_envs:
        return "--async-envs steps the envs in subprocesses of one learner"
    return None


def plan(
    config: Config, execution: Execution = Execution(), learners: int | None = None, because: str | None = None
) -> LearnerPlan:
    """The learner plan of a run of `config` on this process's allowed cores. learners: K by hand
    (None: the rule). because: another reason to keep one learner (the CLI's videos). Agents that
    train as several programs (config/programs.py) get at least one learner per program."""
    groups = programs(config)
    if len(groups) > 1:
        return _programs_plan(config, groups, execution, learners, because)
    return decide(
        len(members(config)),
        config.num_envs,
        len(cores.allowed()) or 1,
        learners,
        because or single_because(config, execution),
    )


def _programs_plan(config: Config, groups: list, execution: Execution, learners, because) -> LearnerPlan:
    cores_now = len(cores.allowed()) or 1
    envs = [program_config(config, p).num_envs for p in groups]
    k, limit, why = program_learners(
        [len(p.agents) for p in groups], envs, cores_now, learners, because or single_because(config, execution)
    )
    shards = split(config, k)
    owned = [(label(config, p), p.agents, tuple(i for i, a in enumerate(shards) if a[0] in p.agents)) for p in groups]
    return LearnerPlan(tuple(len(a) for a in shards), cores_now, why, limit, tuple(owned))


def run(config: Config, learner_plan: LearnerPlan, out, execution: Execution = Execution(), **launch) -> dict:
    """Train `config` as `learner_plan.learners` learner processes in the one run directory `out`;
    returns its merged summary (with "placement"). launch: study.options.Launch's fields."""
    return run_study(
        config,
        learner_plan.learners,
        out,
        launcher="local",
        execution=execution,
        placement=learner_plan.describe(),
        **launch,
    )


class KeepPlan(Callback):
    """A one-learner run's callback: its plan written to RUN_DIR/placement.json at its first
    checkpoint (a resume starts from one), for record_resumed."""

    def __init__(self, out, learner_plan: LearnerPlan):
        self.path, self.placement, self.kept = Path(out) / PLAN_FILE, learner_plan.describe(), False

    def on_checkpoint(self, run, path) -> None:
        if not self.kept:
            tmp = self.path.with_name(f".{PLAN_FILE}.tmp")
            tmp.write_text(json.dumps(self.placement, indent=2) + "\n")
            os.replace(tmp, self.path)  # whole or not at all
            self.kept = True


def record(out, learner_plan: LearnerPlan, summary: dict) -> dict:
    """Add the plan to a one-learner run's summary (and its RUN_DIR/summary.json)."""
    return _add_placement(out, learner_plan.describe(), summary)


def record_resumed(out, summary: dict) -> dict:
    """Add the plan that a resumed one-learner run kept (KeepPlan) to its summary (and its
    RUN_DIR/summary.json), as `record` does for a run never stopped; one that kept none (a run of
    `jaxlander.train`, or one stopped before its first checkpoint) is left as it is."""
    path = Path(out) / PLAN_FILE
    return _add_placement(out, json.loads(path.read_text()), summary) if path.exists() else summary


def _add_placement(out, placement: dict, summary: dict) -> dict:
    placement = {**placement, **{k: v for k, v in (summary.get("placement") or {}).items() if k not in placement}}
    summary["placement"] = placement  # the plan, and the run's own env worker choice (runtime/loop.py)
    path = Path(out) / "summary.json"
    if path.exists():  # rewritten atomically, as the run wrote it, plus the plan
        write_summary(Path(out), {**json.loads(path.read_text()), "placement": placement})
    return summary


def train(config: Config, out=None, learners: int | None = None, execution: Execution = Execution(), **launch) -> dict:
    """Train every agent of `config` on the local machine's cores (system/learners.py: K learner
    programs of widths fixed by the agents alone) in the one run directory `out`; returns its
    summary (what OUT/summary.json holds, "placement" included)."""
    chosen = plan(config, execution, learners)
    if chosen.learners > 1:
        return run(config, chosen, out, execution, **launch)
    if out is None:
        return dict(train_run(config, execution=execution).summary)
    result = train_run(config, out=out, execution=execution, callbacks=[KeepPlan(out, chosen)])
    return record(out, chosen, dict(result.summary))


def placement_of(out) -> dict | None:
    """The "placement" a finished run's summary.json records (None if it has none)."""
    path = Path(out) / "summary.json"
    return json.loads(path.read_text()).get("placement") if path.exists() else None

"""One run on every core: a population wider than one learner program trains as several learner
processes (system/learners.py says how many and why), run by the local launcher as the shards
of a study, and merged into one run directory.

    summary = jaxlander.study.train(config, out="runs/x")            # the rule decides
    summary = jaxlander.study.train(config, out="runs/x", learners=1)  # today's one program

A run of K > 1 learners is a study of K shards whose study.json records the plan (its
"placement"); its merged episodes.csv, metrics.csv, evals.csv and summary.json have a single
run's format, so `evaluate`, `plot`, `export` and `--resume` (each learner bitwise from its own
newest checkpoint) read it as one run, and its lock is the study's. A run of one learner is
`jaxlander.train`'s, with the plan added to its summary.json.

Here, above the façade, because it launches processes (study/local.py, with its retries and the
stall watchdog); api/ cannot import study/.
"""

from __future__ import annotations

import json
from pathlib import Path

from jaxlander.api.training import train as train_run
from jaxlander.config import Config, Execution, members
from jaxlander.runtime.runlog import write_summary
from jaxlander.study.control import run as run_study
from jaxlander.system import cores
from jaxlander.system.learners import LearnerPlan, decide
from jaxlander.system.placement import backend


def single_because(config: Config, execution: Execution = Execution()) -> str | None:
    """Why a run of `config` keeps one learner (today's placement) whatever its width, or None."""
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


def plan(config: Config, execution: Execution = Execution(), learners: int | None = None,
         because: str | None = None) -> LearnerPlan:
    """The learner plan of a run of `config` on this process's allowed cores. learners: K by hand
    (None: the rule). because: another reason to keep one learner (the CLI's videos)."""
    return decide(len(members(config)), config.num_envs, len(cores.allowed()) or 1, learners,
                  because or single_because(config, execution))


def run(config: Config, learner_plan: LearnerPlan, out, execution: Execution = Execution(), **launch) -> dict:
    """Train `config` as `learner_plan.learners` learner processes in the one run directory `out`;
    returns its merged summary (with "placement"). launch: study.options.Launch's fields."""
    return run_study(config, learner_plan.learners, out, launcher="local", execution=execution,
                     placement=learner_plan.describe(), **launch)


def record(out, learner_plan: LearnerPlan, summary: dict) -> dict:
    """Add the plan to a one-learner run's summary (and its RUN_DIR/summary.json)."""
    summary["placement"] = learner_plan.describe()
    path = Path(out) / "summary.json"
    if path.exists():  # rewritten atomically, as the run wrote it, plus the plan
        write_summary(Path(out), {**json.loads(path.read_text()), "placement": summary["placement"]})
    return summary


def train(config: Config, out=None, learners: int | None = None, execution: Execution = Execution(),
          **launch) -> dict:
    """Train every agent of `config` on this machine's cores (system/learners.py: K learner
    programs of widths fixed by the agents alone) in the one run directory `out`; returns its
    summary (what OUT/summary.json holds, "placement" included)."""
    chosen = plan(config, execution, learners)
    if chosen.learners > 1:
        return run(config, chosen, out, execution, **launch)
    result = train_run(config, out=out, execution=execution)
    return record(out, chosen, dict(result.summary)) if out is not None else dict(result.summary)


def placement_of(out) -> dict | None:
    """The "placement" a finished run's summary.json records (None if it has none)."""
    path = Path(out) / "summary.json"
    return json.loads(path.read_text()).get("placement") if path.exists() else None

"""The commands `jaxlander train | tune | evaluate | export | plot`, each a parsed namespace handed
to the library.

Imported by `cli.main` once the train command has claimed its loop's core (this module imports
JAX, and pinning reaches JAX's threads only if none has started yet: system/placement.py). Each
command raises the library's exceptions; `cli.main` prints them in one line and exits with
`errors.exit_code`.
"""

from __future__ import annotations

import json
import os
import shlex
import time
from pathlib import Path

from jaxlander import study
from jaxlander.api import tune as tuning  # Optuna itself is imported by the tune command only
from jaxlander.api.aggregate import plot_aggregate
from jaxlander.api.export import export as export_agent
from jaxlander.api.plot import plot_runs, runs_of
from jaxlander.api.trained import load_policies
from jaxlander.api.training import out_of_memory_is_one_line, resume
from jaxlander.api.training import train as train_run
from jaxlander.api.tune_report import describe_best
from jaxlander.api.video import DEFAULT_EVERY, VideoRecorder
from jaxlander.cli import bench as bench_command
from jaxlander.cli.args import (
    check_same_config,
    check_study_flags,
    check_video_flags,
    config_from_args,
    execution_from_args,
    explicit_config_flags,
    is_study,
    launch_from_args,
    tracking_from_args,
)
from jaxlander.config import Config, validate
from jaxlander.config.files import to_toml
from jaxlander.config.programs import programs
from jaxlander.errors import UsageError
from jaxlander.runtime import shards
from jaxlander.runtime.episodes import evaluate_policies, record_video, summarize
from jaxlander.runtime.rundir import check_creatable, refuse_existing, refuse_shape_groups
from jaxlander.runtime.runlog import print_summary
from jaxlander.study import learners
from jaxlander.system import placement
from jaxlander.system.compile_cache import apply as apply_compile_cache


def _refuse_with_resume(ns) -> None:
    """The flags a --resume cannot take: RUN_DIR keeps its own learners and config."""
    if ns.learners is not None:
        raise UsageError("--resume continues RUN_DIR with its own learners; do not give --learners with it")
    if ns.config is not None or ns.print_config:
        raise UsageError(
            "--resume continues RUN_DIR with its own config; do not give --config or --print-config with it"
        )


def train(ns) -> int:
    """`jaxlander train`: one run (started or resumed; its population in one learner program or
    several, study/learners.py), or a study (--shards, --shard, --merge)."""
    if is_study(ns):
        return _study(ns)
    if placement.backend() != "cpu":
        placement.gpu_memory_default()
    check_video_flags(ns)
    execution = execution_from_args(ns)
    if ns.resume is not None:
        if ns.out is not None:
            raise UsageError("--resume continues RUN_DIR in place; do not give --out with it")
        refuse_shape_groups(ns.resume, "jaxlander tune --resume continues the tune; train --resume continues")
        _refuse_with_resume(ns)
        saved = _run_config(Path(ns.resume))
        with out_of_memory_is_one_line(ns.resume):
            result = resume(
                ns.resume,
                check=lambda config: check_same_config(ns, config),
                callbacks=_videos(ns, saved, ns.resume),
                execution=execution.replace(track=tracking_from_args(ns, ns.resume)),
            )
        learners.record_resumed(ns.resume, result.summary)  # the plan it kept at its first checkpoint
        out = ns.resume
    else:
        config = config_from_args(ns)
        if ns.print_config:
            print(to_toml(config, execution.given()), end="")
            return 0
        out = ns.out or os.path.join("runs", time.strftime("%Y%m%d-%H%M%S"))
        check_creatable(Path(out))
        refuse_existing(out)
        execution = execution.replace(track=tracking_from_args(ns))
        if ns.capture_video and len(programs(config)) > 1:
            raise UsageError(
                "--capture-video records the agents of one learner program, and these agents train as "
                f"{len(programs(config))} programs; render an episode of agent 0 once they are trained with "
                "`jaxlander evaluate RUN_DIR --video FILE.mp4`"
            )
        plan = learners.plan(
            config,
            execution,
            ns.learners,
            because="videos (--capture-video) are recorded by one process" if ns.capture_video else None,
        )
        if plan.learners > 1:  # one run on every core: learner processes, merged (study/learners.py)
            print_summary(out, learners.run(config, plan, out, execution=execution))
            return 0
        with out_of_memory_is_one_line(out, config):
            result = train_run(
                config,
                out=out,
                callbacks=[*_videos(ns, config, out), learners.KeepPlan(out, plan)],
                execution=execution,
            )
        learners.record(out, plan, result.summary)
    print_summary(out, result.summary)
    return 0


def _study(ns) -> int:
    """`jaxlander train` of a study: --merge OUT, --shard I/N (one shard here), --shards N, or
    --resume of a study (every unfinished shard, by the launcher)."""
    check_study_flags(ns)
    if ns.merge is not None:
        print_summary(ns.merge, study.merge(ns.merge))
        return 0
    execution = execution_from_args(ns)
    if ns.shard is not None:
        i, n = shards.parse_shard(ns.shard)
        if ns.resume is not None:
            found = study.study_for_shard(ns.resume, i, n, check=lambda config: check_same_config(ns, config))
        else:
            config = config_from_args(ns)
            if ns.print_config:
                print(to_toml(config, execution.given()), end="")
                return 0
            found = study.study_for_shard(
                ns.out or os.path.join("runs", time.strftime("%Y%m%d-%H%M%S")), i, n, config=config
            )
        result = study.run_shard(found, i, ns.cpus_per_shard, execution)
        print_summary(found.shard_dir(i), result.summary)
        return 0
    if ns.resume is not None:
        out = ns.resume
        summary = study.resume(
            out, execution=execution, check=lambda config: check_same_config(ns, config), **launch_from_args(ns)
        )
    else:
        config = config_from_args(ns)
        if ns.print_config:
            print(to_toml(config, execution.given()), end="")
            return 0
        out = ns.out or os.path.join("runs", time.strftime("%Y%m%d-%H%M%S"))
        summary = study.run(config, ns.shards, out, execution=execution, **launch_from_args(ns))
    print_summary(out, summary)
    return 0


def _run_config(run_dir: Path) -> Config | None:
    """RUN_DIR/config.json of a run to resume (None if there is none: resume says so); one line
    (a UsageError) if it is not JSON or not a valid config."""
    path = run_dir / "config.json"
    if not path.is_file():
        return None
    try:
        saved = json.loads(path.read_text())
        if not isinstance(saved, dict):
            raise ValueError(f"a JSON {type(saved).__name__}, not an object")
        return validate(Config.from_dict(saved))
    except (OSError, ValueError, TypeError) as exc:  # ConfigError and JSON errors are ValueErrors
        raise UsageError(
            f"--resume {run_dir}: {path} is not a readable jaxlander config ({exc}); it cannot be resumed"
        ) from None


def _videos(ns, config: Config | None, run_dir) -> list:
    """The --capture-video recorders ([] without it); a bad video flag is a UsageError (one line)."""
    if not ns.capture_video or config is None:  # no config.json: resume says so, in its own words
        return []
    every = DEFAULT_EVERY if ns.video_every is None else ns.video_every
    try:
        return [VideoRecorder(config, run_dir, every, tuple(ns.video_agents or (0,)))]
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def evaluate(ns) -> int:
    """`jaxlander evaluate RUN_DIR`: the run's agents over --episodes episodes; prints JSON."""
    if ns.episodes < 1:
        raise UsageError(f"--episodes must be >= 1, got {ns.episodes}")
    if not 0.0 <= ns.epsilon <= 1.0:
        raise UsageError(f"--epsilon must be in [0, 1], got {ns.epsilon}")
    refuse_shape_groups(ns.run_dir, "evaluate")
    apply_compile_cache(not ns.no_compile_cache)
    policies = load_policies(Path(ns.run_dir), ns.params)
    returns = evaluate_policies(policies, ns.episodes, seed=ns.seed, epsilon=ns.epsilon)
    report = summarize(returns.reshape(-1))
    report["agents"] = [
        dict(seed=p.config.seeds[0], params=p.params_source, **summarize(r)) for p, r in zip(policies, returns)
    ]
    if ns.video:
        report["video"] = ns.video
        report["video_return"] = record_video(policies[0], ns.video, seed=ns.seed, epsilon=ns.epsilon)
    print(json.dumps(report, indent=2))
    return 0


def export(ns) -> int:
    """`jaxlander export RUN_DIR OUT`: prints OUT."""
    refuse_shape_groups(ns.run_dir, "export")
    command = f"jaxlander export {shlex.quote(ns.run_dir)} {shlex.quote(ns.out)} --agent {ns.agent}" + (
        f" --params {ns.params}" if ns.params else ""
    )
    print(export_agent(ns.run_dir, ns.out, ns.agent, ns.params, command=command))
    return 0


def plot(ns) -> int:
    """`jaxlander plot RUN_DIR ... --out FIG.png [--aggregate ...]`."""
    if ns.aggregate:
        plot_aggregate(runs_of(ns.run_dirs), Path(ns.out), ns.stat, ns.axis, ns.points, ns.window, ns.reps)
    else:
        plot_runs(runs_of(ns.run_dirs), Path(ns.out))
    print(ns.out)
    return 0


def tune(ns) -> int:
    """`jaxlander tune`: a new tune (--space, --trials) or --resume TUNE_DIR; prints the best trial."""
    tuning._optuna()  # without the extra: one line naming it
    execution = execution_from_args(ns).replace(track=tracking_from_args(ns, ns.resume))
    if ns.resume is not None:
        if ns.out or ns.space or ns.config or ns.trials is not None or explicit_config_flags(ns) or ns.storage:
            raise UsageError(
                "--resume continues TUNE_DIR's study with its own space, config and storage; give no "
                "--out, --space, --config, --trials, --storage or config flags with it"
            )
        out = ns.resume
        study = tuning.resume_tune(out, execution=execution)
    else:
        if ns.space is None:
            raise UsageError("jaxlander tune needs --space SPACE.toml (or --resume TUNE_DIR)")
        config = config_from_args(ns)
        out = ns.out or os.path.join("runs", time.strftime("tune-%Y%m%d-%H%M%S"))
        check_creatable(Path(out))
        refuse_existing(out)
        with out_of_memory_is_one_line(out, config):
            study = tuning.tune(
                config,
                ns.space,
                trials=16 if ns.trials is None else ns.trials,
                max_live=config.max_live,
                out=out,
                storage=ns.storage,
                sampler=ns.sampler,
                pruner=ns.pruner,
                startup_trials=ns.startup_trials,
                execution=execution,
                group_trials=ns.group_trials,
            )
    print(describe_best(Path(out), study))
    return 0


COMMANDS = {
    "train": train,
    "evaluate": evaluate,
    "plot": plot,
    "export": export,
    "tune": tune,
    "bench": bench_command.command,  # cli/bench.py
}

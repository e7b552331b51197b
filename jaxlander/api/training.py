"""`jaxlander.train` and `jaxlander.resume`: a run started, or continued from its checkpoint.

Each checks the config, places the run on the CPU (system.placement), claims the run directory
(runtime.rundir) and hands over to the host loop (runtime.loop._Run).
"""

from __future__ import annotations

import contextlib
import json
import os
from pathlib import Path

import jax

from jaxlander.config import Config, ConfigError, Execution, check_run, differing_fields, families, members
from jaxlander.config import validate as validate_config
from jaxlander.config.programs import check_one_program
from jaxlander.config.execution import split_legacy
from jaxlander.envs.recipe import EnvRecipe, fn_name, register_fn
from jaxlander.envs.vector import EnvSpec, check_env
from jaxlander.errors import AlreadyFinished, TrainingError, warn
from jaxlander.learn import precision
from jaxlander.runtime import checkpoint, rundir, tracking
from jaxlander.runtime.heartbeat import Heartbeat
from jaxlander.runtime.loop import TrainResult, _Run
from jaxlander.runtime.records import AgentRecord
from jaxlander.runtime.rundir import holds_files, prepare_run_dir
from jaxlander.system import compiles, cores, memory
from jaxlander.system.compile_cache import apply as apply_compile_cache
from jaxlander.system.placement import (
    EnvWorkerChoice,
    claimed,
    default_pin_cpu,
    env_worker_choice,
    pinned_to,
    plan,
)

EXECUTION_FILE = "execution.json"


def train(
    config: Config,
    out=None,
    progress=None,
    pin_cpu=None,
    callbacks=(),
    track=None,
    compile_cache=None,
    execution: Execution | None = None,
    env_fn=None,
    exist_ok: bool = False,
    trials=None,
) -> TrainResult:
    """Train one agent per seed in `config.seeds` (and per variant in `config.variants`) together,
    as one vmapped program; write the run to `out` if given (with checkpoints to resume from).
    A config whose agents train as several programs (config/programs.py: `--algo dqn c51`) is a
    ConfigError here: `jaxlander.study.train(config, out=...)` and the CLI train each program as
    learners of its own in one run directory.

    env_fn: a callable returning the env (a gymnasium.Env, wrappers included), called with
    `config.env_kwargs`; the run records its `module:qualname` as `config.env_fn`, which a resume or
    `jaxlander evaluate` in another process imports (one defined in a script or a notebook: pass it
    to `resume` again). `config.env_id` then only names the env.

    exist_ok: where `out` already holds a run of this same config (a notebook cell run again),
    return it instead of refusing: a finished run is read back (its final state, records and
    summary; nothing is trained or written), an unfinished one is resumed. A run of another
    config, or a directory that is no run, is still refused: nothing there is ever removed.

    execution: how it runs (config.Execution: env workers, devices, checkpoints, pinning, progress
    bar, compilation cache, trackers); it never changes a result. Its run-layout fields are saved
    in RUN_DIR/execution.json for `resume`. progress, pin_cpu, track and compile_cache are its
    fields given one by one (not with `execution`). callbacks:
    `callbacks.Callback`s called at episode ends, log points and checkpoints.
    trials: api/tune.py's Trials (jaxlander.tune), which decides each agent's config as it starts.
    Returns a TrainResult whose `summary` is what summary.json holds. Raises TrainingError when an
    env fails or every agent diverges, Interrupted after SIGINT/SIGTERM/SIGUSR2 (a checkpoint saved).
    """
    if env_fn is not None:
        config = config.replace(env_fn=register_fn(env_fn))
    if exist_ok and out is not None and holds_files(out):
        given = dict(progress=progress, pin_cpu=pin_cpu, callbacks=callbacks, track=track, compile_cache=compile_cache)
        return _reuse(config, Path(out), dict(given, execution=execution))
    config, execution = check_run(
        config, _execution(execution, progress=progress, pin_cpu=pin_cpu, track=track, compile_cache=compile_cache)
    )
    check_one_program(config)  # agents of several programs: jaxlander.study.train runs each as learners
    track = tracking.checked(execution.track)
    apply_compile_cache(execution.compile_cache)
    pin_cpu, chosen = pin_choice(execution, config)
    where = plan(pin_cpu, config, execution, env_worker=chosen)
    precision.apply_backend_precision(config.precision, where.backend)
    with claimed(where), pinned_to(where.learner):
        return _start(config, execution, out, pin_cpu, where, callbacks, track, trials)


def _start(config: Config, execution: Execution, out, pin_cpu, where, callbacks, track, trials) -> TrainResult:
    """The part of `train` that runs placed and pinned: the env checked, the run directory
    prepared and locked, its config, execution and trackers written, the loop run."""
    spec = check_env(EnvRecipe.of(config))
    config, note = env_defaults(config, spec)
    memory.check(config, spec.obs_dim, spec.num_actions)  # before the run dir or any buffer exists
    run_dir = prepare_run_dir(out) if out is not None else None
    if note:  # once the run is sure to start: bad input is one line and nothing else
        warn(note)
    unrecorded = families.unrecorded_import(config) if run_dir is not None else None
    if unrecorded:
        warn(unrecorded)
    with rundir.run_lock(run_dir) if run_dir is not None else contextlib.nullcontext():
        if run_dir is not None:
            (run_dir / "config.json").write_text(json.dumps(config.to_dict(), indent=2) + "\n")
            write_execution(run_dir, execution)
            track.save(run_dir)
        with beating(run_dir) as beat:
            run = _Run(config, execution, spec, run_dir, pin_cpu == "split", where, callbacks, track, beat, trials)
            run.start()
            return run.execute(execution.progress)


def resume(
    run_dir,
    progress=None,
    pin_cpu=None,
    check=None,
    callbacks=(),
    track=None,
    compile_cache=None,
    execution: Execution | None = None,
    env_fn=None,
    trials=None,
) -> TrainResult:
    """Continue the run in `run_dir` from its newest good checkpoint, exactly as if never stopped,
    executed as `execution` says (any choices: they never change a result). Its run-layout fields
    left at None are the run's own (execution.json); the other arguments are train's; a resume
    without trackers keeps the run's own.

    check(saved_config): called before anything is changed; raise ConfigError there to refuse a
    resume with other settings. Raises AlreadyFinished for a finished run, CheckpointError when
    no checkpoint is usable. env_fn: the callable the run was trained with (train's env_fn), for
    one that cannot be imported here (defined in a script or a notebook); it must have the name the
    run recorded.
    """
    run_dir = Path(run_dir)
    if not (run_dir / "config.json").exists():
        raise checkpoint.CheckpointError(f"{run_dir} is not a jaxlander run directory (no config.json)")
    saved, execution = check_run(
        Config.from_dict(json.loads((run_dir / "config.json").read_text())),
        _execution(execution, progress=progress, pin_cpu=pin_cpu, track=track, compile_cache=compile_cache),
        saved_execution(run_dir),
    )
    if env_fn is not None:
        if fn_name(env_fn) != saved.env_fn:
            raise ConfigError(
                f"env_fn {fn_name(env_fn)} differs from the run's {saved.env_fn}; resuming with "
                f"another env is not allowed"
            )
        register_fn(env_fn)
    apply_compile_cache(execution.compile_cache)
    pin_cpu, chosen = pin_choice(execution, saved)
    where = plan(pin_cpu, saved, execution, env_worker=chosen)  # before pinning, which hides the other cores
    precision.apply_backend_precision(saved.precision, where.backend)
    with claimed(where), pinned_to(where.learner), rundir.run_lock(run_dir):  # one writer: a second resume stops here
        if check is not None:  # first: a differing flag is refused whether or not the run has finished
            check(saved)
        if (run_dir / "summary.json").exists():
            raise AlreadyFinished(f"{run_dir} has already finished (summary.json is written); nothing to resume")
        if (run_dir / "checkpoint").is_dir():
            raise checkpoint.CheckpointError(
                f"{run_dir} was written by jaxlander 0.1 (checkpoint/ without host state); it cannot be resumed"
            )
        with beating(run_dir) as beat:  # a watchdog sees it from here on: loading, replaying, training
            return _continue(run_dir, saved, execution, pin_cpu, where, callbacks, beat, trials)


def _continue(run_dir: Path, saved: Config, execution: Execution, pin_cpu, where, callbacks, beat, trials=None):
    """The part of `resume` that runs in the locked run directory, beating."""
    spec = check_env(EnvRecipe.of(saved))
    memory.check(saved, spec.obs_dim, spec.num_actions, resume=True)  # before a checkpoint is loaded
    loaded = None
    if checkpoint.checkpoints(run_dir, clean=True):
        loaded = checkpoint.load_latest(run_dir, warn=warn, progress=beat.beat)
        if checkpoint.config_hash(saved) != checkpoint.config_hash(loaded.config):
            raise checkpoint.CheckpointError(
                f"{loaded.path} was written with another config than {run_dir}/config.json"
            )
    track = tracking.checked(execution.track, run_dir)  # None: the run's own trackers
    spec = loaded.spec if loaded is not None else spec
    write_execution(run_dir, execution)  # the layout it continues with, for the next resume
    run = _Run(saved, execution, spec, run_dir, pin_cpu == "split", where, callbacks, track, beat, trials)
    if loaded is None:  # stopped before its first checkpoint: nothing was kept, so it starts over
        warn(f"{run_dir} has no checkpoint yet (it stopped before the first); starting it from the beginning")
        run.start()
    else:
        run.restore(loaded)
    return run.execute(execution.progress)


@contextlib.contextmanager
def beating(run_dir):
    """The run's Heartbeat (runtime/heartbeat.py; into RUN_DIR/heartbeat.json, nowhere for None)
    for the `with` block, every XLA compile of this process announced in it."""
    beat = Heartbeat(run_dir)
    with compiles.announced(beat.compiling, beat.compiled):
        yield beat


def _reuse(config: Config, run_dir: Path, options: dict) -> TrainResult:
    """train(..., exist_ok=True) where `run_dir` holds files: the run there, if it is of `config`."""
    if not (run_dir / "config.json").is_file():
        raise ConfigError(
            f"out={str(run_dir)!r} holds files but no jaxlander run (no config.json); nothing there "
            f"is touched: choose another directory"
        )
    saved = Config.from_dict(json.loads((run_dir / "config.json").read_text()))
    differ = differing_fields(validate_config(config), saved)
    if differ:
        raise ConfigError(
            f"out={str(run_dir)!r} holds a run of another config ({', '.join(differ)} differ); it is "
            f"left as it is: choose another directory, or delete it to train afresh"
        )
    if not (run_dir / "summary.json").is_file():
        return resume(run_dir, **options)
    loaded = checkpoint.load_latest(run_dir)
    records = []
    for i, (m, d) in enumerate(zip(members(saved), loaded.host["records"])):
        rec = AgentRecord(i, m.seeds[0], m)
        rec.load_json(d)
        records.append(rec)
    summary = json.loads((run_dir / "summary.json").read_text())
    return TrainResult(
        config=saved,
        spec=loaded.spec,
        population=loaded.population,
        state=loaded.state,
        agents=records,
        summary=summary,
        run_dir=run_dir,
    )


LUNAR_LANDER = "LunarLander"


def env_defaults(config: Config, spec: EnvSpec) -> tuple:
    """(`config` with what its env decides filled in, a warning line or None). An unset
    --solved-threshold becomes the env's reward_threshold (200 for LunarLander-v3, so a preset run
    there is unchanged). When a preset tuned for LunarLander runs another env on that default, the
    warning says what it stops on and when it evaluates."""
    if config.solved_threshold is not None:
        return config, None
    if spec.reward_threshold is None:
        return config, (
            f"env {config.env_id} has no reward_threshold, so no agent counts as solved; give "
            f"--solved-threshold to stop on one"
        )
    config = config.replace(solved_threshold=spec.reward_threshold)
    note = None
    if LUNAR_LANDER not in config.env_id and config.stop_when_solved:
        when = (
            f"; it evaluates every {config.eval_every:,} env steps from {config.eval_starts:,} on "
            f"(--eval-every, --eval-starts)"
            if config.eval_every
            else ""
        )
        never = (
            f", which --total-steps {config.total_steps:,} never reaches, so no agent can solve"
            if config.solved_by == "eval" and config.eval_every and config.eval_starts >= config.total_steps
            else ""
        )
        note = (
            f"the {config.preset} preset is tuned for LunarLander-v3; on {config.env_id} an agent is solved "
            f"at the env's reward_threshold {config.solved_threshold:g} (--solved-threshold){when}{never}"
        )
    return config, note


def pin_choice(execution: Execution, config: Config) -> tuple:
    """(The placement, system.placement's pin_cpu, of `config` run as `execution` says; the
    EnvWorkerChoice behind it). "auto" is `jaxlander train`'s: K env workers for --env-workers K,
    nothing pinned with async envs or overlap, else the envs in a worker process where
    --env-worker, or without that flag system.placement.env_worker_rule, says so (else the loop
    pinned)."""
    if execution.pin_cpu != "auto":
        on = execution.pin_cpu == "worker" or bool(execution.env_workers)
        return execution.pin_cpu, EnvWorkerChoice(on, f"pin_cpu={execution.pin_cpu!r}", "placement given")
    if execution.env_workers:
        k = execution.env_workers
        pin = default_pin_cpu(env_worker=execution.env_worker is not False)
        return pin, EnvWorkerChoice(True, f"--env-workers {k}", f"{k} env workers asked for")
    if execution.async_envs or config.overlap:
        flag = "--async-envs" if execution.async_envs else "--overlap"
        return False, EnvWorkerChoice(False, flag, f"{flag}: the envs step in this process's own way, unpinned")
    chosen = env_worker_choice(execution, config, len(cores.allowed()))
    return ("worker" if chosen.on else True), chosen


def saved_execution(run_dir) -> dict:
    """The run-layout fields `run_dir` was last run with: its execution.json, or for a run from
    before Execution, those of its config.json; {} where it has neither."""
    run_dir = Path(run_dir)
    try:
        if (run_dir / EXECUTION_FILE).is_file():
            return json.loads((run_dir / EXECUTION_FILE).read_text())
        return split_legacy(json.loads((run_dir / "config.json").read_text()))[1]
    except (OSError, ValueError) as exc:
        raise ConfigError(f"{run_dir}: {EXECUTION_FILE} or config.json is unreadable ({exc})") from None


def write_execution(run_dir: Path, execution: Execution) -> None:
    """RUN_DIR/execution.json, written whole or not at all (a reader never sees half of it)."""
    tmp = run_dir / f".{EXECUTION_FILE}.tmp"
    tmp.write_text(json.dumps(execution.run_fields(), indent=2) + "\n")
    os.replace(tmp, run_dir / EXECUTION_FILE)


def _execution(execution: Execution | None, **fields) -> Execution:
    given = {k: v for k, v in fields.items() if v is not None}
    if execution is None:
        return Execution(**given)
    if given:
        raise TypeError(f"give {', '.join(given)} in `execution`, not beside it")
    return execution


@contextlib.contextmanager
def out_of_memory_is_one_line(run_dir, config: Config | None = None):
    """An allocation failure mid-run (another process took the memory) becomes a TrainingError
    (one line, exit 1) naming the agents and buffer size; the checkpoints are left as they are."""
    try:
        yield
    except (jax.errors.JaxRuntimeError, MemoryError) as exc:
        if not (isinstance(exc, MemoryError) or memory.is_out_of_memory(exc)):
            raise
        if config is None:
            config = Config.from_dict(json.loads((Path(run_dir) / "config.json").read_text()))
        found = checkpoint.checkpoints(run_dir) if Path(run_dir).is_dir() else []
        raise TrainingError(memory.oom_message(config, found[0] if found else None)) from None

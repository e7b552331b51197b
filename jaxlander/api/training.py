"""`jaxlander.train` and `jaxlander.resume`: a run started, or continued from its checkpoint.

Each checks the config, places the run on the CPU (system.placement), claims the run directory
(runtime.rundir) and hands over to the host loop (runtime.loop._Run).
"""

from __future__ import annotations

import contextlib
import json
from pathlib import Path

from jaxlander.config import Config, validate
from jaxlander.errors import AlreadyFinished, warn
from jaxlander.learn import precision
from jaxlander.runtime import checkpoint, rundir, tracking
from jaxlander.runtime.loop import TrainResult, _Run
from jaxlander.runtime.rundir import prepare_run_dir
from jaxlander.envs.vector import check_env
from jaxlander.system import memory
from jaxlander.system.compile_cache import apply as apply_compile_cache
from jaxlander.system.placement import claimed, plan, pinned_to


def train(config: Config, out=None, progress: bool = False, pin_cpu=False, callbacks=(), track=None,
          compile_cache=True) -> TrainResult:
    """Train one agent per seed in `config.seeds` (and per variant in `config.variants`) together,
    as one vmapped program; write the run to `out` if given (with checkpoints to resume from).

    pin_cpu: where the loop's threads and the envs run (see placement; the CLI passes "worker",
    the envs in a process of their own on another core). callbacks: `callbacks.Callback`s called
    at episode ends, log points and checkpoints. track: tracking.Tracking, the trackers of the logs.
    compile_cache: JAX's persistent compilation cache for this process from now on (True: in
    compile_cache.default_dir(); False: off; a path); it never changes a result.
    Returns a TrainResult whose `summary` is what summary.json holds. Raises TrainingError when an
    env fails or every agent diverges, Interrupted after SIGINT/SIGTERM/SIGUSR2 (a checkpoint saved).
    """
    config = validate(config)
    track = tracking.checked(track)
    apply_compile_cache(compile_cache)
    where = plan(pin_cpu, config)
    precision.apply_backend_precision(config.precision, where.backend)
    with claimed(where), pinned_to(where.learner):
        spec = check_env(config.env_id)
        memory.check(config, spec.obs_dim, spec.num_actions)  # before the run dir or any buffer exists
        run_dir = prepare_run_dir(out) if out is not None else None
        with rundir.run_lock(run_dir) if run_dir is not None else contextlib.nullcontext():
            if run_dir is not None:
                (run_dir / "config.json").write_text(json.dumps(config.to_dict(), indent=2) + "\n")
                track.save(run_dir)
            run = _Run(config, spec, run_dir, None, pin_cpu == "split", where, callbacks, track)
            run.start()
            return run.execute(progress)


def resume(run_dir, progress: bool = False, pin_cpu=False, check=None, callbacks=(), track=None,
           compile_cache=True) -> TrainResult:
    """Continue the run in `run_dir` from its newest good checkpoint, exactly as if never stopped.
    The other arguments are train's.

    check(saved_config): called before anything is changed; raise ConfigError there to refuse a
    resume with other settings. Raises AlreadyFinished for a finished run, CheckpointError when
    no checkpoint is usable.
    """
    run_dir = Path(run_dir)
    if not (run_dir / "config.json").exists():
        raise checkpoint.CheckpointError(f"{run_dir} is not a jaxlander run directory (no config.json)")
    saved = validate(Config.from_dict(json.loads((run_dir / "config.json").read_text())))
    apply_compile_cache(compile_cache)
    where = plan(pin_cpu, saved)  # before pinning, which hides the other cores
    precision.apply_backend_precision(saved.precision, where.backend)
    with claimed(where), pinned_to(where.learner), rundir.run_lock(run_dir):  # one writer: a second resume stops here
        if (run_dir / "summary.json").exists():
            raise AlreadyFinished(f"{run_dir} has already finished (summary.json is written); nothing to resume")
        if (run_dir / "checkpoint").is_dir():
            raise checkpoint.CheckpointError(f"{run_dir} was written by jaxlander 0.1 (checkpoint/ without host "
                                             f"state); it cannot be resumed")
        spec = check_env(saved.env_id)
        memory.check(saved, spec.obs_dim, spec.num_actions, resume=True)  # before a checkpoint is loaded
        loaded = None
        if checkpoint.checkpoints(run_dir, clean=True):
            loaded = checkpoint.load_latest(run_dir, warn=warn)
            if checkpoint.config_hash(saved) != checkpoint.config_hash(loaded.config):
                raise checkpoint.CheckpointError(f"{loaded.path} was written with another config than "
                                                 f"{run_dir}/config.json")
        if check is not None:
            check(saved)
        track = tracking.checked(track, run_dir)  # None: the run's own trackers
        spec = loaded.spec if loaded is not None else spec
        run = _Run(saved, spec, run_dir, loaded and loaded.population, pin_cpu == "split", where, callbacks, track)
        if loaded is None:  # stopped before its first checkpoint: nothing was kept, so it starts over
            warn(f"{run_dir} has no checkpoint yet (it stopped before the first); starting it from the beginning")
            run.start()
        else:
            run.restore(loaded)
        return run.execute(progress)

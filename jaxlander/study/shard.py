"""One shard of a study, trained or continued in this process: what `jaxlander train --shard I/N`,
a SLURM array task, each local launcher's process and each Ray task run.

A shard is a run directory like any other (runtime/shards.py); this starts it, or resumes it from
its newest checkpoint (bitwise, so a shard restarted any number of times ends as one that never
stopped), on `cpus_per_shard` cores of its own, and records each attempt in OUT/launch/<i>.jsonl.
While it runs, SIGUSR1 writes every thread's Python stack to OUT/launch/<i>.log (faulthandler,
from its C signal handler, so a main thread blocked inside XLA answers too): the stall watchdog
(study/watchdog.py) asks for them before it kills a stalled shard, and anyone may (`kill -USR1`).
"""

from __future__ import annotations

import contextlib
import faulthandler
import signal
import sys
from pathlib import Path

from jaxlander.api.training import TrainResult, out_of_memory_is_one_line, resume, train
from jaxlander.config import Config, ConfigError, Execution, differing_fields
from jaxlander.errors import AlreadyFinished
from jaxlander.runtime import checkpoint, shards
from jaxlander.runtime.rundir import check_creatable
from jaxlander.system import cores
from jaxlander.system.placement import claim_loop_core, confine


def study_for_shard(out, i: int, n: int | None = None, config: Config | None = None, check=None) -> shards.Study:
    """The study that shard i of n belongs to: the one in `out`, or, given `config`, the study of
    `config` in n shards made in `out` if it is not there yet (several array tasks may start at once:
    the first writes it, the others check it is the same). ConfigError (one line) otherwise.
    check(saved_config), for an existing study: raise there to refuse it (other flags than its own)."""
    if config is not None:
        shards.split(config, n)  # a bad n or i: one line before anything is written
        check_creatable(Path(out))
        study = shards.create(out, config, n, fresh=False)
    else:
        study = shards.open_study(out)
        if check is not None:
            check(study.config)
    if n is not None and n != study.n:
        raise ConfigError(f"--shard {i}/{n}: the study in {out} has {study.n} shards")
    if not 0 <= i < study.n:
        raise ConfigError(f"--shard {i}/{study.n}: shards are numbered 0 to {study.n - 1}")
    return study


def run_shard(
    study: shards.Study, i: int, cpus_per_shard: int | None = None, execution: Execution = Execution()
) -> TrainResult:
    """Train shard i of `study` in this process, or continue it from its newest checkpoint.
    Raises AlreadyFinished for a finished shard, and train's and resume's exceptions."""
    config, run_dir = study.shard_config(i), study.shard_dir(i)
    if study.finished(i):
        raise AlreadyFinished(f"shard {i}/{study.n} of {study.out} has already finished; nothing to resume")
    if execution.pin_cpu and not cores.held():  # a Ray task; the CLI claimed its loop core first thing
        claim_loop_core()
    if cpus_per_shard:
        confine(cpus_per_shard)
    started = study.started(i)
    found = checkpoint.checkpoints(run_dir) if started else []
    shards.record_attempt(
        study, i, node=_ray_node(), cores=cores.allowed(), resumes_from=found[0].name if found else None
    )

    def same(saved):
        if differing_fields(config, saved):
            raise ConfigError(f"{run_dir}/config.json is not shard {i} of the study in {study.out}")

    with out_of_memory_is_one_line(run_dir, config), stacks_on_signal(shards.log_path(study, i)):
        if started:
            return resume(run_dir, execution=execution, check=same)
        return train(config, out=run_dir, execution=execution)


@contextlib.contextmanager
def stacks_on_signal(log: Path, signum: int = signal.SIGUSR1):
    """For the `with` block, `signum` appends every thread's Python stack to `log`."""
    log.parent.mkdir(parents=True, exist_ok=True)
    with open(log, "a") as f:  # kept open: faulthandler writes to its descriptor
        faulthandler.register(signum, file=f, all_threads=True)
        try:
            yield
        finally:
            faulthandler.unregister(signum)


def _ray_node():
    """The Ray node this process runs on, in a Ray task; else None."""
    if "ray" not in sys.modules:
        return None
    try:
        import ray

        return ray.get_runtime_context().get_node_id() if ray.is_initialized() else None
    except Exception:  # noqa: BLE001 - only a label in the attempt record
        return None

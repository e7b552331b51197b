"""`--launcher ray`: each shard of a study is one Ray task, retried by Ray when it dies.

A task runs shard i (study.shard.run_shard) in its worker process (`max_calls=1`, so
every attempt gets a fresh process whose JAX threads can still be pinned, and whose memory is
returned when it ends). It asks Ray for --cpus-per-shard CPUs (default 1 + --env-workers, or 2:
the loop and one env worker) and --gpus-per-shard GPUs, and claims that many free cores of its
node (cores.py), so shards that Ray puts on one node do not share cores. A local Ray (no cluster
address) shares this machine's cores out as the local launcher does.

Ray restarts a task whose worker or node died (`max_retries`); the new attempt resumes from the
shard's newest checkpoint. A shard stopped by a signal (preemption) raises ShardInterrupted,
which Ray retries too; one that fails (exit 1 or 2: an env error, bad input) raises ShardFailed,
which it does not. SIGINT, SIGTERM or SIGUSR2 to the launcher cancels the tasks: Ray then
interrupts each one's main thread as a SIGINT would, so the shard checkpoints and stops, for
`--resume OUT` to continue. A retry may start while the dead attempt's process is still exiting on its
node; it waits up to LOCK_WAIT_S for the shard directory's lock instead of failing on it.

OUT must be on storage every node sees (a shared filesystem); a path that looks node-local is
named in a warning when the launcher joins a cluster. Without --ray-address or RAY_ADDRESS a local
Ray starts, so the same command runs on a laptop. Ray is the optional extra `jaxlander[ray]`.
"""

from __future__ import annotations

import logging
import os
import sys
import time
from pathlib import Path

from jaxlander.config import Execution
from jaxlander.errors import RunDirLocked, ShardFailed, ShardInterrupted, UsageError, exit_code
from jaxlander.runtime import shards
from jaxlander.runtime.rundir import run_lock
from jaxlander.runtime.runlog import print_summary
from jaxlander.study.local import StopSignals, outcome
from jaxlander.study.options import Launch
from jaxlander.study.shard import run_shard
from jaxlander.system import cores

LOCK_WAIT_S = 120.0


def shard_task(out: str, i: int, cpus: int, execution: Execution) -> None:
    """The body of one shard's Ray task: shard i of the study in `out`, in this worker process,
    on `cpus` cores. A signal's stop raises ShardInterrupted (Ray retries it: it resumes), a
    failure ShardFailed (not retried: it would fail again); each prints its one line first."""
    study = shards.open_study(out)
    _wait_unlocked(study.shard_dir(i), LOCK_WAIT_S)
    try:
        result = run_shard(study, i, cpus, execution)
    except BaseException as exc:
        code = exit_code(exc)
        if code is None:
            raise
        print(f"jaxlander: {'' if code == 0 else 'error: '}{' '.join(str(exc).split())}", file=sys.stderr, flush=True)
        if code == 0:
            return
        if code >= 128:
            raise ShardInterrupted(f"{study.shard_dir(i)} stopped by signal {code - 128} (exit {code})") from None
        raise ShardFailed(f"{study.shard_dir(i)} failed with exit code {code}: {' '.join(str(exc).split())}") from None
    print_summary(study.shard_dir(i), result.summary)


def _wait_unlocked(run_dir: Path, timeout: float) -> None:
    """Wait until no process holds `run_dir`'s lock (a dead attempt's may still be exiting)."""
    deadline = time.monotonic() + timeout
    while run_dir.is_dir():
        try:
            with run_lock(run_dir):
                return
        except RunDirLocked:
            if time.monotonic() > deadline:
                return  # the shard itself then reports who holds it
            time.sleep(0.5)


def import_ray():
    try:
        import ray
    except ImportError:
        raise UsageError("--launcher ray needs Ray: pip install 'jaxlander[ray]'") from None
    return ray


def default_cpus(execution: Execution) -> int:
    """CPUs a shard asks for: its loop and its env workers (one where --env-workers is 0)."""
    return 1 + (execution.env_workers or 1)


def launch(study: shards.Study, todo: list, how: Launch, execution: Execution) -> None:
    """Run the shards in `todo` as Ray tasks and wait for them. Raises StudyFailed (one failed) or
    StudyInterrupted (a stop signal)."""
    ray = import_ray()
    address = how.ray_address or os.environ.get("RAY_ADDRESS") or None
    why = shards.node_local(study.out) if address else None
    if why:
        print(f"jaxlander: warning: {study.out} looks node-local ({why}); every Ray node must see it "
              f"(a shared filesystem)", file=sys.stderr, flush=True)
    # A local Ray shares this machine's cores out as the local launcher does.
    cpus = how.cpus_per_shard or (default_cpus(execution) if address else max(1, len(cores.allowed()) // len(todo)))
    ray.init(address=address, include_dashboard=False, logging_level=logging.WARNING, log_to_driver=True)
    try:
        task = ray.remote(max_calls=1)(shard_task).options(
            num_cpus=cpus, num_gpus=how.gpus_per_shard or 0,
            max_retries=how.retries, retry_exceptions=[ShardInterrupted])
        refs = {task.remote(str(study.out), i, cpus, execution): i for i in todo}
        print(f"jaxlander: {len(todo)} shard{'s' * (len(todo) != 1)} of {study.out} as Ray tasks of {cpus} "
              f"CPU{'s' * (cpus != 1)} each", flush=True)
        _wait(ray, study, refs)
    finally:
        ray.shutdown()


def _wait(ray, study: shards.Study, refs: dict) -> None:
    """Wait for every task. SIGINT, SIGTERM or SIGUSR2 cancels them: Ray interrupts each task's main
    thread as a SIGINT would, so each shard checkpoints and stops (not retried: it was cancelled)."""
    failed, t0, cancelled = [], time.perf_counter(), False
    with StopSignals() as stop:
        while refs:
            if stop.signum is not None and not cancelled:
                for ref in refs:
                    ray.cancel(ref)
                cancelled = True
            ready, _ = ray.wait(list(refs), num_returns=1, timeout=0.5)
            for ref in ready:
                i = refs.pop(ref)
                try:
                    ray.get(ref)
                    print(f"jaxlander: shard {i}/{study.n} finished ({time.perf_counter() - t0:.1f} s since launch)",
                          flush=True)
                except ray.exceptions.RayError as exc:
                    if not cancelled:
                        failed.append(i)
                        cause = getattr(exc, "cause", None) or exc
                        print(f"jaxlander: shard {i}/{study.n} failed: {' '.join(str(cause).split())[:300]}",
                              flush=True)
    outcome(study, stop.signum, failed)

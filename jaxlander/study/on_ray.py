"""`--launcher ray`: each shard of a study is one Ray task, resubmitted when it dies or stalls.

A task runs shard i (study.shard.run_shard) in a fresh worker process (`max_calls=1`), asks Ray for
--cpus-per-shard CPUs (default 1 + --env-workers, or 2) and --gpus-per-shard GPUs, and claims that
many free cores of its node (cores.py). A local Ray (no cluster address) shares the local cores
out as the local launcher does.

The launcher retries, not Ray (`max_retries=0`), so --retries counts every early end: a lost
worker or node, or a signal on its node (ShardInterrupted), is submitted again and resumes from the
shard's checkpoint; a failure (exit 1 or 2: ShardFailed) is not. A stalled task (study/watchdog.py,
watched from its start on its node, which it marks first thing) is asked for its stacks, SIGKILLed
by a zero-CPU task on its node, cancelled and submitted again. SIGINT, SIGTERM or SIGUSR2 to the
launcher cancels the tasks, which checkpoint and stop. OUT must be on storage every node sees (a
node-local path is warned about). Without --ray-address or RAY_ADDRESS a local Ray starts. Ray is
the extra `jaxlander[ray]`."""

from __future__ import annotations

import logging
import os
import socket
import sys
import time
from pathlib import Path

from jaxlander.config import Execution
from jaxlander.errors import RunDirLocked, ShardFailed, ShardInterrupted, UsageError, exit_code
from jaxlander.runtime import shards
from jaxlander.runtime.rundir import run_lock
from jaxlander.runtime.runlog import print_summary
from jaxlander.study.local import KILL_WAIT_S, StopSignals, outcome, stall_line
from jaxlander.study.options import Launch
from jaxlander.study.shard import run_shard
from jaxlander.study.watchdog import DUMP_WAIT_S, NATIVE_WAIT_S, Stall, Watch, dump_and_kill
from jaxlander.system import cores

LOCK_WAIT_S = 120.0
# The wait for the task that asks a stalled shard on its node for its stacks and kills it: its
# worker's start, the stacks, gdb's native ones.
REMOTE_KILL_S = 30.0 + DUMP_WAIT_S + NATIVE_WAIT_S


def shard_task(out: str, i: int, cpus: int, execution: Execution) -> None:
    """The body of one shard's Ray task: shard i of the study in `out`, in this worker process,
    on `cpus` cores. A signal's stop raises ShardInterrupted (Ray retries it: it resumes), a
    failure ShardFailed (not retried: it would fail again); each prints its one line first."""
    study = shards.open_study(out)
    shards.mark_task_start(study, i)  # the watchdog times a silent start from here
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
    """Run the shards in `todo` as Ray tasks and wait for them. Raises StudyFailed (one failed, or
    died or stalled past the retries) or StudyInterrupted (a stop signal)."""
    ray = import_ray()
    address = how.ray_address or os.environ.get("RAY_ADDRESS") or None
    why = shards.node_local(study.out) if address else None
    if why:
        print(
            f"jaxlander: warning: {study.out} looks node-local ({why}); every Ray node must see it "
            f"(a shared filesystem)",
            file=sys.stderr,
            flush=True,
        )
    # A local Ray shares the local machine's cores out as the local launcher does.
    cpus = how.cpus_per_shard or (default_cpus(execution) if address else max(1, len(cores.allowed()) // len(todo)))
    ray.init(address=address, include_dashboard=False, logging_level=logging.WARNING, log_to_driver=True)
    try:
        # max_retries=0: the launcher retries (a dead worker, a lost node, a stalled shard), one count for all.
        task = ray.remote(max_calls=1)(shard_task).options(
            num_cpus=cpus, num_gpus=how.gpus_per_shard or 0, max_retries=0, runtime_env=worker_env()
        )
        print(
            f"jaxlander: {len(todo)} shard{'s' * (len(todo) != 1)} of {study.out} as Ray tasks of {cpus} "
            f"CPU{'s' * (cpus != 1)} each",
            flush=True,
        )
        out = os.path.abspath(study.out)  # a task's working directory is its worker's, not the driver's
        _wait(ray, study, todo, how, lambda i: task.remote(out, i, cpus, execution))
    finally:
        ray.shutdown()


def worker_env() -> dict:
    """The runtime_env of the launcher's tasks: Ray's workers at nice 0 (RAY_worker_niceness; one
    set in this process's environment is passed on instead). Ray starts workers at nice 15, to
    yield to its own daemons; a shard is the work, and at nice 15 beside busy processes it got 2-3%
    of a core: its first compile took minutes, the 'hang' of a shard's first compile under load."""
    return {"env_vars": {"RAY_worker_niceness": os.environ.get("RAY_worker_niceness", "0")}}


def _wait(ray, study: shards.Study, todo: list, how: Launch, submit) -> None:
    """Submit shards `todo` (submit(i): a task's ref) and wait for every task, restarting one that
    died (its worker or node lost, or stopped by a signal on its node) or stalled (study/watchdog.py;
    killed first) up to how.retries times. SIGINT, SIGTERM or SIGUSR2 cancels them: Ray interrupts
    each task's main thread as a SIGINT would, so each shard checkpoints and stops (not retried)."""
    tasks = _Tasks(ray, study, todo, how, submit)
    with StopSignals() as stop:
        for i in todo:
            tasks.start(i)
        while tasks.running:
            if stop.signum is not None:
                tasks.cancel()
            ready, _ = ray.wait(list(tasks.running), num_returns=len(tasks.running), timeout=0.5, fetch_local=False)
            for ref in ready:
                tasks.ended(ref)
            tasks.watch(stop)
    outcome(study, stop.signum, tasks.failed, stalled=tasks.hung)


class _Tasks:
    """The Ray tasks of one `_wait`: those running (ref -> its Watch), each shard's attempts, the
    shards that failed (`hung`: those whose last attempt stalled), and the stalled ones killed and
    not yet reported ended (shard -> when)."""

    def __init__(self, ray, study: shards.Study, todo: list, how: Launch, submit):
        self.ray, self.study, self.how, self.submit = ray, study, how, submit
        self.running, self.tries, self.failed, self.hung, self.killed = {}, {i: 0 for i in todo}, [], set(), {}
        self.t0, self.cancelled = time.perf_counter(), False

    def start(self, i: int) -> None:
        self.tries[i] += 1
        marker = shards.task_marker(self.study, i)
        self.running[self.submit(i)] = Watch(i, self.study.shard_dir(i), time.monotonic(), start_marker=marker)

    def cancel(self) -> None:
        """A stop signal came: cancel every running task (once)."""
        if not self.cancelled:
            for ref in self.running:
                self.ray.cancel(ref)
            self.cancelled = True

    def ended(self, ref) -> None:
        """Task `ref` is done: say how (its shard finished, died, failed), and start it again where
        it died within the retries or was a killed stalled attempt (none once cancelled)."""
        i, study, how = self.running.pop(ref).shard, self.study, self.how
        end = _ended(self.ray, ref)
        if self.killed.pop(i, None) is not None and end is not None:
            self._after_kill(i)
        elif end is None:
            print(
                f"jaxlander: shard {i}/{study.n} finished ({time.perf_counter() - self.t0:.1f} s since launch)",
                flush=True,
            )
        elif self.cancelled:
            return
        elif end[0] and self.tries[i] <= how.retries:
            print(
                f"jaxlander: shard {i}/{study.n} died ({end[1]}); restarting it from its newest checkpoint "
                f"(retry {self.tries[i]} of {how.retries})",
                flush=True,
            )
            self.start(i)
        else:
            self.failed.append(i)
            print(f"jaxlander: shard {i}/{study.n} failed: {end[1]}", flush=True)

    def watch(self, stop: StopSignals) -> None:
        """Kill the running tasks that stalled (retried unless `stop` has had a signal, read as each
        is killed), and give up on a killed one whose end Ray never reports."""
        now = time.monotonic()
        for ref, watch in list(self.running.items()):
            i = watch.shard
            if i in self.killed:  # its end is on its way; one Ray never reports is given up on
                if now - self.killed[i] > KILL_WAIT_S:
                    del self.running[ref], self.killed[i]
                    self._after_kill(i)
                continue
            stall = watch.check(now, self.how.stall_timeout, self.how.compile_timeout)
            if stall is not None:
                stacks, where = _stop_stalled(self.ray, self.study, stall, ref)
                self.killed[i] = time.monotonic()
                retry = stop.signum is None and self.tries[i] <= self.how.retries
                print(
                    stall_line(self.study, stall, stacks, self.tries[i], self.how.retries, retry, stop.signum, where),
                    flush=True,
                )

    def _after_kill(self, i: int) -> None:
        """A stalled attempt is over (its line is printed): start it again, or count it failed."""
        if self.tries[i] <= self.how.retries and not self.cancelled:
            self.start(i)
        elif not self.cancelled:
            self.failed.append(i)
            self.hung.add(i)


def _ended(ray, ref):
    """How a finished task ended: None (the shard finished), or (whether a retry may help, one line)."""
    try:
        ray.get(ref)
        return None
    except ray.exceptions.RayTaskError as exc:  # the shard raised: retried only if a signal stopped it
        cause = getattr(exc, "cause", None) or exc
        return isinstance(cause, ShardInterrupted), " ".join(str(cause).split())[:300]
    except (ray.exceptions.TaskUnschedulableError, ray.exceptions.RuntimeEnvSetupError) as exc:
        return False, " ".join(str(exc).split())[:300]
    except ray.exceptions.RayError as exc:  # its worker or node died, or it was cancelled
        return True, f"{type(exc).__name__}: {' '.join(str(exc).split())[:200]}"


def _stop_stalled(ray, study: shards.Study, stall: Stall, ref) -> tuple:
    """Ask a stalled task's process for its stacks and kill it (through a task on its node, or
    here if it runs on the launcher's machine), then cancel the task. Returns what became of the stacks and
    where the task ran, for the launcher's line."""
    node = next(
        (a.get("node") for a in reversed(shards.attempts(study, stall.shard)) if a.get("pid") == stall.pid), None
    )
    header = f"jaxlander: watchdog: shard {stall.shard}/{study.n} (pid {stall.pid}) stalled: {stall.describe()}"
    log, stacks, native = str(shards.log_path(study, stall.shard)), None, stall.phase == "compiling"
    if node:
        try:
            import ray.util.scheduling_strategies as strategies

            on_node = strategies.NodeAffinitySchedulingStrategy(node_id=node, soft=False)
            killer = ray.remote(num_cpus=0, max_retries=0)(dump_and_kill).options(
                scheduling_strategy=on_node, runtime_env=worker_env()
            )
            stacks = ray.get(killer.remote(stall.pid, log, header, native), timeout=REMOTE_KILL_S)
        except Exception:  # noqa: BLE001 - the node did not answer: kill it from here if it is here
            stacks = None
    if stacks is None and stall.host == socket.gethostname():
        stacks = dump_and_kill(stall.pid, log, header, native)
    try:
        ray.cancel(ref, force=True)  # kills the worker if it still runs; Ray does not retry a cancelled task
    except Exception:  # noqa: BLE001 - it may have ended meanwhile
        pass
    where = f" on node {node[:12]}" if node else ""
    return stacks or "its node did not answer, so no stacks", f"{where} (Ray task {ref.task_id().hex()[:16]})"

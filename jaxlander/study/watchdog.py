"""The stall watchdog of both launchers: a shard that stops beating is stopped, its stacks kept,
and retried like a shard that died.

A shard that hangs (a hung XLA compile, a deadlock, SIGSTOP) never dies, so restarting dead shards
alone would wait for it forever. The launcher watches each attempt's beats (runtime/heartbeat.py;
`Watch`) and calls it stalled when the newest is older than its phase's `budget`:
--compile-timeout while it starts and compiles (blocking calls that cannot beat), --stall-timeout
while it trains, evaluates or checkpoints. `dump_and_kill` then appends each thread's /proc state
to OUT/launch/<i>.log, sends SIGUSR1 (the shard's faulthandler writes its Python stacks; a stalled
compile also gets gdb's native stacks where gdb exists), SIGKILLs it, prints one line, and the
shard restarts from its newest checkpoint, up to --retries times, then StudyFailed (exit 1).
A beat is timed by when this process saw it change, on its own clock; a local attempt counts only
its child's pid, a Ray attempt is watched from its first beat. The defaults are ten times the
longest silences measured on healthy, loaded runs (BENCHMARKS.md, "What reliability costs")."""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import signal
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path

from jaxlander.runtime import heartbeat

DUMP_WAIT_S = 3.0  # the longest wait for a stalled process's stacks (faulthandler answers in milliseconds)
NATIVE_WAIT_S = 60.0  # gdb's bound: attaching to a JAX process and reading its symbols took 10 s here, loaded


# The phases that are single blocking calls, not loops that beat: a process starting up to its first
# beat (imports, the lock), loading and replaying a checkpoint, and each XLA compile.
BLOCKING = ("starting", "compiling")


def budget(phase: str, stall_timeout: float, compile_timeout: float) -> float:
    """Seconds a shard in `phase` may go without a new beat: compile_timeout in BLOCKING phases,
    stall_timeout in those that beat (training, evaluating) and checkpointing."""
    return compile_timeout if phase in BLOCKING else stall_timeout


@dataclass(frozen=True)
class Stall:
    """A shard's attempt declared stalled: what its last beat said, and how long it has been silent."""

    shard: int
    silent_s: float
    limit_s: float
    phase: str
    what: str | None = None  # the program being compiled
    env_steps: int | None = None
    pid: int | None = None
    host: str | None = None

    def describe(self) -> str:
        """E.g. `no heartbeat for 12.3 s (limit 10 s) while compiling jit(_step), at env step 750`."""
        doing = f"{self.phase} {self.what}" if self.what else self.phase
        steps = f", at env step {self.env_steps}" if self.env_steps else ""
        return f"no heartbeat for {self.silent_s:.1f} s (limit {self.limit_s:g} s) while {doing}{steps}"


def stalled(
    beat: dict | None, seen_at: float, now: float, stall_timeout: float, compile_timeout: float, shard: int = 0
) -> Stall | None:
    """The decision: a Stall if the newest beat (`beat`, None: none yet, timed from the start),
    first seen at `seen_at`, is older at `now` than its phase's budget; else None."""
    phase = beat["phase"] if beat else "starting"
    limit = budget(phase, stall_timeout, compile_timeout)
    silent = now - seen_at
    if silent <= limit:
        return None
    beat = beat or {}
    return Stall(
        shard, silent, limit, phase, beat.get("what"), beat.get("env_steps"), beat.get("pid"), beat.get("host")
    )


def _key(beat: dict | None):
    return None if beat is None else (beat.get("pid"), beat.get("host"), beat.get("seq"))


class Watch:
    """One attempt at shard `shard` (run directory `run_dir`), as its launcher sees it.

    pid: the attempt's process, if the launcher knows it (only its beats count; before the first,
    the attempt is timed from `started`); None (a Ray task): only beats that differ from the file's
    content now count, and the attempt is not judged before its first, or before its task's start
    on its node appears in `start_marker` (runtime/shards.py's mark_task_start): from then on,
    a silence is "starting", under the compile budget."""

    def __init__(self, shard: int, run_dir: Path, started: float, pid: int | None = None, start_marker=None):
        self.shard, self.run_dir, self.pid = shard, Path(run_dir), pid
        self.before = _key(heartbeat.read(self.run_dir))  # an earlier attempt's last beat, if any
        self.beat: dict | None = None
        self.seen_at = started
        self.marker = Path(start_marker) if start_marker is not None else None
        self.marked_before = _key(_read_json(self.marker))  # an earlier task's start
        self.task: dict | None = None  # this attempt's task start, once seen

    def poll(self, now: float) -> None:
        """Read the heartbeat; a new beat of this attempt restarts its silence at `now`."""
        beat = heartbeat.read(self.run_dir)
        if self.beat is None and self.task is None and self.marker is not None:
            task = _read_json(self.marker)
            if task is not None and _key(task) != self.marked_before:
                self.task, self.seen_at = task, now
        if beat is None or (self.pid is not None and beat["pid"] != self.pid):
            return
        key = _key(beat)
        if key == _key(self.beat) or (self.beat is None and key == self.before):
            return
        self.beat, self.seen_at = beat, now

    def check(self, now: float, stall_timeout: float, compile_timeout: float) -> Stall | None:
        """poll, then the decision (None for a Ray attempt that has neither started nor beaten yet)."""
        self.poll(now)
        if self.beat is None and self.pid is None and self.task is None:
            return None
        stall = stalled(self.beat, self.seen_at, now, stall_timeout, compile_timeout, self.shard)
        if stall is not None and stall.pid is None:
            task = self.task or {}
            stall = dataclasses.replace(stall, pid=self.pid or task.get("pid"), host=task.get("host"))
        return stall


def _read_json(path: Path | None) -> dict | None:
    try:
        found = json.loads(path.read_text()) if path is not None else None
    except (OSError, ValueError):
        return None
    return found if isinstance(found, dict) else None


def process_state(pid: int) -> str | None:
    """The state letter of process `pid` in /proc (R, S, D, T, Z, ...); None if it is gone, "?"
    where /proc cannot tell."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except FileNotFoundError:
        return None if not _exists(pid) else "?"
    except OSError:
        return "?"
    return stat.rpartition(")")[2].split()[0]  # the name in parentheses may hold spaces


def _exists(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def dump_and_kill(pid: int, log: str, header: str, native: bool = False, wait_s: float = DUMP_WAIT_S) -> str:
    """Append `header` and the state of each of process `pid`'s threads to `log`, ask the process
    for its Python stacks (SIGUSR1: its faulthandler writes them to `log`) unless it is stopped,
    with `native` also its native stacks (gdb, where installed), then SIGKILL it. Returns what
    became of the stacks, for the launcher's line. Runs on the process's own machine (a Ray task
    there, for a Ray shard)."""
    state = process_state(pid)
    if state is None or state == "Z":
        return "it had exited"
    path = Path(log)
    with open(path, "a") as f:
        f.write(f"\n{header}\n{thread_states(pid)}")
    if state in ("T", "t"):
        note = "it was stopped (SIGSTOP or a debugger), so it could not write its stacks"
    else:
        size = path.stat().st_size
        os.kill(pid, signal.SIGUSR1)
        note = f"its stacks are in {path}" if _grew(path, size, wait_s, pid) else f"it wrote no stacks in {wait_s:g} s"
        if native and _native_stacks(pid, path):
            note += " (native ones too)"
    try:
        os.kill(pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    return note


def thread_states(pid: int) -> str:
    """A header (the process's nice value and CPU seconds), then one line per thread of `pid`
    from /proc: its id, name, state, where in the kernel it waits (wchan: futex_do_wait for a lock
    or condition) and its CPU seconds; "" where /proc cannot tell. A deadlock shows as threads
    asleep that use no more CPU; starvation as threads runnable (R) that get none."""
    lines, tick, total = [], os.sysconf("SC_CLK_TCK"), 0.0
    try:
        tids = sorted(os.listdir(f"/proc/{pid}/task"), key=int)
        nice = Path(f"/proc/{pid}/stat").read_text().rpartition(")")[2].split()[16]
    except (OSError, IndexError):
        return ""
    for tid in tids:
        try:
            stat = Path(f"/proc/{pid}/task/{tid}/stat").read_text()
            wchan = Path(f"/proc/{pid}/task/{tid}/wchan").read_text().strip() or "-"
        except OSError:
            continue
        name, fields = stat[stat.index("(") + 1 : stat.rindex(")")], stat[stat.rindex(")") + 2 :].split()
        cpu = (int(fields[11]) + int(fields[12])) / tick
        total += cpu
        lines.append(f"  thread {tid} {name!r}: state {fields[0]}, waiting in {wchan}, {cpu:.2f} s of CPU\n")
    # The nice value too: a process at nice 15 (Ray's workers' default) beside busy ones looks hung
    # (runnable, using no CPU) while it only starves.
    return f"{len(lines)} threads, nice {nice}, {total:.2f} s of CPU in all:\n{''.join(lines)}" if lines else ""


def _native_stacks(pid: int, path: Path) -> bool:
    """Append every thread's native stack of `pid` to `path` with gdb (bounded by NATIVE_WAIT_S);
    whether it could. A hang inside XLA is in its C++ threads, which faulthandler cannot see."""
    gdb = shutil.which("gdb")
    if gdb is None:
        return False
    with open(path, "a") as f:
        f.write(f"native stacks (gdb -p {pid}):\n")
        f.flush()
        try:
            done = subprocess.run(
                [gdb, "-batch", "-nx", "-p", str(pid), "-ex", "thread apply all bt"],
                stdout=f,
                stderr=subprocess.STDOUT,
                stdin=subprocess.DEVNULL,
                timeout=NATIVE_WAIT_S,
            )
        except (OSError, subprocess.TimeoutExpired):
            return False
    return done.returncode == 0


def _grew(path: Path, size: int, wait_s: float, pid: int) -> bool:
    """Whether `path` grew past `size` within wait_s, waiting until it stops growing (or process
    `pid` is gone: one that had no handler yet dies of the signal)."""
    deadline, last = time.monotonic() + wait_s, size
    while time.monotonic() < deadline and process_state(pid) not in (None, "Z"):
        time.sleep(0.1)
        now = path.stat().st_size
        if now > size and now == last:
            return True
        last = now
    return last > size

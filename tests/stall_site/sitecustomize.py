"""A stall planted from outside the library, for tests/test_watchdog.py: only that test puts this
directory on a CLI child's PYTHONPATH (Python imports `sitecustomize` at start-up), so the shard
processes of its study, which inherit it, carry the fault.

JAXLANDER_TEST_STALL=<shard I/N>:<where>:<marker file>:
- where `compile`: the process hangs inside its heartbeat's announcement of the train step's
  compile (`Heartbeat.compiling("jit(_step)")`, once announced: the file says "compiling"), as a
  hung XLA compile would;
- where `train`: it hangs in its loop's first beat past env step 250 (after its first checkpoint);
- in the process of `--shard I/N` only, while the marker file holds fewer lines than
  JAXLANDER_TEST_STALLS (default 1): each stall adds a line first, so the fault fires on the
  first attempts only and the later ones (a retry, a resume) run clean.
The hang is a sleep in the main thread: the process stays alive, beating no more, as a hung one.

JAXLANDER_TEST_SLOW_ORPHAN=<seconds>:<marker file>, for tests/test_orphans.py: a launcher's child
whose launcher has gone (its parent is no longer the pid the launcher named, system/lifeline.py)
adds a line to the marker file in its checkpoint save (the "checkpointing" phase), then waits
there until the file `<marker file>.go` exists, at most that long: an orphan still saving when a
resume starts, for as long as the test needs.

JAXLANDER_TEST_HOLD=<marker file>, for tests/test_orphans.py: each process that trains holds once in
its loop's first beat past env step 250 (after its first checkpoint): it adds a line to the marker
file and waits there, its heartbeat kept fresh, until the file `<marker file>.go` exists, at most
300 s. A test sees every shard of a study held mid-training at once, so none can finish before
the signal it sends; a signal that arrives during the hold is seen at the next step boundary.
"""

import os
import sys
import time

_SPEC = os.environ.get("JAXLANDER_TEST_STALL")


def _install(shard: str, where: str, marker: str, times: int) -> None:
    from jaxlander.runtime import heartbeat

    def stall() -> None:
        done = open(marker).read().count("\n") if os.path.exists(marker) else 0
        if done >= times:
            return
        with open(marker, "a") as f:
            f.write(f"{os.getpid()}\n")
        while True:
            time.sleep(3600)

    if where == "compile":
        compiling = heartbeat.Heartbeat.compiling

        def hanging_compile(self, what=None):
            compiling(self, what)
            if what == "jit(_step)":
                stall()

        heartbeat.Heartbeat.compiling = hanging_compile
    else:
        beat = heartbeat.Heartbeat.beat

        def hanging_beat(self, env_steps=None):
            beat(self, env_steps)
            if env_steps is not None and env_steps > 250:
                stall()

        heartbeat.Heartbeat.beat = hanging_beat


def _orphaned(launcher: str, wait: float = 2.0) -> bool:
    """Whether this process's launcher has gone. The death signal fires when the launcher's forking
    thread exits, which can be before its last thread has torn the process down and this process
    is reparented, so getppid() may still name the launcher for a moment: wait for the change."""
    deadline = time.monotonic() + wait
    while str(os.getppid()) == launcher:
        if time.monotonic() >= deadline:
            return False
        time.sleep(0.01)
    return True


def _hold_until_go(marker: str, seconds: float, meanwhile=lambda: None) -> None:
    """Add this process's pid to `marker`, then wait until `marker`.go exists, at most `seconds`,
    calling `meanwhile` as it waits."""
    with open(marker, "a") as f:
        f.write(f"{os.getpid()}\n")
    deadline = time.monotonic() + seconds
    while not os.path.exists(marker + ".go") and time.monotonic() < deadline:
        meanwhile()
        time.sleep(0.01)


def _install_slow_orphan(seconds: float, marker: str, launcher: str) -> None:
    import contextlib

    from jaxlander.runtime import heartbeat

    during = heartbeat.Heartbeat.during

    @contextlib.contextmanager
    def slow_during(self, phase):
        with during(self, phase) as beat:
            if phase == "checkpointing" and _orphaned(launcher):
                _hold_until_go(marker, seconds)
            yield beat

    heartbeat.Heartbeat.during = slow_during


def _install_hold(marker: str) -> None:
    from jaxlander.runtime import heartbeat

    beat, held = heartbeat.Heartbeat.beat, []

    def holding_beat(self, env_steps=None):
        beat(self, env_steps)
        if env_steps is not None and env_steps > 250 and not held:
            held.append(True)
            _hold_until_go(marker, 300, lambda: beat(self))  # alive, as far as the launcher's watchdog can tell

    heartbeat.Heartbeat.beat = holding_beat


_HOLD = os.environ.get("JAXLANDER_TEST_HOLD")
if _HOLD:
    _install_hold(_HOLD)

_SLOW = os.environ.get("JAXLANDER_TEST_SLOW_ORPHAN")
_LAUNCHER = os.environ.get("JAXLANDER_LAUNCHER_PID")  # before the CLI takes it out
if _SLOW and _LAUNCHER:
    _seconds, _slow_marker = _SLOW.split(":", 1)
    _install_slow_orphan(float(_seconds), _slow_marker, _LAUNCHER)

if _SPEC:
    _shard, _where, _marker = _SPEC.split(":", 2)
    _argv = sys.argv[1:]
    if "--shard" in _argv and _argv[_argv.index("--shard") + 1 :][:1] == [_shard]:
        _install(_shard, _where, _marker, int(os.environ.get("JAXLANDER_TEST_STALLS", "1")))

"""A resume that knows its own run's leftovers: a shard still held by a process of the same run.

A launcher killed outright (kill -9, a lost session) leaves its shards to notice and stop on their
own (system/lifeline.py): each checkpoints and exits, which takes up to a checkpoint's save. A
`--resume` started meanwhile finds a shard's lock held. When the holder is this run's own shard,
the lock's pid being the pid of the shard's heartbeat and its command line `jaxlander train`
of shard i/N of this study (read from /proc), the local launcher says so in one line, naming the
pid and the heartbeat's phase, and waits for it to stop, up to that phase's stall budget
(study/watchdog.py); one still holding the lock then is asked for its stacks and killed, as a
stalled shard is, and the shard continues from its newest checkpoint. Any other holder is not
this run's: the shard refuses it, as a second writer is refused (runtime/rundir.py).
"""

from __future__ import annotations

import contextlib
import os
import time
from pathlib import Path

from jaxlander.runtime import heartbeat, rundir, shards
from jaxlander.study.options import Launch
from jaxlander.study.watchdog import budget, dump_and_kill

POLL_S = 0.2
KILL_WAIT_S = 30.0  # after the kill: the lock goes with the process, once its last call returns


def leftover(study: shards.Study, i: int) -> dict | None:
    """Shard i's heartbeat if the lock of its directory is held by a process of this run (the
    heartbeat's pid, running shard i of this study); else None."""
    run_dir = study.shard_dir(i)
    pid = rundir.held_by(run_dir) if run_dir.is_dir() else None
    if pid is None or pid == os.getpid():
        return None
    beat = heartbeat.read(run_dir)
    if not beat or beat.get("pid") != pid or not runs_shard(pid, study.out, i, study.n):
        return None
    return beat


def runs_shard(pid: int, out, i: int, n: int) -> bool:
    """Whether process `pid`'s command line is `jaxlander train` of shard i/n of the study in `out`
    (`--resume OUT` or `--out OUT`, resolved from its working directory). False where /proc cannot
    tell."""
    try:
        argv = [a.decode(errors="replace") for a in Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0") if a]
        cwd = os.readlink(f"/proc/{pid}/cwd")
    except OSError:
        return False
    if "train" not in argv or not any("jaxlander" in a for a in argv[: argv.index("train")]):
        return False
    given = dict(_flags(argv))
    where = given.get("--resume") or given.get("--out")
    return given.get("--shard") == f"{i}/{n}" and where is not None and _same(Path(cwd, where), Path(out))


def _flags(argv: list):
    for k, a in enumerate(argv):
        if a.startswith("--") and "=" in a:
            yield tuple(a.split("=", 1))
        elif a.startswith("--") and k + 1 < len(argv):
            yield a, argv[k + 1]


def _same(a: Path, b: Path) -> bool:
    with contextlib.suppress(OSError):
        return a.resolve() == b.resolve()
    return False


def wait_for(study: shards.Study, i: int, how: Launch, noun: str = "shard", poll: float = POLL_S) -> None:
    """If shard i is held by a leftover of this run: one line, then wait until it lets go, up to
    its phase's budget; one that holds on is killed (its stacks kept first)."""
    beat = leftover(study, i)
    if beat is None:
        return
    pid, phase, run_dir = beat["pid"], beat.get("phase") or "starting", study.shard_dir(i)
    limit = budget(phase, how.stall_timeout, how.compile_timeout)
    print(
        f"jaxlander: {noun} {i}/{study.n} is still held by pid {pid}, its own process left by an earlier "
        f"launcher ({phase}); waiting up to {limit:g} s for it to stop",
        flush=True,
    )
    if _released(run_dir, pid, limit, poll):
        return
    header = f"jaxlander: {noun} {i}/{study.n} (pid {pid}) did not stop within {limit:g} s while {phase}"
    log = shards.log_path(study, i)
    log.parent.mkdir(exist_ok=True)
    stacks = dump_and_kill(pid, str(log), header, native=False)
    print(f"{header}; {stacks}; killed, continuing from its newest checkpoint", flush=True)
    _released(run_dir, pid, KILL_WAIT_S, poll)


def _released(run_dir: Path, pid: int, limit: float, poll: float) -> bool:
    deadline = time.monotonic() + limit
    while rundir.held_by(run_dir) == pid:
        if time.monotonic() >= deadline:
            return False
        time.sleep(poll)
    return True

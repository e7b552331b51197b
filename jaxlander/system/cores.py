"""Claims on CPU cores, so jaxlander processes on one machine never pick the same ones.

Each core a process pins something to (its loop, an env worker) is claimed with a non-blocking
exclusive `fcntl.flock` on `<dir>/core-<n>.lock`, where <dir> is $JAXLANDER_CORES_DIR, else
$XDG_RUNTIME_DIR/jaxlander-cores, else /tmp/jaxlander-cores-<uid>. The kernel drops a flock when
its file is closed or its process dies (kill -9 included), so a crashed run never leaves a core
taken, and there is no daemon or PID file to go stale. Only cores in the process's affinity mask
(taskset, cgroups, SLURM) are candidates. Processes of other users, or with another directory,
do not see each other's claims. Holding a lock costs one open file; a claim is an open and a
flock (a few µs).
"""

from __future__ import annotations

import contextlib
import fcntl
import os
from pathlib import Path

_held: dict = {}  # core -> open file holding its flock (this process's claims)


def claims_dir() -> Path:
    """Where the lock files live (see the module docstring)."""
    if os.environ.get("JAXLANDER_CORES_DIR"):
        return Path(os.environ["JAXLANDER_CORES_DIR"])
    if os.environ.get("XDG_RUNTIME_DIR") and os.path.isdir(os.environ["XDG_RUNTIME_DIR"]):
        return Path(os.environ["XDG_RUNTIME_DIR"]) / "jaxlander-cores"
    return Path(f"/tmp/jaxlander-cores-{os.getuid()}")


def allowed() -> list:
    """The cores this process may run on, sorted."""
    return sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []


def claim(candidates, k: int) -> list:
    """Claim up to `k` of `candidates` (in that order of preference) that no other process holds;
    a core this process already holds counts as free. Returns the claimed cores."""
    got = []
    for core in candidates:
        if len(got) == k:
            break
        if core in _held or _try_lock(core):
            got.append(core)
    return got


def _try_lock(core: int) -> bool:
    d = claims_dir()
    d.mkdir(parents=True, exist_ok=True)
    f = open(d / f"core-{core}.lock", "a+")
    try:
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        f.close()
        return False
    _held[core] = f
    return True


def release(cores) -> None:
    """Drop this process's claims on `cores`."""
    for core in cores:
        f = _held.pop(core, None)
        if f is not None:
            with contextlib.suppress(OSError):
                f.close()


def held() -> list:
    """The cores this process holds, sorted."""
    return sorted(_held)

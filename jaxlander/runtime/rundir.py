"""One writer per run directory: an exclusive OS lock held from a run's start to its exit.

Two processes training into one run directory (say `train --resume RUN` started twice) both wrote
its logs and checkpoints: `episodes.csv` ended out of order, and one save failed because the other
had renamed or pruned its files. `run_lock(dir)` takes `fcntl.flock(LOCK_EX | LOCK_NB)` on
`dir/.lock`. The kernel drops a flock when its process dies, `kill -9` included, so a lock is never
stale and nothing has to clean it up; the file stays (deleting it would let two processes lock two
different files of one name). The holder writes its pid into the file for the refusal message.
The descriptor is opened non-inheritable, and the env workers are spawned (fork + exec), so no child
keeps the lock alive after its parent is killed.

Readers (`evaluate`, `plot`) do not take the lock. A directory is locked on its own, so a sharded
run takes one lock per shard directory. Where the filesystem has no working flock (some network
filesystems) the run warns once and goes on unlocked.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import os
import tempfile
import time
from pathlib import Path

from jaxlander.config import ConfigError
from jaxlander.errors import RunDirLocked, UsageError, warn

LOCK_FILE = ".lock"
# flock's answers on a filesystem that does not support it (NFS without lockd, some FUSE mounts).
_UNSUPPORTED = {errno.ENOLCK, errno.EOPNOTSUPP, errno.ENOTSUP, errno.EINVAL, errno.ENOSYS}


def holder(run_dir) -> int | None:
    """The pid written by the process that holds (or last held) `run_dir`'s lock, if readable."""
    try:
        text = (Path(run_dir) / LOCK_FILE).read_text().strip()
    except OSError:
        return None
    return int(text) if text.isdigit() else None


def held_by(run_dir) -> int | None:
    """The pid of the process that holds `run_dir`'s lock now (None: nobody holds it, or no lock
    file). Probes with a lock of its own, released at once."""
    try:
        fd = os.open(Path(run_dir) / LOCK_FILE, os.O_RDONLY)
    except OSError:
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        return holder(run_dir)
    except OSError:  # no working flock here: nothing can tell
        return None
    finally:
        os.close(fd)  # releases the probe's lock, if it got one
    return None


def _refusal(run_dir: Path) -> RunDirLocked:
    # The holder writes its pid right after locking; give it a moment if we came in between.
    for _ in range(20):
        pid = holder(run_dir)
        if pid is not None:
            break
        time.sleep(0.01)
    return RunDirLocked(run_dir, pid)


@contextlib.contextmanager
def run_lock(run_dir):
    """Hold `run_dir`'s exclusive lock for the `with` block; the directory must exist.

    Raises RunDirLocked at once (no waiting) if another process holds it. On a filesystem without
    a working flock, warns once and runs the block unlocked.
    """
    run_dir = Path(run_dir)
    fd = os.open(run_dir / LOCK_FILE, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        if _try_lock(fd, run_dir):
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        yield
    finally:
        os.close(fd)  # closing the last descriptor releases the flock


def _try_lock(fd: int, run_dir: Path) -> bool:
    """True once locked; False (after the warning) where flock does not work; RunDirLocked if held."""
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        raise _refusal(run_dir) from None
    except OSError as exc:
        if exc.errno not in _UNSUPPORTED:
            raise
        warn(
            f"{run_dir} is on a filesystem without a working file lock ({exc.strerror}); "
            f"nothing stops a second process from writing into it"
        )
        return False
    return True


def shape_groups(path) -> list:
    """The runs of a tune of shape groups in `path` (TUNE_DIR/group-<j>, api/tune.py), in order;
    [] for any other directory."""
    path = Path(path)
    if not (path / "tune.json").is_file():
        return []
    return [g for g in sorted(path.glob("group-[0-9][0-9][0-9]")) if (g / "config.json").is_file()]


def refuse_shape_groups(path, what: str) -> None:
    """One line for a command given a tune of shape groups where it needs one run."""
    groups = shape_groups(path)
    if groups:
        names = ", ".join(g.name for g in groups[:3]) + (", ..." if len(groups) > 3 else "")
        raise UsageError(
            f"{path} is a tune of {len(groups)} shape groups, each a run ({names}); {what} one of them, "
            f"e.g. {groups[0]}"
        )


def check_creatable(out: Path) -> None:
    """Refuse an --out that cannot be created or written, before anything starts. Train makes the
    directory; this only makes and removes a probe in its nearest existing ancestor (permission
    bits do not tell for root, read-only mounts or /proc)."""
    existing = next(p for p in (out.absolute(), *out.absolute().parents) if p.exists())
    if not existing.is_dir():
        if existing == out.absolute():
            return  # train refuses an --out that exists, in its own words
        raise UsageError(f"--out {out}: {existing} is not a directory")
    try:
        os.rmdir(tempfile.mkdtemp(prefix=".jaxlander-probe-", dir=existing))
    except OSError as exc:
        raise UsageError(f"--out {out}: cannot write in {existing} ({exc.strerror or exc})") from None


def holds_files(out) -> bool:
    """Whether `out` exists as anything but an empty directory."""
    run_dir = Path(out)
    return run_dir.exists() and (not run_dir.is_dir() or any(run_dir.iterdir()))


def refuse_existing(out) -> None:
    """The CLI's refusal of an --out that holds files, in its words."""
    if holds_files(out):
        raise ConfigError(
            f"--out {out} already exists and is not empty; choose a new run directory "
            f"(or continue it with --resume {out})"
        )


def prepare_run_dir(out) -> Path:
    """Create `out` for a new run; refuse one that already holds files (nothing is overwritten), in
    the library's words (the CLI says it in its own first, refuse_existing)."""
    run_dir = Path(out)
    if holds_files(run_dir):
        raise ConfigError(
            f"out={str(run_dir)!r} already holds files; train(..., exist_ok=True) reuses the run "
            f"there if it has this config (a finished run is read, an unfinished one continued), "
            f"or choose another directory"
        )
    run_dir.mkdir(parents=True, exist_ok=True)
    return run_dir

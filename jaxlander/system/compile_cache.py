"""JAX's persistent compilation cache, on by default: a second run loads its programs from disk.

`apply` makes the process's choice: True (the default place), False (off) or a directory. It never
changes a result, so it is not a Config field and `--resume` takes either.
- Where: `$JAX_COMPILATION_CACHE_DIR`, else `${XDG_CACHE_HOME:-~/.cache}/jaxlander/xla/<cpu>`, <cpu>
  a hash of platform.machine(), /proc/cpuinfo's flags and the jax and jaxlib versions, so a shared
  home directory never loads another CPU's executable (jax's own key does not promise that).
- What: every program (min compile time 0; jax's 1 s would skip most of ours: BENCHMARKS.md,
  "Speed and ceilings").
- Never fails a run: an unwritable directory is one warning and no cache; an entry that fails to
  read or write is removed and compiled afresh (unless written in the last minute).
- `apply` resets jax's cache whenever the choice changes."""

from __future__ import annotations

import contextlib
import hashlib
import os
import platform
import re
import tempfile
import threading
import time
import warnings
from pathlib import Path

from jaxlander.errors import warn

ENV_DIR = "JAX_COMPILATION_CACHE_DIR"
ENV_MIN_COMPILE_S = "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"
# What jax's own compiler module (jax/_src/compiler) warns, once per program, when an entry cannot be read or written.
_ENTRY_ERROR = re.compile(r"Error (reading|writing) persistent compilation cache entry for '([^']*)'")
_VERBS = {"reading": "read", "writing": "write"}
# A write of an entry (a few kB to a few MB) takes far less; an older entry that fails to read is broken.
WRITING_S = 60.0

_lock = threading.Lock()
_state = {"dir": None, "applied": False, "warned": False}


def cpu_identity() -> str:
    """A short hash of what an executable compiled for this host depends on beyond jax's key."""
    import jax
    import jaxlib

    flags = ""
    with contextlib.suppress(OSError):
        with open("/proc/cpuinfo") as f:
            flags = next((line.split(":", 1)[1].strip() for line in f if line.startswith(("flags", "Features"))), "")
    text = "\n".join([platform.machine(), flags, jax.__version__, jaxlib.__version__])
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def default_dir() -> Path:
    """$JAX_COMPILATION_CACHE_DIR if set, else the user's cache dir/jaxlander/xla/<cpu_identity>."""
    if os.environ.get(ENV_DIR):
        return Path(os.environ[ENV_DIR])
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "jaxlander" / "xla" / cpu_identity()


def apply(choice=True) -> Path | None:
    """Use the persistent compilation cache in this process from now on: True, in default_dir();
    False, not at all; a path, there. Returns the directory in use (None: off, or not writable,
    which warns once)."""
    import jax
    from jax.experimental.compilation_cache import compilation_cache as cc

    directory = None if choice is False else default_dir() if choice is True else Path(choice)
    with _lock:
        if directory is not None:
            problem = _unwritable(directory)
            if problem is not None:
                _warn_once(f"the compilation cache {directory} cannot be written ({problem}); running without it")
                directory = None
        if _state["applied"] and directory == _state["dir"]:
            return directory
        cc.reset_cache()  # jax reads its settings once per process: from here on it reads them again
        jax.config.update("jax_enable_compilation_cache", directory is not None)
        jax.config.update("jax_compilation_cache_dir", None if directory is None else str(directory))
        if directory is not None and ENV_MIN_COMPILE_S not in os.environ:
            jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
        _state.update(dir=directory, applied=True)
        if directory is not None:
            _hook_entry_errors()
    return directory


def _unwritable(directory: Path) -> str | None:
    """Why `directory` cannot hold cache entries (made if missing), or None if a file was written."""
    try:
        directory.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".jaxlander-probe-", dir=directory)
        try:
            os.write(fd, b"probe")
        finally:
            os.close(fd)
            os.unlink(probe)
    except OSError as exc:
        return f"{type(exc).__name__}: {exc.strerror or exc}"
    return None


def _hook_entry_errors() -> None:
    """Route jax's per-entry warnings to `_entry_failed`: always shown to the hook (so `-W error`
    cannot make them fail the run), never printed themselves. Again where a warnings.catch_warnings
    (pytest's, a caller's) has put its own hook back since."""
    if getattr(warnings.showwarning, "jaxlander_cache_hook", False):
        return
    warnings.filterwarnings("always", message="Error (reading|writing) persistent compilation cache entry")
    shown = warnings.showwarning

    def showwarning(message, category, filename, lineno, file=None, line=None):
        found = _ENTRY_ERROR.match(str(message))
        if found is None:
            return shown(message, category, filename, lineno, file, line)
        _entry_failed(found.group(1), found.group(2), str(message))

    showwarning.jaxlander_cache_hook = True
    warnings.showwarning = showwarning


def _entry_failed(verb: str, module: str, message: str) -> None:
    """An entry of program `module` could not be read or written: remove the program's entries (a
    broken one would never be rewritten) and warn, once per process. A read of an entry younger
    than WRITING_S may have caught another process writing it (jax writes in place): that entry
    is left alone, and nothing is said."""
    directory = _state["dir"]
    found = _entries(directory, module)
    if verb == "reading" and any(_age(p) < WRITING_S for p in found):
        return
    removed = 0
    for path in found:
        with contextlib.suppress(OSError):
            path.unlink()
            removed += path.name.endswith("-cache")
    detail = message.split("': ", 1)[-1]
    gone = f", removed {removed} cached entr{'y' if removed == 1 else 'ies'} of it" if removed else ""
    _warn_once(
        f"the compilation cache {directory} could not {_VERBS[verb]} an entry of {module} ({detail}); "
        f"compiled it instead{gone}; later cache errors of this process are not shown"
    )


def _entries(directory: Path, module: str) -> list:
    """The files of program `module`'s entries (`module` may be a whole key)."""
    name = re.escape(module) if re.search(r"-[0-9a-f]{64}$", module) else re.escape(module) + "-[0-9a-f]{64}"
    entry = re.compile(name + "-(cache|atime)")
    with contextlib.suppress(OSError):
        return [p for p in directory.iterdir() if entry.fullmatch(p.name)]
    return []


def _age(path: Path) -> float:
    try:
        return time.time() - path.stat().st_mtime
    except OSError:
        return 0.0  # gone or unreadable as it is being replaced: as young as can be


def _warn_once(msg: str) -> None:
    if not _state["warned"]:
        _state["warned"] = True
        warn(" ".join(msg.split()))

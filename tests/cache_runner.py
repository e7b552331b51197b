"""`python tests/cache_runner.py ARGS...` runs `jaxlander ARGS...` as `python -m jaxlander.cli` does,
and writes what jax's compilation cache did to $CACHE_EVENTS (JSON: each monitoring event's count,
e.g. "/jax/compilation_cache/cache_hits", and each duration event's count and seconds).

CACHE_FULL_DISK=1: every write of a cache entry stops half-way with ENOSPC, as on a full disk
(the half-written file is left, as a real full disk leaves it).
"""

import builtins
import errno
import io
import json
import os
import pathlib
import sys
from collections import Counter


def full_disk() -> None:
    """Fail each cache entry's write half-way, below jax (its own path class or pathlib: both open())."""
    _open = io.open

    class FullDisk(io.FileIO):
        def write(self, data):
            super().write(bytes(data)[: len(data) // 2])
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), self.name)

    def opener(file, mode="r", *args, **kwargs):
        if "w" in mode and isinstance(file, (str, os.PathLike)) and os.fspath(file).endswith("-cache"):
            return FullDisk(file, "wb")
        return _open(file, mode, *args, **kwargs)

    builtins.open = io.open = opener


def main(argv) -> int:
    import jax.monitoring

    from jaxlander import cli

    counts, seconds = Counter(), Counter()

    def duration(event, duration_secs, **kw):
        counts[event] += 1
        seconds[event] += duration_secs

    jax.monitoring.register_event_listener(lambda event, **kw: counts.update([event]))
    jax.monitoring.register_event_duration_secs_listener(duration)
    if os.environ.get("CACHE_FULL_DISK") == "1":
        full_disk()
    try:
        return cli.main(argv)
    finally:
        pathlib.Path(os.environ["CACHE_EVENTS"]).write_text(json.dumps({"counts": counts, "seconds": seconds}))


if __name__ == "__main__":  # not in the env worker, which multiprocessing starts from this file
    sys.exit(main(sys.argv[1:]))

"""Run the jaxlander CLI with faults planted from outside the library, for the crash tests.

`python tests/faults.py kill-in-save=N [CLI ARGS ...]` runs `jaxlander.cli.main(CLI ARGS)` in this
process; in its N-th checkpoint save, right after `state.npz` is written and before `host.npz`, the
process SIGKILLs itself, leaving the save's `.tmp-` directory half written (a kill that can land
nowhere else by chance). The seam is `jaxlander.checkpoint._write`, wrapped here; the library
carries no hook of its own.
"""

from __future__ import annotations

import os
import signal
import sys


def kill_in_save(n: int) -> None:
    """SIGKILL this process inside its n-th checkpoint save, between its first and second file."""
    from jaxlander import checkpoint

    write, saves = checkpoint._write, 0

    def writing(path, fn):
        nonlocal saves
        write(path, fn)
        if path.name == "state.npz":
            saves += 1
            if saves == n:
                os.kill(os.getpid(), signal.SIGKILL)

    checkpoint._write = writing


FAULTS = {"kill-in-save": kill_in_save}


def main(argv: list[str]) -> int:
    while argv and "=" in argv[0] and argv[0].split("=")[0] in FAULTS:
        name, value = argv.pop(0).split("=")
        FAULTS[name](int(value))
    from jaxlander.cli import main as cli

    return cli(argv)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

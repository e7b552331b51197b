"""The ways a run ends other than by finishing: a failure, a signal, a run that is already done.

Raised by `jaxlander.train` / `jaxlander.resume` (and importable from jaxlander.train as before);
the CLI turns each into one line and an exit status.
"""

from __future__ import annotations

import signal


class TrainingError(RuntimeError):
    """Training stopped on a failure (an env raised, every agent diverged); one line; exit 1."""


class Interrupted(Exception):
    """SIGINT, SIGTERM or SIGUSR2 (SLURM's preemption warning): a checkpoint was saved, training stopped."""

    def __init__(self, signum: int, path):
        self.signum, self.path = signum, path
        saved = f"checkpoint saved to {path}" if path is not None else "no new checkpoint (see the warning above)"
        super().__init__(f"interrupted by {signal.Signals(signum).name}: {saved}")


class AlreadyFinished(Exception):
    """`resume` of a run that has finished (its summary.json is written)."""

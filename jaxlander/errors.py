"""Every exception jaxlander raises for the user, the exit status of each (`exit_code`), and `warn`.

A run ends other than by finishing in one of three ways: bad input (exit 2: a one-line message,
nothing started or nothing already written lost), a failure while training (exit 1: the checkpoints
are kept), or a signal (128 + the signal: a checkpoint was saved). The CLI prints the message and
returns `exit_code(exc)`; a Ray shard task turns the same code into retry or not. Everything
else is a bug and keeps its traceback.
"""

from __future__ import annotations

import signal
import sys
from pathlib import Path


def warn(msg: str) -> None:
    """One line on stderr: something the user should know that does not stop the run."""
    print(f"jaxlander: warning: {msg}", file=sys.stderr, flush=True)


# Bad input: one line, exit code 2.


class UsageError(Exception):
    """Bad input from the user: one line, exit code 2."""


class ConfigError(ValueError):
    """A configuration that cannot be trained; its message is one line for the user."""


class InsufficientMemory(ConfigError):
    """The run cannot fit in the machine's (or device's) memory; one line, exit code 2."""


class EnvError(ValueError):
    """An env that cannot be used; its message is one line for the user."""


class CheckpointError(ValueError):
    """A checkpoint that cannot be loaded; one line for the user."""


class MissingDependency(RuntimeError):
    """An optional dependency is not installed; one line for the user."""


class RunDirLocked(Exception):
    """Another process holds the run directory's lock; one line, exit code 2."""

    def __init__(self, run_dir: Path, pid: int | None):
        who = f"process {pid}" if pid is not None else "another process"
        super().__init__(
            f"{run_dir} is in use: {who} is training in it (one writer per run directory); "
            f"wait for it to finish or stop it first"
        )
        self.run_dir, self.pid = run_dir, pid


class TrackingError(ValueError):
    """A tracker that cannot be used (an extra not installed, an unknown name); one line."""


class PolicyError(ValueError):
    """A policy that cannot be loaded as asked (no such agent, no best params); one line."""


class LogError(ValueError):
    """A log file cannot be resumed (shorter than its checkpoint says); one line."""


class MergeError(ValueError):
    """A study that cannot be merged yet (a shard is unfinished) or whose shards disagree; one line."""


# Failures while training: one line, exit code 1.


class TrainingError(RuntimeError):
    """Training stopped on a failure (an env raised, every agent diverged); one line; exit 1."""


class CheckpointSaveError(RuntimeError):
    """A checkpoint could not be written (disk full, say); the previous ones are intact."""


class SubEnvError(RuntimeError):
    """A sub-env raised in reset or step; the message starts with `sub-env <index>`."""


class EnvWorkerError(RuntimeError):
    """The env worker process died or could not start; one line for the user."""


class EnvStepTimeout(EnvWorkerError):
    """A step took longer than the worker's timeout; the message starts with `sub-env <index>`
    (like a SubEnvError's) when the child was inside a sub-env's step."""


class StudyFailed(TrainingError):
    """A study's shard failed (the others ran on); one line naming the shards and their logs."""


# Ends that are not failures.


class Interrupted(Exception):
    """SIGINT, SIGTERM, SIGUSR2 (SLURM's preemption warning) or SIGHUP (a hang-up): a checkpoint was
    saved, training stopped."""

    def __init__(self, signum: int, path):
        self.signum, self.path = signum, path
        saved = f"checkpoint saved to {path}" if path is not None else "no new checkpoint (see the warning above)"
        super().__init__(f"interrupted by {signal.Signals(signum).name}: {saved}")


class StudyInterrupted(Interrupted):
    """SIGINT, SIGTERM, SIGUSR2 or SIGHUP to a study's launcher: every running shard saved a checkpoint."""

    def __init__(self, signum: int, out):
        self.signum, self.path, self.out = signum, None, out
        Exception.__init__(
            self,
            f"interrupted by {signal.Signals(signum).name}; the shards saved checkpoints; "
            f"continue with: jaxlander train --resume {out}",
        )


class AlreadyFinished(Exception):
    """`resume` of a run that has finished (its summary.json is written)."""


# A Ray shard task's outcome, which Ray retries or not.


class ShardInterrupted(RuntimeError):
    """The shard checkpointed and stopped on a signal; Ray retries it (it resumes)."""


class ShardFailed(RuntimeError):
    """The shard failed in a way a retry would repeat; Ray does not retry it."""


EXIT_OK, EXIT_FAILURE, EXIT_USAGE = 0, 1, 2
_USAGE = (
    UsageError,
    ConfigError,
    EnvError,
    CheckpointError,
    MissingDependency,
    FileNotFoundError,
    RunDirLocked,
    TrackingError,
    PolicyError,
    LogError,
    MergeError,
)
_FAILURE = (TrainingError, CheckpointSaveError, ShardFailed)


def exit_code(exc: BaseException) -> int | None:
    """The process exit status that `exc` ends a command with: 0 (nothing left to do), 1 (training
    failed), 2 (bad input), 128 + signal (interrupted; a checkpoint saved); None for an exception
    that is not one of ours (a bug: it keeps its traceback)."""
    if isinstance(exc, AlreadyFinished):
        return EXIT_OK
    if isinstance(exc, Interrupted):
        return 128 + exc.signum
    if isinstance(exc, KeyboardInterrupt):
        return 128 + signal.SIGINT
    if isinstance(exc, BrokenPipeError):  # the reader of stdout went away (`| head`): as a shell's SIGPIPE
        return 128 + signal.SIGPIPE
    if isinstance(exc, _USAGE):
        return EXIT_USAGE
    if isinstance(exc, _FAILURE):
        return EXIT_FAILURE
    return None

"""`jaxlander train | tune | evaluate | export | plot | bench`: the command line, a thin main over the library.

`cli.parser` defines the flags, `cli.args` turns them into a Config, an Execution and a launcher, `cli.commands`
hands them
to the library (`jaxlander.train`, `resume`, `study.run`, ...), and `main` turns whatever ends a
command into one line and the exit status of `errors.exit_code`. Bad input ends with one line on
stderr and exit code 2.

`import jaxlander.cli` does not import JAX: `main` claims the train command's CPU core first thing
(processes started together each get a core of their own, system/placement.py), then parses the
flags, and only then imports the commands, which import JAX.
"""

from __future__ import annotations

import contextlib
import os
import sys

from jaxlander.cli.parser import build_parser
from jaxlander.config import families
from jaxlander.errors import AlreadyFinished, Interrupted, StudyInterrupted, UsageError, exit_code
from jaxlander.system import cores, lifeline, placement

__all__ = ["UsageError", "build_parser", "main"]


def main(argv=None) -> int:
    """Exit codes: 0 done (or nothing left to resume), 1 training failed (env error, every agent
    diverged, a checkpoint could not be written, out of memory mid-run, a shard failed), 2 bad input
    (a run that cannot fit in memory, a run directory another process is training in), 128 + signal
    after SIGINT/SIGTERM/SIGUSR2/SIGHUP (a learner whose launcher died stops as on SIGTERM)."""
    args = sys.argv[1:] if argv is None else [str(a) for a in argv]
    lifeline.follow_launcher()  # a launcher's learner or shard: SIGTERM to it when the launcher is gone
    held = set(cores.held())
    if args[:1] in (["train"], ["tune"]) and "--no-pin-cpu" not in args:
        placement.claim_loop_core()  # before JAX's import: processes started together each get a core
    try:
        return _command(args)
    finally:  # called in-process (a notebook, a test): the claims this call made end with it
        cores.release([c for c in cores.held() if c not in held])


def _command(args: list) -> int:
    try:
        families.import_modules(_imports(args))  # a user's family first: its --algo and flags join the parser
        ns = build_parser().parse_args(args)
        from jaxlander.cli import commands  # JAX-free boundary: the commands import JAX, after the claim above

        code = commands.COMMANDS[ns.command](ns)
        sys.stdout.flush()  # here, so a reader that went away (`| head`) is a BrokenPipeError we catch
        return code
    except (Exception, KeyboardInterrupt) as exc:
        code = exit_code(exc)
        if code is None:
            raise
        if isinstance(exc, BrokenPipeError):  # `jaxlander evaluate RUN | head`: the reader has what it wanted
            _silence_stdout()
            return code
        with contextlib.suppress(OSError):  # after a hang-up the terminal may be gone; the exit code still tells
            print(_message(exc), file=sys.stdout if isinstance(exc, AlreadyFinished) else sys.stderr, flush=True)
        return code


def _imports(args: list) -> list:
    """The modules of each `--import MODULE` (or `--import=MODULE`) among `args`."""
    found = [b for a, b in zip(args, args[1:]) if a == "--import"]
    return found + [a.split("=", 1)[1] for a in args if a.startswith("--import=")]


def _silence_stdout() -> None:
    """Point stdout at /dev/null, so the interpreter's flush at exit does not raise again (the
    recipe of Python's signal docs, "Note on SIGPIPE")."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):  # stdout is not a file (a test's capture)
        pass


def _message(exc: BaseException) -> str:
    """The one line that ends a command."""
    text = " ".join(str(exc).split())
    if isinstance(exc, AlreadyFinished) or isinstance(exc, StudyInterrupted):
        return f"jaxlander: {text}"
    if isinstance(exc, Interrupted):
        run_dir = exc.path.parent.parent if exc.path is not None else "RUN_DIR"
        if os.path.isfile(os.path.join(os.path.dirname(str(run_dir)), "tune.json")):  # a tune's shape group
            run_dir = os.path.dirname(str(run_dir))
        study = os.path.dirname(os.path.dirname(str(run_dir)))  # a learner is shard OUT/shards/<i> of study OUT
        if os.path.basename(os.path.dirname(str(run_dir))) == "shards" and os.path.isfile(
            os.path.join(study, "study.json")
        ):
            run_dir = study
        command = "tune" if os.path.isfile(os.path.join(str(run_dir), "tune.json")) else "train"  # api/tune.py's
        return f"jaxlander: {text}; continue with: jaxlander {command} --resume {run_dir}"
    if isinstance(exc, KeyboardInterrupt):
        return "jaxlander: interrupted"
    return f"jaxlander: error: {text}"

"""errors.exit_code: the one place an exception's exit status is decided, for every exception of
ours, and None for anything else (a bug keeps its traceback)."""

import signal
from pathlib import Path

import pytest

from jaxlander import errors

EXPECTED = {
    errors.UsageError("x"): 2,
    errors.ConfigError("x"): 2,
    errors.InsufficientMemory("x"): 2,
    errors.EnvError("x"): 2,
    errors.CheckpointError("x"): 2,
    errors.MissingDependency("x"): 2,
    errors.RunDirLocked(Path("run"), 1): 2,
    errors.TrackingError("x"): 2,
    errors.PolicyError("x"): 2,
    errors.LogError("x"): 2,
    errors.MergeError("x"): 2,
    FileNotFoundError("x"): 2,
    errors.TrainingError("x"): 1,
    errors.CheckpointSaveError("x"): 1,
    errors.StudyFailed("x"): 1,
    errors.ShardFailed("x"): 1,
    errors.AlreadyFinished("x"): 0,
    errors.Interrupted(signal.SIGTERM, None): 128 + signal.SIGTERM,
    errors.StudyInterrupted(signal.SIGUSR2, "out"): 128 + signal.SIGUSR2,
    KeyboardInterrupt(): 130,
    BrokenPipeError(): 128 + signal.SIGPIPE,
}


@pytest.mark.parametrize("exc", list(EXPECTED), ids=lambda e: type(e).__name__)
def test_exit_code_of_each_exception(exc):
    assert errors.exit_code(exc) == EXPECTED[exc]


@pytest.mark.parametrize(
    "exc", [ValueError("x"), RuntimeError("x"), errors.EnvWorkerError("x"), errors.SubEnvError("x"), SystemExit(0)]
)
def test_other_exceptions_are_not_ours_to_end(exc):
    assert errors.exit_code(exc) is None


def test_every_exception_class_lives_in_errors():
    import jaxlander

    root = Path(jaxlander.__file__).parent
    found = [
        f"{p.relative_to(root)}: {line.strip()}"
        for p in root.rglob("*.py")
        if p.name != "errors.py"
        for line in p.read_text().splitlines()
        if line.startswith("class ") and ("Error" in line or "Exception" in line or "Interrupted" in line)
    ]
    assert found == []


def test_the_cli_prints_one_line_with_the_code(capsys, monkeypatch):
    from jaxlander import cli
    from jaxlander.cli import commands

    def fail(ns):
        raise errors.StudyFailed("shard 1 failed; the others are kept")

    monkeypatch.setitem(commands.COMMANDS, "plot", fail)
    assert cli.main(["plot", "r", "--out", "f.png"]) == 1
    assert capsys.readouterr().err == "jaxlander: error: shard 1 failed; the others are kept\n"


def test_warn_is_one_line_on_stderr(capsys):
    errors.warn("disk nearly full")
    assert capsys.readouterr() == ("", "jaxlander: warning: disk nearly full\n")

"""Bad input to `jaxlander train` that only shows on disk: a broken run directory to resume, an
--out that cannot be created. Each is one line on stderr and exit 2, never a traceback."""

import json
import os
import shutil

import pytest

from jaxlander import cli
from jaxlander.runtime import checkpoint

EXIT_USAGE = 2
TINY = [
    "--env-id",
    "CartPole-v1",
    "--preset",
    "report",
    "--buffer-size",
    "500",
    "--hidden",
    "8",
    "--learning-starts",
    "64",
    "--batch-size",
    "32",
    "--total-steps",
    "200",
    "--checkpoint-every",
    "100",
    "--eval-episodes",
    "0",
    "--no-stop-when-solved",
    "--no-progress",
    "--no-pin-cpu",
    "--no-env-worker",
]


def run_main(capsys, argv):
    code = cli.main([str(a) for a in argv])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def assert_one_line_error(err, fragment):
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("jaxlander: error:"), err
    assert "Traceback" not in err and fragment in err, err


@pytest.fixture(scope="module")
def stopped_run(tmp_path_factory):
    """A run with checkpoints but no summary.json, as one killed before its end leaves it."""
    run = tmp_path_factory.mktemp("stopped") / "run"
    assert cli.main(["train", *TINY, "--out", str(run)]) == 0
    (run / "summary.json").unlink()
    assert checkpoint.checkpoints(run)
    return run


@pytest.mark.slow
@pytest.mark.parametrize(
    "text, fragment",
    [
        pytest.param('{"lr": 0.001,', "Expecting", id="truncated-json"),
        pytest.param("[1, 2]", "a JSON list, not an object", id="not-an-object"),
        pytest.param('{"no_such_field": 1}', "unknown config keys: no_such_field", id="unknown-key"),
        pytest.param('{"lr": -1}', "--lr must be > 0", id="invalid-value"),
        pytest.param('{"hidden": 5}', "config.json is not a readable jaxlander config", id="wrong-type"),
    ],
)
def test_resume_with_a_corrupt_config_json(stopped_run, tmp_path, capsys, text, fragment):
    run = tmp_path / "run"
    shutil.copytree(stopped_run, run)
    (run / "config.json").write_text(text)
    code, out, err = run_main(capsys, ["train", "--resume", run, "--no-progress"])
    assert code == EXIT_USAGE and out == ""
    assert_one_line_error(err, fragment)
    assert "it cannot be resumed" in err


@pytest.mark.slow
def test_resume_whose_config_hash_differs_from_its_checkpoint(stopped_run, tmp_path, capsys):
    run = tmp_path / "run"
    shutil.copytree(stopped_run, run)
    saved = json.loads((run / "config.json").read_text())
    (run / "config.json").write_text(json.dumps(dict(saved, lr=saved["lr"] * 2)))
    before = sorted(p.name for p in checkpoint.checkpoints(run))
    code, out, err = run_main(capsys, ["train", "--resume", run, "--no-progress"])
    assert code == EXIT_USAGE
    assert_one_line_error(err, "was written with another config than")
    assert sorted(p.name for p in checkpoint.checkpoints(run)) == before  # nothing was changed


def test_resume_together_with_out(stopped_run, tmp_path, capsys):
    code, _, err = run_main(capsys, ["train", "--resume", stopped_run, "--out", tmp_path / "other", "--no-progress"])
    assert code == EXIT_USAGE
    assert_one_line_error(err, "do not give --out with it")
    assert not (tmp_path / "other").exists()


def test_out_below_a_file(tmp_path, capsys):
    (tmp_path / "file").write_text("")
    code, _, err = run_main(capsys, ["train", *TINY, "--out", tmp_path / "file" / "run"])
    assert code == EXIT_USAGE
    assert_one_line_error(err, f"{tmp_path / 'file'} is not a directory")


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes through directory permissions")
def test_out_in_a_read_only_directory(tmp_path, capsys):
    locked = tmp_path / "locked"
    locked.mkdir(mode=0o500)
    try:
        code, _, err = run_main(capsys, ["train", *TINY, "--out", locked / "run"])
    finally:
        locked.chmod(0o700)
    assert code == EXIT_USAGE
    assert_one_line_error(err, f"cannot write in {locked} (Permission denied)")
    assert not list(locked.iterdir())  # not even the probe
    assert not (locked / "run").exists()


def test_out_where_not_even_root_can_write(capsys):
    """The check does not rely on permission bits: root passes them, yet cannot create under /proc."""
    code, _, err = run_main(capsys, ["train", *TINY, "--out", "/proc/jaxlander-run"])
    assert code == EXIT_USAGE
    assert_one_line_error(err, "--out /proc/jaxlander-run: cannot write in /proc (")


def test_env_step_timeout_must_be_positive(tmp_path, capsys):
    code, _, err = run_main(capsys, ["train", *TINY, "--env-step-timeout", "0", "--out", tmp_path / "run"])
    assert code == EXIT_USAGE
    assert_one_line_error(err, "--env-step-timeout must be > 0")
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize(
    "flags, fragment",
    [
        (["--prioritized", "--per-alpha", "-1"], "--per-alpha must be >= 0, got -1.0"),
        (["--n-step", "0"], "--n-step must be >= 1, got 0"),
        (["--prioritized", "--per-beta", "2"], "--per-beta must be in [0, 1], got 2.0"),
    ],
)
def test_bad_rainbow_flags_are_one_line_exit_2(tmp_path, capsys, flags, fragment):
    code, _, err = run_main(capsys, ["train", *TINY, *flags, "--out", tmp_path / "run"])
    assert code == EXIT_USAGE
    assert_one_line_error(err, fragment)
    assert not (tmp_path / "run").exists()


@pytest.mark.slow
def test_a_log_shorter_than_its_checkpoint_is_one_line_exit_2(tmp_path, capsys):
    """episodes.csv cut below the length the newest checkpoint recorded: the resume refuses in one
    line (the rows it would continue from are gone), and nothing is written."""
    from support import pinned_config
    from test_resume import rewind

    from jaxlander.api.training import train
    from jaxlander.config import Execution

    cfg = pinned_config(buffer_size=500, learning_starts=50, batch_size=16, hidden=(8,), total_steps=600, log_every=200)
    train(cfg, out=tmp_path / "run", execution=Execution(checkpoint_every=200, keep_checkpoints=10))
    rewind(tmp_path / "run", tmp_path / "copy", keep_step=400)
    (tmp_path / "copy" / "episodes.csv").write_text("agent,seed\n")
    code = cli.main(["train", "--resume", str(tmp_path / "copy"), "--no-progress", "--no-pin-cpu"])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "shorter than at the checkpoint" in err, err
    assert not (tmp_path / "copy" / "summary.json").exists()


def test_an_interrupted_learner_names_its_study_to_resume_not_its_shard(tmp_path):
    """A study's learner (shard OUT/shards/<i>) that is stopped says to resume OUT: resuming the
    shard alone would train it outside the study."""
    import signal

    from jaxlander.errors import Interrupted

    study = tmp_path / "study"
    saved = study / "shards" / "1" / "checkpoints" / "step_100"
    saved.mkdir(parents=True)
    (study / "study.json").write_text("{}")
    line = cli._message(Interrupted(signal.SIGTERM, saved))
    assert line.endswith(f"continue with: jaxlander train --resume {study}"), line
    alone = tmp_path / "run" / "checkpoints" / "step_100"  # a run of its own names itself
    alone.mkdir(parents=True)
    assert cli._message(Interrupted(signal.SIGTERM, alone)).endswith(f"--resume {tmp_path / 'run'}")

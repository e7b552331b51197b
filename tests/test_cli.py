"""The command line: bad input is one line and exit 2; presets and overrides; an end-to-end run."""

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from jaxlander import cli
from jaxlander.cli import args as cli_args
from jaxlander.cli import parser
from jaxlander.config import Config, families, preset

EXIT_USAGE = 2


def run_main(capsys, argv):
    code = cli.main([str(a) for a in argv])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def assert_one_line_error(err):
    lines = err.splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("jaxlander: error:"), err
    assert "Traceback" not in err


BAD_TRAIN_FLAGS = [
    pytest.param(["--lr", "0"], "--lr", id="lr-zero"),
    pytest.param(["--gamma", "1.5"], "--gamma", id="gamma"),
    pytest.param(["--batch-size", "128", "--buffer-size", "64"], "--buffer-size", id="batch-over-buffer"),
    pytest.param(["--target-period", "0"], "--target-period", id="target-period"),
    pytest.param(["--tau", "0"], "--tau", id="tau-zero"),
    pytest.param(["--tau", "2"], "--tau", id="tau-big"),
    pytest.param(["--algo", "double_dqn", "--target-update", "none"], "target network", id="ddqn-none"),
    pytest.param(["--no-such-flag"], "unrecognized arguments", id="unknown-flag"),
    pytest.param(["--env-id", "NoSuchEnv-v9"], "cannot make env", id="unknown-env"),
    pytest.param(["--env-id", "Pendulum-v1"], "Discrete action space", id="continuous-env"),
    pytest.param(["--env-id", "fake_envs:jaxlander-test/ImageObs-v0"], "flat (1-D) Box observation", id="image-obs"),
    pytest.param(["--lr", "fast"], "--lr", id="lr-not-a-number"),
    pytest.param(["--algo", "sarsa"], "--algo", id="bad-choice"),
    pytest.param(["--seeds", "a"], "--seeds", id="seed-not-int"),
    pytest.param(["--seeds", "1", "1"], "distinct", id="repeated-seeds"),
    pytest.param(["--hidden", "0"], "--hidden", id="zero-width"),
    pytest.param(["--preset", "slow"], "--preset", id="bad-preset"),
    pytest.param(
        ["--algo", "dqn", "double_dqn", "--target-update", "none"], "combination --algo double_dqn", id="grid-ddqn-none"
    ),
    pytest.param(["--target-update", "soft", "--target-period", "100", "200"], "no effect", id="grid-no-effect"),
    pytest.param(["--lr", "1e-3", "1e-3"], "twice", id="grid-duplicate"),
    pytest.param(["--lr", "1e-3", "-1"], "--lr must be > 0", id="grid-bad-value"),
]


@pytest.mark.parametrize("flags, fragment", BAD_TRAIN_FLAGS)
def test_bad_train_flags_exit_2_with_one_line(capsys, tmp_path, flags, fragment):
    out = tmp_path / "run"
    code, stdout, err = run_main(capsys, ["train", "--env-id", "CartPole-v1", "--out", out, "--no-progress"] + flags)
    assert code == EXIT_USAGE
    assert_one_line_error(err)
    assert fragment in err
    assert stdout == ""
    assert not out.exists()  # nothing was created


@pytest.mark.parametrize(
    "argv, fragment",
    [
        pytest.param([], "command", id="no-command"),
        pytest.param(["fly"], "invalid choice", id="unknown-command"),
        pytest.param(["evaluate", "{tmp}/missing"], "no checkpoint in", id="evaluate-missing"),
        pytest.param(["evaluate", "{tmp}", "--episodes", "0"], "--episodes", id="evaluate-episodes"),
        pytest.param(["evaluate", "{tmp}", "--epsilon", "2"], "--epsilon", id="evaluate-epsilon"),
        pytest.param(["plot", "{tmp}/missing", "--out", "{tmp}/f.png"], "episodes.csv not found", id="plot-missing"),
        pytest.param(["plot", "{tmp}"], "--out", id="plot-no-out"),
    ],
)
def test_other_bad_input(capsys, tmp_path, argv, fragment):
    code, _, err = run_main(capsys, [a.format(tmp=tmp_path) for a in argv])
    assert code == EXIT_USAGE
    assert_one_line_error(err)
    assert fragment in err


def test_existing_nonempty_out_is_refused(capsys, tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    (out / "keep.txt").write_text("precious\n")
    code, _, err = run_main(
        capsys, ["train", "--env-id", "CartPole-v1", "--total-steps", "10", "--out", out, "--no-progress"]
    )
    assert code == EXIT_USAGE
    assert_one_line_error(err)
    assert "already exists" in err
    assert sorted(p.name for p in out.iterdir()) == ["keep.txt"]
    assert (out / "keep.txt").read_text() == "precious\n"


def parse_config(*flags):
    return cli_args.config_from_args(parser.build_parser().parse_args(["train", *flags]))


def test_report_preset_for_dqn():
    c = parse_config("--preset", "report", "--algo", "dqn")
    assert (c.algo, c.target_update, c.buffer_size, c.loss) == ("dqn", "none", 1_000_000, "mse")
    assert c.preset == "report"
    assert (c.eps_decay, c.learning_starts, c.hidden) == (0.996, 64, (128, 128))


def test_report_preset_for_double_dqn():
    c = parse_config("--preset", "report")
    assert (c.algo, c.target_update, c.target_period, c.loss) == ("double_dqn", "hard", 100, "mse")


def test_default_is_fast_preset():
    assert parse_config() == preset("fast")


def test_explicit_flags_override_preset():
    c = parse_config(
        "--preset",
        "report",
        "--algo",
        "dqn",
        "--loss",
        "huber",
        "--buffer-size",
        "5000",
        "--target-update",
        "soft",
        "--tau",
        "0.1",
        "--hidden",
        "32",
        "16",
        "--seeds",
        "0-2",
        "7",
        "--max-grad-norm",
        "10",
        "--max-episodes",
        "none",
        "--no-stop-when-solved",
        "--lr",
        "3e-4",
        "--eps-schedule",
        "linear",
        "--env-id",
        "CartPole-v1",
    )
    assert (c.algo, c.loss, c.buffer_size, c.target_update, c.tau) == ("dqn", "huber", 5000, "soft", 0.1)
    assert c.hidden == (32, 16) and c.seeds == (0, 1, 2, 7)
    assert c.max_grad_norm == 10.0 and c.max_episodes is None and c.stop_when_solved is False
    assert c.lr == 3e-4 and c.eps_schedule == "linear" and c.env_id == "CartPole-v1"
    # Untouched fields keep the preset's values.
    assert (c.gamma, c.batch_size, c.eps_decay, c.preset) == (0.99, 64, 0.996, "report")


def test_grid_of_the_report_study():
    """DQN has no target net in the report preset, so --target-period does not apply to it: the
    grid of the issue's example is the report's four configurations, each with every seed."""
    from jaxlander.config import describe, members, variant_configs, varied

    c = parse_config(
        "--preset", "report", "--algo", "dqn", "double_dqn", "--target-period", "100", "200", "400", "--seeds", "0-9"
    )
    assert varied(c) == ["algo", "target_update", "target_period"]
    assert [describe(v, varied(c)) for v in variant_configs(c)] == [
        "algo=dqn target_update=none",
        "algo=double_dqn target_update=hard target_period=100",
        "algo=double_dqn target_update=hard target_period=200",
        "algo=double_dqn target_update=hard target_period=400",
    ]
    ms = members(c)
    assert len(ms) == 40 and [m.seeds[0] for m in ms[:11]] == list(range(10)) + [0]
    assert all(m.buffer_size == 1_000_000 and m.updates_per_step == 1 for m in ms)


def test_grid_product_with_single_values():
    from jaxlander.config import variant_configs

    c = parse_config("--lr", "1e-3", "5e-4", "--gamma", "0.9", "0.99", "--tau", "0.01", "--target-update", "soft")
    vs = variant_configs(c)
    assert [(v.lr, v.gamma) for v in vs] == [(1e-3, 0.9), (1e-3, 0.99), (5e-4, 0.9), (5e-4, 0.99)]
    assert all(v.tau == 0.01 and v.target_update == "soft" for v in vs)


def test_every_config_field_is_a_flag_with_help(capsys):
    import dataclasses

    with pytest.raises(SystemExit) as info:
        parser.build_parser().parse_args(["train", "--help"])
    assert info.value.code == 0
    help_text = capsys.readouterr().out
    for f in dataclasses.fields(Config):
        # filled from flags given several values / by --shards / by each family's own flags
        if f.name in ("variants", "agent_subset", "algo_options"):
            continue
        flag = {"env_imports": "env_import", "imports": "import"}.get(f.name, f.name)  # one module a flag, repeatable
        assert "--" + flag.replace("_", "-") in help_text, f.name
    assert "--no-stop-when-solved" in help_text
    assert "Polyak rate of soft target updates" in help_text
    for name in families.HYPERS:  # each family's own hyperparameters (config/families)
        assert "--" + name.replace("_", "-") in help_text, name


# ---- subprocess ----------------------------------------------------------------------------------


def jaxlander_cmd():
    return [sys.executable, "-m", "jaxlander.cli"]


def run_cli(*args, timeout=120):
    env = dict(os.environ, JAX_NUMPY_RANK_PROMOTION="raise", JAX_PLATFORMS="cpu")
    return subprocess.run(
        jaxlander_cmd() + [str(a) for a in args],
        capture_output=True,
        text=True,
        timeout=timeout,
        env=env,
        cwd=Path(__file__).parent,
    )


@pytest.mark.slow
def test_cli_end_to_end(tmp_path):
    run = tmp_path / "run"
    p = run_cli(
        "train",
        "--preset",
        "report",
        "--env-id",
        "CartPole-v1",
        "--total-steps",
        600,
        "--eval-episodes",
        2,
        "--seeds",
        0,
        1,
        "--buffer-size",
        5000,
        "--out",
        run,
        "--no-progress",
    )
    assert p.returncode == 0, p.stderr
    assert f"run: {run}" in p.stdout
    assert "seed 0:" in p.stdout and "seed 1:" in p.stdout

    assert {"config.json", "episodes.csv", "metrics.csv", "summary.json", "checkpoints"} <= {
        x.name for x in run.iterdir()
    }
    config = json.loads((run / "config.json").read_text())
    assert config["preset"] == "report" and config["seeds"] == [0, 1] and config["buffer_size"] == 5000
    assert config["total_steps"] == 600 and config["target_update"] == "hard"

    with open(run / "episodes.csv", newline="") as f:
        rows = list(csv.reader(f))
    assert rows[0] == ["agent", "seed", "episode", "env_steps", "return", "length", "epsilon", "wall_s"]
    episodes = rows[1:]
    assert {r[1] for r in episodes} == {"0", "1"}
    for r in episodes:  # CartPole gives reward 1 a step, so return == length
        assert float(r[4]) == int(r[5])
    with open(run / "metrics.csv", newline="") as f:
        metrics = list(csv.reader(f))
    assert metrics[0][:4] == ["agent", "seed", "env_steps", "grad_steps"]
    assert len(metrics) >= 3  # at least the final row for each agent

    summary = json.loads((run / "summary.json").read_text())
    assert {"wall_s", "compile_s", "env_steps_per_s", "agents"} <= set(summary)
    assert [a["seed"] for a in summary["agents"]] == [0, 1]
    for a in summary["agents"]:
        assert set(a) >= {
            "agent",
            "seed",
            "episodes",
            "env_steps",
            "solved_episode",
            "solved_env_steps",
            "solved_wall_s",
            "final_mean100",
            "eval_mean",
            "eval_std",
        }
        assert a["env_steps"] == 600
        assert a["eval_mean"] is not None and a["eval_std"] is not None
        assert a["episodes"] == sum(1 for r in episodes if int(r[1]) == a["seed"])
    final = run / "checkpoints" / "ckpt-000000000600"  # the final checkpoint, named by env steps
    assert (final / "meta.json").is_file() and (final / "state.npz").is_file()

    video = run / "v.mp4"
    p = run_cli("evaluate", run, "--episodes", 2, "--video", video)
    assert p.returncode == 0, p.stderr
    report = json.loads(p.stdout)
    assert {"mean", "std", "min", "max", "episodes"} <= set(report)
    assert report["episodes"] == 4  # 2 episodes for each of the 2 agents
    assert report["min"] <= report["mean"] <= report["max"]
    assert [a["seed"] for a in report["agents"]] == [0, 1]
    assert video.is_file() and video.stat().st_size > 0

    fig = run / "fig.png"
    p = run_cli("plot", run, "--out", fig)
    assert p.returncode == 0, p.stderr
    assert fig.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.slow
@pytest.mark.parametrize("case", ["bad-flag", "existing-out"])
def test_cli_bad_input_subprocess(tmp_path, case):
    out = tmp_path / "run"
    if case == "existing-out":
        out.mkdir()
        (out / "keep.txt").write_text("precious\n")
        p = run_cli("train", "--env-id", "CartPole-v1", "--total-steps", 10, "--out", out, "--no-progress")
    else:
        p = run_cli("train", "--env-id", "CartPole-v1", "--tau", "0", "--out", out, "--no-progress")
    assert p.returncode == EXIT_USAGE
    assert "Traceback" not in p.stderr
    assert len(p.stderr.splitlines()) == 1, p.stderr
    assert p.stderr.startswith("jaxlander: error:")
    if case == "existing-out":
        assert sorted(x.name for x in out.iterdir()) == ["keep.txt"]
        assert (out / "keep.txt").read_text() == "precious\n"
    else:
        assert not out.exists()


# ---- packaging basics --------------------------------------------------------------------------


def test_version(capsys):
    import jaxlander

    with pytest.raises(SystemExit) as info:
        cli.main(["--version"])
    assert info.value.code == 0
    assert capsys.readouterr().out == f"jaxlander {jaxlander.__version__}\n"


def test_license_changelog_and_py_typed_ship():
    import tomllib

    root = Path(__file__).parent.parent
    assert (root / "LICENSE").read_text().startswith("MIT License")
    assert "## Unreleased" in (root / "CHANGELOG.md").read_text()
    assert (root / "jaxlander" / "py.typed").is_file()
    project = tomllib.loads((root / "pyproject.toml").read_text())
    assert project["project"]["license"] == {"text": "MIT"}
    assert "py.typed" in project["tool"]["setuptools"]["package-data"]["jaxlander"]


def test_train_help_is_grouped_with_defaults(capsys):
    with pytest.raises(SystemExit):
        parser.build_parser().parse_args(["train", "--help"])
    text = capsys.readouterr().out
    for heading in (
        "the run:",
        "experiment: environment:",
        "experiment: algorithm and network:",
        "experiment: exploration:",
        "how it runs (never changes a result",
        "studies:",
        "tracking:",
    ):
        assert f"\n{heading}" in text, heading
    flat = " ".join(text.split())
    assert "Adam learning rate. (default 0.001)" in flat
    assert "Gymnasium sub-envs per agent. (default 4; --preset report: 1)" in flat


def test_evaluate_help_has_help_and_defaults(capsys):
    with pytest.raises(SystemExit):
        parser.build_parser().parse_args(["evaluate", "--help"])
    flat = " ".join(capsys.readouterr().out.split())
    assert "--episodes EPISODES episodes per agent (default 100)" in flat
    assert "(default 0)" in flat.split("--seed SEED ")[-1].split("--epsilon")[0]


def test_a_reader_that_goes_away_is_a_quiet_exit(monkeypatch, capsys):
    class GoneReader:
        def write(self, text):
            raise BrokenPipeError(32, "Broken pipe")

        def flush(self):
            raise BrokenPipeError(32, "Broken pipe")

        def fileno(self):
            raise ValueError("not a file")

    monkeypatch.setattr(sys, "stdout", GoneReader())
    assert cli.main(["train", "--print-config"]) == 141
    assert capsys.readouterr().err == ""

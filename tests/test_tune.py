"""jaxlander tune: the space's bad input (quick tier), a tune's outputs and its exact resume after
kill -9 between an ask and its checkpoint, and between a tell and its checkpoint (slow tier)."""

import json
import subprocess
import sys
from pathlib import Path

import optuna
import pytest
from study_support import cli_env, run_tune, table

from jaxlander import cli
from jaxlander.config import ConfigError, preset
from jaxlander.config.space import parse_space
from jaxlander.runtime import checkpoint, rundir

SPACE = '[lr]\ntype = "log_uniform"\nlow = 1e-4\nhigh = 3e-3\n[target_period]\ntype = "int"\nlow = 50\nhigh = 500\n'


def space_file(tmp_path, text=SPACE, name="space.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


# ---- bad input: one line, exit 2, nothing written ------------------------------------------------
@pytest.mark.parametrize(
    "text, words",
    [
        ('[lrr]\ntype = "float"\nlow = 1\nhigh = 2\n', "unknown field 'lrr'"),
        ('[hidden]\ntype = "int"\nlow = 32\nhigh = 64\n', "hidden is searched as a categorical"),
        ('[hidden]\ntype = "categorical"\nchoices = [[64, 0]]\n', "each choice is a list of layer widths"),
        ('[dueling]\ntype = "int"\nlow = 0\nhigh = 1\n', "dueling is searched as a categorical"),
        ('[batch_size]\ntype = "int"\nlow = 0\nhigh = 64\n', "batch_size: 0 is not a valid value here"),
        ('[total_steps]\ntype = "int"\nlow = 1000\nhigh = 2000\n', "total_steps cannot be searched (it is shared"),
        ('[lr]\ntype = "float"\nlow = 1e-3\nhigh = 1e-3\n', "lr: the range is empty"),
        ('[lr]\ntype = "float"\nlow = 1e-2\nhigh = 1e-3\n', "lr: the range is inverted"),
        ('[gamma]\ntype = "float"\nlow = 0.9\nhigh = 1.5\n', "gamma: 1.5 is not a valid value here"),
        ('[lr]\ntype = "log_uniform"\nlow = 0\nhigh = 1e-3\n', "a log range needs low > 0"),
        ('[algo]\ntype = "categorical"\nchoices = []\n', "a non-empty list of choices"),
        ('[algo]\ntype = "categorical"\nchoices = ["dqn", "nope"]\n', "'nope' is not a valid value here"),
        ('[lr]\ntype = "normal"\nlow = 1\nhigh = 2\n', "type must be one of"),
        ("", "the space is empty"),
        ('[tau]\ntype = "float"\nlow = 0.001\nhigh = 0.1\n', "tau has no effect in the base config"),
    ],
)
def test_bad_space_is_one_line_exit_2(tmp_path, capsys, text, words):
    out = tmp_path / "t"
    code = cli.main(["tune", "--space", space_file(tmp_path, text), "--out", out, "--no-pin-cpu"])
    err = capsys.readouterr().err
    assert code == 2
    assert err.count("\n") == 1 and words in err, err
    assert not out.exists()


@pytest.mark.parametrize(
    "storage, words",
    [
        ("bogus", "Could not parse"),
        ("sqlite:////nonexistent/dir/x.db", "unable to open database file"),
    ],
)
def test_storage_that_cannot_be_opened_is_one_line_exit_2(tmp_path, capsys, storage, words):
    code = cli.main(
        ["tune", "--space", space_file(tmp_path), "--out", tmp_path / "t", "--storage", storage, "--no-pin-cpu"]
    )
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and f"--storage {storage} cannot be opened" in err and words in err


def test_a_tune_needs_evaluations_and_one_seed(tmp_path, capsys):
    space = space_file(tmp_path)
    assert cli.main(["tune", "--space", space, "--out", tmp_path / "a", "--preset", "report", "--no-pin-cpu"]) == 2
    assert "--eval-every > 0" in capsys.readouterr().err
    assert cli.main(["tune", "--space", space, "--out", tmp_path / "b", "--seeds", "0", "1", "--no-pin-cpu"]) == 2
    assert "one --seeds value" in capsys.readouterr().err
    assert cli.main(["tune", "--out", tmp_path / "c", "--no-pin-cpu"]) == 2
    assert "needs --space" in capsys.readouterr().err


def test_second_writer_to_a_tune_dir_is_refused(tmp_path, capsys):
    """A tune directory another process trains in (its lock held) is refused, as in train."""
    d = tmp_path / "t"
    d.mkdir()
    base = preset("fast").replace(total_steps=2000)
    (d / "config.json").write_text(json.dumps(base.replace(seeds=(0, 1), max_live=1).to_dict()))
    meta = {
        "space": {"lr": {"type": "float", "low": 1e-4, "high": 1e-3, "log": True}},
        "trials": 2,
        "max_live": 1,
        "storage": f"sqlite:///{d / 'optuna.db'}",
        "storage_given": False,
        "sampler": "tpe",
        "pruner": "median",
        "startup_trials": 10,
        "seed": 0,
    }
    (d / "tune.json").write_text(json.dumps(meta))
    with rundir.run_lock(d):
        code = cli.main(["tune", "--resume", d, "--no-pin-cpu"])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "is training in it (one writer per run directory)" in err, err
    assert not (d / "optuna.db").exists()  # refused before the storage was touched


def test_without_optuna_the_error_names_the_extra(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "optuna", None)  # `import optuna` raises ImportError
    code = cli.main(["tune", "--space", space_file(tmp_path), "--out", tmp_path / "t", "--no-pin-cpu"])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "pip install 'jaxlander[tune]'" in err


def test_space_kinds_are_optunas():
    base = preset("fast")
    lr, period, algo = parse_space(
        {
            "lr": {"type": "log_uniform", "low": 1e-4, "high": 1e-3},
            "target-period": {"type": "int", "low": 50, "high": 500, "step": 50},
            "algo": {"type": "categorical", "choices": ["dqn", "double_dqn"]},
        },
        base,
    )
    assert (lr.kind, lr.log, period.kind, period.name, period.step, algo.choices) == (
        "float",
        True,
        "int",
        "target_period",
        50,
        ("dqn", "double_dqn"),
    )
    # a field that only some categorical choices use may be searched beside it
    parse_space(
        {
            "target_update": {"type": "categorical", "choices": ["hard", "soft"]},
            "tau": {"type": "float", "low": 1e-3, "high": 0.1, "log": True},
        },
        base,
    )
    with pytest.raises(ConfigError, match="step and log cannot be combined"):
        parse_space({"lr": {"type": "float", "low": 1e-4, "high": 1e-3, "log": True, "step": 1e-4}}, base)


# ---- a whole tune, and its exact resume ----------------------------------------------------------
TUNE = [
    "--env-id",
    "CartPole-v1",
    "--no-stop-when-solved",
    "--total-steps",
    "2000",
    "--eval-every",
    "500",
    "--eval-starts",
    "0",
    "--eval-during-episodes",
    "2",
    "--eval-episodes",
    "2",
    "--buffer-size",
    "4000",
    "--hidden",
    "32",
    "32",
    "--log-every",
    "500",
    "--checkpoint-every",
    "400",
    "--keep-checkpoints",
    "100",
    "--trials",
    "5",
    "--max-live",
    "2",
    "--pruner",
    "halving",
    "--startup-trials",
    "2",
    "--no-progress",
]


def assert_same_tune(a: Path, b: Path):
    """The trials (params, states, scores, env steps), episodes and evaluations are identical."""
    assert table(a / "trials.csv", "wall_s") == table(b / "trials.csv", "wall_s")
    assert table(a / "episodes.csv", "wall_s") == table(b / "episodes.csv", "wall_s")
    assert table(a / "evals.csv", "wall_s") == table(b / "evals.csv", "wall_s")


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    d = tmp_path_factory.mktemp("tuneref")
    run_tune(["--space", space_file(d), "--out", d / "t", *TUNE])
    return d / "t"


@pytest.mark.slow
def test_a_tune_writes_its_outputs(reference, tmp_path):
    trials = table(reference / "trials.csv")
    assert [t["trial"] for t in trials] == ["0", "1", "2", "3", "4"]
    assert {t["state"] for t in trials} <= {"COMPLETE", "PRUNED"} and "PRUNED" in {t["state"] for t in trials}
    assert len({t["lr"] for t in trials}) == 5  # each trial its own params
    pruned = [t for t in trials if t["state"] == "PRUNED"]
    assert all(int(t["env_steps"]) < 2000 for t in pruned)  # a pruned trial freed its slot early
    for name in ("best.toml", "optimization_history.png", "param_importances.png", "optuna.db", "tune.json"):
        assert (reference / name).is_file(), name
    # best.toml is an experiment file: train --config reads it (its params, its seed)
    done = subprocess.run(
        [sys.executable, "-m", "jaxlander.cli", "train", "--config", reference / "best.toml", "--print-config"],
        capture_output=True,
        text=True,
        env=cli_env(),
    )
    best = max((t for t in trials if t["state"] == "COMPLETE"), key=lambda t: float(t["score"]))
    assert done.returncode == 0 and f"lr = {best['lr']}" in done.stdout and f"seeds = [{best['seed']}]" in done.stdout
    # its params export like any run's, with the trial's own config
    out = tmp_path / "best"
    assert (
        subprocess.run(
            [sys.executable, "-m", "jaxlander.cli", "export", reference, out, "--agent", best["trial"]],
            capture_output=True,
            env=cli_env(),
        ).returncode
        == 0
    )
    assert json.loads((out / "config.json").read_text())["lr"] == float(best["lr"])
    # plot reads a tune directory as a run
    assert (
        subprocess.run(
            [sys.executable, "-m", "jaxlander.cli", "plot", reference, "--out", tmp_path / "p.png"],
            capture_output=True,
            env=cli_env(),
        ).returncode
        == 0
    )


@pytest.mark.slow
@pytest.mark.parametrize("fault", ["kill-after-ask=3", "kill-after-tell=1", "kill-after-tell=3", "kill-in-prune=2"])
def test_kill_9_between_storage_and_checkpoint_resumes_exactly(reference, tmp_path, fault):
    """SIGKILLed right after an ask (trial 2 in storage, unknown to every checkpoint), right after a
    tell (the trial finished in storage, live in the newest checkpoint) or inside a successive
    halving decision (stored, the rungs it holds not yet), then resumed: the study and the run
    equal the uninterrupted tune's, no trial lost or told twice."""
    out = tmp_path / "t"
    killed = run_tune(["--space", space_file(tmp_path), "--out", out, *TUNE], fault=fault, check=False)
    assert killed.returncode == -9, killed.stderr[-2000:]
    assert not (out / "trials.csv").exists()
    # the kill left the storage ahead of the newest checkpoint, as the test means it to
    stored = optuna.load_study(study_name="jaxlander", storage=f"sqlite:///{out / 'optuna.db'}").trials
    saved = checkpoint.load_latest(out).host["trials"]
    if fault.startswith("kill-after-ask"):
        assert len(stored) == 3 and "2" not in saved["params"] and stored[2].state.name == "RUNNING"
    elif fault.startswith("kill-in-prune"):  # successive halving's decision stored, its rungs not yet
        held = [
            k
            for t in stored
            for d in t.user_attrs.values()
            if isinstance(d, dict)
            for k in d.get("rungs", {})
            if k not in t.system_attrs
        ]
        assert held, [t.user_attrs for t in stored]
    else:
        told = {t.number for t in stored if t.state.is_finished()}
        assert told - set(saved["told"]), (told, saved)
    run_tune(["--resume", out, "--no-progress"])
    assert_same_tune(reference, out)


@pytest.mark.slow
def test_the_library_returns_the_study_and_tracks_to_tensorboard(tmp_path):
    """jaxlander.tune in a notebook: the Optuna study back, its run in TensorBoard like any run's."""
    import jaxlander
    from jaxlander.config import Execution
    from jaxlander.runtime.tracking import Tracking

    base = preset("fast").replace(
        env_id="CartPole-v1",
        stop_when_solved=False,
        total_steps=1000,
        eval_every=500,
        eval_starts=0,
        eval_during_episodes=2,
        eval_episodes=0,
        buffer_size=2000,
        hidden=(16, 16),
    )
    space = {
        "lr": {"type": "float", "low": 1e-4, "high": 1e-3, "log": True},
        "algo": {"type": "categorical", "choices": ["dqn", "double_dqn"]},
    }
    study = jaxlander.tune(
        base,
        space,
        trials=3,
        max_live=2,
        out=tmp_path / "t",
        progress=False,
        execution=Execution(track=Tracking(("tensorboard",)), progress=False),
    )
    assert isinstance(study, optuna.Study) and len(study.trials) == 3
    assert {t.state.name for t in study.trials} == {"COMPLETE"}
    assert list((tmp_path / "t" / "tb").glob("**/events.out.tfevents.*"))
    assert jaxlander.resume_tune(tmp_path / "t").best_trial.number == study.best_trial.number  # finished: outputs again


# ---- a trial whose params break a rule fails alone -----------------------------------------------
EPS = '[eps_start]\ntype = "float"\nlow = 0.05\nhigh = 1.0\n[eps_min]\ntype = "float"\nlow = 0.05\nhigh = 1.0\n'
RULE = [
    *TUNE[: TUNE.index("--trials")],
    "--trials",
    "6",
    "--max-live",
    "2",
    "--sampler",
    "random",
    "--pruner",
    "none",
    "--no-progress",
]


@pytest.fixture(scope="module")
def rule_reference(tmp_path_factory):
    d = tmp_path_factory.mktemp("ruleref")
    run_tune(["--space", space_file(d, EPS), "--out", d / "t", *RULE])
    return d / "t"


@pytest.mark.slow
def test_a_trial_whose_params_break_a_rule_fails_and_the_tune_goes_on(rule_reference):
    """ε-min and ε-start drawn apart: a draw with ε-min above ε-start fails its trial (the rule in
    its error column, no env step trained) and its slot goes to the next trial; the others train.
    (The random sampler's draws are numpy's, the same on every CPU.)"""
    trials = table(rule_reference / "trials.csv")
    assert len(trials) == 6
    failed = [t for t in trials if t["state"] == "FAIL"]
    assert failed and all(float(t["eps_min"]) > float(t["eps_start"]) for t in failed)
    assert all("cannot exceed --eps-start" in t["error"] and t["env_steps"] == "0" for t in failed)
    done = [t for t in trials if t["state"] == "COMPLETE"]
    assert done and all(float(t["eps_min"]) <= float(t["eps_start"]) and t["env_steps"] == "2000" for t in done)
    episodes = table(rule_reference / "episodes.csv")
    assert {r["seed"] for r in episodes} == {t["seed"] for t in done}  # a failed trial's agent never stepped


@pytest.mark.slow
@pytest.mark.parametrize("fault", ["kill-after-ask=1", "kill-after-tell=1"])
def test_a_tune_with_failed_trials_resumes_exactly(rule_reference, tmp_path, fault):
    """Killed right after the first ask (a trial that then fails, in storage only) or the first tell,
    then resumed: the failed trials are failed once, and the tune equals the uninterrupted one."""
    out = tmp_path / "t"
    killed = run_tune(["--space", space_file(tmp_path, EPS), "--out", out, *RULE], fault=fault, check=False)
    assert killed.returncode == -9, killed.stderr[-2000:]
    run_tune(["--resume", out, "--no-progress"])
    assert_same_tune(rule_reference, out)

"""jaxlander tune over shape fields: trials that share a shape train as one population, the groups
one after the other (api/tune.py). The planning of groups and their bad input in the quick tier;
whole tunes, a kill -9 and its exact resume in the slow tier."""

import json
import subprocess
import sys

import optuna
import pytest
from study_support import cli_env, run_tune, table

from jaxlander import cli
from jaxlander.api import tune as tuning
from jaxlander.api.trials import Trials, open_study
from jaxlander.config import ConfigError, preset
from jaxlander.config.space import config_values, parse_space

SHAPES = {
    "lr": {"type": "log_uniform", "low": 1e-4, "high": 3e-3},
    "hidden": {"type": "categorical", "choices": [[16, 16], [32]]},
    "batch_size": {"type": "categorical", "choices": [32, 512]},
    "buffer_size": {"type": "categorical", "choices": [256, 4000]},
}


def base():
    return preset("fast").replace(
        env_id="CartPole-v1",
        stop_when_solved=False,
        total_steps=1000,
        eval_every=500,
        eval_starts=0,
        eval_during_episodes=2,
        eval_episodes=2,
        buffer_size=4000,
        hidden=(16, 16),
        log_every=500,
    )


def meta_of(storage: str, trials=5, group_trials=2, sampler="random"):
    return {
        "trials": trials,
        "group_trials": group_trials,
        "max_live": 2,
        "seed": 0,
        "sampler": sampler,
        "startup_trials": 2,
        "storage": storage,
        "pruner": "none",
    }


# ---- the space and the groups' plan (no training) ------------------------------------------------
def test_a_hidden_choice_round_trips_through_optunas_storage():
    params = parse_space(SHAPES, base())
    hidden = next(p for p in params if p.name == "hidden")
    assert hidden.choices == ((16, 16), (32,)) and hidden.optuna_choices() == ("16-16", "32")
    assert config_values(params, {"hidden": "16-16", "lr": 1e-3, "batch_size": 32}) == {
        "hidden": (16, 16),
        "lr": 1e-3,
        "batch_size": 32,
    }
    assert [p.shape for p in params] == [False, True, True, True]


def test_an_unknown_field_lists_the_shape_fields_among_those_that_may_be_searched():
    with pytest.raises(ConfigError, match="unknown field 'hiden'") as exc:
        parse_space({"hiden": {"type": "categorical", "choices": [[64]]}}, base())
    assert "lr" in str(exc.value) and "hidden" in str(exc.value) and "batch_size" in str(exc.value)


def test_each_group_is_asked_at_its_shape_and_a_shape_that_breaks_a_rule_fails_its_trial(tmp_path):
    """Trial 0 is stored at batch 512 with a 256-row buffer (each valid alone, not together): it
    fails with the rule's words, trial 1 opens group 0 from the whole space, and the group's other
    trial is asked at that shape (PartialFixedSampler) with its own lr."""
    storage = f"sqlite:///{tmp_path / 'optuna.db'}"
    params, meta = parse_space(SHAPES, base()), meta_of(storage)
    study = open_study(storage)
    dists = {p.name: tuning.distribution(p) for p in params}
    study.sampler = optuna.samplers.PartialFixedSampler(
        {"batch_size": 512, "buffer_size": 256}, optuna.samplers.RandomSampler(seed=1)
    )
    study.ask(dists)  # as a killed run left it: asked, not yet judged
    groups = tuning._groups(study, meta, params, base(), ask=True)
    first = next(groups)
    trials = study.get_trials(deepcopy=False)
    assert trials[0].state.name == "FAIL" and "cannot exceed --buffer-size" in trials[0].user_attrs["error"]
    assert (first.index, first.offset, first.size, first.name) == (0, 1, 2, "group-000")
    assert first.shape == {k: trials[1].params[k] for k in ("hidden", "batch_size", "buffer_size")}
    assert first.config.seeds == (1, 2) and first.config.max_live == 2
    assert first.config.hidden == config_values(params, {"hidden": first.shape["hidden"]})["hidden"]
    hook = Trials(
        tmp_path, params, storage, 0, "random", "none", first.config, 2, offset=first.offset, fixed=first.shape
    )
    asked = hook.config_for(1, first.config.replace(seeds=(2,)))  # the group's second agent: trial 2
    p2 = study.get_trials(deepcopy=False)[2].params
    assert {k: p2[k] for k in first.shape} == first.shape and p2["lr"] != trials[1].params["lr"]
    assert (asked.hidden, asked.batch_size, asked.lr) == (first.config.hidden, first.config.batch_size, p2["lr"])
    second = next(groups)  # opened by trial 3 (or the first after it whose shape passes), from the whole space
    trials = study.get_trials(deepcopy=False)
    assert second.index == 1 and second.offset >= 3 and second.size == min(2, 5 - second.offset)
    assert len(trials) == second.offset + 1 and trials[second.offset].state.name == "RUNNING"
    assert all(t.state.name == "FAIL" and "error" in t.user_attrs for t in trials[3 : second.offset])
    assert list(tuning._groups(study, meta, params, base(), ask=False))[:1] == [first]  # read back, as resume does


def test_group_trials_without_a_shape_field_is_one_line(tmp_path, capsys):
    space = tmp_path / "space.toml"
    space.write_text('[lr]\ntype = "log_uniform"\nlow = 1e-4\nhigh = 3e-3\n')
    code = cli.main(["tune", "--space", space, "--group-trials", "2", "--out", tmp_path / "t", "--no-pin-cpu"])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "searches no shape field" in err, err
    with pytest.raises(ConfigError, match="give a count >= 1"):
        tuning.tune(base(), SHAPES, trials=2, out=tmp_path / "u", group_trials=0)
    assert not (tmp_path / "t").exists() and not (tmp_path / "u").exists()
    (tmp_path / "v").mkdir()
    (tmp_path / "v" / "notes.txt").write_text("mine")
    with pytest.raises(ConfigError, match="already holds files"):
        tuning.tune(base(), SHAPES, trials=2, out=tmp_path / "v")
    assert [f.name for f in (tmp_path / "v").iterdir()] == ["notes.txt"]


@pytest.mark.parametrize(
    "argv, words",
    [
        (["evaluate", "{d}"], "evaluate one of them"),
        (["export", "{d}", "{d}/x"], "export one of them"),
        (["train", "--resume", "{d}"], "jaxlander tune --resume continues the tune"),
    ],
)
def test_a_command_that_needs_one_run_names_the_groups_of_a_tune(tmp_path, capsys, argv, words):
    d = tmp_path / "t"
    for name in ("group-000", "group-001"):
        (d / name).mkdir(parents=True)
        (d / name / "config.json").write_text(json.dumps(base().to_dict()))
    (d / "tune.json").write_text("{}")
    code = cli.main([a.format(d=d) for a in argv])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1, err
    assert f"{d} is a tune of 2 shape groups, each a run (group-000, group-001)" in err and words in err, err
    assert not (d / "x").exists()


def test_a_second_writer_to_a_grouped_tune_is_refused(tmp_path, capsys):
    """The tune directory of shape groups is locked for the whole tune, as a run directory is."""
    from jaxlander.runtime import rundir

    d = tmp_path / "t"
    d.mkdir()
    meta = {**meta_of(f"sqlite:///{d / 'optuna.db'}"), "space": SHAPES, "base": base().to_dict()}
    (d / "tune.json").write_text(json.dumps(meta))
    with rundir.run_lock(d):
        code = cli.main(["tune", "--resume", d, "--no-pin-cpu"])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "is training in it (one writer per run directory)" in err, err
    assert not (d / "optuna.db").exists() and not list(d.glob("group-*"))


# ---- whole tunes ---------------------------------------------------------------------------------
SPACE = (
    '[lr]\ntype = "log_uniform"\nlow = 1e-4\nhigh = 3e-3\n'
    '[hidden]\ntype = "categorical"\nchoices = [[16, 16], [32]]\n'
    '[batch_size]\ntype = "categorical"\nchoices = [32, 64]\n'
)
TUNE = [
    "--env-id",
    "CartPole-v1",
    "--no-stop-when-solved",
    "--total-steps",
    "1000",
    "--eval-every",
    "500",
    "--eval-starts",
    "0",
    "--eval-during-episodes",
    "2",
    "--eval-episodes",
    "2",
    "--buffer-size",
    "2000",
    "--log-every",
    "500",
    "--checkpoint-every",
    "200",
    "--keep-checkpoints",
    "100",
    "--trials",
    "5",
    "--max-live",
    "2",
    "--sampler",
    "random",
    "--pruner",
    "none",
    "--no-progress",
]


@pytest.fixture(scope="module")
def grouped(tmp_path_factory):
    d = tmp_path_factory.mktemp("groups")
    (d / "space.toml").write_text(SPACE)
    run_tune(["--space", d / "space.toml", "--out", d / "t", *TUNE])
    return d / "t"


@pytest.mark.slow
def test_trials_that_share_a_shape_train_as_one_population(grouped, tmp_path):
    trials = table(grouped / "trials.csv")
    assert [t["run"] for t in trials] == ["group-000"] * 2 + ["group-001"] * 2 + ["group-002"]
    assert {t["state"] for t in trials} == {"COMPLETE"}
    for name in ("group-000", "group-001", "group-002"):
        config = json.loads((grouped / name / "config.json").read_text())
        mine = [t for t in trials if t["run"] == name]
        assert {(t["hidden"], t["batch_size"]) for t in mine} == {
            ("-".join(map(str, config["hidden"])), str(config["batch_size"]))
        }  # one shape per group
        assert config["seeds"] == [int(t["seed"]) for t in mine] and len({t["lr"] for t in mine}) == len(mine)
    assert not (grouped / "config.json").exists()  # the tune directory is not itself a run
    best = max(trials, key=lambda t: float(t["score"]))
    done = subprocess.run(
        [sys.executable, "-m", "jaxlander.cli", "train", "--config", grouped / "best.toml", "--print-config"],
        capture_output=True,
        text=True,
        env=cli_env(),
    )
    hidden = "[" + ", ".join(best["hidden"].split("-")) + "]"
    assert (
        done.returncode == 0
        and f"hidden = {hidden}" in done.stdout
        and f"batch_size = {best['batch_size']}" in done.stdout
    )
    assert f"seeds = [{best['seed']}]" in done.stdout
    # plot reads the tune directory as its groups' runs
    assert (
        subprocess.run(
            [sys.executable, "-m", "jaxlander.cli", "plot", grouped, "--out", tmp_path / "p.png"],
            capture_output=True,
            env=cli_env(),
        ).returncode
        == 0
    )


@pytest.mark.slow
def test_a_grouped_tune_killed_in_its_second_group_resumes_exactly(grouped, tmp_path):
    """SIGKILLed right after the third tell (group-001's first trial told, the group still live),
    then resumed: the finished group is kept, the live one resumes from its checkpoint, the last
    starts; trials and every group's episodes equal the uninterrupted tune's."""
    (tmp_path / "space.toml").write_text(SPACE)
    out = tmp_path / "t"
    killed = run_tune(["--space", tmp_path / "space.toml", "--out", out, *TUNE], fault="kill-after-tell=3", check=False)
    assert killed.returncode == -9, killed.stderr[-2000:]
    assert (out / "group-000" / "summary.json").exists() and not (out / "group-001" / "summary.json").exists()
    run_tune(["--resume", out, "--no-progress"])
    assert table(out / "trials.csv", "wall_s") == table(grouped / "trials.csv", "wall_s")
    for name in ("group-000", "group-001", "group-002"):
        assert table(out / name / "episodes.csv", "wall_s") == table(grouped / name / "episodes.csv", "wall_s"), name

"""Each zoo config (packaged in jaxlander/config/zoo/, named `--config zoo:ENV_ID`) loads and resolves, and trains
its env to the budget of the rl-baselines3-zoo score it is compared with (experiments/zoo.py's PUBLISHED)."""

import importlib.util
import json
import shutil
import tomllib
from pathlib import Path

import pytest

from jaxlander import cli
from jaxlander.config.files import zoo_envs, zoo_file

EXPERIMENTS = Path(__file__).parent.parent / "experiments"
spec = importlib.util.spec_from_file_location("zoo", EXPERIMENTS / "zoo.py")
zoo = importlib.util.module_from_spec(spec)
spec.loader.exec_module(zoo)


def test_there_is_a_config_for_each_env_of_the_table():
    assert zoo_envs() == sorted(zoo.PUBLISHED)


def test_an_unknown_zoo_env_is_one_line_naming_those_there_are(capsys):
    assert cli.main(["train", "--print-config", "--config", "zoo:Pong-v5"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "no file for 'Pong-v5'" in err and "zoo:CartPole-v1" in err


def test_the_zoo_files_are_package_data_an_install_ships():
    """The wheel's package-data names them, and they sit beside the package's modules, not in the
    repository's experiments/ (which an installed jaxlander does not have)."""
    pyproject = tomllib.loads((Path(__file__).parent.parent / "pyproject.toml").read_text())
    assert "config/zoo/*.toml" in pyproject["tool"]["setuptools"]["package-data"]["jaxlander"]
    import jaxlander.config

    assert zoo_file("CartPole-v1").parent == Path(jaxlander.config.__file__).parent / "zoo"


@pytest.mark.parametrize("env_id", sorted(zoo.PUBLISHED))
def test_zoo_config_resolves_to_its_budget(env_id, capsys):
    assert cli.main(["train", "--print-config", "--config", f"zoo:{env_id}", "--seeds", "0-9"]) == 0
    resolved = tomllib.loads(capsys.readouterr().out)
    assert resolved["env_id"] == env_id
    assert resolved["total_steps"] == zoo.PUBLISHED[env_id][2]
    assert resolved["seeds"] == list(range(10))
    assert resolved["eval_episodes"] == 100 and resolved["stop_when_solved"] is False


USED_FOR_TUNING = set(range(32)) | set(range(100, 110))  # the tunes' trials and their held-out check


@pytest.mark.parametrize("env_id", sorted(zoo.PUBLISHED))
def test_each_zoo_file_names_its_tuning_and_held_out_seeds_apart(env_id):
    about = zoo.provenance(env_id)
    assert about["tuning_seeds"] and len(about["heldout_seeds"]) >= 10
    assert not set(about["heldout_seeds"]) & set(about["tuning_seeds"])
    assert not set(about["heldout_seeds"]) & USED_FOR_TUNING  # held-out seeds are taken from 1000 on
    assert about["heldout_score"]


def test_seed_lists_parse_as_the_headers_write_them():
    assert zoo.parse_seeds("1000-1003") == [1000, 1001, 1002, 1003]
    assert zoo.parse_seeds("0-2, 7 9") == [0, 1, 2, 7, 9]
    assert zoo.span([1000, 1001, 1002]) == "1000-1002" and zoo.span([3, 5]) == "3 5"


def test_the_verdict_rule_judges_the_ci_against_the_published_mean():
    assert zoo.verdict(160.0, 230.0, 154.4) == "beats"  # the whole CI above it
    assert zoo.verdict(111.2, 192.7, 154.4) == "matches"  # the CI holds it
    assert zoo.verdict(154.4, 190.0, 154.4) == "matches"
    assert zoo.verdict(90.0, 150.0, 154.4) == "below"


def test_seeds_that_chose_the_settings_never_score_them(tmp_path):
    with pytest.raises(SystemExit, match="seeds 5-9 chose CartPole-v1's settings"):
        zoo.main(["--envs", "CartPole-v1", "--seeds", "5-14", "--out", str(tmp_path)])
    kept = EXPERIMENTS / "results" / "zoo" / "runs" / "CartPole-v1" / "seeds-0-9"  # trained on its tuning seeds
    out = tmp_path / "zoo"
    shutil.copytree(kept, out / "runs" / "CartPole-v1" / "seeds-0-9")
    rows, missing = zoo.scored(out)
    assert rows == [] and "CartPole-v1" in missing


def test_a_kept_run_of_other_settings_than_its_file_is_not_scored(tmp_path):
    kept = EXPERIMENTS / "results" / "zoo" / "runs" / "CartPole-v1" / "seeds-1000-1009"
    keep = tmp_path / "zoo" / "runs" / "CartPole-v1" / "seeds-1000-1009"
    shutil.copytree(kept, keep)
    assert zoo.differs("CartPole-v1", keep) == []
    rows, missing = zoo.scored(tmp_path / "zoo")
    assert [r["env"] for r in rows] == ["CartPole-v1"] and "CartPole-v1" not in missing
    config = json.loads((keep / "config.json").read_text())
    (keep / "config.json").write_text(json.dumps({**config, "lr": config["lr"] * 2}))  # the file has moved on
    assert zoo.differs("CartPole-v1", keep) == ["lr"]
    rows, missing = zoo.scored(tmp_path / "zoo")
    assert rows == [] and "CartPole-v1" in missing

"""Each zoo config (experiments/configs/) loads and resolves, and trains its env to the budget of the
rl-baselines3-zoo score it is compared with (experiments/zoo.py's PUBLISHED)."""

import importlib.util
import tomllib
from pathlib import Path

import pytest

from jaxlander import cli

EXPERIMENTS = Path(__file__).parent.parent / "experiments"
spec = importlib.util.spec_from_file_location("zoo", EXPERIMENTS / "zoo.py")
zoo = importlib.util.module_from_spec(spec)
spec.loader.exec_module(zoo)


def test_there_is_a_config_for_each_env_of_the_table():
    assert sorted(p.stem for p in (EXPERIMENTS / "configs").glob("*.toml")) == sorted(zoo.PUBLISHED)


@pytest.mark.parametrize("env_id", sorted(zoo.PUBLISHED))
def test_zoo_config_resolves_to_its_budget(env_id, capsys):
    assert cli.main(["train", "--print-config", "--config", str(EXPERIMENTS / "configs" / f"{env_id}.toml"),
                     "--seeds", "0-9"]) == 0
    resolved = tomllib.loads(capsys.readouterr().out)
    assert resolved["env_id"] == env_id
    assert resolved["total_steps"] == zoo.PUBLISHED[env_id][2]
    assert resolved["seeds"] == list(range(10))
    assert resolved["eval_episodes"] == 100 and resolved["stop_when_solved"] is False

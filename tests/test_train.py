"""The host loop's stopping rules and logs, on the scripted Counter env (returns 5, 7, 5, 7, ...)."""

import csv
import json

import pytest
from test_envs import small_config

from jaxlander.api.training import train
from jaxlander.config import ConfigError
from jaxlander.runtime.rundir import prepare_run_dir
from jaxlander.runtime.runlog import EPISODE_COLUMNS, METRIC_COLUMNS

pytestmark = pytest.mark.slow  # each test trains a run


def read_csv(path):
    with open(path, newline="") as f:
        return list(csv.reader(f))


def test_stop_when_solved_at_hand_computed_episode(tmp_path):
    # Returns alternate 5, 7: the first 100 episodes (600 env steps) have mean exactly 6.
    cfg = small_config(total_steps=100_000, stop_when_solved=True, solved_threshold=6.0, log_every=250)
    result = train(cfg, out=tmp_path / "run")
    (summary,) = result.summary["agents"]
    assert summary["solved_episode"] == 100
    assert summary["solved_env_steps"] == 600
    assert summary["episodes"] == 100 and summary["env_steps"] == 600
    assert summary["final_mean100"] == 6.0
    assert summary["solved_wall_s"] is not None and summary["eval_mean"] is None
    assert json.loads((tmp_path / "run" / "summary.json").read_text())["agents"][0] == summary

    episodes = read_csv(tmp_path / "run" / "episodes.csv")
    assert episodes[0] == EPISODE_COLUMNS
    assert [int(r[2]) for r in episodes[1:]] == list(range(1, 101))
    assert [float(r[4]) for r in episodes[1:4]] == [5.0, 7.0, 5.0]
    assert [int(r[3]) for r in episodes[1:5]] == [5, 12, 17, 24]  # env steps when each episode ended
    assert [int(r[5]) for r in episodes[1:4]] == [5, 7, 5]

    metrics = read_csv(tmp_path / "run" / "metrics.csv")
    assert metrics[0] == METRIC_COLUMNS
    assert [int(r[2]) for r in metrics[1:]] == [250, 500, 600]  # every log_every steps, and at the end
    assert int(metrics[-1][3]) == 600 - 10 + 1  # gradient steps from the 10th transition on


def test_max_episodes_and_total_steps(tmp_path):
    result = train(small_config(total_steps=100_000, max_episodes=3))
    assert result.agents[0].returns == [5.0, 7.0, 5.0]
    assert result.agents[0].env_steps == 17
    assert result.run_dir is None
    result = train(small_config(total_steps=30, seeds=(0, 4)))
    assert [r.env_steps for r in result.agents] == [30, 30]
    assert [r.returns for r in result.agents] == [[5.0, 7.0, 5.0, 7.0, 5.0]] * 2  # 29 steps, then 1 more
    assert result.summary["env_steps"] == 60


def test_prepare_run_dir(tmp_path):
    assert prepare_run_dir(tmp_path / "a" / "b").is_dir()  # parents are created
    empty = tmp_path / "empty"
    empty.mkdir()
    assert prepare_run_dir(empty) == empty  # an existing empty directory is fine
    (empty / "x").write_text("1")
    with pytest.raises(ConfigError, match="already holds files"):
        prepare_run_dir(empty)
    with pytest.raises(ConfigError):
        prepare_run_dir(empty / "x")  # a file
    assert (empty / "x").read_text() == "1"

"""Env-aware defaults (api/training.env_defaults): an unset solved threshold is the env's own
reward_threshold, a LunarLander preset on another env says so in one line, and plots draw the run's
own threshold (api/plot.run_curves)."""

import json

import numpy as np
import pytest
from support import pinned_config

import jaxlander
from jaxlander.api.plot import run_curves
from jaxlander.api.training import env_defaults
from jaxlander.config import preset
from jaxlander.envs.vector import EnvSpec, check_env


def test_the_presets_leave_the_threshold_to_the_env():
    assert preset("fast").solved_threshold is None and preset("report").solved_threshold is None


def test_lunarlander_keeps_200_and_says_nothing():
    config, note = env_defaults(preset("fast"), check_env("LunarLander-v3"))
    assert config.solved_threshold == 200.0 and note is None
    assert config == preset("fast").replace(solved_threshold=200.0)  # the run it always was


def test_cartpole_solves_at_its_reward_threshold_and_the_preset_says_so():
    config, note = env_defaults(
        preset("fast").replace(env_id="CartPole-v1", total_steps=10_000), check_env("CartPole-v1")
    )
    assert config.solved_threshold == 475.0
    assert note == (
        "the fast preset is tuned for LunarLander-v3; on CartPole-v1 an agent is solved at the env's "
        "reward_threshold 475 (--solved-threshold); it evaluates every 10,000 env steps from 50,000 on "
        "(--eval-every, --eval-starts), which --total-steps 10,000 never reaches, so no agent can solve"
    )


def test_a_threshold_given_is_kept_and_an_env_without_one_never_solves():
    given = preset("fast").replace(env_id="CartPole-v1", solved_threshold=100.0)
    assert env_defaults(given, check_env("CartPole-v1")) == (given, None)
    config, note = env_defaults(preset("report").replace(env_id="X-v0"), EnvSpec("X-v0", 2, 2, 0))
    assert config.solved_threshold is None and "no reward_threshold" in note


@pytest.mark.slow  # trains a run: the full tier
def test_a_cartpole_run_records_475_and_its_plot_draws_it(tmp_path, capsys):
    run = tmp_path / "run"
    jaxlander.train(
        pinned_config(
            solved_threshold=None,
            stop_when_solved=True,
            total_steps=300,
            hidden=(8,),
            learning_starts=64,
            buffer_size=1_000,
        ),
        out=run,
    )
    assert json.loads((run / "config.json").read_text())["solved_threshold"] == 475.0
    err = capsys.readouterr().err
    assert err.count("jaxlander: warning: the fast preset is tuned for LunarLander-v3; on CartPole-v1") == 1
    (curve,) = run_curves([run])
    assert curve.threshold == 475.0 and curve.label == "run seed 0"


def test_plot_titles_name_the_variant_and_each_run_its_own_threshold(tmp_path):
    run = tmp_path / "grid"
    run.mkdir()
    (run / "episodes.csv").write_text(
        "agent,seed,lr,episode,env_steps,return,length,epsilon,wall_s\n"
        "0,0,0.001,1,10,1.0,10,0.5,0.1\n1,0,0.0005,1,10,2.0,10,0.5,0.1\n"
    )
    (run / "config.json").write_text(json.dumps({"solved_threshold": -100.0}))
    old = tmp_path / "old"  # a run directory without config.json: no line
    old.mkdir()
    (old / "episodes.csv").write_text(
        "agent,seed,episode,env_steps,return,length,epsilon,wall_s\n0,3,1,10,4.0,10,0.5,0.1\n"
    )
    curves = run_curves([run, old])
    assert [c.label for c in curves] == ["grid seed 0 lr=0.001", "grid seed 0 lr=0.0005", "old seed 3"]
    assert [c.threshold for c in curves] == [-100.0, -100.0, None]
    np.testing.assert_array_equal(curves[1].returns, [2.0])

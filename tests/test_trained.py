"""load_policy: one trained agent maps one observation or a batch to greedy env actions, as its
Q-values say; "best" params of a run without evaluations during training are a one-line error
(tests/test_eval_during_training.py covers runs with them); evaluate uses the policies."""

import gymnasium as gym
import numpy as np
import pytest
from support import pinned_config

import jaxlander
from jaxlander import cli
from jaxlander.api.trained import PolicyError, load_policies

pytestmark = pytest.mark.slow  # a trained run shared by the tests


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("policy") / "run"
    jaxlander.train(pinned_config(seeds=(0, 1), total_steps=400, learning_starts=100), out=out)
    return out


def test_policy_maps_observations_to_greedy_actions(run):
    policy = jaxlander.load_policy(run, agent=1)
    assert policy.config.seeds == (1,) and policy.params_source == "final"
    env = gym.make("CartPole-v1")
    obs, _ = env.reset(seed=0)
    action = policy(obs)
    assert isinstance(action, int) and action == int(np.argmax(policy.q_values(obs)))
    env.step(action)
    batch = np.stack([obs, obs * 0.5, -obs])
    np.testing.assert_array_equal(policy(batch), np.argmax(policy.q_values(batch), axis=1))
    assert policy.q_values(batch).shape == (3, 2)
    other = jaxlander.load_policy(run, agent=0)
    assert not np.allclose(other.q_values(batch), policy.q_values(batch))  # each agent its own params


def test_bad_requests_are_one_line(run):
    with pytest.raises(PolicyError, match="no best params"):
        jaxlander.load_policy(run, params="best")
    with pytest.raises(PolicyError, match="agents 0 to 1, not 2"):
        jaxlander.load_policy(run, agent=2)
    with pytest.raises(PolicyError, match=r"shape \(4,\)"):
        jaxlander.load_policy(run)(np.zeros(3))


def test_evaluate_cli_uses_the_policies(run, capsys):
    assert cli.main(["evaluate", str(run), "--episodes", "2"]) == 0
    out = capsys.readouterr().out
    assert [a["seed"] for a in __import__("json").loads(out)["agents"]] == [
        p.config.seeds[0] for p in load_policies(run)
    ]

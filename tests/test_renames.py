"""The renamed names: each old one still resolves to the new one, with a DeprecationWarning."""

import importlib
import sys

import pytest

from jaxlander import replay
from jaxlander.learn import agent
from jaxlander.replay import buffer


@pytest.mark.parametrize(
    "module, old, new",
    [
        (agent, "Learner", "LearnedState"),
        (replay, "ReplayBuffer", "ReplayState"),
        (replay, "PrioritizedBuffer", "PrioritizedState"),
        (buffer, "ReplayBuffer", "ReplayState"),
        (buffer, "PrioritizedBuffer", "PrioritizedState"),
    ],
)
def test_an_old_name_warns_and_is_the_new_one(module, old, new):
    with pytest.warns(DeprecationWarning, match=f"{old} is deprecated; use {new}"):
        value = getattr(module, old)
    assert value is getattr(module, new)


def test_an_unknown_name_is_still_an_attribute_error():
    with pytest.raises(AttributeError, match="no attribute 'ReplayBufer'"):
        replay.ReplayBufer  # noqa: B018


def test_the_old_rollout_module_warns_and_re_exports_the_episodes_functions():
    sys.modules.pop("jaxlander.runtime.rollout", None)
    with pytest.warns(DeprecationWarning, match="runtime.rollout is deprecated; use jaxlander.runtime.episodes"):
        rollout = importlib.import_module("jaxlander.runtime.rollout")
    episodes = importlib.import_module("jaxlander.runtime.episodes")
    for name in ("evaluate", "evaluate_policies", "make_eval_act", "record_video", "summarize"):
        assert getattr(rollout, name) is getattr(episodes, name)


def test_agent_train_step_warns_and_takes_the_same_gradient_steps():
    import jax
    import numpy as np

    import jaxlander

    config = jaxlander.preset("fast").replace(env_id="CartPole-v1", learning_starts=1, batch_size=2, buffer_size=8)
    a = jaxlander.make_agent(config, obs_dim=4, num_actions=2)
    state = a.init(jax.random.PRNGKey(0))
    rows = np.arange(2 * replay.row_width(4), dtype=np.float32).reshape(2, -1) % 2
    state = a.observe(state, replay.from_rows(rows, 4), np.zeros(2, bool))
    with pytest.warns(DeprecationWarning, match="Agent.train_step is deprecated; use Agent.gradient_steps"):
        old, old_metrics = a.train_step(state)
    new, new_metrics = a.gradient_steps(state)
    assert int(new.grad_steps) > 0
    for x, y in zip(jax.tree.leaves((old, old_metrics)), jax.tree.leaves((new, new_metrics))):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))

"""The renamed names: each old one still resolves to the new one, with a DeprecationWarning."""

import importlib
import sys

import pytest

import jaxlander
from jaxlander import replay
from jaxlander.algorithms import dqn
from jaxlander.learn import agent, losses
from jaxlander.replay import buffer


@pytest.mark.parametrize(
    "module, old, new",
    [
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


AGENT_MOVED = ("HParams", "hparams", "AgentState", "StepMetrics", "LearnedState", "LearnOut", "Choices", "Agent")
LOSSES_MOVED = ("TD_TARGETS", "register_td_target", "td_target_id", "td_loss", "q_learning_target", "double_q_target")


@pytest.mark.parametrize(
    "module, old, new",
    [(agent, n, n) for n in AGENT_MOVED + ("make_agent",)]
    + [(agent, "Learner", "LearnedState")]
    + [(losses, n, n) for n in LOSSES_MOVED],
)
def test_a_moved_name_warns_naming_the_dqn_module_and_is_its_object(module, old, new):
    """learn/agent.py and learn/losses.py moved into the DQN family's module: their names forward there."""
    with pytest.warns(
        DeprecationWarning, match=rf"{module.__name__}\.{old} is deprecated; use jaxlander\.algorithms\.dqn\.{new}$"
    ):
        value = getattr(module, old)
    assert value is getattr(dqn, new)


@pytest.mark.parametrize(
    "name", ["make_agent", "HParams", "AgentState", "StepMetrics", "hparams", "TD_TARGETS", "td_loss"]
)
def test_a_top_level_name_of_the_dqn_agent_warns_at_each_read_and_is_the_dqn_modules(name):
    for _ in range(2):  # not cached: a later `from jaxlander import make_agent` warns as well
        with pytest.warns(
            DeprecationWarning, match=rf"jaxlander\.{name} is deprecated; use jaxlander\.algorithms\.dqn\.{name}"
        ):
            value = getattr(jaxlander, name)
        assert value is getattr(dqn, name)


@pytest.mark.parametrize("name", ["register_td_target", "q_learning_target", "double_q_target"])
def test_the_td_target_seam_stays_top_level_without_a_warning(name, recwarn):
    assert getattr(jaxlander, name) is getattr(dqn, name)
    assert not [w for w in recwarn if issubclass(w.category, DeprecationWarning)]


def test_a_name_the_old_modules_never_had_is_an_attribute_error():
    for module in (agent, losses):
        with pytest.raises(AttributeError, match="has no attribute 'make_agnet'"):
            module.make_agnet  # noqa: B018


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

    config = jaxlander.preset("fast").replace(env_id="CartPole-v1", learning_starts=1, batch_size=2, buffer_size=8)
    a = dqn.make_agent(config, obs_dim=4, num_actions=2)
    state = a.init(jax.random.PRNGKey(0))
    rows = np.arange(2 * replay.row_width(4), dtype=np.float32).reshape(2, -1) % 2
    state = a.observe(state, replay.from_rows(rows, 4), np.zeros(2, bool))
    with pytest.warns(DeprecationWarning, match="Agent.train_step is deprecated; use Agent.gradient_steps"):
        old, old_metrics = a.train_step(state)
    new, new_metrics = a.gradient_steps(state)
    assert int(new.grad_steps) > 0
    for x, y in zip(jax.tree.leaves((old, old_metrics)), jax.tree.leaves((new, new_metrics))):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))

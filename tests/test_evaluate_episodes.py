"""Greedy evaluation episodes (runtime/episodes.py's evaluate and summarize): quotas and summaries
on the scripted Counter env (returns 5, 7, 5, ... whatever the actions), and the policy itself on
RewardedActionEnv (the return counts one action), with params built so that each agent's greedy
action is known."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scripted_envs
from scripted_envs import EPISODE_LENGTH, NUM_ACTIONS, REWARDED_ACTION, REWARDED_ID
from support import pinned_config
from test_envs import COUNTER_ID, small_config

from jaxlander import Population
from jaxlander.algorithms.dqn import make_agent
from jaxlander.envs.vector import check_env
from jaxlander.runtime.episodes import evaluate, summarize


def test_evaluate_quota_per_sub_env():
    spec = check_env(COUNTER_ID)
    cfg = small_config(seeds=(0, 1))
    pop = Population(make_agent(cfg, spec.obs_dim, spec.num_actions), 2)
    params = pop.init_from_seeds(cfg.seeds).params
    # 5 episodes over 2 sub-envs: quotas 3 and 2; each sub-env plays episodes 0, 1, 2, ... (5, 7, 5, ...).
    returns = evaluate(pop, params, spec, episodes=5, envs_per_agent=2, seed=3)
    np.testing.assert_array_equal(returns, [[5, 7, 5, 5, 7]] * 2)
    # Fewer episodes than sub-envs: one sub-env per episode.
    np.testing.assert_array_equal(evaluate(pop, params, spec, episodes=2), [[5, 5]] * 2)
    np.testing.assert_array_equal(evaluate(pop, params, spec, episodes=3, epsilon=1.0), [[5, 5, 5]] * 2)


def test_summarize():
    s = summarize(np.array([1.0, 2.0, 6.0]))
    assert s == {"mean": 3.0, "std": pytest.approx(np.sqrt(14 / 3)), "min": 1.0, "max": 6.0, "episodes": 3}


# ---- the policy, on an env that rewards one action ------------------------------------------------

OTHER_ACTION = 3  # agent 1's greedy action: never rewarded, and not the 0 of an all-equal argmax
EPISODES = 50  # per agent: 500 decisions each, so the ε bounds below are tight enough to catch ε ignored


def params_preferring(agent, template, action):
    """Flat params whose Q-values are 1 for `action` and 0 for the others, for every observation:
    every kernel zero, the last layer's bias one-hot."""
    tree = jax.tree.map(jnp.zeros_like, agent.param_tree(template))
    layers = tree["params"]
    last = max(layers, key=lambda name: int(name.split("_")[-1]))
    layers[last]["bias"] = layers[last]["bias"].at[action].set(1.0)
    return agent.flatten(tree)


@pytest.fixture(scope="module")
def rewarded():
    """(population, stacked params, spec): agent 0 greedily takes the rewarded action, agent 1 another."""
    spec = check_env(REWARDED_ID)
    cfg = pinned_config(env_id=REWARDED_ID, hidden=(8,), buffer_size=100, seeds=(0, 1))
    agent = make_agent(cfg, spec.obs_dim, spec.num_actions)
    pop = Population(agent, 2)
    template = pop.init_from_seeds(cfg.seeds).params[0]
    params = jnp.stack([params_preferring(agent, template, a) for a in (REWARDED_ACTION, OTHER_ACTION)])
    for p, a in zip(params, (REWARDED_ACTION, OTHER_ACTION)):  # the construction did what it says
        assert int(agent.greedy_action(p, jnp.zeros((spec.obs_dim,)))) == a
    return pop, params, spec


def test_greedy_evaluation_follows_each_agents_params(rewarded):
    """ε = 0: agent 0 earns the maximum return every episode, agent 1 (same env seeds) nothing. Fails
    if evaluate ignores the params (all-equal Q-values pick action 0) or gives agent 0's to both."""
    pop, params, spec = rewarded
    returns = evaluate(pop, params, spec, episodes=EPISODES, seed=4, epsilon=0.0)
    assert returns.shape == (2, EPISODES)
    np.testing.assert_array_equal(returns[0], np.full(EPISODES, float(EPISODE_LENGTH)))
    np.testing.assert_array_equal(returns[1], np.zeros(EPISODES))


@pytest.mark.parametrize("epsilon", [0.5, 1.0])
def test_epsilon_evaluation_explores_uniformly(rewarded, epsilon):
    """With probability ε a uniform action, else the greedy one: the rewarded actions of each agent
    over n decisions are Binomial(n, p), p = (1 - ε) [greedy is rewarded] + ε / A. Each count must lie
    within 5 standard deviations of its mean (a chance failure has probability < 1e-6), which a
    greedy policy (ε ignored: n and 0) or ε treated as 1 (n / A for agent 0 at ε = 0.5) falls outside."""
    pop, params, spec = rewarded
    returns = evaluate(pop, params, spec, episodes=EPISODES, seed=5, epsilon=epsilon)
    assert returns.shape == (2, EPISODES)
    assert np.all((returns >= 0) & (returns <= EPISODE_LENGTH))
    n = EPISODES * EPISODE_LENGTH
    for agent, greedy_rewarded in ((0, 1.0), (1, 0.0)):
        p = (1 - epsilon) * greedy_rewarded + epsilon / NUM_ACTIONS
        mean, sd = n * p, np.sqrt(n * p * (1 - p))
        count = returns[agent].sum()
        assert mean - 5 * sd <= count <= mean + 5 * sd, (agent, count, mean, sd)


def test_scripted_env_counts_the_rewarded_action():
    """The env the two tests above rely on: a return counts the rewarded actions of the episode."""
    env = scripted_envs.RewardedActionEnv()
    env.reset(seed=0)
    rewards, done = [], False
    for t in range(EPISODE_LENGTH):
        assert not done
        _, r, done, trunc, _ = env.step(REWARDED_ACTION if t % 2 else OTHER_ACTION)
        rewards.append(r)
    assert done and not trunc and sum(rewards) == EPISODE_LENGTH // 2

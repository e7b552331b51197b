"""Evaluation quotas and summaries, on the scripted Counter env (returns 5, 7, 5, ...)."""

import numpy as np
import pytest

from jaxlander.agent import Population, make_agent
from jaxlander.envs import check_env
from jaxlander.evaluate import evaluate, summarize

from test_envs import COUNTER_ID, small_config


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

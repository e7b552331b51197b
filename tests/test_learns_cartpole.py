"""Double DQN learns CartPole-v1: mean return of 100 consecutive episodes reaches 195.

Settings: the report's Double DQN (hard target copy every 100 gradient steps, MSE loss, lr 1e-3,
ε decayed x0.996 per gradient step) with a 64x64 network and 1000 warm-up transitions. Checked
on the 2-core Xeon: seeds 0-11 (batched) and seeds 0-3 trained alone all solved within 21k-35k env
steps (about 15-20 s per agent); the budget below is 60k steps.
"""

import pytest
from support import pinned_config

from jaxlander.api.training import train

SOLVED = 195.0

# Everything else (Double DQN, hard copy every 100, lr 1e-3, ε x0.996 per update, 1000 warm-up,
# batch 64, 1 env, 1 update per step) is support.PINNED.
CONFIG = pinned_config(
    env_id="CartPole-v1",
    loss="mse",
    buffer_size=50_000,
    hidden=(64, 64),
    total_steps=60_000,
    stop_when_solved=True,
    solved_threshold=SOLVED,
    eval_episodes=10,
    log_every=10_000,
)


@pytest.mark.slow
def test_double_dqn_solves_cartpole():
    # Two seeds in one vmapped population; each stops on its own when solved (seed 0 first, at
    # ~21k steps; seed 2 keeps training to ~26k while seed 0 stays frozen).
    result = train(CONFIG.replace(seeds=(0, 2)))
    for rec, summary in zip(result.agents, result.summary["agents"]):
        assert summary["solved_episode"] is not None, summary
        assert summary["final_mean100"] >= SOLVED
        assert len(rec.last100) == 100
        assert rec.env_steps == summary["solved_env_steps"] < CONFIG.total_steps  # stopped when solved
        # Greedy evaluation is far above a random policy (~22); it varies from 150 to 500 by seed.
        assert summary["eval_mean"] >= 120.0, summary

"""Each distributional family, and Rainbow, learns CartPole-v1: the mean return of 100 consecutive
training episodes reaches 195 within the budget, as test_learns_cartpole.py asks of Double DQN.

Settings: test_learns_cartpole.py's (hard target copy every 100 gradient steps, lr 1e-3, 1000 warm-up
transitions, batch 64, one env and one update per step, 64x64), with each family's own head on a
support that covers CartPole's discounted returns (γ = 0.99, reward 1 a step: at most 100).
ε is decayed x0.996 per gradient step where the family explores by ε; Rainbow explores by its
noisy nets, and so does the noisy Double DQN (σ₀ 0.5). C51, QR-DQN, Rainbow and the noisy Double
DQN (seed 0) each passed once on the shared 2-core machine under heavy load (about 4, 5, 9 and
4.5 minutes); C51 with double selection was not run.
"""

import pytest
from support import pinned_config

from jaxlander.api.training import train

SOLVED = 195.0

BASE = pinned_config(
    buffer_size=50_000,
    hidden=(64, 64),
    total_steps=80_000,
    stop_when_solved=True,
    solved_threshold=SOLVED,
    eval_episodes=10,
    log_every=10_000,
    loss="mse",  # the pinned value the distributional families take as "not given"
)

FAMILIES = {
    "c51": dict(algo="c51", v_min=0.0, v_max=100.0),
    "c51-double": dict(algo="c51", v_min=0.0, v_max=100.0, double=True),
    "qrdqn": dict(algo="qrdqn", quantiles=21),
    # Rainbow's additions by hand (pinned_config starts from no preset): double, PER, dueling, 3-step, noisy
    "rainbow": dict(
        algo="rainbow", v_min=0.0, v_max=100.0, double=True, prioritized=True, dueling=True, n_step=3, noisy=True
    ),
    # the DQN family with noisy nets (σ₀ 0.5): Double DQN exploring by its noise alone, ε off
    "double_dqn-noisy": dict(algo="double_dqn", noisy=True),
}


@pytest.mark.slow
@pytest.mark.parametrize("name", FAMILIES)
def test_family_solves_cartpole(name):
    result = train(BASE.replace(**FAMILIES[name]))
    (rec,), (summary,) = result.agents, result.summary["agents"]
    assert summary["solved_episode"] is not None, summary
    assert summary["final_mean100"] >= SOLVED
    assert rec.env_steps == summary["solved_env_steps"] < BASE.total_steps  # stopped when solved
    assert summary["eval_mean"] >= 120.0, summary  # greedy, on the means: far above random (~22)

"""n-step returns: folded by hand on scripted episodes (termination, truncation, none), the
target's discount, and never across an episode boundary."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scripted_envs  # noqa: F401  (registers the envs)
from scripted_envs import COUNTING_ID, COUNTING_TRUNCATED_ID
from support import pinned_config

from jaxlander import replay
from jaxlander.api.training import train
from jaxlander.learn import nstep
from jaxlander.algorithms.dqn import make_agent

GAMMA = 0.5


def stored(env_id, n_step, total_steps, num_envs=1):
    """The replay contents (oldest first) after `total_steps` env steps on `env_id`, no learning."""
    cfg = pinned_config(
        env_id=env_id,
        n_step=n_step,
        gamma=GAMMA,
        total_steps=total_steps,
        num_envs=num_envs,
        buffer_size=64,
        batch_size=4,
        learning_starts=64,
        hidden=(4,),
        eval_episodes=0,
    )
    buffer = train(cfg).state.buffer
    return replay.contents(jax.tree.map(lambda x: x[0], buffer))


def columns(t):
    """(start step, reward, next step, terminated, discount) per stored transition."""
    return [
        (int(o[0]), float(r), int(n[0]), bool(d), float(g))
        for o, r, n, d, g in zip(
            np.asarray(t.obs),
            np.asarray(t.reward),
            np.asarray(t.next_obs),
            np.asarray(t.terminated),
            np.asarray(t.discount),
        )
    ]


def test_terminating_episode_by_hand():
    # Rewards 1..5 at steps 1..5, terminated at 5; gamma 0.5, 3 steps. The transition from step 2
    # reaches the terminal step (3 + 0.5*4 + 0.25*5); those from 3 and 4 stop there, shorter.
    # 12 env steps: the first 2 only fill the window, so 10 transitions: the first episode, then the
    # second's first five (from step 0 again), the last of which ends at the episode's end.
    got = columns(stored(COUNTING_ID, 3, 12))
    first = [
        (0, 1 + 0.5 * 2 + 0.25 * 3, 3, False, 0.125),
        (1, 2 + 0.5 * 3 + 0.25 * 4, 4, False, 0.125),
        (2, 3 + 0.5 * 4 + 0.25 * 5, 5, True, 0.125),
        (3, 4 + 0.5 * 5, 5, True, 0.25),
        (4, 5.0, 5, True, 0.5),
    ]
    assert got == first + first


def test_truncated_episode_bootstraps_from_its_last_observation():
    # Truncated after 3 steps (rewards 1, 2, 3): nothing terminates, so every transition bootstraps
    # from the observation at step 3 with gamma to the power of the steps it spans.
    got = columns(stored(COUNTING_TRUNCATED_ID, 3, 8))
    episode = [(0, 1 + 0.5 * 2 + 0.25 * 3, 3, False, 0.125), (1, 2 + 0.5 * 3, 3, False, 0.25), (2, 3.0, 3, False, 0.5)]
    assert got == episode + episode


def test_sub_envs_fold_apart():
    t = stored(COUNTING_TRUNCATED_ID, 2, 8, num_envs=2)  # 4 vector steps; rows interleave the sub-envs
    got = columns(t)
    assert got[0::2] == got[1::2]
    assert got[0::2] == [(0, 1 + 0.5 * 2, 2, False, 0.25), (1, 2 + 0.5 * 3, 3, False, 0.25), (2, 3.0, 3, False, 0.5)]


def test_fold_by_hand_without_an_episode_end():
    rows = replay.to_rows(
        replay.Transition(
            obs=jnp.array([[[0.0]], [[1.0]], [[2.0]]]),
            action=jnp.zeros((3, 1), jnp.int32),
            reward=jnp.array([[1.0], [10.0], [100.0]]),
            next_obs=jnp.array([[[1.0]], [[2.0]], [[3.0]]]),
            terminated=jnp.zeros((3, 1), bool),
        )
    )
    t = nstep.fold(rows, jnp.zeros((3, 1), bool), jnp.float32(0.9), 1)
    np.testing.assert_allclose(np.asarray(t.reward), [1 + 0.9 * 10 + 0.81 * 100], rtol=1e-6)
    np.testing.assert_allclose(np.asarray(t.discount), [0.729], rtol=1e-6)
    assert float(t.next_obs[0, 0]) == 3.0 and not bool(t.terminated[0])
    # A done at the first step cuts everything after it: the one-step transition.
    t = nstep.fold(rows, jnp.array([[True], [False], [False]]), jnp.float32(0.9), 1)
    assert (float(t.reward[0]), float(t.next_obs[0, 0]), float(t.discount[0])) == (1.0, 1.0, pytest.approx(0.9))


def test_the_target_uses_the_stored_discount():
    cfg = pinned_config(n_step=3, gamma=0.5, hidden=(4,), algo="dqn", target_update="none")
    agent = make_agent(cfg, 1, 2)
    state = agent.init(jax.random.PRNGKey(0))
    batch = replay.Transition(
        obs=jnp.zeros((2, 1)),
        action=jnp.zeros(2, jnp.int32),
        reward=jnp.array([1.0, 2.0]),
        next_obs=jnp.ones((2, 1)),
        terminated=jnp.array([False, True]),
        discount=jnp.array([0.125, 0.25]),
    )
    _, (q_taken, td) = agent.loss(state.params, state.target_params, batch, state.hp)
    q_next = np.max(np.asarray(agent.q_values(state.params, batch.next_obs)), axis=-1)
    want = np.array([1.0 + 0.125 * q_next[0], 2.0])  # the terminated one does not bootstrap
    np.testing.assert_allclose(np.asarray(q_taken) - np.asarray(td), want, rtol=1e-6)

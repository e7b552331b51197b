"""learn/exploration.py: ε schedules and ε-greedy action selection."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxlander.learn import exploration

f32 = lambda x: jnp.asarray(x, jnp.float32)


@pytest.mark.parametrize("jit", [False, True], ids=["eager", "jit"])
def test_exponential_epsilon(jit):
    fn = jax.jit(exploration.exponential_epsilon) if jit else exploration.exponential_epsilon
    eps = lambda n: float(fn(jnp.asarray(n, jnp.int32), f32(1.0), f32(0.01), f32(0.996)))
    assert eps(0) == pytest.approx(1.0)
    assert eps(10) == pytest.approx(1.0 * 0.996**10, rel=1e-6)
    assert eps(500) == pytest.approx(0.996**500, rel=1e-5)  # 0.1347, still above the floor
    assert eps(2000) == pytest.approx(0.01)  # 0.996**2000 = 3.3e-4 < eps_min
    # eps_start scales the decay.
    assert float(fn(jnp.asarray(3), f32(0.5), f32(0.0), f32(0.5))) == pytest.approx(0.5 * 0.125)


@pytest.mark.parametrize("jit", [False, True], ids=["eager", "jit"])
def test_linear_epsilon(jit):
    fn = jax.jit(exploration.linear_epsilon) if jit else exploration.linear_epsilon
    eps = lambda n: float(fn(jnp.asarray(n, jnp.int32), f32(1.0), f32(0.1), f32(1000.0)))
    assert eps(0) == pytest.approx(1.0)
    assert eps(250) == pytest.approx(1.0 - 0.25 * 0.9)
    assert eps(500) == pytest.approx(0.55)
    assert eps(1000) == pytest.approx(0.1)
    assert eps(5000) == pytest.approx(0.1)  # constant after decay_steps


def test_epsilon_zero_is_argmax():
    q = jax.random.normal(jax.random.PRNGKey(1), (64, 5))
    for k in range(5):
        actions = jax.jit(exploration.epsilon_greedy)(jax.random.PRNGKey(k), q, 0.0)
        assert actions.dtype == jnp.int32 and actions.shape == (64,)
        np.testing.assert_array_equal(np.asarray(actions), np.argmax(np.asarray(q), axis=-1))


def test_epsilon_one_is_uniform():
    n_actions, draws = 4, 20_000
    q = jnp.tile(f32([0.0, 0.0, 9.0, 0.0]), (draws, 1))  # greedy would always pick 2
    actions = np.asarray(jax.jit(exploration.epsilon_greedy)(jax.random.PRNGKey(0), q, f32(1.0)))
    counts = np.bincount(actions, minlength=n_actions)
    assert counts.sum() == draws
    # Each action ~5000; 4 sigma of a binomial(20000, 1/4) is ~245.
    np.testing.assert_allclose(counts / draws, 0.25, atol=0.015)


def test_epsilon_half_mixes_greedy_and_random():
    draws = 20_000
    q = jnp.tile(f32([0.0, 1.0]), (draws, 1))
    actions = np.asarray(exploration.epsilon_greedy(jax.random.PRNGKey(3), q, 0.5))
    # Greedy (1) half the time, plus half of the random half: P(1) = 0.75.
    assert np.mean(actions == 1) == pytest.approx(0.75, abs=0.015)


def test_batch_shape_is_kept():
    q = jnp.zeros((3, 2, 6))
    actions = exploration.epsilon_greedy(jax.random.PRNGKey(0), q, 1.0)
    assert actions.shape == (3, 2)
    assert int(actions.min()) >= 0 and int(actions.max()) < 6

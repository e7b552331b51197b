"""The Q-network: the dueling head's algebra by hand, and that the plain network is unchanged."""

import jax
import jax.numpy as jnp
import numpy as np

from jaxlander.learn.networks import QNetwork, dueling_q


def test_dueling_q_by_hand():
    # V = 2, A = (1, 2, 6): mean 3, so Q = 2 + (1, 2, 6) - 3 = (0, 1, 5).
    np.testing.assert_array_equal(
        np.asarray(dueling_q(jnp.array([[2.0]]), jnp.array([[1.0, 2.0, 6.0]]))), [[0.0, 1.0, 5.0]]
    )
    # The head fixes what V and A mean: mean_a Q = V, and a constant added to A changes nothing.
    a = jnp.array([0.5, -1.0, 3.0])
    q = dueling_q(jnp.array([1.5]), a)
    np.testing.assert_allclose(float(jnp.mean(q)), 1.5, rtol=1e-6)
    np.testing.assert_allclose(np.asarray(dueling_q(jnp.array([1.5]), a + 7.0)), np.asarray(q), rtol=1e-6)


def test_dueling_network_joins_its_two_streams():
    net = QNetwork(num_actions=3, hidden=(4,), dueling=True)
    obs = jnp.array([[0.5, -1.0], [2.0, 0.25]])
    params = net.init(jax.random.PRNGKey(0), obs)["params"]
    assert set(params) == {"Dense_0", "value", "advantage"}
    assert params["value"]["kernel"].shape == (4, 1) and params["advantage"]["kernel"].shape == (4, 3)
    p = jax.tree.map(np.asarray, params)  # by hand, in numpy
    h = np.maximum(np.asarray(obs) @ p["Dense_0"]["kernel"] + p["Dense_0"]["bias"], 0.0)
    v = h @ p["value"]["kernel"] + p["value"]["bias"]
    a = h @ p["advantage"]["kernel"] + p["advantage"]["bias"]
    want = v + a - a.mean(axis=-1, keepdims=True)
    np.testing.assert_allclose(np.asarray(net.apply({"params": params}, obs)), want, rtol=1e-5, atol=1e-6)


def test_plain_network_has_no_dueling_streams():
    params = QNetwork(num_actions=3, hidden=(4,)).init(jax.random.PRNGKey(0), jnp.zeros((1, 2)))["params"]
    assert set(params) == {"Dense_0", "Dense_1"}

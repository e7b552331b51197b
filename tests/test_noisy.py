"""learn/noisy.py and learn/heads.py: factorised noise, fresh draws per key, the mean mode, and
the distributional heads (dueling over atoms) by hand."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxlander.learn import noisy
from jaxlander.learn.heads import DistributionalQNetwork, dueling_atoms

f32 = lambda x: jnp.asarray(x, jnp.float32)
P, Q = 3, 2


def layer_and_params(sigma0=0.5):
    layer = noisy.NoisyDense(Q, sigma0=sigma0)
    return layer, jax.jit(layer.init)(jax.random.PRNGKey(0), jnp.zeros((1, P)))


def test_scaled_noise():
    np.testing.assert_allclose(np.asarray(noisy.scaled_noise(f32([4.0, -9.0, 0.0, 0.25]))), [2.0, -3.0, 0.0, 0.5])


def test_init_ranges():
    layer, params = layer_and_params(sigma0=0.5)
    p = params["params"]
    assert {k: v.shape for k, v in p.items()} == {
        "mu_kernel": (P, Q),
        "mu_bias": (Q,),
        "sigma_kernel": (P, Q),
        "sigma_bias": (Q,),
    }
    bound = 1 / np.sqrt(P)
    assert float(jnp.max(jnp.abs(p["mu_kernel"]))) <= bound and float(jnp.max(jnp.abs(p["mu_bias"]))) <= bound
    np.testing.assert_allclose(np.asarray(p["sigma_kernel"]), np.full((P, Q), 0.5 / np.sqrt(P)), rtol=1e-6)
    np.testing.assert_allclose(np.asarray(p["sigma_bias"]), np.full(Q, 0.5 / np.sqrt(P)), rtol=1e-6)


@pytest.mark.parametrize("jit", [False, True], ids=["eager", "jit"])
def test_noise_is_factorised(jit):
    layer, params = layer_and_params()
    p = params["params"]
    key = jax.random.PRNGKey(7)
    apply = jax.jit(layer.apply) if jit else layer.apply
    # Rows of the identity read out the effective weights; the zero row the effective bias.
    x = jnp.concatenate([jnp.eye(P), jnp.zeros((1, P))])
    y = apply(params, x, key)
    eps_in, eps_out = noisy.factorised_noise(key, P, Q)  # p + q draws
    assert eps_in.shape == (P,) and eps_out.shape == (Q,)
    w = np.asarray(y[:P]) - np.asarray(p["mu_bias"] + p["sigma_bias"] * eps_out)
    b = np.asarray(y[P])
    want_w = np.asarray(p["mu_kernel"]) + np.asarray(p["sigma_kernel"]) * np.outer(eps_in, eps_out)
    np.testing.assert_allclose(w, want_w, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(b, np.asarray(p["mu_bias"] + p["sigma_bias"] * eps_out), rtol=1e-5, atol=1e-6)
    noise = (w - np.asarray(p["mu_kernel"])) / np.asarray(p["sigma_kernel"])
    assert np.linalg.matrix_rank(noise) == 1  # an outer product, not p·q independent draws


def test_mean_mode_has_no_noise():
    layer, params = layer_and_params()
    p = params["params"]
    x = f32([[1.0, -2.0, 0.5], [0.0, 3.0, -1.0]])
    want = np.asarray(x) @ np.asarray(p["mu_kernel"]) + np.asarray(p["mu_bias"])
    np.testing.assert_allclose(np.asarray(jax.jit(layer.apply)(params, x)), want, rtol=1e-5, atol=1e-6)
    assert not np.allclose(np.asarray(jax.jit(layer.apply)(params, x, jax.random.PRNGKey(1))), want)


def test_new_draw_per_key_and_per_agent_under_vmap():
    layer, params = layer_and_params()
    x = jnp.ones((4, P))
    apply = jax.jit(layer.apply)
    k1, k2 = jax.random.split(jax.random.PRNGKey(3))
    a, a_again, b = apply(params, x, k1), apply(params, x, k1), apply(params, x, k2)
    np.testing.assert_array_equal(np.asarray(a), np.asarray(a_again))  # the key decides the draw
    assert not np.allclose(np.asarray(a), np.asarray(b))  # a new key, a new draw
    # One draw per call: every row of a batch sees the same weights.
    np.testing.assert_allclose(np.asarray(a[0]), np.asarray(a[3]), rtol=1e-6)

    # Two agents under vmap, each with its own key and σ₀ (built inside the vmapped init).
    def init(key, sigma0):
        return noisy.NoisyDense(Q, sigma0=sigma0).init(key, jnp.zeros((1, P)))

    stacked = jax.vmap(init)(jax.random.split(jax.random.PRNGKey(0), 2), f32([0.5, 0.1]))
    sigma = np.asarray(stacked["params"]["sigma_bias"])
    np.testing.assert_allclose(sigma, [[0.5 / np.sqrt(P)] * Q, [0.1 / np.sqrt(P)] * Q], rtol=1e-6)
    same_params = jax.tree.map(lambda v: jnp.stack([v, v]), params)
    keys = jax.random.split(jax.random.PRNGKey(9), 2)
    out = jax.vmap(lambda prm, k: layer.apply(prm, x, k))(same_params, keys)
    assert not np.allclose(np.asarray(out[0]), np.asarray(out[1]))


def test_dueling_atoms_by_hand():
    # One atom axis of 2: V = (1, 2); A over 2 actions = ((0, 4), (2, 0)), mean (1, 2).
    q = dueling_atoms(f32([[1.0, 2.0]]), f32([[0.0, 4.0], [2.0, 0.0]]))
    np.testing.assert_allclose(np.asarray(q), [[0.0, 4.0], [2.0, 0.0]])


def test_distributional_network_dueling_by_hand():
    net = DistributionalQNetwork(num_actions=2, num_atoms=3, hidden=(4,), dueling=True)
    obs = f32([[0.5, -1.0], [2.0, 0.25]])
    params = jax.jit(net.init)(jax.random.PRNGKey(0), obs)
    p = jax.tree.map(np.asarray, params["params"])
    assert p["value"]["kernel"].shape == (4, 3) and p["advantage"]["kernel"].shape == (4, 6)
    h = np.maximum(np.asarray(obs) @ p["hidden_0"]["kernel"] + p["hidden_0"]["bias"], 0.0)
    v = (h @ p["value"]["kernel"] + p["value"]["bias"])[:, None, :]
    a = (h @ p["advantage"]["kernel"] + p["advantage"]["bias"]).reshape(2, 2, 3)
    out = jax.jit(net.apply)(params, obs)
    assert out.shape == (2, 2, 3)
    np.testing.assert_allclose(np.asarray(out), v + a - a.mean(axis=1, keepdims=True), rtol=1e-5, atol=1e-6)


def test_noisy_network_draws_per_key_and_means_without_one():
    net = DistributionalQNetwork(num_actions=2, num_atoms=3, hidden=(4,), dueling=True, noisy=True)
    obs = jnp.ones((1, 2))
    params = jax.jit(net.init)(jax.random.PRNGKey(0), obs)
    assert set(params["params"]["hidden_0"]) == {"mu_kernel", "mu_bias", "sigma_kernel", "sigma_bias"}
    apply = jax.jit(net.apply)
    mean = apply(params, obs)
    np.testing.assert_array_equal(np.asarray(mean), np.asarray(apply(params, obs, None)))
    k1, k2 = jax.random.split(jax.random.PRNGKey(1))
    assert not np.allclose(np.asarray(apply(params, obs, k1)), np.asarray(apply(params, obs, k2)))
    assert not np.allclose(np.asarray(apply(params, obs, k1)), np.asarray(mean))
    # Plain Q-values (num_atoms None) for a noisy DQN head.
    plain = DistributionalQNetwork(num_actions=2, hidden=(4,), noisy=True)
    assert jax.eval_shape(lambda k: plain.apply(plain.init(k, obs), obs, k), k1).shape == (1, 2)
    with pytest.raises(ValueError, match="float32"):
        jax.eval_shape(DistributionalQNetwork(num_actions=2, noisy=True, dtype=jnp.bfloat16).init, k1, obs)

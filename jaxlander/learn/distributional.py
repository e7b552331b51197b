"""Distributional pieces, each for ONE transition (callers vmap), rlax style: C51's support,
projection, cross-entropy and expected Q (Bellemare et al. 2017), and QR-DQN's quantile midpoints
and quantile Huber loss (Dabney et al. 2018).

The support is built in the graph from per-agent `v_min`/`v_max` arrays, so agents of one program
may differ there; only the number of atoms is static (it is a shape).

The projection spreads each shifted atom `b` (in atom units) over its neighbours with the triangle
kernel `max(0, 1 - |b - i|)`. It is the lower/upper split `(u - b, b - l)` of the paper, and it
also covers the case where `b` is an integer (l == u), whose mass the split `(u - b, b - l)` would
lose: there the kernel puts all of it on atom `b`. For b in [0, N-1] the weights sum to 1, so no
mass is lost; the target is clipped to [v_min, v_max] first.
"""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp
import numpy as np


def support(v_min, v_max, num_atoms: int) -> jnp.ndarray:
    """The `num_atoms` evenly spaced atoms from `v_min` to `v_max` (both () arrays or floats), (N,) float32."""
    if num_atoms < 2:
        raise ValueError(f"a support needs at least 2 atoms, got {num_atoms}")
    v_min, v_max = jnp.asarray(v_min, jnp.float32), jnp.asarray(v_max, jnp.float32)
    chex.assert_rank([v_min, v_max], 0)
    fraction = jnp.arange(num_atoms, dtype=jnp.float32) / (num_atoms - 1)
    return v_min + (v_max - v_min) * fraction


def categorical_projection(reward, discount, probs, atoms) -> jnp.ndarray:
    """The distribution of `reward + discount * Z` projected onto `atoms`, (N,).

    reward, discount: () (the discount is γ^n, and 0 at a terminal transition); probs (N,): the
    probabilities of Z on `atoms` (N,), evenly spaced from atoms[0] = v_min to atoms[-1] = v_max.
    Shifted atoms outside [v_min, v_max] are clipped onto its ends.
    """
    chex.assert_rank([reward, discount, probs, atoms], [0, 0, 1, 1])
    chex.assert_equal_shape([probs, atoms])
    n = atoms.shape[0]
    v_min, v_max = atoms[0], atoms[-1]
    shifted = jnp.clip(reward + discount * atoms, v_min, v_max)
    b = jnp.clip((shifted - v_min) / ((v_max - v_min) / (n - 1)), 0.0, n - 1.0)  # (N,) in atom units
    index = jnp.arange(n, dtype=jnp.float32)
    weight = jnp.maximum(0.0, 1.0 - jnp.abs(b[None, :] - index[:, None]))  # (target atom i, source atom j)
    return weight @ probs


def cross_entropy(target_probs, logits) -> jnp.ndarray:
    """-Σ_i target_i log softmax(logits)_i, (); the target's gradient is stopped. Both (N,)."""
    chex.assert_rank([target_probs, logits], 1)
    chex.assert_equal_shape([target_probs, logits])
    return -jnp.sum(jax.lax.stop_gradient(target_probs) * jax.nn.log_softmax(logits))


def expected_q(logits, atoms) -> jnp.ndarray:
    """Σ_i z_i softmax(logits)_i over the last axis: logits (..., A, N), atoms (N,) -> Q (..., A)."""
    chex.assert_rank(atoms, 1)
    probs = jax.nn.softmax(logits, axis=-1)
    return jnp.sum(probs * atoms.reshape((1,) * (logits.ndim - 1) + atoms.shape), axis=-1)


def quantile_midpoints(num_quantiles: int) -> np.ndarray:
    """τ̂_i = (2i - 1) / 2N for i = 1..N, (N,) float32: the quantile levels QR-DQN's outputs estimate."""
    return ((2.0 * np.arange(1, num_quantiles + 1) - 1.0) / (2.0 * num_quantiles)).astype(np.float32)


def huber(u, kappa) -> jnp.ndarray:
    """L_κ(u): u²/2 where |u| ≤ κ, else κ(|u| - κ/2); elementwise, κ a () array or float."""
    a = jnp.abs(u)
    return jnp.where(a <= kappa, 0.5 * jnp.square(u), kappa * (a - 0.5 * kappa))


def quantile_huber_loss(quantiles, target, tau, kappa=1.0) -> jnp.ndarray:
    """Σ_i mean_j |τ̂_i - 1{u_ij < 0}| L_κ(u_ij) / κ with u_ij = target_j - quantiles_i, ().

    quantiles (N,): the predicted quantiles at levels `tau` (N,); target (M,): samples of the target
    distribution (gradient stopped); kappa () > 0 (Dabney et al. 2018, eq. 10).
    """
    chex.assert_rank([quantiles, target, tau], 1)
    chex.assert_equal_shape([quantiles, tau])
    u = jax.lax.stop_gradient(target)[None, :] - quantiles[:, None]  # (N, M)
    weight = jnp.abs(tau[:, None] - (u < 0.0).astype(jnp.float32))
    return jnp.sum(jnp.mean(weight * huber(u, kappa) / kappa, axis=1))

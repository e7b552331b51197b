"""Prioritized replay's learner side (Schaul et al. 2016, proportional): the per-agent exponents,
the annealed beta, the importance weights and the priorities of new TD errors.

The buffer side (the sum tree, sampling in proportion to it) is `replay.prioritized`. A row's
tree leaf is p^alpha with p = |TD error| + eps, so it is drawn with probability
P(i) = p_i^alpha / sum_k p_k^alpha; its importance weight (N P(i))^-beta, N the filled rows, is
divided by the minibatch's largest so that weights only ever scale the loss down.
"""

from __future__ import annotations

import jax.numpy as jnp
from flax import struct


class PERParams(struct.PyTreeNode):
    """Per-agent prioritized-replay hyperparameters, as () float32 arrays (a grid may vary them)."""

    alpha: jnp.ndarray  # priority exponent: 0 is uniform, 1 fully proportional
    beta: jnp.ndarray  # importance-weight exponent at the start, annealed linearly to 1
    beta_steps: jnp.ndarray  # env steps (per agent) over which beta reaches 1
    eps: jnp.ndarray  # added to |TD error| so that no row's priority is 0


def per_params(config) -> PERParams:
    """The PERParams of `config` (a single variant)."""
    f32 = lambda x: jnp.asarray(x, jnp.float32)
    return PERParams(
        alpha=f32(config.per_alpha),
        beta=f32(config.per_beta),
        beta_steps=f32(config.per_beta_steps),
        eps=f32(config.per_eps),
    )


def beta(hp: PERParams, env_steps) -> jnp.ndarray:
    """() beta after `env_steps`: hp.beta at 0, 1 from hp.beta_steps on."""
    frac = jnp.minimum(env_steps.astype(jnp.float32) / hp.beta_steps, 1.0)
    return hp.beta + frac * (1.0 - hp.beta)


def importance_weights(probs, size, beta_now) -> jnp.ndarray:
    """(N P(i))^-beta over the last axis' max, same shape as probs (..., B). size: () filled rows."""
    w = jnp.power(size.astype(jnp.float32) * probs, -beta_now)
    return w / jnp.max(w, axis=-1, keepdims=True)


def priorities(hp: PERParams, td_error) -> jnp.ndarray:
    """(|TD error| + eps)^alpha, the tree leaf of a row, same shape as td_error."""
    return jnp.power(jnp.abs(td_error) + hp.eps, hp.alpha)

"""Factorised Gaussian noisy layers (Fortunato et al. 2018, "Noisy Networks for Exploration").

A noisy Dense of p inputs and q outputs holds means μ (p, q), μ_b (q) and scales σ (p, q), σ_b (q):
    y = x (μ + σ ⊙ f(ε_in) f(ε_out)ᵀ) + μ_b + σ_b ⊙ f(ε_out),   f(x) = sgn(x) √|x|,
with ε_in (p) and ε_out (q) standard normal: p + q draws per layer, not p·q. μ starts U(±1/√p)
and σ at σ₀/√p (σ₀ = 0.5 in the paper). The noise term is computed as ((x ⊙ f(ε_in)) σ) ⊙ f(ε_out),
so the (p, q) noise matrix is never formed.

Noise comes from an explicit key passed to the call (one draw per call, shared by the rows of a
batch), so the caller decides when it is fresh: at each act call and each gradient step, per agent
under vmap. Calling with `key=None` uses the mean weights μ, μ_b: greedy evaluation and export.
`sigma0` is a Python float or, where the module is built inside a vmapped init, a per-agent ()
array: it only sets σ's initial value.
"""

from __future__ import annotations

from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp


def scaled_noise(x: jnp.ndarray) -> jnp.ndarray:
    """f(x) = sgn(x) √|x|, elementwise."""
    return jnp.sign(x) * jnp.sqrt(jnp.abs(x))


def factorised_noise(key: jax.Array, p: int, q: int) -> tuple[jnp.ndarray, jnp.ndarray]:
    """(f(ε_in) (p,), f(ε_out) (q,)) for a layer of p inputs and q outputs; the weight noise is their outer product."""
    k_in, k_out = jax.random.split(key)
    return scaled_noise(jax.random.normal(k_in, (p,))), scaled_noise(jax.random.normal(k_out, (q,)))


def _rows(v: jnp.ndarray, ndim: int) -> jnp.ndarray:
    """A (k,) vector shaped to broadcast over the leading axes of a rank-`ndim` array (no rank promotion)."""
    return v.reshape((1,) * (ndim - 1) + v.shape)


class NoisyDense(nn.Module):
    """A factorised Gaussian noisy Dense layer: `__call__(x (..., p), key)` -> (..., features) float32.

    `key=None` gives the mean layer x μ + μ_b (no noise)."""

    features: int
    sigma0: Any = 0.5  # σ starts at sigma0 / √p: a float, or a () array inside a vmapped init

    @nn.compact
    def __call__(self, x: jnp.ndarray, key: jax.Array | None = None) -> jnp.ndarray:
        x = x.astype(jnp.float32)
        p, q = x.shape[-1], self.features
        bound = 1.0 / jnp.sqrt(jnp.float32(p))
        mu = lambda k, shape: jax.random.uniform(k, shape, jnp.float32, -bound, bound)
        sigma = lambda k, shape: jnp.full(shape, self.sigma0 * bound, jnp.float32)
        mu_w, mu_b = self.param("mu_kernel", mu, (p, q)), self.param("mu_bias", mu, (q,))
        sigma_w, sigma_b = self.param("sigma_kernel", sigma, (p, q)), self.param("sigma_bias", sigma, (q,))
        y = x @ mu_w + _rows(mu_b, x.ndim)
        if key is None:
            return y
        eps_in, eps_out = factorised_noise(key, p, q)
        noise = ((x * _rows(eps_in, x.ndim)) @ sigma_w) * _rows(eps_out, x.ndim)
        return y + noise + _rows(sigma_b * eps_out, x.ndim)

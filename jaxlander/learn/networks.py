"""The Q-network: an MLP from a flat observation to one value per discrete action, with an
optional dueling head (Wang et al. 2016).

`dtype` is the matmuls' input type (the precision policy, precision.py). With bfloat16 the params
stay float32, each Dense's inputs are cast to bf16, every dot accumulates and returns float32
(`bf16_dot_general`), and so the loss, the gradients and Adam run in float32. `dtype=None` is the
plain float32 path (no casts in its HLO).

Why a dot of our own: on an AMX CPU a bf16 dot with a float32 result is fast only in the plain
(M,K)x(K,N) layout, and flax's bf16 result and the backward pass's transposed operands are slower
than float32 (BENCHMARKS.md, "Scaling"). `bf16_matmul`'s backward pass materializes the
transposes behind an optimization barrier, so every dot keeps the fast layout."""

from __future__ import annotations

from typing import Any, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp

_BF16, _F32 = jnp.bfloat16, jnp.float32


def _mm(a, b):
    return jnp.matmul(a, b, preferred_element_type=_F32)


@jax.custom_vjp
def bf16_matmul(x, w):
    """x (..., K) @ w (K, N), both bfloat16, accumulated and returned in float32."""
    return _mm(x, w)


def _bf16_matmul_fwd(x, w):
    return _mm(x, w), (x, w)


def _bf16_matmul_bwd(res, g):
    x, w = res
    g = g.astype(_BF16)
    dx = _mm(g, jax.lax.optimization_barrier(w.T))
    x2, g2 = x.reshape(-1, x.shape[-1]), g.reshape(-1, g.shape[-1])
    dw = _mm(jax.lax.optimization_barrier(x2.T), g2)
    return dx.astype(_BF16), dw.astype(_BF16)


bf16_matmul.defvjp(_bf16_matmul_fwd, _bf16_matmul_bwd)


def bf16_dot_general(lhs, rhs, dimension_numbers, precision=None, preferred_element_type=None):
    """flax Dense's `dot_general` for bf16: (..., K) x (K, N) only, through `bf16_matmul`."""
    if dimension_numbers != (((lhs.ndim - 1,), (0,)), ((), ())) or rhs.ndim != 2:
        raise ValueError(f"bf16_dot_general handles (..., K) x (K, N) only, got {dimension_numbers}")
    return bf16_matmul(lhs.astype(_BF16), rhs.astype(_BF16))


def dueling_q(value: jnp.ndarray, advantages: jnp.ndarray) -> jnp.ndarray:
    """Q = V + A - mean_a A. value (..., 1), advantages (..., A); returns (..., A).

    Subtracting the mean makes V and A identifiable (a constant moved from A to V changes nothing)."""
    return value + advantages - jnp.mean(advantages, axis=-1, keepdims=True)


class QNetwork(nn.Module):
    """MLP with ReLU hidden layers and a linear output; with `dueling`, a linear value stream and a
    linear advantage stream on the last hidden layer, joined by `dueling_q`.

    `__call__(obs)` maps obs `(..., obs_dim)` to float32 Q-values `(..., num_actions)`.
    """

    num_actions: int
    hidden: Sequence[int] = (128, 128)
    dtype: Any = None  # matmul input dtype; None: float32 throughout
    dueling: bool = False

    @nn.compact
    def __call__(self, obs: jnp.ndarray) -> jnp.ndarray:
        x = obs.astype(jnp.float32)
        if self.dtype is None:  # the plain float32 path: no casts in its HLO
            kw, out = {}, (lambda y: y)
        else:
            kw, out = dict(dtype=self.dtype, param_dtype=_F32, dot_general=bf16_dot_general), (lambda y: y.astype(_F32))
        for width in self.hidden:
            x = nn.relu(out(nn.Dense(width, **kw)(x)))
        if not self.dueling:
            return out(nn.Dense(self.num_actions, **kw)(x))
        return dueling_q(
            out(nn.Dense(1, name="value", **kw)(x)), out(nn.Dense(self.num_actions, name="advantage", **kw)(x))
        )

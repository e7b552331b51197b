"""The Q-network: an MLP from a flat observation to one value per discrete action.

`dtype` is the matmuls' input type (the precision policy, see precision.py). With bfloat16 the
params stay float32 (flax's `param_dtype`), the inputs of each Dense are cast to bf16 and the
Q-values come back as float32, so the loss, the gradients and Adam run in float32. On this CPU's
AMX units a 64x128x128 bf16 dot takes ~5 µs against ~17 µs in float32. `dtype=None` keeps the
float32 path exactly as it was (same HLO, bit-for-bit results).
"""

from __future__ import annotations

from typing import Any, Sequence

import flax.linen as nn
import jax.numpy as jnp


class QNetwork(nn.Module):
    """MLP with ReLU hidden layers and a linear output.

    `__call__(obs)` maps obs `(..., obs_dim)` to float32 Q-values `(..., num_actions)`.
    """

    num_actions: int
    hidden: Sequence[int] = (128, 128)
    dtype: Any = None  # matmul input dtype; None: float32 throughout

    @nn.compact
    def __call__(self, obs: jnp.ndarray) -> jnp.ndarray:
        x = obs.astype(jnp.float32)
        if self.dtype is None:
            for width in self.hidden:
                x = nn.relu(nn.Dense(width)(x))
            return nn.Dense(self.num_actions)(x)
        for width in self.hidden:
            x = nn.relu(nn.Dense(width, dtype=self.dtype, param_dtype=jnp.float32)(x))
        return nn.Dense(self.num_actions, dtype=self.dtype, param_dtype=jnp.float32)(x).astype(jnp.float32)

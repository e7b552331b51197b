"""The Q-network: an MLP from a flat observation to one value per discrete action."""

from __future__ import annotations

from typing import Sequence

import flax.linen as nn
import jax.numpy as jnp


class QNetwork(nn.Module):
    """MLP with ReLU hidden layers and a linear output.

    `__call__(obs)` maps obs `(..., obs_dim)` to Q-values `(..., num_actions)`.
    """

    num_actions: int
    hidden: Sequence[int] = (128, 128)

    @nn.compact
    def __call__(self, obs: jnp.ndarray) -> jnp.ndarray:
        x = obs.astype(jnp.float32)
        for width in self.hidden:
            x = nn.relu(nn.Dense(width)(x))
        return nn.Dense(self.num_actions)(x)

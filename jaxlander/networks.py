"""The Q-network: an MLP from a flat observation to one value per discrete action, with an
optional dueling head (Wang et al. 2016)."""

from __future__ import annotations

from typing import Sequence

import flax.linen as nn
import jax.numpy as jnp


def dueling_q(value: jnp.ndarray, advantages: jnp.ndarray) -> jnp.ndarray:
    """Q = V + A - mean_a A. value (..., 1), advantages (..., A); returns (..., A).

    Subtracting the mean makes V and A identifiable (a constant moved from A to V changes nothing)."""
    return value + advantages - jnp.mean(advantages, axis=-1, keepdims=True)


class QNetwork(nn.Module):
    """MLP with ReLU hidden layers and a linear output; with `dueling`, a linear value stream and a
    linear advantage stream on the last hidden layer, joined by `dueling_q`.

    `__call__(obs)` maps obs `(..., obs_dim)` to Q-values `(..., num_actions)`.
    """

    num_actions: int
    hidden: Sequence[int] = (128, 128)
    dueling: bool = False

    @nn.compact
    def __call__(self, obs: jnp.ndarray) -> jnp.ndarray:
        x = obs.astype(jnp.float32)
        for width in self.hidden:
            x = nn.relu(nn.Dense(width)(x))
        if not self.dueling:
            return nn.Dense(self.num_actions)(x)
        return dueling_q(nn.Dense(1, name="value")(x), nn.Dense(self.num_actions, name="advantage")(x))

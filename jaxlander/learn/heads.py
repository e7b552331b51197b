"""Distributional Q-networks: the MLP torso of `networks.QNetwork` with a head of `num_atoms`
outputs per action, optionally dueling over atoms and optionally noisy.

One module serves C51 and QR-DQN: C51 reads the (..., A, N) output as logits over its support
(softmax over atoms), QR-DQN as N quantiles. With `dueling`, the value stream gives N outputs and
the advantage stream A × N, joined per atom as in Rainbow (Hessel et al. 2018): out[a, i] =
V[i] + A[a, i] - mean_a A[a, i], before C51's softmax. `num_atoms=None` gives plain Q-values
(..., A), for a noisy DQN.

With `noisy`, every Dense layer (torso and head) is a `noisy.NoisyDense`, as in Rainbow; the call's
key is split into one key per layer, and `key=None` runs the mean weights. Noisy layers compute in
float32, so `noisy` takes no bfloat16 `dtype`. With `noisy` off the key is unused.
"""

from __future__ import annotations

from typing import Any, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp

from jaxlander.learn.networks import bf16_dot_general
from jaxlander.learn.noisy import NoisyDense


def dueling_atoms(value: jnp.ndarray, advantages: jnp.ndarray) -> jnp.ndarray:
    """value (..., 1, N) + advantages (..., A, N) - their mean over actions, (..., A, N): the dueling join per atom."""
    return value + advantages - jnp.mean(advantages, axis=-2, keepdims=True)


class DistributionalQNetwork(nn.Module):
    """MLP with ReLU hidden layers and a linear head of `num_actions × num_atoms` outputs.

    `__call__(obs (..., obs_dim), key=None)` -> float32 (..., num_actions, num_atoms), or
    (..., num_actions) with `num_atoms=None`.
    """

    num_actions: int
    num_atoms: int | None = None
    hidden: Sequence[int] = (128, 128)
    dtype: Any = None  # matmul input dtype (precision.py); None: float32 throughout
    dueling: bool = False
    noisy: bool = False
    sigma0: Any = 0.5  # noisy layers' σ₀: a float, or a () array inside a vmapped init

    def _dense(self, features: int, name: str, x: jnp.ndarray, key) -> jnp.ndarray:
        """One layer of the network, float32 out: noisy (with `key`), plain, or bfloat16 as in QNetwork."""
        if self.noisy:
            if self.dtype is not None:
                raise ValueError("noisy layers compute in float32; they take no bfloat16 dtype")
            return NoisyDense(features, sigma0=self.sigma0, name=name)(x, key)
        if self.dtype is None:
            return nn.Dense(features, name=name)(x)
        kw = dict(dtype=self.dtype, param_dtype=jnp.float32, dot_general=bf16_dot_general)
        return nn.Dense(features, name=name, **kw)(x).astype(jnp.float32)

    @nn.compact
    def __call__(self, obs: jnp.ndarray, key: jax.Array | None = None) -> jnp.ndarray:
        heads = ("value", "advantage") if self.dueling else ("out",)
        names = [f"hidden_{i}" for i in range(len(self.hidden))] + list(heads)
        keys = dict(zip(names, jax.random.split(key, len(names)))) if self.noisy and key is not None else {}
        x = obs.astype(jnp.float32)
        for name, width in zip(names, self.hidden):
            x = nn.relu(self._dense(width, name, x, keys.get(name)))
        atoms = 1 if self.num_atoms is None else self.num_atoms
        lead = x.shape[:-1]
        adv = self._dense(self.num_actions * atoms, heads[-1], x, keys.get(heads[-1]))
        q = adv.reshape(lead + (self.num_actions, atoms))
        if self.dueling:
            q = dueling_atoms(self._dense(atoms, "value", x, keys.get("value")).reshape(lead + (1, atoms)), q)
        return q[..., 0] if self.num_atoms is None else q

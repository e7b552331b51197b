"""The QR-DQN family (Dabney et al. 2018): each action's head gives `quantiles` return quantiles
at the midpoints τ̂ᵢ = (2i−1)/2N. The target quantiles are `r + γⁿ θ'(s', a*)`, a* the argmax of
the mean (the target net's, or the online net's with `double`); the loss is the quantile Huber
loss with the agent's own κ (learn/distributional.py). The greedy action is the argmax of the
mean quantile. The learning side shared with C51 is algorithms/distributional.py.
"""

from __future__ import annotations

import jax.numpy as jnp

from jaxlander.algorithms import distributional as family
from jaxlander.algorithms.protocol import Algorithm, Family
from jaxlander.config import Config
from jaxlander.learn import distributional as D


def head(config: Config) -> family.Head:
    """QR-DQN's reading of the network: `config.quantiles` quantiles per action."""
    tau = D.quantile_midpoints(config.quantiles)

    def loss(quantiles, action, reward, discount, next_quantiles, next_action, hp):
        target = reward + discount * next_quantiles[next_action]
        return D.quantile_huber_loss(quantiles[action], target, jnp.asarray(tau), hp["kappa"])

    return family.Head(
        num_outputs=config.quantiles,
        hparams=lambda c: {"kappa": jnp.asarray(c.kappa, jnp.float32)},
        q=lambda quantiles, hp: jnp.mean(quantiles, axis=-1),
        loss=loss,
        export_meta=lambda c: {"distribution": "quantiles", "quantiles": c.quantiles, "tau": tau.tolist()},
    )


def build(config: Config, obs_dim: int, num_actions: int) -> Algorithm:
    """The QR-DQN family's Algorithm for `config`."""
    return family.build("qrdqn", config, obs_dim, num_actions, head(config))


FAMILY = Family("qrdqn", build)

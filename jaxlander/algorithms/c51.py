"""The C51 family (Bellemare et al. 2017): a categorical return distribution on `atoms` evenly
spaced atoms from the agent's own `v_min` to `v_max` (the support is built in the graph, so agents
of one program may differ there). The target `r + γⁿ z` of the next state's selected action (the
target net's argmax of the mean, or the online net's with `double`) is clipped and projected onto
the support (learn/distributional.py); the loss is the cross-entropy to it, which is also a row's
priority under prioritized replay. The greedy action is the argmax of the mean Σ z p.
The learning side shared with QR-DQN and Rainbow is algorithms/distributional.py.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxlander.algorithms import distributional as family
from jaxlander.algorithms.protocol import Algorithm, Family
from jaxlander.config import Config
from jaxlander.learn import distributional as D


def head(config: Config) -> family.Head:
    """C51's reading of the network: logits over `config.atoms` atoms per action."""
    n = config.atoms

    def q(logits, hp):
        return D.expected_q(logits, D.support(hp["v_min"], hp["v_max"], n))

    def loss(logits, action, reward, discount, next_logits, next_action, hp):
        target = D.categorical_projection(
            reward, discount, jax.nn.softmax(next_logits[next_action]), D.support(hp["v_min"], hp["v_max"], n)
        )
        return D.cross_entropy(target, logits[action])

    return family.Head(
        num_outputs=n,
        hparams=lambda c: {"v_min": jnp.asarray(c.v_min, jnp.float32), "v_max": jnp.asarray(c.v_max, jnp.float32)},
        q=q,
        loss=loss,
        export_meta=lambda c: {"distribution": "categorical", "atoms": n, "v_min": c.v_min, "v_max": c.v_max},
    )


def build(config: Config, obs_dim: int, num_actions: int) -> Algorithm:
    """The C51 family's Algorithm for `config`."""
    return family.build("c51", config, obs_dim, num_actions, head(config))


FAMILY = Family("c51", build)

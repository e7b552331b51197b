"""The Rainbow family (Hessel et al. 2018): C51's head and loss (algorithms/c51.py) with its
preset's pieces on (config/families/rainbow.py): double selection, prioritized replay with the
per-sample cross-entropy as priority, dueling over atoms, 3-step returns and noisy nets. Each is
an option of the shared learning side (algorithms/distributional.py); nothing is copied here.
"""

from __future__ import annotations

from jaxlander.algorithms import c51
from jaxlander.algorithms import distributional as family
from jaxlander.algorithms.protocol import Algorithm, Family
from jaxlander.config import Config


def build(config: Config, obs_dim: int, num_actions: int) -> Algorithm:
    """The Rainbow family's Algorithm for `config`."""
    return family.build("rainbow", config, obs_dim, num_actions, c51.head(config))


FAMILY = Family("rainbow", build)

"""The QR-DQN family's declaration (Dabney et al. 2018): `--algo qrdqn`, `--quantiles` return
quantiles at the midpoints τ̂ᵢ = (2i−1)/2N, learned by the quantile Huber loss with `--kappa`,
acting greedily on their mean. It shares C51's `--double`, and the DQN family's `--noisy` and `--sigma0`.
"""

from __future__ import annotations

from jaxlander.config.families import Declaration, Hyper
from jaxlander.config.families.c51 import (
    DOUBLE,
    _at_least,
    network_text,
    param_count,
    refuse_common,
    refuse_flag_common,
)
from jaxlander.config.families.dqn import NOISY, SIGMA0, _positive

QUANTILES = Hyper(
    "quantiles", 51, "return quantiles each action's head estimates (QR-DQN)", "static", int, _at_least(1)
)
KAPPA = Hyper("kappa", 1.0, "the quantile Huber loss's threshold κ (QR-DQN)", check=_positive)

DECLARATION = Declaration(
    name="qrdqn",
    algos={"qrdqn": True},
    implementation="jaxlander.algorithms.qrdqn",
    param_count=lambda config, obs_dim, num_actions: param_count(config, obs_dim, num_actions, config.quantiles),
    hypers=(QUANTILES, KAPPA, DOUBLE, NOISY, SIGMA0),
    network=lambda config, obs_dim, num_actions: network_text(
        config, obs_dim, num_actions, config.quantiles, "return quantiles"
    ),
    refuse=lambda config: refuse_common(config, "--algo qrdqn", "the quantile Huber loss"),
    refuse_flag=lambda name, config: refuse_flag_common(name, config, "--algo qrdqn", "the quantile Huber loss"),
    summary="QR-DQN: --quantiles return quantiles and the quantile Huber loss (--kappa); "
    "--preset fast|report keeps the preset's learner, replay and ε",
)

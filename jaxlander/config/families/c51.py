"""The C51 family's declaration (Bellemare et al. 2017): `--algo c51`, a categorical return
distribution on `--atoms` evenly spaced atoms from `--v-min` to `--v-max`, learned by the
cross-entropy to the projected target, acting greedily on the mean. `--double` selects the next
action with the online net (Rainbow's); `--noisy` swaps every layer for a factorised noisy one
(ε off; `NOISY` and `SIGMA0` are the DQN family's Hyper objects, declared again). Its pieces
(`DOUBLE`, `refuse_common`) are shared with QR-DQN and Rainbow, which declare the same Hyper
objects again.
"""

from __future__ import annotations

import dataclasses

from jaxlander.config.families import Declaration, Hyper, bool_flag
from jaxlander.config.families.dqn import NOISY, SIGMA0, mlp_param_count, refuse_noisy, refuse_noisy_flag


def _at_least(low):
    return lambda v: None if v >= low else f"must be at least {low}, got {v}"


ATOMS = Hyper("atoms", 51, "atoms of the return distribution's support (C51, Rainbow)", "static", int, _at_least(2))
V_MIN = Hyper("v_min", -100.0, "lowest return of the support (C51, Rainbow)")
V_MAX = Hyper("v_max", 100.0, "highest return of the support (C51, Rainbow)")
DOUBLE = Hyper("double", False, "the online net selects the next action, the target net evaluates it", type=bool_flag)


def refuse_common(config, algo_text: str, loss_text: str) -> str | None:
    """The flags a distributional family refuses (one line each): `--loss`, `--target-update none`,
    ε's flags with noisy nets, and noisy nets in bfloat16."""
    defaults = {f.name: f.default for f in dataclasses.fields(type(config))}
    if config.loss != defaults["loss"]:
        return f"--loss does not apply to {algo_text} (its loss is {loss_text})"
    if config.target_update == "none":
        return f"--target-update none does not apply to {algo_text} (it bootstraps from a target net)"
    return refuse_noisy(config)


def refuse_flag_common(name: str, config, algo_text: str, loss_text: str) -> str | None:
    """`--loss` and, with noisy nets, ε's flags, given at all (even at their default value)."""
    if name == "loss":
        return f"--loss does not apply to {algo_text} (its loss is {loss_text})"
    return refuse_noisy_flag(name, config)


def param_count(config, obs_dim: int, num_actions: int, outputs_per_action: int) -> int:
    """One agent's weights: the MLP with `outputs_per_action` outputs per action (a dueling value
    stream of as many), twice over with noisy layers (means and scales)."""
    return mlp_param_count(config, obs_dim, num_actions, outputs_per_action) * (2 if config.noisy else 1)


def network_text(config, obs_dim: int, num_actions: int, outputs: int, what: str) -> str:
    """'a 8 → 128 → 4×51 ReLU MLP of return atoms[, noisy][, dueling over atoms]' (an export's model card)."""
    widths = " → ".join(str(n) for n in (obs_dim, *config.hidden, f"{num_actions}×{outputs}"))
    extras = ["factorised noisy layers (exported as their mean weights)"] * bool(config.noisy)
    extras += [f"a dueling head over {what}"] * bool(config.dueling)
    return f"a {widths} ReLU MLP of {what}" + "".join(f", {e}" for e in extras)


def describe(config, obs_dim: int, num_actions: int) -> str:
    """C51's (and Rainbow's) network in words."""
    what = f"return-distribution logits on [{config.v_min}, {config.v_max}]"
    return network_text(config, obs_dim, num_actions, config.atoms, what)


def _refuse(config) -> str | None:
    if config.v_min >= config.v_max:
        return f"--v-min must be below --v-max, got {config.v_min} and {config.v_max}"
    return refuse_common(config, f"--algo {config.algo}", "the cross-entropy to the projected target")


DECLARATION = Declaration(
    name="c51",
    algos={"c51": True},
    implementation="jaxlander.algorithms.c51",
    param_count=lambda config, obs_dim, num_actions: param_count(config, obs_dim, num_actions, config.atoms),
    hypers=(ATOMS, V_MIN, V_MAX, DOUBLE, NOISY, SIGMA0),
    refuse=_refuse,
    network=describe,
    refuse_flag=lambda name, config: refuse_flag_common(
        name, config, f"--algo {config.algo}", "the cross-entropy to the projected target"
    ),
    summary="C51: a categorical return distribution (--atoms on [--v-min, --v-max]); "
    "--preset fast|report keeps the preset's learner, replay and ε",
)

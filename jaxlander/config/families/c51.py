"""The C51 family's declaration (Bellemare et al. 2017): `--algo c51`, a categorical return
distribution on `--atoms` evenly spaced atoms from `--v-min` to `--v-max`, learned by the
cross-entropy to the projected target, acting greedily on the mean. `--double` selects the next
action with the online net (Rainbow's); `--noisy` swaps every layer for a factorised noisy one
(ε off). Its pieces (`DOUBLE`, `NOISY`, `SIGMA0`, `refuse_common`) are shared with QR-DQN and
Rainbow, which declare the same Hyper objects again.
"""

from __future__ import annotations

import dataclasses

from jaxlander.config.families import Declaration, Hyper, bool_flag
from jaxlander.config.families.dqn import mlp_param_count

EPS_FIELDS = ("eps_schedule", "eps_start", "eps_min", "eps_decay", "eps_decay_unit", "eps_decay_steps")


def _at_least(low):
    return lambda v: None if v >= low else f"must be at least {low}, got {v}"


def _positive(v):
    return None if v > 0 else f"must be positive, got {v}"


ATOMS = Hyper("atoms", 51, "atoms of the return distribution's support (C51, Rainbow)", "static", int, _at_least(2))
V_MIN = Hyper("v_min", -100.0, "lowest return of the support (C51, Rainbow)")
V_MAX = Hyper("v_max", 100.0, "highest return of the support (C51, Rainbow)")
DOUBLE = Hyper("double", False, "the online net selects the next action, the target net evaluates it", type=bool_flag)
NOISY = Hyper("noisy", False, "factorised Gaussian noisy layers (Fortunato et al. 2018); ε is off", "static", bool_flag)
SIGMA0 = Hyper("sigma0", 0.5, "noisy layers' initial noise scale σ₀ (σ = σ₀/√inputs)", check=_positive)


def refuse_common(config, algo_text: str, loss_text: str) -> str | None:
    """The flags a distributional family refuses (one line each): `--loss`, `--target-update none`,
    ε's flags with noisy nets, and noisy nets in bfloat16."""
    defaults = {f.name: f.default for f in dataclasses.fields(type(config))}
    if config.loss != defaults["loss"]:
        return f"--loss does not apply to {algo_text} (its loss is {loss_text})"
    if config.target_update == "none":
        return f"--target-update none does not apply to {algo_text} (it bootstraps from a target net)"
    if config.noisy:
        changed = [f for f in EPS_FIELDS if getattr(config, f) != defaults[f]]
        if changed:
            return f"--{changed[0].replace('_', '-')} does not apply with --noisy (noisy nets explore; ε is off)"
        if config.precision == "bfloat16":
            return "--precision bfloat16 does not apply with --noisy (noisy layers compute in float32)"
    return None


def refuse_flag_common(name: str, config, algo_text: str, loss_text: str) -> str | None:
    """`--loss` and, with noisy nets, ε's flags, given at all (even at their default value)."""
    if name == "loss":
        return f"--loss does not apply to {algo_text} (its loss is {loss_text})"
    if name in EPS_FIELDS and config.noisy:
        return f"--{name.replace('_', '-')} does not apply with --noisy (noisy nets explore; ε is off)"
    return None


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

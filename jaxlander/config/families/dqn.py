"""The DQN family's declaration: `--algo dqn` (max over the bootstrap net) and `--algo double_dqn`
(the online net selects, the target net evaluates), and every name `register_td_target` adds. Its
network is the MLP of `--hidden`, optionally dueling; `--noisy` swaps every layer for a factorised
noisy one (ε off), with `--sigma0` its initial scale. `NOISY`, `SIGMA0` and the flags they refuse
(`refuse_noisy`, `refuse_noisy_flag`) are shared with the distributional families."""

from __future__ import annotations

import dataclasses

from jaxlander.config.families import Declaration, Hyper, bool_flag

EPS_FIELDS = ("eps_schedule", "eps_start", "eps_min", "eps_decay", "eps_decay_unit", "eps_decay_steps")


def _positive(v):
    return None if v > 0 else f"must be positive, got {v}"


NOISY = Hyper(
    "noisy",
    False,
    "every layer a factorised Gaussian noisy one (Fortunato et al. 2018): it explores in place of ε (ε off, its "
    "flags refused); greedy evaluation and export use the mean weights",
    "static",
    bool_flag,
)
SIGMA0 = Hyper("sigma0", 0.5, "noisy layers' initial noise scale σ₀ (σ = σ₀/√inputs)", check=_positive)


def refuse_noisy(config) -> str | None:
    """With noisy nets: an ε flag changed from its default, or bfloat16 (one line each)."""
    if not config.noisy:
        return None
    defaults = {f.name: f.default for f in dataclasses.fields(type(config))}
    changed = [f for f in EPS_FIELDS if getattr(config, f) != defaults[f]]
    if changed:
        return f"--{changed[0].replace('_', '-')} does not apply with --noisy (noisy nets explore; ε is off)"
    if config.precision == "bfloat16":
        return "--precision bfloat16 does not apply with --noisy (noisy layers compute in float32)"
    return None


def refuse_noisy_flag(name: str, config) -> str | None:
    """An ε flag given at all (even at its default value) with noisy nets."""
    if name in EPS_FIELDS and config.noisy:
        return f"--{name.replace('_', '-')} does not apply with --noisy (noisy nets explore; ε is off)"
    return None


def mlp_param_count(config, obs_dim: int, num_actions: int, outputs_per_action: int = 1) -> int:
    """Weights and biases of the MLP obs_dim -> hidden... -> num_actions x outputs_per_action; a
    dueling head adds its value stream (outputs_per_action values). (Noisy layers double it:
    `param_count`.)"""
    widths = [obs_dim, *config.hidden, num_actions * outputs_per_action]
    count = sum((a + 1) * b for a, b in zip(widths[:-1], widths[1:]))
    if config.dueling:
        count += (config.hidden[-1] + 1) * outputs_per_action
    return count


def mlp_description(config, obs_dim: int, num_actions: int) -> str:
    """'a 8 → 128 → 128 → 4 ReLU MLP Q-network[ with a dueling head]' (an export's model card)."""
    widths = " → ".join(str(n) for n in (obs_dim, *config.hidden, num_actions))
    return f"a {widths} ReLU MLP Q-network{' with a dueling head' if config.dueling else ''}"


def param_count(config, obs_dim: int, num_actions: int) -> int:
    """One DQN agent's weights: the MLP's, twice over with noisy layers (means and scales)."""
    return mlp_param_count(config, obs_dim, num_actions) * (2 if config.noisy else 1)


def description(config, obs_dim: int, num_actions: int) -> str:
    """The DQN family's network in words: `mlp_description`, and its noisy layers."""
    noisy = ", factorised noisy layers (exported as their mean weights)"
    return mlp_description(config, obs_dim, num_actions) + noisy * bool(config.noisy)


def _preset(name: str, algo: str) -> dict:
    # The report's DQN has no target network; its Double DQN copies it every 100 steps.
    return {"target_update": "none" if algo == "dqn" else "hard"} if name == "report" else {}


DECLARATION = Declaration(
    name="dqn",
    algos={"dqn": False, "double_dqn": True},
    implementation="jaxlander.algorithms.dqn",
    param_count=param_count,
    hypers=(NOISY, SIGMA0),
    refuse=refuse_noisy,
    refuse_flag=refuse_noisy_flag,
    preset=_preset,
    network=description,
    summary="DQN and Double DQN (scalar TD targets; jaxlander.register_td_target adds one), optionally noisy",
)

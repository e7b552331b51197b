"""The names a config may choose from, and the table of per-agent fields, in one place for the
fields, the rules, the grid, the agent and the CLI.

`ALGOS` names every TD target `--algo` may choose and whether it needs a target network. The
targets' functions (JAX) live in algorithms/dqn.py; `jaxlander.register_td_target` adds a target to
both, so a config naming it validates here without importing JAX.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Callable

from jaxlander.config import families

TARGET_UPDATES = ("none", "hard", "soft")
LOSSES = ("mse", "huber")
EPS_SCHEDULES = ("exp", "linear")
EPS_DECAY_UNITS = ("episode", "update")
PRECISIONS = ("float32", "tf32", "bfloat16")
PRESET_NAMES = ("fast", "report")
SOLVED_BY = ("train", "eval")
PARAMS = ("best", "final")


@dataclass(frozen=True)
class PerAgent:
    """A hyperparameter that may differ between the agents of one population (a grid's axis)."""

    name: str
    applies: Callable = lambda c: True
    """Whether it has any effect in a config (--tau only with soft target updates, say)."""
    selector: str | None = None
    """The choice it makes per agent (algorithms.dqn.Choices, HParams): a branch compiled in where the
    population's agents share it, selected per agent where they differ. None: a number in HParams."""
    option: Callable | None = None
    """The selector's option for a config (an algorithm name, a bool)."""


def _exp(c) -> bool:
    return c.eps_schedule == "exp"


def _per(c) -> bool:
    return c.prioritized


# The one table of per-agent fields: the grid (config.grid), relevant(), algorithms.dqn's Choices and
# HParams selectors all read it. Its order is the grid's (and so the variants' and agents').
PER_AGENT = (
    PerAgent("algo", selector="td_target", option=lambda c: c.algo),
    PerAgent("target_update", selector="use_target", option=lambda c: c.target_update != "none"),
    PerAgent("target_period", applies=lambda c: c.target_update == "hard"),
    PerAgent("tau", applies=lambda c: c.target_update == "soft"),
    PerAgent("lr"),
    PerAgent("gamma"),
    PerAgent("eps_start"),
    PerAgent("eps_min"),
    PerAgent("eps_decay", applies=_exp),
    PerAgent(
        "eps_decay_unit", applies=_exp, selector="eps_per_episode", option=lambda c: c.eps_decay_unit == "episode"
    ),
    PerAgent("eps_decay_steps", applies=lambda c: c.eps_schedule == "linear"),
    PerAgent("per_alpha", applies=_per),
    PerAgent("per_beta", applies=_per),
    PerAgent("per_beta_steps", applies=_per),
    PerAgent("per_eps", applies=_per),
) + tuple(  # the families' own per-agent hyperparameters apply to their own family only
    PerAgent(name, applies=lambda c, name=name: name in families.hypers_of(c.algo))
    for name in dict.fromkeys(
        # DQN's (σ₀, which the distributional families declared first) last: a grid keeps its axes' order
        h.name
        for d in sorted(families.DECLARED.values(), key=lambda d: d.name == "dqn")
        for h in d.hypers
        if h.kind == "per_agent"
    )
)
VARIABLE_FIELDS = tuple(f.name for f in PER_AGENT)
SELECTORS = tuple(f for f in PER_AGENT if f.selector)


# The shared fields whose values change a program's array shapes or its compiled structure: agents
# that differ in one (or in their family's static hyperparameters, families.static_key) train as
# separate programs (config/programs.py), and a tune searches them by shape group (config/space.py).
SHAPE_FIELDS = (
    "hidden",
    "batch_size",
    "buffer_size",
    "num_envs",
    "updates_per_step",
    "n_step",
    "prioritized",
    "dueling",
    "precision",
)


def static_hypers() -> tuple:
    """The names of every registered family's static hyperparameters (atoms, quantiles, noisy)."""
    return tuple(name for name, (_, h) in families.HYPERS.items() if h.kind == "static")


def relevant(c, name: str) -> bool:
    """Whether hyperparameter `name` has any effect in config `c`."""
    return next((f.applies(c) for f in PER_AGENT if f.name == name), True)


class _Algos(Mapping):
    """Every `--algo` name -> whether it needs a target network: a read-only view of the one
    registry of algorithms, config/families (in registration order)."""

    def __getitem__(self, name: str) -> bool:
        if name not in families.FAMILY_OF:
            raise KeyError(name)
        return families.needs_target_net(name)

    def __iter__(self):
        return iter(families.FAMILY_OF)

    def __len__(self) -> int:
        return len(families.FAMILY_OF)


ALGOS = _Algos()


def register_algo(name: str, needs_target_net: bool) -> None:
    """Make `name` a valid --algo of the DQN family (its `register_td_target` calls it)."""
    try:
        families.add_algo("dqn", name, needs_target_net)
    except ValueError:
        raise ValueError(f"a TD target named {name!r} is already registered") from None

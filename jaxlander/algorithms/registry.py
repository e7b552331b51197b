"""The one registry of algorithms: `--algo` names -> families -> `protocol.Algorithm`.

The names and declarations live JAX-free in config/families (the CLI, validation and `--help` read
them there); this module holds each family's JAX half, importing a built-in family's module
(`Declaration.implementation`) on first use, and builds the Algorithm a run trains.
"""

from __future__ import annotations

import functools
import importlib

from jaxlander.algorithms.protocol import Algorithm, Family
from jaxlander.config import Config, families, programs

FAMILIES: dict[str, Family] = {}  # family name -> its JAX half (built-in ones filled on first use)


def family(algo: str) -> Family:
    """The family that trains `--algo algo` (ConfigError naming the choices if none does)."""
    decl = families.of(algo)
    if decl.name not in FAMILIES:
        found = importlib.import_module(decl.implementation).FAMILY
        if found.name != decl.name:
            raise ValueError(f"{decl.implementation}.FAMILY is {found.name!r}, declared as {decl.name!r}")
        FAMILIES[decl.name] = found
    return FAMILIES[decl.name]


@functools.lru_cache(maxsize=16)
def build(config: Config, obs_dim: int, num_actions: int) -> Algorithm:
    """The Algorithm of `config` (all its agents in one family and one program; see program_key)
    for an env of `obs_dim` observations and `num_actions` actions. Cached: one per config."""
    return family(config.algo).build(config, obs_dim, num_actions)


def as_algorithm(obj, algo: str = "dqn") -> Algorithm:
    """`obj` if it is an Algorithm, else its family's `adopt(obj)` (an algorithms.dqn.Agent: DQN's)."""
    if isinstance(obj, Algorithm):
        return obj
    adopt = family(algo).adopt
    if adopt is None:
        raise TypeError(f"{type(obj).__name__} is not an Algorithm (algorithms.protocol)")
    return adopt(obj)


def register_algorithm(declaration: families.Declaration, implementation: Family) -> None:
    """Make a user's family trainable: its `--algo` names, hyperparameters and flags
    (`declaration`, JAX-free) and its functions (`implementation`). Register before building a
    config that names it, and again (the same module, via --import) before resuming its run."""
    if implementation.name != declaration.name:
        raise ValueError(f"the family is named {implementation.name!r}, its declaration {declaration.name!r}")
    if declaration.name in families.DECLARED:
        raise ValueError(f"an algorithm family named {declaration.name!r} is already registered")
    families.declare(declaration)
    FAMILIES[declaration.name] = implementation


def program_key(config: Config) -> tuple:
    """Agents share one compiled program only where this agrees: the family, its static
    hyperparameters and the shape fields (config/programs.py, which groups a population by it)."""
    return programs.program_key(config)

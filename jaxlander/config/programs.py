"""Programs: which agents of a population compile into one vmapped program.

Agents share one program if and only if their shape fields (choices.SHAPE_FIELDS) and their
family's static hyperparameters (families.static_key: the family, atoms, quantiles, noisy) agree:
arrays of other shapes cannot be vmapped together. A population of several programs (`--algo dqn
c51`; `--algo c51 rainbow`, whose preset adds PER, 3-step returns, dueling and noisy nets) trains
each as learner processes of its own in one run directory (study/learners.py, runtime/shards.py).

Each agent's program is a function of its config alone (`program_key`); programs are ordered by
their first variant. `program_config` is the config a program's learners train: its variants only,
its first as the base, which is the config of a run of those agents alone, so that each agent
trains as it would there.
"""

from __future__ import annotations

from dataclasses import dataclass

from jaxlander.config import families
from jaxlander.config.choices import SHAPE_FIELDS, static_hypers
from jaxlander.config.experiment import Config, variant_configs
from jaxlander.errors import ConfigError


def program_key(member: Config) -> tuple:
    """What agents of one program agree on: the family and its static hyperparameters, and the
    shape fields."""
    return families.static_key(member) + tuple((f, getattr(member, f)) for f in SHAPE_FIELDS)


@dataclass(frozen=True)
class Program:
    """One program of a population: its key, its variants (indices into the config's variants)
    and its agents (study indices, increasing)."""

    key: tuple
    variants: tuple
    agents: tuple


def programs(config: Config) -> list:
    """The programs of `config`'s agents (all the study's, whatever its agent_subset), in the order
    of their first variant."""
    study = config.replace(agent_subset=())
    found: dict = {}
    for v, member in enumerate(variant_configs(study)):
        found.setdefault(program_key(member), []).append(v)
    seeds = len(config.seeds)
    return [
        Program(key, tuple(vs), tuple(v * seeds + s for v in vs for s in range(seeds))) for key, vs in found.items()
    ]


def label(config: Config, program: Program) -> str:
    """A program in words, e.g. `c51 atoms=51 noisy=False` or `rainbow ... dueling=True`: its
    family and static hyperparameters, and the shape fields in which the programs differ."""
    every = programs(config)
    shaped = [f for i, f in enumerate(SHAPE_FIELDS) if len({p.key[-len(SHAPE_FIELDS) + i] for p in every}) > 1]
    static = program.key[: len(program.key) - len(SHAPE_FIELDS)]
    shape = dict(program.key[len(static) :])
    words = [static[0]] + [f"{k}={v}" for k, v in static[1:]] + [f"{f}={shape[f]}" for f in shaped]
    return " ".join(words)


def program_config(config: Config, program: Program) -> Config:
    """The config that trains `program`'s agents (agent_subset unset): its first variant as the base
    and its variants only, their shared fields left out, as a run of those variants alone has it.
    A config of one program is returned as it is (without its agent_subset)."""
    if len(programs(config)) == 1:
        return config.replace(agent_subset=())
    vs = variant_configs(config.replace(agent_subset=()))
    base = vs[program.variants[0]]
    if len(program.variants) == 1:
        return base
    shared = set(SHAPE_FIELDS) | set(static_hypers())
    own = tuple(
        tuple((k, val) for k, val in config.variants[v] if not (k in shared and getattr(base, k) == val))
        for v in program.variants
    )
    return base.replace(variants=own)


def describe_programs(config: Config) -> list:
    """Each program in words with its agents' study indices, for `--print-config` and the plan."""
    return [(label(config, p), p.agents) for p in programs(config)]


def check_one_program(config: Config, where: str = "jaxlander.train") -> Config:
    """`config` if every variant trains in the program its own fields make (one program, as
    `jaxlander.train` runs it); else a ConfigError naming the programs and what trains them."""
    every = programs(config)
    if len(every) > 1:
        names = "; ".join(f"{label(config, p)} (agents {', '.join(map(str, p.agents))})" for p in every)
        raise ConfigError(
            f"the agents of this config train as {len(every)} programs ({names}); {where} runs one: train it "
            f"with jaxlander.study.train(config, out=...) or the `jaxlander train` command, which run each "
            f"program as learners of its own in one run directory"
        )
    if config.variants and every[0].key != program_key(config):
        raise ConfigError(
            "the config's own algo, shape fields and static hyperparameters differ from its variants'; "
            "make its first variant the config itself (jaxlander.grid builds it so)"
        )
    return config

"""Grids: the Config of a product of per-agent values (`--lr 1e-3 3e-3 --algo dqn double_dqn`),
each combination a variant of one population, checked as it is built."""

from __future__ import annotations

import dataclasses
import itertools

from jaxlander.config import families
from jaxlander.config.choices import SHAPE_FIELDS, VARIABLE_FIELDS, relevant, static_hypers
from jaxlander.config.experiment import Config
from jaxlander.config.rules import check_one
from jaxlander.errors import ConfigError


def _shared_differ(a: Config, b: Config) -> list:
    """The fields that agents of one population share (all but the per-agent ones) where `a` and `b` differ."""
    names = [f.name for f in dataclasses.fields(Config) if f.name not in ("variants", "algo_options")]
    names += [n for n, (_, h) in families.HYPERS.items() if h.kind == "static"]
    return [n for n in names if n not in VARIABLE_FIELDS and getattr(a, n) != getattr(b, n)]


def grid(base_for, given: dict, lists: dict) -> Config:
    """The Config of the product of `lists` (field -> values; fields of VARIABLE_FIELDS).

    base_for(algo) gives the preset for an algorithm; `given` holds the single-valued overrides.
    Values of a field that has no effect in a combination (a --target-period without hard target
    updates, say) are set to the preset's, so such combinations collapse into one. A field given
    several values that has an effect in no combination, a duplicate value, or a combination that
    cannot be trained is a ConfigError. A family's own hyperparameters, given once or listed, apply
    to that family's combinations only. Combinations that differ in a shape field or a static
    hyperparameter (`--algo c51 rainbow`: Rainbow's preset adds PER, n-step, dueling and noisy nets)
    keep those fields in their variants: they train as separate programs (config/programs.py).
    """
    names = [f for f in VARIABLE_FIELDS if f in lists]
    for f in names:
        if len(set(lists[f])) != len(lists[f]):
            raise ConfigError(f"--{f.replace('_', '-')} lists a value twice: {list(lists[f])}")
    combos, variants = [], []
    algos = list(lists.get("algo", [given.get("algo", "double_dqn")]))
    anyone = {h for a in algos for h in families.hypers_of(a)}  # the hyperparameters some family listed has
    program_fields = set(SHAPE_FIELDS) | set(static_hypers())
    for values in itertools.product(*(lists[f] for f in names)):
        combo = dict(zip(names, values))
        algo = combo.get("algo", given.get("algo", "double_dqn"))
        base = base_for(algo)
        own = families.hypers_of(algo)
        # another family's hyperparameter is no part of this combination (a bad name still reaches check_one)
        theirs = {k for k in families.HYPERS if k in anyone and k not in own}
        member = base.replace(
            **{k: v for k, v in given.items() if k not in theirs},
            **{k: v for k, v in combo.items() if k not in theirs},
        )
        try:
            check_one(member)
        except ConfigError as exc:
            label = " ".join(f"--{k.replace('_', '-')} {v}" for k, v in combo.items())
            raise ConfigError(f"the combination {label} cannot be trained: {exc}") from None
        member = member.replace(**{f: getattr(base, f) for f in VARIABLE_FIELDS if not relevant(member, f)})
        # what its preset sets beyond the per-agent fields (Rainbow's PER, n-step, dueling, noisy): another program
        differ = _shared_differ(member, combos[0]) if combos else []
        shared = [f for f in differ if f not in program_fields]
        if shared:
            raise ConfigError(
                f"--algo {member.algo} and --algo {combos[0].algo} differ in {', '.join(shared)}, which every "
                f"agent of one run shares; train them as runs of their own"
            )
        combos.append(member)
        variant = tuple((f, getattr(member, f)) for f in VARIABLE_FIELDS if f not in families.HYPERS or f in own)
        variant += tuple((f, getattr(member, f)) for f in differ)
        if variant not in variants:
            variants.append(variant)
    for f in names:
        if len(lists[f]) > 1 and not any(relevant(m, f) for m in combos):
            raise ConfigError(f"--{f.replace('_', '-')} is given several values but has no effect in any combination")
    first = combos[0]
    if len(variants) == 1:
        return first
    return first.replace(variants=tuple(variants))

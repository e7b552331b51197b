"""config/choices.py: the one table of per-agent fields drives the grid, relevant(), the agent's
Choices and its HParams; and the names --algo may take agree with the TD targets' registry."""

import dataclasses

import jax
import numpy as np
import pytest
from support import pinned_config

from jaxlander.algorithms import registry
from jaxlander.config import ALGOS, PER_AGENT, VARIABLE_FIELDS, Config, families, relevant
from jaxlander.algorithms import dqn as dqn_family
from jaxlander.algorithms.dqn import Choices

# A change of each per-agent field, from a config where it has an effect.
CHANGES = {
    "algo": (dict(algo="double_dqn"), dict(algo="dqn")),
    "target_update": (dict(target_update="hard"), dict(target_update="none", algo="dqn")),
    "target_period": (dict(target_update="hard", target_period=100), dict(target_update="hard", target_period=200)),
    "tau": (dict(target_update="soft", tau=0.005), dict(target_update="soft", tau=0.01)),
    "lr": (dict(lr=1e-3), dict(lr=2e-3)),
    "gamma": (dict(gamma=0.99), dict(gamma=0.9)),
    "eps_start": (dict(eps_start=1.0), dict(eps_start=0.5)),
    "eps_min": (dict(eps_min=0.01), dict(eps_min=0.05)),
    "eps_decay": (dict(eps_decay=0.996), dict(eps_decay=0.99)),
    "eps_decay_unit": (dict(eps_decay_unit="update"), dict(eps_decay_unit="episode")),
    "eps_decay_steps": (
        dict(eps_schedule="linear", eps_decay_steps=100),
        dict(eps_schedule="linear", eps_decay_steps=200),
    ),
    "per_alpha": (dict(prioritized=True, per_alpha=0.6), dict(prioritized=True, per_alpha=0.5)),
    "per_beta": (dict(prioritized=True, per_beta=0.4), dict(prioritized=True, per_beta=0.5)),
    "per_beta_steps": (dict(prioritized=True, per_beta_steps=100), dict(prioritized=True, per_beta_steps=200)),
    "per_eps": (dict(prioritized=True, per_eps=1e-6), dict(prioritized=True, per_eps=1e-5)),
    # the distributional families' own (config/families)
    "v_min": (dict(algo="c51", v_min=-10.0), dict(algo="c51", v_min=-20.0)),
    "v_max": (dict(algo="c51", v_max=10.0), dict(algo="c51", v_max=20.0)),
    "double": (dict(algo="c51", double=False), dict(algo="c51", double=True)),
    "sigma0": (dict(algo="qrdqn", noisy=True, sigma0=0.5), dict(algo="qrdqn", noisy=True, sigma0=0.4)),
    "kappa": (dict(algo="qrdqn", kappa=1.0), dict(algo="qrdqn", kappa=2.0)),
}


def test_the_table_names_config_fields_in_the_grids_order():
    assert VARIABLE_FIELDS == tuple(f.name for f in PER_AGENT)
    assert set(VARIABLE_FIELDS) <= {f.name for f in dataclasses.fields(Config)} | set(families.HYPERS)
    assert set(CHANGES) == set(VARIABLE_FIELDS)


def _config(**changes) -> Config:
    """pinned_config with a family's own hyperparameters set on top."""
    own = {k: changes.pop(k) for k in list(changes) if k in families.HYPERS}
    return pinned_config(**changes).replace(**own)


@pytest.mark.parametrize("name", VARIABLE_FIELDS)
def test_every_per_agent_field_reaches_the_agent(name):
    """Two configs that differ in one per-agent field only: the agent's per-agent arrays (HParams)
    differ, so a population can tell its agents apart by it."""
    a, b = (_config(**c) for c in CHANGES[name])
    assert relevant(a, name) and relevant(b, name)
    ha, hb = (jax.tree.leaves(registry.build(c, 4, 2).hparams(c)) for c in (a, b))
    assert len(ha) == len(hb) and any(not np.array_equal(x, y) for x, y in zip(ha, hb)), name


def test_relevant_follows_the_table():
    hard, soft = pinned_config(target_update="hard"), pinned_config(target_update="soft")
    assert relevant(hard, "target_period") and not relevant(hard, "tau")
    assert relevant(soft, "tau") and not relevant(soft, "target_period")
    assert not relevant(pinned_config(prioritized=False), "per_alpha")
    assert relevant(hard, "batch_size")  # not a per-agent field: always has an effect


def test_choices_hold_each_selectors_options_in_order_of_first_use():
    cfg = pinned_config(
        variants=(
            (("algo", "dqn"), ("target_update", "none")),
            (("algo", "double_dqn"),),
            (("algo", "dqn"), ("eps_decay_unit", "episode")),
        )
    )
    assert Choices.of(cfg) == Choices(
        td_target=("dqn", "double_dqn"), use_target=(False, True), eps_per_episode=(False, True)
    )
    assert {f.selector for f in PER_AGENT if f.selector} == set(Choices._fields)


def test_algo_names_agree_with_the_td_target_registry():
    dqn = {n: ALGOS[n] for n in ALGOS if families.FAMILY_OF[n] == "dqn"}
    assert {n: t.needs_target_net for n, t in dqn_family.TD_TARGETS.items()} == dqn

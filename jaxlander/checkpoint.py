"""Saving and loading the whole population state with its config.

A checkpoint is a directory holding `state.npz` (every leaf of the stacked AgentState, named by its
tree path) and `meta.json` (format version, config, env spec). It is written to a temporary
directory and renamed into place, so a reader never sees half a checkpoint.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import jax
import numpy as np

from jaxlander.agent import AgentState, Population, make_agent
from jaxlander.config import Config, members
from jaxlander.envs import EnvSpec

FORMAT_VERSION = 1


class CheckpointError(ValueError):
    """A checkpoint that cannot be loaded; one line for the user."""


def _leaf_names(tree) -> list[str]:
    return [jax.tree_util.keystr(path) for path, _ in jax.tree_util.tree_flatten_with_path(tree)[0]]


def save(path: str | os.PathLike, state: AgentState, config: Config, spec: EnvSpec) -> Path:
    """Write `state` (stacked over agents) and its config to directory `path`, atomically."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    leaves = jax.device_get(jax.tree.leaves(state))
    arrays = {f"{i:04d}": np.asarray(x) for i, x in enumerate(leaves)}
    with open(tmp / "state.npz", "wb") as f:
        np.savez(f, **arrays)
        f.flush()
        os.fsync(f.fileno())
    meta = {
        "format_version": FORMAT_VERSION,
        "config": config.to_dict(),
        "env": {"env_id": spec.env_id, "obs_dim": spec.obs_dim, "num_actions": spec.num_actions,
                "action_start": spec.action_start},
        "leaves": _leaf_names(state),
    }
    with open(tmp / "meta.json", "w") as f:
        json.dump(meta, f, indent=1)
        f.flush()
        os.fsync(f.fileno())
    old = path.with_name(path.name + ".old")
    if path.exists():
        shutil.rmtree(old, ignore_errors=True)
        os.replace(path, old)
    os.replace(tmp, path)
    shutil.rmtree(old, ignore_errors=True)
    return path


def load(path: str | os.PathLike):
    """Read a checkpoint; returns (state, config, spec, population)."""
    path = Path(path)
    try:
        meta = json.loads((path / "meta.json").read_text())
    except (OSError, ValueError) as exc:
        raise CheckpointError(f"cannot read checkpoint {path}: {exc}") from None
    version = meta.get("format_version")
    if version != FORMAT_VERSION:
        raise CheckpointError(f"checkpoint {path} has format version {version}; this jaxlander reads {FORMAT_VERSION}")
    config = Config.from_dict(meta["config"])
    spec = EnvSpec(**meta["env"])
    agents = members(config)
    population = Population(make_agent(config, spec.obs_dim, spec.num_actions), len(agents))
    template = jax.eval_shape(lambda: population.init_members(agents))
    names = _leaf_names(template)
    if names != meta["leaves"]:
        raise CheckpointError(f"checkpoint {path} does not match this jaxlander's agent state layout")
    try:
        with np.load(path / "state.npz") as data:
            leaves = [data[f"{i:04d}"] for i in range(len(names))]
    except (OSError, ValueError, KeyError) as exc:
        raise CheckpointError(f"cannot read checkpoint {path}: {exc}") from None
    expected = jax.tree.leaves(template)
    for name, got, want in zip(names, leaves, expected):
        if got.shape != want.shape or got.dtype != want.dtype:
            raise CheckpointError(f"checkpoint {path}: leaf {name} is {got.dtype}{got.shape}, expected {want.dtype}{want.shape}")
    state = jax.tree.unflatten(jax.tree.structure(template), [jax.numpy.asarray(x) for x in leaves])
    return state, config, spec, population

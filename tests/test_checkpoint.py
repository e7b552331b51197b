"""Checkpoints: exact round trip, atomic overwrite, refusal of unknown formats."""

import json

import numpy as np
import pytest

from jaxlander import checkpoint
from jaxlander.agent import Population, make_agent
from jaxlander.envs import EnvSpec

from support import pinned_config

from test_packing import assert_trees_identical, randomized

SPEC = EnvSpec("CartPole-v1", 4, 2, 0)
CFG = pinned_config(buffer_size=100, batch_size=8, hidden=(16,), seeds=(3, 4), max_grad_norm=10.0)


@pytest.fixture(scope="module")
def state():
    pop = Population(make_agent(CFG, SPEC.obs_dim, SPEC.num_actions), len(CFG.seeds))
    return randomized(pop.init_from_seeds(CFG.seeds), seed=1)


def test_save_load_round_trip(tmp_path, state):
    path = checkpoint.save(tmp_path / "ckpt", state, CFG, SPEC)
    assert path == tmp_path / "ckpt"
    assert sorted(p.name for p in path.iterdir()) == ["meta.json", "state.npz"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ckpt"]  # no .tmp / .old left behind
    loaded, config, spec, population = checkpoint.load(path)
    assert config == CFG
    assert spec == SPEC
    assert population.num_agents == 2
    assert_trees_identical(loaded, state)


def test_save_overwrites_atomically(tmp_path, state):
    checkpoint.save(tmp_path / "ckpt", state, CFG, SPEC)
    other = randomized(state, seed=2)
    checkpoint.save(tmp_path / "ckpt", other, CFG, SPEC)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ckpt"]
    assert_trees_identical(checkpoint.load(tmp_path / "ckpt")[0], other)


def test_future_format_version_is_refused(tmp_path, state):
    path = checkpoint.save(tmp_path / "ckpt", state, CFG, SPEC)
    meta = json.loads((path / "meta.json").read_text())
    meta["format_version"] = checkpoint.FORMAT_VERSION + 1
    (path / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(checkpoint.CheckpointError, match="format version"):
        checkpoint.load(path)


def test_missing_checkpoint_is_refused(tmp_path):
    with pytest.raises(checkpoint.CheckpointError, match="cannot read checkpoint"):
        checkpoint.load(tmp_path / "nothing-here")


def test_mismatched_leaf_is_refused(tmp_path, state):
    path = checkpoint.save(tmp_path / "ckpt", state, CFG, SPEC)
    with np.load(path / "state.npz") as data:
        arrays = dict(data)
    first = sorted(arrays)[0]
    arrays[first] = arrays[first][:1]  # wrong shape
    np.savez(path / "state.npz", **arrays)
    with pytest.raises(checkpoint.CheckpointError, match="expected"):
        checkpoint.load(path)


def test_layout_change_is_refused(tmp_path, state):
    path = checkpoint.save(tmp_path / "ckpt", state, CFG, SPEC)
    meta = json.loads((path / "meta.json").read_text())
    meta["config"]["hidden"] = [16, 16]  # the stored leaves no longer match the config's network
    (path / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(checkpoint.CheckpointError, match="layout"):
        checkpoint.load(path)

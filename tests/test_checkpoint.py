"""Checkpoints: exact round trip, atomic writes, keep-last-K, and every kind of corruption detected
with a fall back to the previous good checkpoint (never a silent restart)."""

import errno
import json
import os

import jax
import numpy as np
import pytest
from support import pinned_config
from test_packing import assert_trees_identical, randomized

from jaxlander import Population, cli
from jaxlander.algorithms.dqn import make_agent
from jaxlander.envs.vector import EnvSpec
from jaxlander.runtime import checkpoint

SPEC = EnvSpec("CartPole-v1", 4, 2, 0)
CFG = pinned_config(buffer_size=100, batch_size=8, learning_starts=50, hidden=(16,), seeds=(3, 4), max_grad_norm=10.0)
HOST = {"records": [], "note": "host state"}


@pytest.fixture(scope="module")
def state():
    pop = Population(make_agent(CFG, SPEC.obs_dim, SPEC.num_actions), len(CFG.seeds))
    s = randomized(pop.init_from_seeds(CFG.seeds), seed=1)
    # A buffer filled up to row 37 of 100 (rows past the fullest buffer are zeros and not saved).
    rows = np.zeros(s.buffer.rows.shape, np.float32)
    rows[:, :37] = np.random.default_rng(0).normal(size=(2, 37, rows.shape[-1]))
    return s.replace(
        buffer=s.buffer.replace(rows=jax.numpy.asarray(rows), size=jax.numpy.array([37, 20], jax.numpy.int32))
    )


def save(run, state, step, keep=3):
    arrays = {"obs": np.arange(8.0).reshape(2, 4)}
    return checkpoint.save(run, state, CFG, SPEC, dict(HOST, step=step), arrays, step, keep=keep)


def test_round_trip_is_exact(tmp_path, state):
    path = save(tmp_path, state, 100)
    assert path == tmp_path / "checkpoints" / "ckpt-000000000100"
    assert sorted(p.name for p in path.iterdir()) == ["host.json", "host.npz", "meta.json", "state.npz"]
    assert sorted(p.name for p in (tmp_path / "checkpoints").iterdir()) == [path.name]  # no temporary left
    loaded = checkpoint.load_latest(tmp_path)
    assert loaded.config == CFG and loaded.spec == SPEC and loaded.population.num_agents == 2
    assert_trees_identical(loaded.state, state)
    assert loaded.host["step"] == 100 and loaded.host["note"] == "host state"
    np.testing.assert_array_equal(loaded.host_arrays["obs"], np.arange(8.0).reshape(2, 4))
    meta = json.loads((path / "meta.json").read_text())
    assert meta["format_version"] == checkpoint.FORMAT_VERSION
    assert meta["config_hash"] == checkpoint.config_hash(CFG) and len(meta["sha256"]) == 3


def test_a_save_and_a_load_call_progress_as_they_go_and_write_the_same_bytes(tmp_path, state):
    calls = []
    arrays = {"obs": np.arange(8.0).reshape(2, 4)}
    beating = checkpoint.save(
        tmp_path / "a", state, CFG, SPEC, HOST, arrays, 10, keep=1, progress=lambda: calls.append("save")
    )
    quiet = checkpoint.save(tmp_path / "b", state, CFG, SPEC, HOST, arrays, 10, keep=1)
    for name in checkpoint.FILES:
        assert (beating / name).read_bytes() == (quiet / name).read_bytes(), name
    saved = len(calls)
    assert saved >= 4  # the two .npz files' writes and every file's checksum
    loaded = checkpoint.load_latest(tmp_path / "a", progress=lambda: calls.append("load"))
    assert len(calls) > saved and calls[-1] == "load"
    assert_trees_identical(loaded.state, state)


def test_keeps_the_newest_k(tmp_path, state):
    for step in (10, 20, 30, 40):
        save(tmp_path, state, step, keep=2)
    assert [p.name for p in checkpoint.checkpoints(tmp_path)] == ["ckpt-000000000040", "ckpt-000000000030"]


def test_leftovers_of_an_interrupted_save_are_ignored_and_removed_by_the_next_save(tmp_path, state):
    save(tmp_path, state, 10)
    tmp = tmp_path / "checkpoints" / ".tmp-ckpt-000000000020"
    tmp.mkdir()
    (tmp / "state.npz").write_bytes(b"half a file")
    assert checkpoint.load_latest(tmp_path).host["step"] == 10
    assert tmp.exists()  # a reader leaves it: the run's writer may be in the middle of that save
    save(tmp_path, state, 30)
    assert not tmp.exists()


def corrupt_truncate(path):
    f = path / "state.npz"
    os.truncate(f, f.stat().st_size // 2)


def corrupt_flip_byte(path):
    f = path / "state.npz"
    data = bytearray(f.read_bytes())
    data[len(data) // 2] ^= 0x40
    f.write_bytes(bytes(data))


def corrupt_missing_file(path):
    (path / "host.json").unlink()


def corrupt_missing_meta(path):
    (path / "meta.json").unlink()


def corrupt_future_version(path):
    meta = json.loads((path / "meta.json").read_text())
    meta["format_version"] = checkpoint.FORMAT_VERSION + 1
    (path / "meta.json").write_text(json.dumps(meta))


CORRUPTIONS = {
    "truncated": (corrupt_truncate, "state.npz does not match its checksum"),
    "flipped-byte": (corrupt_flip_byte, "state.npz does not match its checksum"),
    "missing-file": (corrupt_missing_file, "host.json is missing"),
    "missing-meta": (corrupt_missing_meta, "meta.json is missing"),
    "future-version": (corrupt_future_version, "newer jaxlander"),
}


@pytest.mark.parametrize("kind", CORRUPTIONS)
def test_corrupt_latest_falls_back_to_previous_with_a_warning(tmp_path, state, kind):
    corrupt, reason = CORRUPTIONS[kind]
    save(tmp_path, state, 10)
    other = randomized(state, seed=5)
    bad = save(tmp_path, other, 20)
    corrupt(bad)
    warnings = []
    loaded = checkpoint.load_latest(tmp_path, warn=warnings.append)
    assert loaded.host["step"] == 10
    assert_trees_identical(loaded.state, state)
    (warning,) = warnings
    assert bad.name in warning and reason in warning and "falling back to ckpt-000000000010" in warning


@pytest.mark.parametrize("kind", CORRUPTIONS)
def test_no_good_checkpoint_is_an_error_not_a_restart(tmp_path, state, kind):
    corrupt, reason = CORRUPTIONS[kind]
    corrupt(save(tmp_path, state, 10))
    with pytest.raises(checkpoint.CheckpointError, match="no usable checkpoint") as err:
        checkpoint.load_latest(tmp_path, warn=lambda m: None)
    assert reason in str(err.value) and "\n" not in str(err.value)


@pytest.mark.slow
def test_cli_exits_2_when_no_checkpoint_is_usable(tmp_path, state, capsys):
    (tmp_path / "config.json").write_text(json.dumps(CFG.to_dict()))
    corrupt_flip_byte(save(tmp_path, state, 10))
    code = cli.main(["train", "--resume", str(tmp_path), "--no-progress"])
    err = capsys.readouterr().err
    assert code == 2
    assert err.count("jaxlander: error:") == 1 and "no usable checkpoint" in err and "Traceback" not in err


def test_disk_full_keeps_the_previous_checkpoint(tmp_path, state, monkeypatch):
    save(tmp_path, state, 10)
    before = {p.name: p.read_bytes() for p in (tmp_path / "checkpoints" / "ckpt-000000000010").iterdir()}
    real_write = checkpoint._write

    def full_disk(path, write):
        if path.name == "host.npz":  # fail mid-save, after state.npz was written
            raise OSError(errno.ENOSPC, "No space left on device")
        real_write(path, write)

    monkeypatch.setattr(checkpoint, "_write", full_disk)
    with pytest.raises(checkpoint.CheckpointSaveError, match="disk full") as err:
        save(tmp_path, randomized(state, seed=9), 20)
    assert "\n" not in str(err.value)
    names = sorted(p.name for p in (tmp_path / "checkpoints").iterdir())
    assert names == ["ckpt-000000000010"]  # temporary directory removed
    after = {p.name: p.read_bytes() for p in (tmp_path / "checkpoints" / "ckpt-000000000010").iterdir()}
    assert after == before
    monkeypatch.setattr(checkpoint, "_write", real_write)
    assert checkpoint.load_latest(tmp_path).host["step"] == 10


def test_changed_state_layout_is_refused(tmp_path, state):
    path = save(tmp_path, state, 10)
    meta = json.loads((path / "meta.json").read_text())
    meta["leaves"] = meta["leaves"][::-1]
    (path / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(checkpoint.CheckpointError, match="layout"):
        checkpoint.load(path)


def test_a_checkpoint_names_its_algorithm_family_and_another_familys_is_refused(tmp_path, state):
    path = save(tmp_path, state, 10)
    meta = json.loads((path / "meta.json").read_text())
    assert meta["algorithm"] == "dqn" and meta["td_targets"][:2] == ["dqn", "double_dqn"]  # the family's own keys
    del meta["algorithm"]  # a checkpoint from before the protocol: DQN's
    (path / "meta.json").write_text(json.dumps(meta))
    assert_trees_identical(checkpoint.load(path).state, state)
    meta["algorithm"] = "c51"
    (path / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(
        checkpoint.CheckpointError, match="its agents are of algorithm family c51, its config trains dqn"
    ):
        checkpoint.load(path)

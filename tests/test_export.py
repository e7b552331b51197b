"""`jaxlander export` (api/export.py): one agent's params by layer, its config and a model card;
load_policy reads the directory alone, and the docs' numpy forward pass gives the same actions."""

import json
import shutil

import numpy as np
import pytest
from docblocks import block
from support import pinned_config

import jaxlander
from jaxlander import cli
from jaxlander.errors import PolicyError


def readme_numpy_policy():
    code = block("python", "def load_numpy_policy")
    scope = {}
    exec(code, scope)
    return scope["load_numpy_policy"]


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    path = tmp_path_factory.mktemp("export") / "run"
    jaxlander.train(
        pinned_config(
            total_steps=400, hidden=(16, 8), learning_starts=64, buffer_size=1_000, seeds=(0, 1), eval_episodes=2
        ),
        out=path,
    )
    return path


@pytest.mark.slow  # trains a run: the full tier
def test_export_writes_a_small_self_contained_directory(run, tmp_path, capsys):
    out = tmp_path / "agent"
    assert cli.main(["export", str(run), str(out), "--agent", "1"]) == 0
    assert capsys.readouterr().out.strip() == str(out)
    assert sorted(p.name for p in out.iterdir()) == ["README.md", "config.json", "params.npz", "policy.json"]
    with np.load(out / "params.npz") as p:
        shapes = {k: p[k].shape for k in p.files}
    assert shapes == {
        "Dense_0/kernel": (4, 16),
        "Dense_0/bias": (16,),
        "Dense_1/kernel": (16, 8),
        "Dense_1/bias": (8,),
        "Dense_2/kernel": (8, 2),
        "Dense_2/bias": (2,),
    }
    assert json.loads((out / "config.json").read_text())["seeds"] == [1]
    card = (out / "README.md").read_text()
    assert "# double_dqn agent for CartPole-v1" in card and "| 400 |" in card and "jaxlander export" in card
    shutil.rmtree(run.parent / "moved", ignore_errors=True)
    moved = shutil.copytree(out, run.parent / "moved")  # no run directory needed
    shutil.rmtree(out)
    obs = np.random.default_rng(0).normal(size=(64, 4)).astype(np.float32)
    exported = jaxlander.load_policy(moved)
    original = jaxlander.load_policy(run, agent=1)
    np.testing.assert_array_equal(exported(obs), original(obs))
    np.testing.assert_allclose(exported.q_values(obs), original.q_values(obs), rtol=1e-6, atol=1e-6)
    np.testing.assert_array_equal(readme_numpy_policy()(moved)(obs), original(obs))  # numpy alone, as the README
    assert readme_numpy_policy()(moved)(obs[0]) == original(obs[0])


@pytest.mark.slow  # trains a run: the full tier
def test_export_refuses_a_directory_that_holds_files(run, tmp_path):
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "keep").write_text("1")
    with pytest.raises(PolicyError, match="not empty"):
        from jaxlander.api.export import export

        export(run, tmp_path / "x")

"""`jaxlander train --algo c51 | qrdqn | rainbow`, and a noisy Double DQN, end to end on
CartPole-v1: a few hundred steps, a resume from a middle checkpoint equal to the uninterrupted run
bit for bit, evaluate, export (its policy.json carries the support; a noisy net's mean weights act)
and load_policy of the export agreeing with the run's."""

import json

import numpy as np
import pytest
from test_resume import assert_same_run, rewind

import jaxlander
from jaxlander import cli
from jaxlander.runtime import checkpoint

SMALL = [
    "--env-id", "CartPole-v1", "--total-steps", "480", "--learning-starts", "64", "--batch-size", "16",
    "--hidden", "16", "--num-envs", "2", "--buffer-size", "1000", "--eval-episodes", "2",
    "--checkpoint-every", "160", "--keep-checkpoints", "10", "--learners", "1", "--no-progress",
]  # fmt: skip

FAMILIES = [
    pytest.param(
        ["--algo", "c51", "--atoms", "11", "--v-min", "0", "--v-max", "100", "--double", "true"],
        id="c51",
        marks=pytest.mark.slow,
    ),
    # the DQN family's noisy nets: its noise in the checkpointed key, σ₀ in its state, the means exported
    pytest.param(["--algo", "double_dqn", "--noisy", "--sigma0", "0.4"], id="double_dqn-noisy", marks=pytest.mark.slow),
    # ~40 s each on the shared 2-core machine (compiling most of it): the full tier
    pytest.param(
        ["--algo", "qrdqn", "--quantiles", "8", "--kappa", "2", "--noisy"], id="qrdqn-noisy", marks=pytest.mark.slow
    ),
    # Rainbow: its preset's PER, 3-step returns, dueling and noisy nets (the slowest to compile)
    pytest.param(
        ["--algo", "rainbow", "--atoms", "11", "--v-min", "0", "--v-max", "100"], id="rainbow", marks=pytest.mark.slow
    ),
]


def main(capsys, *argv):
    code = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    assert code == 0, err
    return out


@pytest.mark.parametrize("flags", FAMILIES)
def test_train_resume_evaluate_export(capsys, tmp_path, flags):
    run, copy, exported = tmp_path / "run", tmp_path / "copy", tmp_path / "export"
    main(capsys, "train", *flags, *SMALL, "--out", run)
    steps = sorted(int(p.name.split("-")[1]) for p in checkpoint.checkpoints(run))
    assert len(steps) >= 3
    rewind(run, copy, steps[len(steps) // 2])
    main(capsys, "train", "--resume", copy, "--no-progress")
    assert_same_run(run, copy)

    assert "mean" in main(capsys, "evaluate", run, "--episodes", "2")
    main(capsys, "export", run, exported)
    meta = json.loads((exported / "policy.json").read_text())
    obs = np.random.default_rng(0).normal(size=(5, 4)).astype(np.float32)
    from_run, from_export = jaxlander.load_policy(run), jaxlander.load_policy(exported)
    np.testing.assert_allclose(from_export.q_values(obs), from_run.q_values(obs), rtol=1e-6)
    np.testing.assert_array_equal(from_export(obs), from_run(obs))
    if "double_dqn" in flags:  # no support; the export's Q-values are its mean weights' (numpy, by hand)
        assert "distribution" not in meta
        layers = np.load(exported / "params.npz")
        x = np.maximum(obs @ layers["hidden_0/mu_kernel"] + layers["hidden_0/mu_bias"], 0.0)
        want = x @ layers["out/mu_kernel"] + layers["out/mu_bias"]
        np.testing.assert_allclose(from_export.q_values(obs), want, rtol=1e-5, atol=1e-6)
        np.testing.assert_array_equal(from_export(obs), np.argmax(want, axis=1))
    else:
        assert meta["distribution"] == ("quantiles" if "qrdqn" in flags else "categorical")

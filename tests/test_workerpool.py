"""--env-workers K: the sub-envs in K env worker processes, each a contiguous slice; every result
bitwise one worker's (and the in-process run's), and errors name the same sub-env, agent and seed."""

import re

import fake_envs
import numpy as np
import pytest
from support import pinned_config

from jaxlander.api.training import train
from jaxlander.config import Execution
from jaxlander.envs import envworker
from jaxlander.envs.vector import env_seeds
from jaxlander.envs.workerpool import merge_infos, slices
from jaxlander.errors import TrainingError

pytestmark = [
    pytest.mark.slow,  # training runs through several env worker processes
    pytest.mark.skipif(not envworker.supported(), reason="the env worker needs x86-64 and 2 cores"),
]


def test_slices_are_contiguous_and_cover_every_sub_env():
    assert slices(5, 2) == [slice(0, 3), slice(3, 5)]
    assert slices(4, 4) == [slice(i, i + 1) for i in range(4)]


def test_merged_infos_put_each_worker_at_its_offset():
    a = {"final_obs": np.array([None, np.ones(2)], object), "_final_obs": np.array([False, True])}
    merged = merge_infos([{}, a], [3, 2])
    assert merged["_final_obs"].tolist() == [False, False, False, False, True]
    assert merged["final_obs"][4].tolist() == [1.0, 1.0] and merged["final_obs"][0] is None


def test_two_env_workers_train_bitwise_as_one(tmp_path):
    """3 sub-envs over 2 workers (slices of 2 and 1), unpinned (this machine has 2 cores), with a
    checkpoint: the same returns, replay rows, params and env snapshots as one worker, and a
    resume from that checkpoint reaches the same run."""
    from jaxlander.runtime import checkpoint

    cfg = pinned_config(
        buffer_size=2000, learning_starts=100, batch_size=32, hidden=(16,), seeds=(0, 1, 2), total_steps=600
    )
    one = train(cfg, out=tmp_path / "one", execution=Execution(env_workers=1, checkpoint_every=300))
    two = train(cfg, out=tmp_path / "two", execution=Execution(env_workers=2, checkpoint_every=300))
    assert (one.summary["env_workers"], two.summary["env_workers"]) == (1, 2)
    assert [r.returns for r in one.agents] == [r.returns for r in two.agents] and len(one.agents[0].returns) > 10
    np.testing.assert_array_equal(np.asarray(one.state.params), np.asarray(two.state.params))
    np.testing.assert_array_equal(np.asarray(one.state.buffer.rows), np.asarray(two.state.buffer.rows))
    a, b = (checkpoint.load(checkpoint.checkpoints(tmp_path / r)[0]) for r in ("one", "two"))
    assert a.host["envs"] == b.host["envs"]
    from test_resume import assert_same_run, rewind

    from jaxlander.api.training import resume

    rewind(tmp_path / "two", tmp_path / "copy", 300)  # resumed from its first checkpoint, with 2 workers
    assert resume(tmp_path / "copy").summary["env_workers"] == 2
    assert_same_run(tmp_path / "one", tmp_path / "copy")


def test_a_stuck_env_in_the_second_worker_names_its_agent_and_seed(tmp_path):
    """Agent 1's env (odd env seed) hangs in worker 1: the error names sub-env 1, agent 1, seed 5."""
    assert [s % 2 for s in env_seeds([4, 5], 1)] == [0, 1]
    cfg = pinned_config(
        env_id=f"fake_envs:{fake_envs.HANG_ID}", buffer_size=2000, hidden=(16,), seeds=(4, 5), total_steps=5000
    )
    with pytest.raises(TrainingError) as err:
        train(cfg, out=tmp_path / "run", execution=Execution(checkpoint_every=100, env_workers=2, env_step_timeout=1.0))
    assert re.fullmatch(
        rf"env fake_envs:{re.escape(fake_envs.HANG_ID)} of agent 1 \(seed 5\) at its env step "
        rf"{fake_envs.HANG_AT - 1} failed: sub-env 1 \(.*\) did not finish a step within 1 s "
        rf"\(--env-step-timeout\); its process was killed; the last checkpoint is kept",
        str(err.value),
    ), str(err.value)

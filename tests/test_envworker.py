"""The env worker: sub-envs in a child process on another core, stepped through shared memory.
It must give exactly what the in-process vector env gives, and fail loudly, never hang."""

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import fake_envs
import numpy as np
import pytest
from support import pinned_config

from jaxlander.api.training import train
from jaxlander.config import ConfigError, Execution
from jaxlander.envs import envworker
from jaxlander.envs.vector import SubEnvError, env_seeds, failed_sub_env, make_vector_env, restore, snapshot
from jaxlander.errors import TrainingError
from jaxlander.runtime import checkpoint

pytestmark = [
    pytest.mark.slow,  # training runs through the env worker process
    pytest.mark.skipif(not envworker.supported(), reason="the env worker needs x86-64 and 2 cores"),
]


def _drive(envs, steps: int, seed: int = 0):
    """Seeded reset, then random actions; returns every array and info the env gave."""
    rng = np.random.default_rng(seed)
    out = [envs.reset(seed=[11, 12, 13])]
    for _ in range(steps):
        out.append(envs.step(rng.integers(0, 2, size=envs.num_envs)))
    return out


def test_steps_resets_and_infos_equal_the_in_process_env():
    local = make_vector_env("CartPole-v1", 3)
    worker = envworker.EnvWorker("CartPole-v1", 3)
    try:
        a, b = _drive(local, 300), _drive(worker, 300)
        ends = 0
        for x, y in zip(a, b):
            assert len(x) == len(y)
            for u, v in zip(x[:-1], y[:-1]):
                assert u.dtype == v.dtype
                np.testing.assert_array_equal(u, v)
            info_x, info_y = x[-1], y[-1]
            assert sorted(info_x) == sorted(info_y)
            if "final_obs" in info_x:
                ends += 1
                np.testing.assert_array_equal(
                    np.stack(info_x["final_obs"][info_x["_final_obs"]]),
                    np.stack(info_y["final_obs"][info_y["_final_obs"]]),
                )
        assert ends > 5  # episode ends (and their infos through the pipe) were exercised
        # Snapshots taken in the child rebuild the same episodes here.
        obs = restore(local, snapshot(worker))
        np.testing.assert_array_equal(obs, b[-1][0])
    finally:
        local.close()
        worker.close()
    assert not worker._process.is_alive()


def test_an_env_error_in_the_child_is_reraised_naming_its_sub_env():
    worker = envworker.EnvWorker(f"fake_envs:{fake_envs.CRASH_ID}", 2)
    try:
        worker.reset(seed=[0, 1])
        with pytest.raises(SubEnvError, match=r"^sub-env 0 .*simulated physics failure"):
            for _ in range(fake_envs.CRASH_AT + 1):
                worker.step(np.zeros(2, np.int64))
    finally:
        worker.close(terminate=True)


def test_a_dead_child_is_an_error_not_a_hang():
    worker = envworker.EnvWorker("CartPole-v1", 1)
    worker.reset(seed=[0])
    os.kill(worker._process.pid, signal.SIGKILL)
    worker._process.join(timeout=10)
    t = time.perf_counter()
    with pytest.raises(envworker.EnvWorkerError, match="died"):
        worker.step(np.zeros(1, np.int64))
    assert time.perf_counter() - t < 5
    worker.close(terminate=True)


def test_training_with_the_worker_equals_training_in_process(tmp_path):
    cfg = pinned_config(
        env_id="CartPole-v1",
        buffer_size=2000,
        learning_starts=100,
        batch_size=32,
        hidden=(16,),
        seeds=(0, 1),
        num_envs=2,
        total_steps=1500,
    )
    a = train(cfg, out=tmp_path / "a", execution=Execution(checkpoint_every=600, pin_cpu=True))
    b = train(cfg, out=tmp_path / "b", execution=Execution(checkpoint_every=600, pin_cpu="worker"))
    for ra, rb in zip(a.agents, b.agents):
        assert ra.returns == rb.returns and ra.env_steps == rb.env_steps and len(ra.returns) > 10
    np.testing.assert_array_equal(np.asarray(a.state.params), np.asarray(b.state.params))
    np.testing.assert_array_equal(np.asarray(a.state.buffer.rows), np.asarray(b.state.buffer.rows))


def test_the_worker_cannot_be_combined_with_async_envs():
    cfg = pinned_config(env_id="CartPole-v1", total_steps=100)
    with pytest.raises(ConfigError, match="cannot be combined with --async-envs"):
        train(cfg, execution=Execution(async_envs=True, pin_cpu="worker"))


def test_an_env_crash_through_the_worker_is_a_training_error(tmp_path):
    cfg = pinned_config(
        env_id=f"fake_envs:{fake_envs.CRASH_ID}", buffer_size=2000, hidden=(16,), seeds=(5,), total_steps=5000
    )
    with pytest.raises(TrainingError, match=r"of agent 0 \(seed 5\) .* failed: sub-env 0 .*last checkpoint is kept"):
        train(cfg, out=tmp_path / "run", execution=Execution(checkpoint_every=100, pin_cpu="worker"))


def test_resume_with_the_worker_equals_the_uninterrupted_in_process_run(tmp_path):
    """The worker starts each env step before the host's bookkeeping of the last one, except where a
    checkpoint, an episode end or a stop needs the envs at rest: checkpoints and resumes stay exact."""
    from test_resume import assert_same_run, rewind

    from jaxlander.api.training import resume

    cfg = pinned_config(
        env_id="CartPole-v1",
        buffer_size=2000,
        learning_starts=100,
        batch_size=32,
        hidden=(16,),
        seeds=(0, 1),
        total_steps=1500,
    )
    checkpoints = Execution(checkpoint_every=300, keep_checkpoints=10)
    train(cfg, out=tmp_path / "ref", execution=checkpoints.replace(pin_cpu=True))
    train(cfg, out=tmp_path / "worker", execution=checkpoints.replace(pin_cpu="worker"))
    assert_same_run(tmp_path / "ref", tmp_path / "worker")
    from jaxlander.runtime import checkpoint

    ref_ckpts, wk_ckpts = (checkpoint.checkpoints(tmp_path / r) for r in ("ref", "worker"))
    assert [p.name for p in ref_ckpts] == [p.name for p in wk_ckpts] and len(ref_ckpts) == 5
    for a, b in zip(ref_ckpts, wk_ckpts):  # the envs' snapshots too: no prefetched step leaked into them
        assert checkpoint.load(a).host["envs"] == checkpoint.load(b).host["envs"]
    rewind(tmp_path / "worker", tmp_path / "copy", 600)
    resume(tmp_path / "copy", pin_cpu="worker")
    assert_same_run(tmp_path / "ref", tmp_path / "copy")


def test_a_stuck_step_times_out_naming_its_sub_env():
    """Sub-env 1 (reset from an odd seed) sleeps inside its step: an EnvStepTimeout naming it, within
    the timeout and a little, the child killed and the shared memory removed."""
    worker = envworker.EnvWorker(f"fake_envs:{fake_envs.HANG_ID}", 2, timeout=0.5)
    shm = Path("/dev/shm") / worker._shm.name
    worker.reset(seed=[10, 11])
    for _ in range(fake_envs.HANG_AT - 1):
        worker.step(np.zeros(2, np.int64))
    t = time.perf_counter()
    with pytest.raises(
        envworker.EnvStepTimeout,
        match=r"^sub-env 1 \(fake_envs:.*Hang-v0\) did not finish a step "
        r"within 0.5 s \(--env-step-timeout\)",
    ):
        worker.step(np.zeros(2, np.int64))
    assert 0.5 <= time.perf_counter() - t < 3
    assert failed_sub_env(envworker.EnvStepTimeout("sub-env 1 (x) did not finish")) == 1
    assert worker.closed and not worker._process.is_alive() and not shm.exists()
    worker.close()  # closing again is harmless


def test_a_stuck_env_in_training_is_a_training_error_naming_agent_and_seed(tmp_path):
    """Agent 1's env (seed 5: its env seed is odd, agent 0's is even) hangs: the error names it."""
    assert [s % 2 for s in env_seeds([4, 5], 1)] == [0, 1]
    cfg = pinned_config(
        env_id=f"fake_envs:{fake_envs.HANG_ID}", buffer_size=2000, hidden=(16,), seeds=(4, 5), total_steps=5000
    )
    t = time.perf_counter()
    with pytest.raises(TrainingError) as err:
        train(
            cfg, out=tmp_path / "run", execution=Execution(checkpoint_every=100, env_step_timeout=1.0, pin_cpu="worker")
        )
    assert time.perf_counter() - t < 60
    assert re.fullmatch(
        rf"env fake_envs:{re.escape(fake_envs.HANG_ID)} of agent 1 \(seed 5\) at its env step "
        rf"{fake_envs.HANG_AT - 1} failed: sub-env 1 \(.*\) did not finish a step within 1 s "
        rf"\(--env-step-timeout\); its process was killed; the last checkpoint is kept",
        str(err.value),
    ), str(err.value)
    loaded = checkpoint.load_latest(tmp_path / "run")  # intact
    assert max(r["env_steps"] for r in loaded.host["records"]) == 200


ORPHAN_PARENT = """
import sys, time
from jaxlander.envs import envworker
w = envworker.EnvWorker("CartPole-v1", 1)
w.reset(seed=[0])
print(w._process.pid, w._shm.name, flush=True)
if sys.argv[1] == "close":
    w.close()
    print("closed", flush=True)
else:
    time.sleep(600)  # killed with -9 here
"""


def _exited(pid: int) -> bool:
    """Gone or a zombie (an orphan's new parent may be slow to reap it)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] == "Z"
    except FileNotFoundError:
        return True


def _start_worker_parent(how: str):
    proc = subprocess.Popen([sys.executable, "-c", ORPHAN_PARENT, how], stdout=subprocess.PIPE, text=True)
    pid, name = proc.stdout.readline().split()
    return proc, int(pid), Path("/dev/shm") / name


def test_the_child_exits_and_removes_the_shared_memory_when_its_parent_is_killed():
    proc, child, shm = _start_worker_parent("kill")
    assert shm.exists() and not _exited(child)
    proc.kill()  # SIGKILL: no close, no atexit
    proc.wait()
    t = time.perf_counter()
    while not (_exited(child) and not shm.exists()):
        assert time.perf_counter() - t < 5, f"child alive: {not _exited(child)}, {shm} exists: {shm.exists()}"
        time.sleep(0.02)


def test_a_normal_close_removes_the_shared_memory():
    proc, child, shm = _start_worker_parent("close")
    assert proc.stdout.readline().strip() == "closed"
    assert not shm.exists()
    proc.wait(timeout=30)
    assert proc.returncode == 0 and _exited(child)


def test_a_crashed_child_leaves_no_shared_memory():
    worker = envworker.EnvWorker("CartPole-v1", 1)
    shm = Path("/dev/shm") / worker._shm.name
    worker.reset(seed=[0])
    os.kill(worker._process.pid, signal.SIGKILL)
    with pytest.raises(envworker.EnvWorkerError, match="died"):
        worker.step(np.zeros(1, np.int64))
    assert shm.exists()  # the parent still owns it ...
    worker.close(terminate=True)
    assert not shm.exists()  # ... until it closes the worker

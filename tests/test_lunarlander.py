"""LunarLander-v3, the env jaxlander is for. Exact resume replays each sub-env's recorded actions
through Box2D (envs.Replayable): a mid-episode snapshot restored in a fresh process must give the
same observations bit for bit, and a run resumed from a checkpoint must equal the uninterrupted one."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from support import pinned_config
from test_resume import assert_same_run, rewind

from jaxlander import envs, resume, train
from jaxlander.config import Execution
from jaxlander.runtime import checkpoint

pytestmark = pytest.mark.slow  # LunarLander runs resumed mid-episode

ENV_ID = "LunarLander-v3"
NUM_ENVS = 3
STEPS = 110  # sub-envs 0 and 1 autoreset before it (steps 69, 79), sub-env 2 after it (127)
MORE = 40  # identical actions stepped on after the restore, in both processes (through an autoreset)

# Runs in a new process: rebuild the envs from the snapshots on stdin, step the given actions, print
# every observation (as float32 bytes), reward and end flag.
RESTORE = """
import json, sys
import numpy as np
from jaxlander import envs
given = json.load(sys.stdin)
vec = envs.make_vector_env(given["env_id"], len(given["snapshots"]))
obs = [envs.restore(vec, given["snapshots"])]
steps = []
for a in given["actions"]:
    o, r, term, trunc, _ = vec.step(np.array(a))
    obs.append(o)
    steps.append([np.asarray(r, np.float64).tolist(), np.asarray(term).tolist(), np.asarray(trunc).tolist()])
vec.close()
print(json.dumps({"obs": [np.asarray(o, np.float32).tobytes().hex() for o in obs], "steps": steps}))
"""


def play(vec, actions):
    """(observations after each step as float32, [[rewards, terminated, truncated] per step])."""
    obs, steps = [], []
    for a in actions:
        o, r, term, trunc, _ = vec.step(np.array(a))
        obs.append(np.asarray(o, np.float32))
        steps.append([np.asarray(r, np.float64).tolist(), np.asarray(term).tolist(), np.asarray(trunc).tolist()])
    return obs, steps


def test_mid_episode_snapshot_restores_bitwise_in_a_new_process():
    rng = np.random.default_rng(0)
    vec = envs.make_vector_env(ENV_ID, NUM_ENVS)
    try:
        vec.reset(seed=envs.env_seeds([7], NUM_ENVS))
        obs, _ = play(vec, rng.integers(0, 4, (STEPS, NUM_ENVS)).tolist())
        snapshots = envs.snapshot(vec)
        more = rng.integers(0, 4, (MORE, NUM_ENVS)).tolist()
        then_obs, then_steps = play(vec, more)
    finally:
        vec.close()
    assert all(s["actions"] for s in snapshots)  # every sub-env is mid-episode
    kinds = {s["seed"] is None for s in snapshots}
    assert kinds == {True, False}, kinds  # from a reset seed, and from an autoreset's RNG state

    given = json.dumps({"env_id": ENV_ID, "snapshots": snapshots, "actions": more})
    p = subprocess.run(
        [sys.executable, "-c", RESTORE],
        input=given,
        capture_output=True,
        text=True,
        timeout=120,
        env=dict(os.environ, JAX_PLATFORMS="cpu"),
    )
    assert p.returncode == 0, p.stderr
    restored = json.loads(p.stdout)
    want = [obs[-1]] + then_obs
    assert len(restored["obs"]) == len(want)
    for t, (hex_obs, o) in enumerate(zip(restored["obs"], want)):
        got = np.frombuffer(bytes.fromhex(hex_obs), np.float32).reshape(o.shape)
        assert np.array_equal(got.view(np.uint32), o.view(np.uint32)), f"step {t} after the snapshot"
    assert restored["steps"] == then_steps  # rewards (as float64) and episode ends too


# Train, then resume from step 1200 of 1600: 6 s on an idle 2-core machine, 10-16 s while it is shared
# (most of it compiling), so marked slow.
RUN = pinned_config(
    env_id=ENV_ID,
    buffer_size=2000,
    hidden=(16,),
    batch_size=32,
    learning_starts=200,
    target_period=100,
    total_steps=1600,
    log_every=400,
    eval_episodes=1,
    seeds=(0,),
)
CHECKPOINTS = Execution(checkpoint_every=400, keep_checkpoints=100)


def test_resume_from_a_mid_episode_checkpoint_equals_the_uninterrupted_run(tmp_path):
    run = tmp_path / "run"
    train(RUN, out=run, execution=CHECKPOINTS)
    ckpts = sorted(checkpoint.checkpoints(run), key=lambda c: int(c.name.split("-")[1]))
    middle = ckpts[len(ckpts) // 2]
    (snap,) = checkpoint.load(middle).host["envs"]
    assert snap["actions"], "the middle checkpoint is at an episode boundary: it replays nothing"
    copy = tmp_path / "copy"
    rewind(run, copy, int(middle.name.split("-")[1]))
    resume(copy)
    assert_same_run(run, copy)

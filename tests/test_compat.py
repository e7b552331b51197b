"""A run directory written before the subpackages and Execution (commit 6b8902e: checkpoint format
5, the run layout inside config.json, TD targets by registry position) resumes with the working tree's code,
bit for bit equal to that tree's uninterrupted run."""

import json
import shutil
import subprocess
import sys

import pytest
from identical_runs import reference_env, reference_tree
from test_identical_results import assert_same_results

from jaxlander.api.training import resume
from jaxlander.runtime import checkpoint

pytestmark = pytest.mark.slow  # trains with two trees

BEFORE = "6b8902e"
CONFIG = dict(
    env_id="CartPole-v1",
    algo="double_dqn",
    buffer_size=2000,
    learning_starts=100,
    batch_size=32,
    hidden=[16],
    seeds=[0, 1],
    total_steps=1200,
    log_every=300,
    checkpoint_every=300,
    keep_checkpoints=10,
    eval_episodes=3,
    eval_every=400,
    eval_during_episodes=2,
    stop_when_solved=False,
)
CHILD = """
import json, sys
import jaxlander
base = jaxlander.preset("fast").to_dict()
jaxlander.train(jaxlander.Config.from_dict({**base, **json.loads(sys.argv[1])}), out=sys.argv[2])
"""


def test_a_run_from_before_the_layers_resumes_bit_for_bit(tmp_path):
    why = reference_tree(tmp_path / "tree", BEFORE)
    if why:
        pytest.skip(why)
    full = tmp_path / "full"
    subprocess.run(
        [sys.executable, "-c", CHILD, json.dumps(CONFIG), str(full)],
        env=reference_env(tmp_path / "tree"),
        cwd=tmp_path,
        check=True,
        capture_output=True,
        timeout=600,
    )
    saved = json.loads((full / "config.json").read_text())
    assert saved["checkpoint_every"] == 300 and not (full / "execution.json").exists()  # the old layout
    part = tmp_path / "part"
    shutil.copytree(full, part)
    (part / "summary.json").unlink()
    found = sorted(checkpoint.checkpoints(part), key=lambda p: p.name)
    for later in found[len(found) // 2 :]:
        shutil.rmtree(later)
    resume(part)
    assert_same_results(part, full)
    assert json.loads((part / "execution.json").read_text())["checkpoint_every"] == 300  # kept from config.json

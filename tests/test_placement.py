"""Core claims and placement: processes never pick the same cores; pinning only on the CPU backend."""

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from support import pinned_config

from jaxlander.config import Execution
from jaxlander.envs import envworker
from jaxlander.system import cores, placement

needs_two = pytest.mark.skipif(not envworker.supported(), reason="needs x86-64 and 2 cores")

_HOLD = (
    "import sys, time; from jaxlander.system import cores; "
    "print(cores.claim([int(sys.argv[1])], 1), flush=True); time.sleep(60)"
)


@pytest.fixture
def claims(tmp_path, monkeypatch):
    monkeypatch.setenv("JAXLANDER_CORES_DIR", str(tmp_path / "cores"))
    yield tmp_path / "cores"
    cores.release(cores.held())


@needs_two
def test_a_core_claimed_by_another_process_is_not_picked(claims):
    top = max(cores.allowed())
    holder = subprocess.Popen([sys.executable, "-c", _HOLD, str(top)], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == f"[{top}]"
        plan = placement.plan("worker", pinned_config(num_envs=4), Execution().resolved(), backend_name="cpu")
        assert plan.learner != top and top not in plan.env_cores
        assert plan.learner in cores.held()
    finally:
        holder.kill()
        holder.wait()
    time.sleep(0.1)
    assert cores.claim([top], 1) == [top]  # the kernel dropped the dead holder's lock


def test_an_in_process_cli_call_ends_holding_no_core_it_claimed(claims, capsys):
    from jaxlander import cli

    with pytest.raises(SystemExit):  # argparse's exit after the help; the CLI claimed its loop core first
        cli.main(["train", "--help"])
    assert "--total-steps" in capsys.readouterr().out
    assert cores.held() == []  # a notebook's or a test's next call finds every core free again


def test_no_pinning_and_no_loop_core_on_a_gpu_backend(claims):
    plan = placement.plan(True, pinned_config(num_envs=4), Execution().resolved(), backend_name="gpu")
    assert plan.learner is None and plan.env_cores == () and plan.claimed == ()


def test_gpu_memory_default_respects_the_users_choice(monkeypatch):
    monkeypatch.delenv("XLA_PYTHON_CLIENT_PREALLOCATE", raising=False)
    placement.gpu_memory_default()
    assert os.environ["XLA_PYTHON_CLIENT_PREALLOCATE"] == "false"
    monkeypatch.setenv("XLA_PYTHON_CLIENT_PREALLOCATE", "true")
    placement.gpu_memory_default()
    assert os.environ["XLA_PYTHON_CLIENT_PREALLOCATE"] == "true"


@pytest.mark.slow
@needs_two
def test_two_train_processes_started_together_report_disjoint_cores(tmp_path):
    env = dict(os.environ, JAX_PLATFORMS="cpu", JAXLANDER_CORES_DIR=str(tmp_path / "cores"))
    args = [
        "train",
        "--env-id",
        "CartPole-v1",
        "--total-steps",
        "300",
        "--buffer-size",
        "1000",
        "--hidden",
        "16",
        "--eval-episodes",
        "0",
        "--no-progress",
        "--num-envs",
        "2",
    ]
    procs = [
        subprocess.Popen(
            [sys.executable, "-m", "jaxlander.cli", *args, "--out", str(tmp_path / f"r{i}")],
            env=env,
            cwd=Path(__file__).parent,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for i in range(2)
    ]
    used = []
    for i, p in enumerate(procs):
        out, err = p.communicate(timeout=180)
        assert p.returncode == 0, err
        c = json.loads((tmp_path / f"r{i}" / "summary.json").read_text())["cores"]
        used.append({c["learner"], *c["env_workers"]})
    assert None not in used[0] | used[1]
    assert not used[0] & used[1], used

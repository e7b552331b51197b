"""Shared by the sharded-study tests: a tiny study, its one-population reference, comparisons.

STUDY is 4 CartPole agents (2 learning rates x 2 seeds), evaluated every 500 env steps.
`--shards 2` cuts it seed-major into shards of 2 agents (study agents 0, 2 and 1, 3), each one program of width 2.
The reference trains
the same 4 agents as one population with --max-live 2, so it too runs them in programs of width
2: only programs of equal width are bitwise equal (jaxlander/population/vmapped.py), so this is the
comparison that can hold exactly. (Its final evaluation runs all 4 agents in one program, the
shards' 2 each; greedy actions agree here.)
"""

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from jaxlander import cli
from jaxlander.runtime import checkpoint, heartbeat

TESTS = Path(__file__).parent
STUDY = [
    "--env-id",
    "CartPole-v1",
    "--preset",
    "report",
    "--seeds",
    "0",
    "1",
    "--lr",
    "0.001",
    "0.003",
    "--max-live",
    "2",
    "--buffer-size",
    "5000",
    "--learning-starts",
    "100",
    "--batch-size",
    "32",
    "--hidden",
    "16",
    "16",
    "--total-steps",
    "1500",
    "--log-every",
    "250",
    "--checkpoint-every",
    "250",
    "--keep-checkpoints",
    "10",
    "--eval-episodes",
    "2",
    "--eval-every",
    "500",
    "--eval-during-episodes",
    "2",
    "--no-stop-when-solved",
    "--no-progress",
]
TIMING = ("wall_s", "env_steps_per_s", "solved_wall_s", "started_wall_s")


def cli_env(**extra):
    """A CLI child's environment: this one, on CPU, tests/ on its path, and `extra` (which wins)."""
    env = dict(os.environ, JAX_PLATFORMS="cpu", PYTHONPATH=str(TESTS) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    env.update(extra)
    return env


def start_cli(*args, log: Path, env=None):
    with open(log, "w") as f:  # a file, not a pipe nobody reads while it runs
        return subprocess.Popen(
            [sys.executable, "-m", "jaxlander.cli", *map(str, args)],
            stdout=f,
            stderr=subprocess.STDOUT,
            text=True,
            env=env or cli_env(),
        )


def run_cli(*args, timeout=600, env=None):
    return subprocess.run(
        [sys.executable, "-m", "jaxlander.cli", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=timeout,
        env=env or cli_env(),
    )


def train_reference(out: Path) -> Path:
    """The study's agents as one population (in this process, unpinned: the envs step here)."""
    assert cli.main(["train", *STUDY, "--out", str(out), "--no-pin-cpu"]) == 0
    return out


def rows(path: Path) -> list:
    """The CSV's rows without timings, each agent's rows together in the order it logged them."""
    with open(path, newline="") as f:
        found = [{k: v for k, v in r.items() if k not in TIMING} for r in csv.DictReader(f)]
    return sorted(found, key=lambda r: int(r["agent"]))


def table(path: Path, *drop) -> list:
    """A CSV's rows in the file's order, without the columns `drop`."""
    with open(path, newline="") as f:
        return [{k: v for k, v in r.items() if k not in drop} for r in csv.DictReader(f)]


def run_tune(args, fault=None, check=True):
    """`jaxlander tune ARGS` in a child; `fault`: one of tests/faults.py's (kill-after-tell=1, say)."""
    argv = [sys.executable, str(TESTS / "faults.py"), *([fault] if fault else []), "tune", *map(str, args)]
    done = subprocess.run(argv, capture_output=True, text=True, env=cli_env(), timeout=900)
    if check:
        assert done.returncode == 0, done.stderr[-2000:]
    return done


def summary(path: Path) -> dict:
    s = json.loads(path.read_text())
    return {
        "env_steps": s["env_steps"],
        "varied": s["varied"],
        "precision": s["precision"],
        "agents": [{k: v for k, v in a.items() if k not in TIMING} for a in s["agents"]],
    }


def assert_same_results(study: Path, single: Path) -> None:
    """Episodes, metrics (env steps, losses, Q, ε), the evaluations during training and the summary
    (the final evaluations included) equal."""
    for name in ("episodes.csv", "metrics.csv", "evals.csv"):
        assert rows(study / name) == rows(single / name), name
    assert summary(study / "summary.json") == summary(single / "summary.json")
    assert len(summary(study / "summary.json")["agents"]) == 4


@pytest.fixture(scope="session")
def reference(tmp_path_factory) -> Path:
    """The one-population run of STUDY (shared by test_shards.py and test_ray_shards.py)."""
    return train_reference(tmp_path_factory.mktemp("one-population") / "run")


def stop_shard_while_it_trains(out: Path, i: int, proc, log: Path) -> dict:
    """SIGSTOP shard i's process (its pid read from its heartbeat) once it has checkpointed and its
    loop beats; returns that beat."""
    shard_dir, t = out / "shards" / str(i), time.time()
    while True:
        assert proc.poll() is None, log.read_text()
        assert time.time() - t < 600, f"shard {i} made no checkpoint"
        beat = heartbeat.read(shard_dir)
        if beat and beat["phase"] == "training" and checkpoint.checkpoints(shard_dir):
            break
        time.sleep(0.005)
    os.kill(beat["pid"], signal.SIGSTOP)
    assert not (shard_dir / "summary.json").exists(), f"shard {i} finished before it was stopped"
    return beat

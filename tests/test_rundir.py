"""One writer per run directory: a second writer is refused at once (exit 2, naming the holder),
the lock dies with its process (kill -9), and readers (`evaluate`) never take it."""

import errno
import fcntl
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from support import pinned_config
from test_resume import read_rows, rewind, without

from jaxlander.api.training import train
from jaxlander.config import Execution
from jaxlander.runtime import checkpoint, rundir
from jaxlander.runtime.rundir import RunDirLocked, run_lock

TESTS = Path(__file__).parent


def cli(*args):
    env = dict(os.environ, JAX_PLATFORMS="cpu", PYTHONPATH=str(TESTS) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.Popen(
        [sys.executable, "-m", "jaxlander.cli", *map(str, args)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )


def test_a_second_holder_is_refused_at_once_naming_the_pid(tmp_path):
    with run_lock(tmp_path):
        assert rundir.holder(tmp_path) == os.getpid()
        with pytest.raises(RunDirLocked) as caught:  # flock: a second open of the file conflicts too
            with run_lock(tmp_path):
                pass
    assert str(tmp_path) in str(caught.value) and f"process {os.getpid()}" in str(caught.value)
    with run_lock(tmp_path):  # released on leaving the block
        pass


def test_a_filesystem_without_flock_warns_once_and_goes_on(tmp_path, monkeypatch, capsys):
    def no_locks(fd, op):
        raise OSError(errno.ENOLCK, "No locks available")

    monkeypatch.setattr(fcntl, "flock", no_locks)
    with run_lock(tmp_path):
        ran = True
    err = capsys.readouterr().err
    assert ran and err.count("\n") == 1 and "without a working file lock" in err and str(tmp_path) in err


@pytest.mark.slow  # two CLI processes starting JAX at once: ~20 s on this loaded 2-core machine
def test_two_concurrent_resumes_one_trains_the_other_exits_2(tmp_path):
    cfg = pinned_config(
        buffer_size=5000, learning_starts=100, batch_size=32, hidden=(16,), total_steps=1500, log_every=500
    )
    train(cfg, out=tmp_path / "run", execution=Execution(checkpoint_every=500, keep_checkpoints=10))
    rewind(tmp_path / "run", tmp_path / "copy", 500)  # killed after its first checkpoint
    procs = [cli("train", "--resume", tmp_path / "copy", "--no-progress", "--no-pin-cpu") for _ in range(2)]
    started = time.time()
    while all(p.poll() is None for p in procs):
        assert time.time() - started < 60
        time.sleep(0.01)
    loser = next(p for p in procs if p.poll() is not None)
    winner = procs[1 - procs.index(loser)]
    refused_after = time.time() - started
    out, err = loser.communicate()
    assert winner.poll() is None, "the refused resume must exit before the other finishes"
    w_out, w_err = winner.communicate(timeout=120)
    assert winner.returncode == 0, w_err
    assert loser.returncode == 2 and err.count("\n") == 1, err
    assert str(tmp_path / "copy") in err and f"process {winner.pid}" in err and "Traceback" not in err
    assert refused_after < 20
    episodes = read_rows(tmp_path / "copy", "episodes.csv")
    assert [int(r["episode"]) for r in episodes] == list(range(1, len(episodes) + 1))
    assert without(episodes, "wall_s") == without(read_rows(tmp_path / "run", "episodes.csv"), "wall_s")


@pytest.mark.slow
def test_evaluate_reads_while_training_and_kill_9_frees_the_lock(tmp_path):
    run = tmp_path / "run"
    proc = cli(
        "train",
        "--env-id",
        "CartPole-v1",
        "--preset",
        "report",
        "--buffer-size",
        "20000",
        "--hidden",
        "16",
        "--total-steps",
        "200000",
        "--checkpoint-every",
        "200",
        "--eval-episodes",
        "0",
        "--no-progress",
        "--out",
        run,
    )
    started = time.time()
    while not checkpoint.checkpoints(run) or rundir.holder(run) != proc.pid:
        assert proc.poll() is None and time.time() - started < 60, proc.communicate()
        time.sleep(0.05)
    ev = subprocess.run(
        [sys.executable, "-m", "jaxlander.cli", "evaluate", run, "--episodes", "2"],
        capture_output=True,
        text=True,
        timeout=60,
        env=dict(os.environ, JAX_PLATFORMS="cpu"),
    )
    assert ev.returncode == 0, ev.stderr
    assert json.loads(ev.stdout)["agents"][0]["seed"] == 0
    assert proc.poll() is None  # still training: evaluate did not wait for it, nor stop it
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    with run_lock(run):  # free at once: the kernel dropped it with the process
        pass

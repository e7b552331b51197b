"""Stop signals and children that follow their launcher (system/lifeline.py), a lock's live holder
(runtime/rundir.py's held_by) and a run's own leftover shard (study/leftovers.py): each in a child
process without JAX."""

import os
import signal
import subprocess
import sys
import time

import pytest

from jaxlander.runtime import rundir
from jaxlander.study import leftovers
from jaxlander.system import lifeline

CHILD = [sys.executable, "-c"]


def test_sighup_is_a_stop_signal_unless_ignored():
    assert signal.SIGHUP in lifeline.stop_signals()
    old = signal.signal(signal.SIGHUP, signal.SIG_IGN)  # as nohup leaves it
    try:
        assert lifeline.stop_signals() == (signal.SIGINT, signal.SIGTERM, signal.SIGUSR2)
    finally:
        signal.signal(signal.SIGHUP, old)


def test_child_env_names_this_process_and_follow_launcher_takes_it_out():
    env = lifeline.child_env({"A": "1"})
    assert env == {"A": "1", lifeline.ENV: str(os.getpid())}
    assert lifeline.follow_launcher({}) is None  # no launcher: nothing to follow
    environ = {lifeline.ENV: "not a pid"}
    assert lifeline.follow_launcher(environ) is None and environ == {}  # taken out all the same


@pytest.mark.parametrize("how", ["follow_launcher({lifeline.ENV: '1'})", "_watch(1, every=0.05)"])
def test_a_child_whose_launcher_is_already_gone_gets_sigterm(how):
    # pid 1 is never this child's parent: the launcher died before the child could ask.
    code = f"import time; from jaxlander.system import lifeline; lifeline.{how}; time.sleep(20)"
    done = subprocess.run([*CHILD, code], timeout=20)
    assert done.returncode == -signal.SIGTERM


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
def test_a_launcher_killed_with_sigkill_takes_its_child_with_it(tmp_path):
    # The launcher starts a child with child_env and is killed; the child gets SIGTERM and says so.
    child = (
        "import signal, sys, time; from jaxlander.system import lifeline; "
        "signal.signal(signal.SIGTERM, lambda *a: (print('stop', flush=True), sys.exit(7))); "
        "print(lifeline.follow_launcher(), flush=True); time.sleep(20)"
    )
    out = tmp_path / "child.txt"
    launcher = (
        "import subprocess, sys, time; from jaxlander.system import lifeline; "
        f"p = subprocess.Popen([sys.executable, '-c', {child!r}], env=lifeline.child_env(), "
        f"stdout=open({str(out)!r}, 'w')); print(p.pid, flush=True); time.sleep(20)"
    )
    p = subprocess.Popen([*CHILD, launcher], stdout=subprocess.PIPE, text=True)
    pid = int(p.stdout.readline())
    deadline = time.monotonic() + 10
    while "pdeathsig" not in out.read_text() and time.monotonic() < deadline:
        time.sleep(0.01)
    p.kill()
    p.wait()
    while _alive(pid) and time.monotonic() < deadline:
        time.sleep(0.01)
    assert not _alive(pid) and out.read_text().split() == ["pdeathsig", "stop"]


def _alive(pid: int) -> bool:
    try:
        state = open(f"/proc/{pid}/stat").read().rpartition(")")[2].split()[0]
    except FileNotFoundError:
        return False
    return state != "Z"


def _holding(run_dir, *argv):
    """A child holding run_dir's lock, its argv ending in `argv`; returns it once it holds."""
    code = (
        "import sys, time; from jaxlander.runtime import rundir\n"
        f"with rundir.run_lock({str(run_dir)!r}):\n print('held', flush=True); time.sleep(20)"
    )
    p = subprocess.Popen([*CHILD, code, *argv], stdout=subprocess.PIPE, text=True)
    assert p.stdout.readline().strip() == "held"
    return p


def test_held_by_names_a_live_holder_only(tmp_path):
    assert rundir.held_by(tmp_path) is None  # no lock file
    p = _holding(tmp_path)
    try:
        assert rundir.held_by(tmp_path) == p.pid
    finally:
        p.kill()
        p.wait()
    assert rundir.held_by(tmp_path) is None and rundir.holder(tmp_path) == p.pid  # a pid left, no holder


def test_a_shard_of_this_run_is_told_from_another_command(tmp_path):
    out = tmp_path / "study"
    (out / "shards" / "1").mkdir(parents=True)
    ours = _holding(out / "shards" / "1", "jaxlander", "train", "--resume", str(out), "--shard", "1/2")
    try:
        assert leftovers.runs_shard(ours.pid, out, 1, 2)
        assert not leftovers.runs_shard(ours.pid, out, 0, 2)  # another shard
        assert not leftovers.runs_shard(ours.pid, tmp_path / "other", 1, 2)  # another study
        assert not leftovers.runs_shard(os.getpid(), out, 1, 2)  # not a jaxlander train at all
    finally:
        ours.kill()
        ours.wait()


LEFTOVER = """
import json, os, sys, time
from jaxlander.runtime import heartbeat, rundir
run_dir, hold = sys.argv[1], float(sys.argv[2])
with rundir.run_lock(run_dir):
    beat = {"pid": os.getpid(), "host": "h", "seq": 1, "phase": "checkpointing"}
    open(os.path.join(run_dir, heartbeat.FILE), "w").write(json.dumps(beat))
    print("held", flush=True)
    time.sleep(hold)
"""


def _leftover(out, hold: float):
    """A process that looks like shard 1/2 of the study in `out` left by a killed launcher: it holds
    the shard's lock, its heartbeat names it, in its save, for `hold` seconds."""
    argv = ["jaxlander", "train", "--resume", str(out), "--shard", "1/2"]
    p = subprocess.Popen([*CHILD, LEFTOVER, str(out / "shards" / "1"), str(hold), *argv], stdout=subprocess.PIPE)
    assert p.stdout.readline().strip() == b"held"
    return p


@pytest.mark.parametrize("hold, limit, killed", [(0.3, 10.0, False), (60.0, 1.0, True)])
def test_a_resume_waits_for_its_runs_leftover_shard_up_to_its_phases_budget(tmp_path, capsys, hold, limit, killed):
    from jaxlander.runtime import shards
    from jaxlander.study.options import Launch

    out = tmp_path / "study"
    (out / "shards" / "1").mkdir(parents=True)
    study = shards.Study(out, None, ((0,), (1,)))
    p = _leftover(out, hold)
    try:
        t0 = time.monotonic()
        leftovers.wait_for(study, 0, Launch(stall_timeout=limit))  # shard 0 is nobody's: nothing to wait for
        assert capsys.readouterr().out == ""
        leftovers.wait_for(study, 1, Launch(stall_timeout=limit), poll=0.05)
        waited = time.monotonic() - t0
        assert rundir.held_by(out / "shards" / "1") is None  # it let go, of itself or killed
    finally:
        p.kill()
        p.wait()
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == (
        f"jaxlander: shard 1/2 is still held by pid {p.pid}, its own process left by an earlier launcher "
        f"(checkpointing); waiting up to {limit:g} s for it to stop"
    )
    if killed:  # held on past the budget: killed as a stalled shard is (its stacks asked for first)
        assert len(lines) == 2 and lines[1].endswith("killed, continuing from its newest checkpoint"), lines
        assert limit <= waited < 20.0
    else:
        assert len(lines) == 1 and waited < limit, (lines, waited)


def test_async_sub_env_workers_ignore_the_stop_signals_their_run_handles():
    """A group-wide Ctrl-C or SIGTERM reaches the workers too: they keep serving, so the run's
    checkpoint can still snapshot its sub-envs through them."""
    from jaxlander.envs.vector import make_vector_env, snapshot

    envs = make_vector_env("CartPole-v1", 2, async_envs=True)
    try:
        envs.reset(seed=0)
        for p in envs.processes:
            for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP, signal.SIGUSR2):
                os.kill(p.pid, s)
        time.sleep(0.5)
        assert all(p.is_alive() for p in envs.processes)
        envs.step([0, 1])
        assert len(snapshot(envs)) == 2
    finally:
        envs.close()


@pytest.mark.slow
def test_ctrl_c_to_the_process_group_of_an_async_envs_run_saves_a_checkpoint(tmp_path):
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "jaxlander.cli", "train", "--env-id", "CartPole-v1", "--seeds", "0"]
    cmd += ["--num-envs", "2", "--async-envs", "--total-steps", "500000", "--learning-starts", "100"]
    p = subprocess.Popen(
        [*cmd, "--out", str(out), "--no-progress"], start_new_session=True, text=True, stderr=subprocess.PIPE
    )
    try:
        deadline = time.monotonic() + 300
        while not (out / "metrics.csv").exists() and time.monotonic() < deadline and p.poll() is None:
            time.sleep(0.5)
        os.killpg(p.pid, signal.SIGINT)  # the terminal's Ctrl-C: the run and its env workers at once
        _, err = p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
    assert p.returncode == 130, err[-2000:]
    last = err.strip().splitlines()[-1]
    assert last.startswith("jaxlander: interrupted by SIGINT: checkpoint saved to"), err[-2000:]
    assert last.endswith(f"continue with: jaxlander train --resume {out}")
    assert "Traceback" not in err

"""No orphans and no lost hang-up (system/lifeline.py, study/leftovers.py), on the tiny study of
study_support.py, each stop driven by events (heartbeats, checkpoints, log lines; every training
process held past its first checkpoint until the stop is sent, stall_site/), then resumed
and compared bit for bit with the uninterrupted run: kill -9 of the launcher alone leaves no live
shard within the stall budget; SIGHUP to the whole process group, to the launcher alone and to a
one-learner run is exit 129 with a checkpoint at the signal, and so is a closed terminal (a pty);
under nohup SIGHUP changes nothing; a resume started while an orphan is still saving waits for
it; `--resume --lr` on a finished run is refused with exit 2 (an execution flag there is "nothing
to resume", exit 0)."""

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from study_support import STUDY, TESTS, assert_same_results, cli_env, reference, run_cli  # noqa: F401

from jaxlander.runtime import checkpoint, heartbeat

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(not hasattr(os, "killpg") or not sys.platform.startswith("linux"), reason="Linux signals"),
]
CONTINUE = "continue with: jaxlander train --resume"
STALL_S = 60  # the stall budget the launchers here run with (--stall-timeout)


def launch(*args, log: Path, env=None, nohup=False) -> subprocess.Popen:
    """`jaxlander ARGS` as the leader of a process group of its own (a terminal's session), its
    output in `log`; nohup: started as `nohup` starts it (SIGHUP ignored)."""
    head = ["nohup"] if nohup else []
    with open(log, "w") as f:
        return subprocess.Popen(
            [*head, sys.executable, "-m", "jaxlander.cli", *map(str, args)],
            stdout=f,
            stderr=subprocess.STDOUT,
            env=env or cli_env(),
            start_new_session=True,
        )


def study_args(out: Path) -> list:
    return ["train", *STUDY, "--shards", "2", "--out", out, "--stall-timeout", STALL_S]


def held_env(hold: Path, **extra) -> dict:
    """A CLI child's environment in which every training process holds once past its first
    checkpoint until `hold`.go exists (JAXLANDER_TEST_HOLD, stall_site/sitecustomize.py)."""
    path = os.pathsep.join([str(TESTS / "stall_site"), cli_env()["PYTHONPATH"]])
    return cli_env(PYTHONPATH=path, JAXLANDER_TEST_HOLD=str(hold), **extra)


def training(run_dirs: list, proc, log: Path, hold: Path) -> list:
    """Once every run dir in `run_dirs` holds mid-training (its process launched with
    held_env(hold)) with a checkpoint: their beats. Release them with release(hold)."""
    deadline = time.monotonic() + 600
    while (hold.read_text().count("\n") if hold.exists() else 0) < len(run_dirs):
        assert proc.poll() is None, log.read_text()
        assert time.monotonic() < deadline, f"no process held: {log.read_text()}"
        time.sleep(0.005)
    beats = [heartbeat.read(d) for d in run_dirs]
    assert all(b["phase"] == "training" and checkpoint.checkpoints(d) for b, d in zip(beats, run_dirs)), beats
    assert not any((d / "summary.json").exists() for d in run_dirs), "a run finished before the signal"
    return beats


def release(hold: Path) -> None:
    Path(f"{hold}.go").touch()


def shard_dirs(out: Path) -> list:
    return [out / "shards" / str(i) for i in range(2)]


def alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rpartition(")")[2].split()[0]
    except FileNotFoundError:
        return False
    return state != "Z"


def gone_within(pids: list, seconds: float) -> float:
    """Seconds until none of `pids` is alive (fails past `seconds`)."""
    t0 = time.monotonic()
    while any(alive(p) for p in pids):
        assert time.monotonic() - t0 < seconds, f"still alive after {seconds} s: {[p for p in pids if alive(p)]}"
        time.sleep(0.05)
    return time.monotonic() - t0


def stop_lines(text: str) -> list:
    return [line for line in text.splitlines() if line.startswith("jaxlander: interrupted by")]


def resume_identical(out: Path, reference: Path, env=None):
    p = run_cli("train", "--resume", out, env=env)
    assert p.returncode == 0, p.stdout + p.stderr
    assert_same_results(out, reference)
    return p


def test_kill_9_of_the_launcher_alone_leaves_no_live_shard_and_the_resume_is_identical(reference, tmp_path):
    out, log, hold = tmp_path / "study", tmp_path / "launcher.log", tmp_path / "held"
    proc = launch(*study_args(out), log=log, env=held_env(hold))
    beats = training(shard_dirs(out), proc, log, hold)
    os.kill(proc.pid, signal.SIGKILL)  # the launcher only; its shards are told by the kernel
    proc.wait()
    release(hold)
    gone_within([b["pid"] for b in beats], STALL_S)
    for i in range(2):  # each saved at the stop request it sent itself, then stopped
        assert not (shard_dirs(out)[i] / "summary.json").exists()
        (line,) = stop_lines((out / "launch" / f"{i}.log").read_text())
        assert line.startswith("jaxlander: interrupted by SIGTERM: checkpoint saved to"), line
    resume_identical(out, reference)


@pytest.mark.parametrize("to", ["group", "launcher"])
def test_sighup_stops_a_study_with_a_checkpoint_and_exit_129(reference, tmp_path, to):
    out, log, hold = tmp_path / "study", tmp_path / "launcher.log", tmp_path / "held"
    proc = launch(*study_args(out), log=log, env=held_env(hold))
    beats = training(shard_dirs(out), proc, log, hold)
    if to == "group":  # a closed terminal: the launcher and every shard get it, and the launcher forwards it
        os.killpg(proc.pid, signal.SIGHUP)
    else:
        os.kill(proc.pid, signal.SIGHUP)
    release(hold)
    assert proc.wait(timeout=300) == 128 + signal.SIGHUP, log.read_text()
    (line,) = stop_lines(log.read_text())
    assert line == f"jaxlander: interrupted by SIGHUP; the shards saved checkpoints; {CONTINUE} {out}", line
    gone_within([b["pid"] for b in beats], 30)
    for i, beat in enumerate(beats):  # once each, with a checkpoint past what it had trained when signalled
        (stopped,) = stop_lines((out / "launch" / f"{i}.log").read_text())
        assert stopped.startswith("jaxlander: interrupted by SIGHUP: checkpoint saved to"), stopped
        assert int(checkpoint.checkpoints(shard_dirs(out)[i])[0].name.split("-")[1]) >= beat["env_steps"]
    resume_identical(out, reference)


def test_sighup_stops_a_one_learner_run_and_its_env_worker_waits_for_the_save(reference, tmp_path):
    out, log, hold = tmp_path / "run", tmp_path / "run.log", tmp_path / "held"
    # --max-live 2: one learner, its envs in a worker
    proc = launch("train", *STUDY, "--out", out, log=log, env=held_env(hold))
    (beat,) = training([out], proc, log, hold)
    os.killpg(proc.pid, signal.SIGHUP)  # the env worker gets it too, and ignores it
    release(hold)
    assert proc.wait(timeout=300) == 128 + signal.SIGHUP, log.read_text()
    (line,) = stop_lines(log.read_text())
    assert line.startswith("jaxlander: interrupted by SIGHUP: checkpoint saved to") and "--resume" in line, line
    assert int(checkpoint.checkpoints(out)[0].name.split("-")[1]) >= beat["env_steps"]
    resume_identical(out, reference)


@pytest.mark.skipif(shutil.which("nohup") is None, reason="needs nohup")
def test_under_nohup_sighup_changes_nothing(reference, tmp_path):
    out, log, hold = tmp_path / "study", tmp_path / "launcher.log", tmp_path / "held"
    proc = launch(*study_args(out), log=log, env=held_env(hold), nohup=True)
    training(shard_dirs(out), proc, log, hold)
    os.killpg(proc.pid, signal.SIGHUP)
    release(hold)
    assert proc.wait(timeout=600) == 0, log.read_text()
    texts = [log.read_text()] + [(out / "launch" / f"{i}.log").read_text() for i in range(2)]
    assert not any(stop_lines(t) for t in texts), texts
    assert_same_results(out, reference)


def test_a_resume_started_while_an_orphan_is_saving_waits_for_it(reference, tmp_path):
    out, log, marker, hold = tmp_path / "study", tmp_path / "launcher.log", tmp_path / "saving", tmp_path / "held"
    # an orphan's save lasts until marker.go exists, at most STALL_S - 10 (stall_site/sitecustomize.py)
    env = held_env(hold, JAXLANDER_TEST_SLOW_ORPHAN=f"{STALL_S - 10}:{marker}")
    proc = launch(*study_args(out), log=log, env=env)
    beats = training(shard_dirs(out), proc, log, hold)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    release(hold)
    deadline = time.monotonic() + STALL_S
    while not (marker.exists() and marker.read_text()):  # an orphan is in its save
        assert time.monotonic() < deadline, "no orphan began to save"
        time.sleep(0.01)
    saving = int(marker.read_text().split()[0])
    assert alive(saving) and saving in [b["pid"] for b in beats]
    resume_log = tmp_path / "resume.log"
    again = launch("train", "--resume", out, log=resume_log, env=env)
    while "is still held by pid" not in resume_log.read_text():  # the resume found an orphan saving
        assert again.poll() is None and alive(saving), resume_log.read_text()
        time.sleep(0.01)
    Path(f"{marker}.go").touch()  # the orphans' saves end now
    assert again.wait(timeout=600) == 0, resume_log.read_text()
    text, orphans = resume_log.read_text(), {int(pid) for pid in marker.read_text().split()}
    waited = [line for line in text.splitlines() if "is still held by pid" in line]
    assert waited and all(
        any(f"pid {pid}, its own process left by an earlier launcher (checkpointing)" in w for pid in orphans)
        for w in waited
    ), text
    assert "killed" not in text  # each stopped of itself, within its budget
    assert_same_results(out, reference)


def test_resume_of_a_finished_run_refuses_a_differing_flag_and_ignores_an_execution_flag(reference, tmp_path):
    run = tmp_path / "run"
    shutil.copytree(reference, run)
    p = run_cli("train", "--resume", run, "--lr", "0.5")
    assert p.returncode == 2 and p.stderr.count("\n") == 1, p.stdout + p.stderr
    assert p.stderr.startswith("jaxlander: error: --lr 0.5 differs from the run's 0.001 0.003"), p.stderr
    p = run_cli("train", "--resume", run, "--no-pin-cpu")
    assert p.returncode == 0 and "nothing to resume" in p.stdout, p.stdout + p.stderr


@pytest.mark.skipif(shutil.which("setsid") is None, reason="needs setsid")
def test_a_closed_terminal_stops_a_one_learner_run_with_a_checkpoint(reference, tmp_path):
    # The run on a terminal of its own (a pty, its controlling terminal, a progress bar on it): the
    # terminal goes away (its master is closed), so the kernel hangs up the session, and every
    # write to the terminal fails from then on.
    import pty
    import select

    out = tmp_path / "run"
    master, slave = pty.openpty()
    args = [a for a in STUDY if a != "--no-progress"]
    proc = subprocess.Popen(  # setsid -c: a session of its own, the pty (its stdin) its controlling terminal
        ["setsid", "-c", sys.executable, "-m", "jaxlander.cli", "train", *args, "--out", str(out)],
        stdin=slave,
        stdout=slave,
        stderr=slave,
        env=cli_env(),
    )
    os.close(slave)
    shown, deadline = b"", time.monotonic() + 600
    while True:
        if select.select([master], [], [], 0.01)[0]:
            shown += os.read(master, 1 << 16)  # read what it shows, as a terminal does
        beat = heartbeat.read(out) if out.is_dir() else None
        if beat and beat["phase"] == "training" and checkpoint.checkpoints(out):
            break
        assert proc.poll() is None and time.monotonic() < deadline, shown.decode(errors="replace")[-3000:]
    os.close(master)
    assert proc.wait(timeout=300) == 128 + signal.SIGHUP
    assert not (out / "summary.json").exists()
    assert int(checkpoint.checkpoints(out)[0].name.split("-")[1]) >= beat["env_steps"]
    resume_identical(out, reference)

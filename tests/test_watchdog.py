"""The stall watchdog (study/watchdog.py): its decision per phase and budget and whose beats count,
without processes; asking a process for its stacks and killing it; bad timeouts refused in one
line. Slow: a shard of a local study stopped by SIGSTOP, one hanging in its compile, and one that
stalls past --retries, each killed and retried (or the study stopped, then resumed), the merged
study equal to the uninterrupted one bit for bit (study_support.py). The Ray launcher's twin of
the SIGSTOP test is in test_ray_shards.py.

The hangs are planted from outside the library: tests/stall_site/sitecustomize.py, on the
PYTHONPATH of these tests' children only."""

import json
import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest
from study_support import (  # noqa: F401
    STUDY,
    TESTS,
    assert_same_results,
    cli_env,
    reference,
    run_cli,
    start_cli,
    stop_shard_while_it_trains,
)

from jaxlander import cli
from jaxlander.runtime import heartbeat, shards
from jaxlander.study import watchdog
from jaxlander.study.watchdog import Watch, budget, stalled

# Small budgets for tiny studies: a CartPole shard beats every second as it trains; a process
# starts (imports JAX) and compiles its step in a few seconds here, in under 20 under load.
TIMEOUTS = ["--stall-timeout", "8", "--compile-timeout", "30"]


def beat(run_dir, pid=4242, seq=1, phase="training", **more):
    (run_dir / heartbeat.FILE).write_text(
        json.dumps({"pid": pid, "host": "h", "seq": seq, "phase": phase, "what": None, "env_steps": 100, **more})
    )


# ---- the decision, without processes --------------------------------------------------------------


@pytest.mark.parametrize(
    "phase, silent, expected",
    [
        ("training", 9.0, None),
        ("training", 11.0, 10.0),
        ("evaluating", 11.0, 10.0),
        ("checkpointing", 11.0, 10.0),
        ("compiling", 11.0, None),
        ("compiling", 61.0, 60.0),
        ("starting", 59.0, None),
        ("starting", 61.0, 60.0),
    ],
)
def test_a_beat_is_stale_past_its_phases_budget(phase, silent, expected):
    found = stalled(
        {"pid": 7, "seq": 3, "phase": phase, "env_steps": 500},
        seen_at=100.0,
        now=100.0 + silent,
        stall_timeout=10.0,
        compile_timeout=60.0,
        shard=1,
    )
    assert (found and found.limit_s) == expected
    if found:
        assert (found.shard, found.pid, found.phase, found.env_steps) == (1, 7, phase, 500)
        said = f"no heartbeat for {silent:.1f} s (limit {expected:g} s) while {phase}, at env step 500"
        assert found.describe() == said


def test_no_beat_yet_is_a_start_and_the_budgets_are_by_phase():
    assert stalled(None, 0.0, 59.0, 10.0, 60.0) is None
    assert stalled(None, 0.0, 61.0, 10.0, 60.0).phase == "starting"
    assert [budget(p, 10.0, 60.0) for p in heartbeat.PHASES] == [60.0, 60.0, 10.0, 10.0, 10.0]
    stall = stalled({"pid": 1, "seq": 1, "phase": "compiling", "what": "jit(_step)"}, 0.0, 61.0, 10.0, 60.0)
    assert stall.describe() == "no heartbeat for 61.0 s (limit 60 s) while compiling jit(_step)"


def test_a_local_watch_counts_only_its_own_processs_beats(tmp_path):
    beat(tmp_path, pid=1, seq=9)  # an earlier attempt's last beat
    w = Watch(0, tmp_path, started=0.0, pid=2)
    assert w.check(5.0, 10.0, 30.0) is None
    assert w.check(31.0, 10.0, 30.0).phase == "starting"  # timed from its start: no beat of its own yet
    beat(tmp_path, pid=2, seq=1)
    assert w.check(32.0, 10.0, 30.0) is None  # its first beat, seen now
    assert w.check(41.0, 10.0, 30.0) is None
    stall = w.check(42.5, 10.0, 30.0)
    assert (stall.pid, stall.phase, round(stall.silent_s, 1)) == (2, "training", 10.5)
    beat(tmp_path, pid=2, seq=2)
    assert w.check(43.0, 10.0, 30.0) is None  # a new beat restarts the silence


def test_a_ray_watch_waits_for_a_beat_newer_than_its_submission(tmp_path):
    beat(tmp_path, pid=1, seq=9)
    w = Watch(0, tmp_path, started=0.0)  # a Ray task: its pid is not known, it may wait for a node
    assert w.check(1000.0, 10.0, 30.0) is None  # the earlier attempt's beat is not its own
    beat(tmp_path, pid=5, seq=1, phase="compiling")
    assert w.check(1001.0, 10.0, 30.0) is None
    assert w.check(1031.5, 10.0, 30.0).pid == 5


def test_a_ray_watch_times_a_silent_start_from_its_tasks_start_on_its_node(tmp_path):
    marker = tmp_path / "0.task.json"
    marker.write_text(json.dumps({"pid": 1, "host": "h", "seq": 1}))  # an earlier task's start
    w = Watch(0, tmp_path, started=0.0, start_marker=marker)
    assert w.check(1000.0, 10.0, 30.0) is None  # queued for a node: not judged, however long
    marker.write_text(json.dumps({"pid": 7, "host": "node7", "seq": 2}))  # this attempt starts on its node
    assert w.check(1001.0, 10.0, 30.0) is None
    stall = w.check(1031.5, 10.0, 30.0)  # silent since its start past the compile budget: hung in its start
    assert (stall.phase, stall.pid, stall.host, stall.limit_s) == ("starting", 7, "node7", 30.0)
    beat(tmp_path, pid=7, seq=1, phase="training")  # once it beats, its beats are what count
    assert w.check(1032.0, 10.0, 30.0) is None
    assert w.check(1042.5, 10.0, 30.0).phase == "training"


# ---- stacks and the kill -----------------------------------------------------------------------------

CHILD = textwrap.dedent("""
    import faulthandler, signal, sys, time
    log = open(sys.argv[1], "a")
    faulthandler.register(signal.SIGUSR1, file=log, all_threads=True)
    def stuck_in_a_compile():
        print("ready", flush=True)
        time.sleep(600)
    stuck_in_a_compile()
""")


def child(log):
    p = subprocess.Popen([sys.executable, "-c", CHILD, str(log)], stdout=subprocess.PIPE, text=True)
    assert p.stdout.readline() == "ready\n"
    return p


def test_a_stalled_process_writes_its_stacks_then_is_killed(tmp_path):
    log = tmp_path / "0.log"
    p = child(log)
    note = watchdog.dump_and_kill(p.pid, str(log), "jaxlander: watchdog: shard 0/2 stalled")
    assert p.wait(timeout=10) == -signal.SIGKILL
    assert note == f"its stacks are in {log}"
    text = log.read_text()
    header, states = text.index("jaxlander: watchdog: shard 0/2 stalled"), text.index(" threads, nice ")
    assert header < states < text.index("stuck_in_a_compile")
    assert "'python'" in text or "state S" in text  # a thread's line: name, state, wait channel, CPU


def test_a_stopped_process_is_killed_without_waiting_for_stacks(tmp_path):
    log = tmp_path / "0.log"
    p = child(log)
    os.kill(p.pid, signal.SIGSTOP)
    while watchdog.process_state(p.pid) != "T":
        time.sleep(0.01)
    t = time.monotonic()
    note = watchdog.dump_and_kill(p.pid, str(log), "header")
    assert time.monotonic() - t < 1.0 and "stopped (SIGSTOP" in note
    assert p.wait(timeout=10) == -signal.SIGKILL
    assert watchdog.dump_and_kill(p.pid, str(log), "header") == "it had exited"


@pytest.mark.parametrize(
    "args, fragment",
    [
        (["--stall-timeout", "0"], "--stall-timeout must be > 0 seconds, got 0"),
        (["--compile-timeout", "-5"], "--compile-timeout must be > 0 seconds, got -5"),
        (["--stall-timeout", "nan"], "--stall-timeout must be > 0 seconds, got nan"),
        (["--max-retries", "-1"], "--retries (--max-retries) must be >= 0, got -1"),
    ],
)
def test_bad_watchdog_flags_are_one_line(tmp_path, capsys, args, fragment):
    out = tmp_path / "study"
    code = cli.main(["train", *STUDY, "--shards", "2", *args, "--out", str(out), "--no-pin-cpu"])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and fragment in err, err
    assert not out.exists()


def test_the_watchdog_flags_are_the_launchers(tmp_path, capsys):
    code = cli.main(
        ["train", *STUDY, "--shard", "0/2", "--stall-timeout", "5", "--out", str(tmp_path / "s"), "--no-pin-cpu"]
    )
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "--stall-timeout" in err and "--shards N" in err, err


# ---- studies that stall --------------------------------------------------------------------------------


def stall_env(where: str, marker, times: int = 1) -> dict:
    """A child environment that plants stall_site's fault in shard 1/2's process (`where`: compile
    or train), `times` times, with stall_site's stand-in gdb first on its PATH."""
    site = str(TESTS / "stall_site")  # its sitecustomize.py, and a stand-in gdb
    return cli_env(
        PYTHONPATH=os.pathsep.join([site, cli_env()["PYTHONPATH"]]),
        PATH=os.pathsep.join([site, os.environ.get("PATH", "")]),
        JAXLANDER_TEST_STALL=f"1/2:{where}:{marker}",
        JAXLANDER_TEST_STALLS=str(times),
    )


def stall_lines(text: str, i: int = 1) -> list:
    return [line for line in text.splitlines() if line.startswith(f"jaxlander: shard {i}/2 stalled")]


@pytest.mark.slow
def test_a_stopped_shard_is_killed_and_retried_by_the_local_launcher(reference, tmp_path):
    out, log = tmp_path / "study", tmp_path / "launcher.log"
    proc = start_cli("train", *STUDY, "--shards", "2", "--out", out, *TIMEOUTS, log=log)
    stopped = stop_shard_while_it_trains(out, 1, proc, log)
    assert proc.wait(timeout=600) == 0, log.read_text()
    (line,) = stall_lines(log.read_text())
    assert "(limit 8 s) while" in line and f"pid {stopped['pid']};" in line, line
    assert "it was stopped (SIGSTOP" in line and "restarting it from its newest checkpoint (retry 1 of 3)" in line
    tries = shards.attempts(shards.open_study(out), 1)
    assert [t["pid"] for t in tries][:1] == [stopped["pid"]] and len(tries) == 2 and tries[1]["resumes_from"]
    assert_same_results(out, reference)


@pytest.mark.slow
def test_a_shard_hung_in_its_compile_is_killed_with_its_stacks_and_retried(reference, tmp_path):
    out, log, marker = tmp_path / "study", tmp_path / "launcher.log", tmp_path / "hung"
    proc = start_cli(
        "train",
        *STUDY,
        "--shards",
        "2",
        "--out",
        out,
        "--stall-timeout",
        "8",
        "--compile-timeout",
        "15",
        "--max-retries",
        "1",
        log=log,
        env=stall_env("compile", marker),
    )
    assert proc.wait(timeout=600) == 0, log.read_text()
    (line,) = stall_lines(log.read_text())
    hung = int(marker.read_text())
    assert "(limit 15 s) while compiling jit(_step);" in line and f"pid {hung};" in line, line
    assert f"its stacks are in {out / 'launch' / '1.log'}" in line and "(retry 1 of 1)" in line, line
    stacks = (out / "launch" / "1.log").read_text()
    header = stacks.index(f"jaxlander: watchdog: shard 1/2 (pid {hung}) stalled")
    assert "hanging_compile" in stacks[header:] and "Current thread" in stacks[header:]  # the main thread's stack
    assert " threads, nice " in stacks[header:] and "waiting in" in stacks[header:]  # each thread's state, from /proc
    # A compile's hang is in XLA's threads: their native stacks too (stall_site's stand-in gdb).
    assert "(native ones too)" in line and f"fake gdb: -batch -nx -p {hung} -ex thread apply all bt" in stacks
    assert_same_results(out, reference)


@pytest.mark.slow
def test_a_shard_stalling_past_the_retries_stops_the_study_and_resume_finishes_it(reference, tmp_path):
    out, marker = tmp_path / "study", tmp_path / "hung"
    p = run_cli(
        "train",
        *STUDY,
        "--shards",
        "2",
        "--out",
        out,
        "--stall-timeout",
        "6",
        "--compile-timeout",
        "30",
        "--retries",
        "1",
        env=stall_env("train", marker, times=2),
    )
    assert p.returncode == 1, p.stdout + p.stderr
    assert p.stderr.count("\n") == 1, p.stderr
    assert p.stderr.startswith("jaxlander: error: shard 1 stalled past --retries"), p.stderr
    assert f"the others are kept; continue with: jaxlander train --resume {out}" in p.stderr
    first, second = stall_lines(p.stdout)
    assert "(limit 6 s) while training, at env step" in first and "(retry 1 of 1)" in first, first
    assert "no retries left (1 used)" in second, second
    assert (out / "shards" / "0" / "summary.json").exists() and not (out / "summary.json").exists()
    p = run_cli("train", "--resume", out)  # without the fault
    assert p.returncode == 0, p.stdout + p.stderr
    assert shards.attempts(shards.open_study(out), 1)[-1]["resumes_from"] is not None
    assert_same_results(out, reference)

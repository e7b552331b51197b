"""A run stopped at any moment resumes exactly: from any checkpoint, after kill -9 (ten times in a
row), after SIGINT or SIGTERM. Faults (an env raising, a diverging agent) stop or freeze cleanly."""

import csv
import glob
import json
import os
import random
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import fake_envs
import jax
import numpy as np
import pytest
from support import pinned_config

from jaxlander import cli
from jaxlander.api.training import resume, train
from jaxlander.config import Execution
from jaxlander.envs import envworker
from jaxlander.runtime import checkpoint

pytestmark = pytest.mark.slow  # each test trains and resumes whole runs (CLI processes, kills, signals)

TESTS = Path(__file__).parent
# A mixed population whose agents stop at different times (so it is compacted mid-run).
MIXED = pinned_config(
    env_id="CartPole-v1",
    buffer_size=5000,
    learning_starts=100,
    batch_size=32,
    hidden=(32, 32),
    seeds=(0, 1, 2),
    total_steps=3000,
    max_episodes=None,
    log_every=400,
    eval_episodes=3,
    variants=(
        (("lr", 1e-3),),
        (("lr", 3e-3), ("target_update", "soft")),
    ),
)
MIXED_CHECKPOINTS = Execution(checkpoint_every=400, keep_checkpoints=100)


def without(rows, *names):
    return [{k: v for k, v in r.items() if k not in names} for r in rows]


def read_rows(run, name):
    with open(run / name, newline="") as f:
        return list(csv.DictReader(f))


def assert_same_run(a: Path, b: Path):
    """Everything but wall-clock times and rates is identical, the final state bit for bit."""
    assert without(read_rows(a, "episodes.csv"), "wall_s") == without(read_rows(b, "episodes.csv"), "wall_s")
    assert without(read_rows(a, "metrics.csv"), "wall_s", "env_steps_per_s") == without(
        read_rows(b, "metrics.csv"), "wall_s", "env_steps_per_s"
    )
    sa, sb = (json.loads((r / "summary.json").read_text()) for r in (a, b))
    assert without(sa["agents"], "solved_wall_s", "started_wall_s") == without(
        sb["agents"], "solved_wall_s", "started_wall_s"
    )
    la, lb = checkpoint.load_latest(a), checkpoint.load_latest(b)
    assert la.path.name == lb.path.name
    for x, y in zip(jax.tree.leaves(la.state), jax.tree.leaves(lb.state)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def rewind(run: Path, to: Path, keep_step: int) -> None:
    """A copy of `run` as it was when checkpoint `keep_step` was the newest (later rows stay in the
    logs, as after a crash: the resume must cut them)."""
    shutil.copytree(run, to)
    (to / "summary.json").unlink()
    for ckpt in checkpoint.checkpoints(to):
        if int(ckpt.name.split("-")[1]) > keep_step:
            shutil.rmtree(ckpt)


# (num_envs, updates_per_step): the report's layout and the default preset's agents x envs one.
LAYOUTS = [
    pytest.param((1, 1), id="1env-1update"),
    pytest.param((4, 4), id="4envs-4updates", marks=pytest.mark.slow),
]  # its reference run: ~23 s


@pytest.fixture(scope="module", params=LAYOUTS)
def reference(tmp_path_factory, request):
    num_envs, updates_per_step = request.param
    run = tmp_path_factory.mktemp("ref") / "run"
    # Agents stop between ~2000 and 3000 steps: compacted 6 -> 3.
    cfg = MIXED.replace(max_episodes=90, num_envs=num_envs, updates_per_step=updates_per_step)
    result = train(cfg, out=run, execution=MIXED_CHECKPOINTS)
    steps = sorted(int(p.name.split("-")[1]) for p in checkpoint.checkpoints(run))
    return run, result, steps


def test_reference_run_compacted(reference):
    run, result, steps = reference
    stops = sorted(r.env_steps for r in result.agents)
    assert stops[2] < stops[-1]  # half the agents stopped before the rest: the program was compacted 6 -> 3
    assert steps[0] < stops[0] and steps[-2] > stops[2]  # resumes start before and after the compaction
    assert len(steps) >= 5


@pytest.mark.parametrize("which", ["first", "middle", "last-before-end"])
def test_resume_from_a_checkpoint_equals_the_uninterrupted_run(reference, tmp_path, which):
    run, _, steps = reference
    step = {"first": steps[0], "middle": steps[len(steps) // 2], "last-before-end": steps[-2]}[which]
    copy = tmp_path / "copy"
    rewind(run, copy, step)
    resume(copy)
    assert_same_run(run, copy)


def test_resume_with_overlap_and_two_envs(tmp_path):
    cfg = pinned_config(
        env_id="CartPole-v1",
        buffer_size=5000,
        learning_starts=100,
        batch_size=32,
        hidden=(16,),
        num_envs=2,
        overlap=True,
        updates_per_step=2,
        total_steps=2000,
        log_every=300,
    )
    train(cfg, out=tmp_path / "run", execution=Execution(checkpoint_every=300, keep_checkpoints=50))
    steps = sorted(int(p.name.split("-")[1]) for p in checkpoint.checkpoints(tmp_path / "run"))
    rewind(tmp_path / "run", tmp_path / "copy", steps[len(steps) // 2])
    resume(tmp_path / "copy")
    assert_same_run(tmp_path / "run", tmp_path / "copy")


def test_resume_with_prioritized_replay_n_step_returns_and_dueling(tmp_path):
    """The sum tree, the n-step windows and the dueling params resume bit for bit."""
    cfg = pinned_config(
        env_id="CartPole-v1",
        buffer_size=3000,
        learning_starts=100,
        batch_size=32,
        hidden=(16,),
        num_envs=2,
        updates_per_step=2,
        total_steps=1200,
        log_every=300,
        seeds=(0, 1),
        prioritized=True,
        n_step=3,
        dueling=True,
    )
    train(cfg, out=tmp_path / "run", execution=Execution(checkpoint_every=300, keep_checkpoints=50))
    steps = sorted(int(p.name.split("-")[1]) for p in checkpoint.checkpoints(tmp_path / "run"))
    rewind(tmp_path / "run", tmp_path / "copy", steps[len(steps) // 2])
    resume(tmp_path / "copy")
    assert_same_run(tmp_path / "run", tmp_path / "copy")


@pytest.mark.parametrize("placement", [True, "worker"])
def test_resume_with_max_live_equals_the_uninterrupted_run(tmp_path, placement):
    """--max-live 2 over 4 agents: checkpoints from before and after waiting agents started (their
    slots, initial states and fresh envs) resume to the same run, in-process and with the worker."""
    if placement == "worker" and not envworker.supported():
        pytest.skip("the env worker needs x86-64 and 2 cores")
    cfg = MIXED.replace(seeds=(0, 1), max_live=2, max_episodes=40, total_steps=2500, eval_episodes=0)
    result = train(
        cfg, out=tmp_path / "run", execution=MIXED_CHECKPOINTS.replace(checkpoint_every=200, pin_cpu=placement)
    )
    started = [r.started_wall_s for r in result.agents]
    assert started[:2] == [0.0, 0.0] and min(started[2:]) > 0  # agents 2 and 3 waited for a slot
    steps = sorted(int(p.name.split("-")[1]) for p in checkpoint.checkpoints(tmp_path / "run"))
    first_stop = min(r.env_steps for r in result.agents[:2])
    for step in (steps[0], [s for s in steps if s > first_stop][0]):
        copy = tmp_path / f"copy{step}"
        rewind(tmp_path / "run", copy, step)
        resume(copy, pin_cpu=placement)
        assert_same_run(tmp_path / "run", copy)


# ---- the CLI, in subprocesses ----------------------------------------------------------------------

CLI_RUN = [
    "--env-id",
    "CartPole-v1",
    "--preset",
    "report",
    "--buffer-size",
    "20000",
    "--hidden",
    "32",
    "32",
    "--total-steps",
    "5000",
    "--checkpoint-every",
    "250",
    "--log-every",
    "100",
    "--eval-episodes",
    "5",
    "--no-stop-when-solved",
    "--no-progress",
]


def cli_env():
    return dict(os.environ, JAX_PLATFORMS="cpu", PYTHONPATH=str(TESTS) + os.pathsep + os.environ.get("PYTHONPATH", ""))


def start(*args):
    return subprocess.Popen(
        [sys.executable, "-m", "jaxlander.cli", *map(str, args)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=cli_env(),
    )


def run_cli(*args, timeout=300):
    return subprocess.run(
        [sys.executable, "-m", "jaxlander.cli", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=timeout,
        env=cli_env(),
    )


def uninterrupted(tmp_path_factory, name, args):
    run = tmp_path_factory.mktemp(name) / "run"
    p = run_cli("train", *args, "--out", run)
    assert p.returncode == 0, p.stderr
    return run


@pytest.fixture(scope="module")
def cli_reference(tmp_path_factory):
    return uninterrupted(tmp_path_factory, "cliref", CLI_RUN)


# Every kill is triggered by an event of the run, never by the clock, so the machine's speed does
# not matter. A kill lands either inside a checkpoint save (tests/faults.py's kill-in-save=n: the
# n-th save of the process SIGKILLs it with its .tmp- directory half written) or while training
# (the test SIGKILLs the process once its m-th new checkpoint is on disk and metrics.csv has then
# grown r more times). A watched process also carries the fault, at its (m + 2)-th save: it cannot
# outrun its kill. So each kill costs at most 3 of the run's 100 checkpoint intervals, and ten of
# them can never finish it, at any speed (nor at half the --total-steps).
KILL_EVERY = 60
KILL_RUN = [
    "--env-id",
    "CartPole-v1",
    "--preset",
    "report",
    "--buffer-size",
    "20000",
    "--hidden",
    "32",
    "32",
    "--total-steps",
    "6000",
    "--checkpoint-every",
    str(KILL_EVERY),
    "--log-every",
    "25",
    "--eval-episodes",
    "5",
    "--no-stop-when-solved",
    "--no-progress",
]
IN_SAVE, TRAINING = "in-save", "training"


@pytest.fixture(scope="module")
def kill_reference(tmp_path_factory):
    return uninterrupted(tmp_path_factory, "killref", KILL_RUN)


def newest_step(run: Path) -> int:
    found = checkpoint.checkpoints(run)
    return int(found[0].name.split("-")[1]) if found else 0


def kill_plan(rng: random.Random) -> list:
    """Ten kills, five of each kind, in a seeded order: (IN_SAVE, n) or (TRAINING, m, r)."""
    plan = [(IN_SAVE, rng.choice([2, 3])) for _ in range(5)]
    plan += [(TRAINING, rng.choice([1, 2]), rng.choice([0, 1, 2])) for _ in range(5)]
    rng.shuffle(plan)
    return plan


def start_logged(log: Path, args, kill_in_save: int):
    """The CLI with `args`, SIGKILLed by tests/faults.py inside its `kill_in_save`-th checkpoint save."""
    with open(log, "w") as f:  # a file, not a pipe nobody reads while it runs
        return subprocess.Popen(
            [sys.executable, str(TESTS / "faults.py"), f"kill-in-save={kill_in_save}", *map(str, args)],
            stdout=f,
            stderr=subprocess.STDOUT,
            text=True,
            env=cli_env(),
        )


def wait_for(condition, proc, what: str, limit_s: float = 300) -> bool:
    """Poll `condition` every 5 ms: True once it holds, False if `proc` exits first. The limit is
    only against a hang (startup and compiling take seconds; this is no race with training)."""
    t = time.time()
    while not condition():
        if proc.poll() is not None:
            return False
        assert time.time() - t < limit_s, f"no {what} in {limit_s} s"
        time.sleep(0.005)
    return True


def test_kill_9_ten_times_then_the_same_result(kill_reference, tmp_path):
    """Killed ten times with SIGKILL, at least three times inside a checkpoint write, resumed each
    time; the finished run equals the uninterrupted one."""
    run = tmp_path / "run"
    args = ["train", *KILL_RUN, "--out", run]
    in_write, seen = 0, []
    for i, kill in enumerate(kill_plan(random.Random(0))):
        log = tmp_path / f"process-{i}.log"
        resumed_from = newest_step(run)
        if kill[0] == IN_SAVE:
            proc = start_logged(log, args, kill_in_save=kill[1])
        else:
            _, m, r = kill
            proc = start_logged(log, args, kill_in_save=m + 2)  # the backstop
            ready = wait_for(lambda: newest_step(run) >= resumed_from + m * KILL_EVERY, proc, f"checkpoint {m}")
            for _ in range(r if ready else 0):
                size = (run / "metrics.csv").stat().st_size
                ready = wait_for(lambda: (run / "metrics.csv").stat().st_size > size, proc, "a metrics row")
            proc.kill()  # SIGKILL (nothing if the backstop came first)
        proc.wait(timeout=300)
        assert proc.returncode == -signal.SIGKILL, log.read_text()
        half_written = glob.glob(str(run / "checkpoints" / ".tmp-*"))  # frozen as the kill left them
        in_write += bool(half_written)
        if kill[0] == IN_SAVE:
            assert half_written, f"kill {i} did not land inside a save"
        seen.append(f"{kill[0]} {resumed_from}->{newest_step(run)}{' (half-written save)' if half_written else ''}")
        assert newest_step(run) > resumed_from, f"kill {i}: no progress"  # no kill was wasted
        args = ["train", "--resume", run, "--no-progress"]
    p = run_cli(*args)
    assert p.returncode == 0, p.stderr
    print("kills:", "; ".join(seen))
    assert in_write >= 3, seen
    episodes = [int(r["episode"]) for r in read_rows(run, "episodes.csv")]
    assert episodes == list(range(1, len(episodes) + 1))  # contiguous, no duplicates
    assert_same_run(kill_reference, run)
    assert not glob.glob(str(run / "checkpoints" / ".tmp-*"))


@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143), (signal.SIGUSR2, 140)])
def test_signal_saves_a_checkpoint_and_exits_cleanly(cli_reference, tmp_path, sig, code):
    run = tmp_path / "run"
    proc = start("train", *CLI_RUN, "--checkpoint-every", "100000", "--out", run)
    while not (run / "episodes.csv").exists() or len(read_rows(run, "episodes.csv")) < 20:
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.05)
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == code, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and f"interrupted by {sig.name}" in lines[0] and "--resume" in lines[0], err
    assert len(checkpoint.checkpoints(run)) == 1
    p = run_cli("train", "--resume", run, "--no-progress", "--checkpoint-every", "100000")
    assert p.returncode == 0, p.stderr
    # Checkpoint cadence differs from the reference, the results may not.
    assert_same_run_except_checkpoints(cli_reference, run)


def assert_same_run_except_checkpoints(a, b):
    assert without(read_rows(a, "episodes.csv"), "wall_s") == without(read_rows(b, "episodes.csv"), "wall_s")
    sa, sb = (json.loads((r / "summary.json").read_text()) for r in (a, b))
    assert without(sa["agents"], "solved_wall_s", "started_wall_s") == without(
        sb["agents"], "solved_wall_s", "started_wall_s"
    )


def test_resume_refuses_another_config_and_a_finished_run(cli_reference, capsys, tmp_path):
    copy = tmp_path / "copy"
    oldest = checkpoint.checkpoints(cli_reference)[-1]
    rewind(cli_reference, copy, int(oldest.name.split("-")[1]))
    code = cli.main(["train", "--resume", str(copy), "--lr", "0.01", "--no-progress"])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "--lr 0.01 differs from the run's 0.001" in err
    assert [c.name for c in checkpoint.checkpoints(copy)] == [oldest.name]  # nothing changed
    code = cli.main(["train", "--resume", str(cli_reference), "--no-progress"])
    out = capsys.readouterr().out
    assert code == 0 and "already finished" in out


# ---- a resume with another execution ---------------------------------------------------------------
# How a run executes (env workers, devices, checkpoint cadence and retention: config.Execution) may
# change at each resume; the results may not.

# 3 agents of one sub-env each: 3 sub-envs, so 1 or 2 env workers (slices of 3, or of 2 and 1).
LAYOUT = pinned_config(
    env_id="CartPole-v1",
    buffer_size=2000,
    learning_starts=100,
    batch_size=32,
    hidden=(16,),
    seeds=(0, 1, 2),
    total_steps=600,
    log_every=150,
)
LAYOUT_EVERY = 150
# summary.json's timings, and its entries saying where the run executed (the tests check those).
NOT_RESULTS = {"wall_s", "compile_s", "env_steps_per_s", "devices", "env_workers", "cores", "placement"}  # how it ran


def summary_results(run: Path) -> dict:
    """summary.json without its timings and placement."""
    s = json.loads((run / "summary.json").read_text())
    s = {k: v for k, v in s.items() if k not in NOT_RESULTS}
    s["agents"] = without(s["agents"], "solved_wall_s", "started_wall_s")
    return s


def assert_same_results_across_layouts(a: Path, b: Path):
    assert_same_run(a, b)  # episodes.csv and metrics.csv rows, the agents, the final checkpoint's state
    assert summary_results(a) == summary_results(b)


def test_a_run_on_one_env_worker_resumed_on_two_equals_the_uninterrupted_run(tmp_path):
    if not envworker.supported():
        pytest.skip("the env worker needs x86-64 and 2 cores")
    full = train(
        LAYOUT,
        out=tmp_path / "full",
        execution=Execution(env_workers=1, pin_cpu="worker", checkpoint_every=LAYOUT_EVERY, keep_checkpoints=10),
    )
    assert full.summary["env_workers"] == 1 and len(full.agents[0].returns) > 10
    steps = sorted(int(p.name.split("-")[1]) for p in checkpoint.checkpoints(tmp_path / "full"))
    assert steps == [150, 300, 450, 600]
    rewind(tmp_path / "full", tmp_path / "copy", 300)  # stopped after its middle checkpoint
    resumed = resume(tmp_path / "copy", execution=Execution(env_workers=2, pin_cpu="worker"))
    assert resumed.summary["env_workers"] == 2
    assert_same_results_across_layouts(tmp_path / "full", tmp_path / "copy")
    np.testing.assert_array_equal(np.asarray(full.state.params), np.asarray(resumed.state.params))
    np.testing.assert_array_equal(np.asarray(full.state.buffer.rows), np.asarray(resumed.state.buffer.rows))
    # The layout it continued with, for the next resume: the new env workers, the run's own cadence.
    saved = json.loads((tmp_path / "copy" / "execution.json").read_text())
    assert (saved["env_workers"], saved["checkpoint_every"], saved["keep_checkpoints"]) == (2, LAYOUT_EVERY, 10)


_RESUME_ON_TWO_DEVICES = """
import json, sys
from pathlib import Path
import jax, numpy as np
from support import pinned_config
from test_resume import rewind
from jaxlander import resume, train
from jaxlander.config import Execution
assert len(jax.local_devices()) == 2
out = Path(sys.argv[1])
cfg = pinned_config(env_id="CartPole-v1", buffer_size=2000, learning_starts=100, batch_size=32, hidden=(16,),
                    seeds=(0, 1, 2, 3), total_steps=600, log_every=150)
full = train(cfg, out=out / "full", execution=Execution(devices=1, checkpoint_every=150, keep_checkpoints=10))
rewind(out / "full", out / "copy", 300)
resumed = resume(out / "copy", execution=Execution(devices=2))
print(json.dumps({"devices": [full.summary["devices"], resumed.summary["devices"]],
                  "returns": [len(r.returns) for r in full.agents],
                  "params": bool(np.array_equal(np.asarray(full.state.params), np.asarray(resumed.state.params))),
                  "rows": bool(np.array_equal(np.asarray(full.state.buffer.rows),
                                              np.asarray(resumed.state.buffer.rows))),
                  "sharded": len(resumed.state.params.sharding.device_set)}))
"""


def test_a_run_on_one_device_resumed_on_two_equals_the_uninterrupted_run(tmp_path):
    """4 agents on 1 of 2 forced host devices, resumed from its middle checkpoint sharded over both."""
    env = dict(
        os.environ,
        XLA_FLAGS="--xla_force_host_platform_device_count=2",
        JAX_PLATFORMS="cpu",
        PYTHONPATH=os.pathsep.join([str(TESTS), os.environ.get("PYTHONPATH", "")]),
    )
    p = subprocess.run(
        [sys.executable, "-c", _RESUME_ON_TWO_DEVICES, str(tmp_path)],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
        cwd=TESTS,
    )
    assert p.returncode == 0, p.stderr[-3000:]
    assert "from the beginning" not in p.stderr  # it continued from the checkpoint
    r = json.loads(p.stdout.strip().splitlines()[-1])
    assert [d["count"] for d in r["devices"]] == [1, 2]  # the resumed run used both devices
    assert r["sharded"] == 2 and min(r["returns"]) > 10
    assert r["params"] and r["rows"]
    assert_same_results_across_layouts(tmp_path / "full", tmp_path / "copy")
    assert json.loads((tmp_path / "copy" / "execution.json").read_text())["devices"] == 2


def test_the_cli_resumes_with_new_execution_flags_but_refuses_other_config_flags(tmp_path):
    """--resume RUN --keep-checkpoints 5 (and --env-workers 2 where the env worker runs) is taken and
    saved in RUN/execution.json; --resume RUN --lr 0.5 is refused in one line, changing nothing."""
    cfg = LAYOUT.replace(seeds=(0, 1))
    train(cfg, out=tmp_path / "full", execution=Execution(checkpoint_every=LAYOUT_EVERY, keep_checkpoints=10))
    rewind(tmp_path / "full", tmp_path / "copy", 300)
    copy = tmp_path / "copy"
    before = (copy / "execution.json").read_text()
    assert json.loads(before)["keep_checkpoints"] == 10

    p = run_cli("train", "--resume", copy, "--lr", "0.5", "--no-progress")
    assert p.returncode == 2, p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "--lr 0.5 differs from the run's 0.001" in lines[0], p.stderr
    assert (copy / "execution.json").read_text() == before and not (copy / "summary.json").exists()
    assert [c.name for c in checkpoint.checkpoints(copy)] == ["ckpt-000000000300", "ckpt-000000000150"]

    workers = ["--env-workers", "2"] if envworker.supported() else []
    p = run_cli("train", "--resume", copy, "--keep-checkpoints", "5", *workers, "--no-progress")
    assert p.returncode == 0, p.stderr
    saved = json.loads((copy / "execution.json").read_text())
    assert (saved["keep_checkpoints"], saved["checkpoint_every"]) == (5, LAYOUT_EVERY)  # the new and the run's own
    if workers:
        assert saved["env_workers"] == 2
        assert json.loads((copy / "summary.json").read_text())["env_workers"] == 2
    assert_same_results_across_layouts(tmp_path / "full", copy)


# ---- faults ----------------------------------------------------------------------------------------


@pytest.mark.parametrize("async_envs", [False, True])
def test_env_raising_mid_episode_names_env_and_agent(tmp_path, async_envs):
    run = tmp_path / "run"
    p = run_cli(
        "train",
        "--env-id",
        f"fake_envs:{fake_envs.CRASH_ID}",
        "--preset",
        "report",
        "--seeds",
        "5",
        "6",
        "--buffer-size",
        "5000",
        "--hidden",
        "16",
        "--total-steps",
        "5000",
        "--checkpoint-every",
        "100",
        "--no-progress",
        "--solved-threshold",
        "200",
        "--out",
        run,
        *(["--async-envs"] if async_envs else []),
        timeout=180,
    )
    assert p.returncode == 1, p.stderr
    lines = [line for line in p.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, p.stderr
    # Both agents' envs fail on the same step; async workers race to report, so either may be named,
    # but always with its own seed and sub-env.
    m = re.search(
        rf"env fake_envs:{re.escape(fake_envs.CRASH_ID)} of agent (\d) \(seed (\d)\) at its env step "
        rf"{fake_envs.CRASH_AT - 1} failed: sub-env (\d) ",
        lines[0],
    )
    assert m and (m.groups() in {("0", "5", "0"), ("1", "6", "1")} if async_envs else m.groups() == ("0", "5", "0")), (
        lines[0]
    )
    assert "simulated physics failure" in lines[0] and "last checkpoint is kept" in lines[0]
    loaded = checkpoint.load_latest(run)  # the last checkpoint is intact
    assert max(r["env_steps"] for r in loaded.host["records"]) == 300


def test_diverging_agent_is_frozen_and_reported_others_go_on(tmp_path, capfd):
    cfg = pinned_config(
        env_id="CartPole-v1",
        buffer_size=5000,
        learning_starts=100,
        batch_size=32,
        hidden=(16,),
        seeds=(0,),
        total_steps=2000,
        loss="mse",
        variants=((("lr", 1e-3),), (("lr", 1e30),)),
    )
    result = train(cfg, out=tmp_path / "run", execution=Execution(checkpoint_every=500, keep_checkpoints=10))
    err = capfd.readouterr().err
    good, bad = result.summary["agents"]
    assert good["diverged_at"] is None and good["env_steps"] == 2000
    assert bad["diverged_at"] is not None and bad["env_steps"] == bad["diverged_at"] < 2000
    assert f"agent 1 (seed 0) diverged at env step {bad['diverged_at']}" in err
    for ckpt in checkpoint.checkpoints(tmp_path / "run"):  # no NaN ever reached a checkpoint
        state = checkpoint.load(ckpt).state
        for leaf in jax.tree.leaves((state.params, state.target_params, state.opt_state)):
            assert np.all(np.isfinite(np.asarray(leaf)))


def test_single_agent_nan_reward_stops_with_a_message(tmp_path, capsys):
    code = cli.main(
        [
            "train",
            "--env-id",
            f"fake_envs:{fake_envs.NAN_REWARD_ID}",
            "--preset",
            "report",
            "--buffer-size",
            "5000",
            "--hidden",
            "16",
            "--total-steps",
            "3000",
            "--no-progress",
            "--out",
            str(tmp_path / "run"),
        ]
    )
    err = capsys.readouterr().err
    assert code == 1
    assert f"agent 0 (seed 0) diverged at env step {fake_envs.NAN_AT - 1} (non-finite reward" in err
    assert err.strip().splitlines()[-1].startswith("jaxlander: error: training stopped: every agent diverged")
    state = checkpoint.load_latest(tmp_path / "run").state
    assert np.all(np.isfinite(np.asarray(state.buffer.rows)))  # the NaN transition was never stored


def test_disk_full_while_training_exits_1_and_keeps_the_last_checkpoint(tmp_path, capsys, monkeypatch):
    """The second periodic save hits a full disk: one line, exit 1, the first checkpoint intact and
    resumable, no temporary directory left."""
    real_write, calls = checkpoint._write, []

    def fill_up(path, write):
        if path.name == "state.npz":
            calls.append(path)
            if len(calls) == 2:
                raise OSError(28, "No space left on device")
        real_write(path, write)

    monkeypatch.setattr(checkpoint, "_write", fill_up)
    run = tmp_path / "run"
    code = cli.main(["train", *CLI_RUN, "--out", str(run)])
    err = capsys.readouterr().err
    assert code == 1
    assert err.count("\n") == 1 and "disk full" in err and "previous checkpoints are intact" in err
    assert [p.name for p in (run / "checkpoints").iterdir()] == ["ckpt-000000000250"]
    monkeypatch.setattr(checkpoint, "_write", real_write)
    assert checkpoint.load_latest(run).host["records"][0]["env_steps"] == 250

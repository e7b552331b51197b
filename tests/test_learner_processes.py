"""Every core learns (system/learners.py, study/learners.py): the learner plan from agents and
sub-envs alone, never the core count; the CLI's --learners; a one-learner run's plan kept for its
resume; and, slow, the same command giving the same per-agent results on one core and on two, in
one run directory, a run of learners killed with SIGKILL resuming bit for bit, and a one-learner
run resumed with the plan of the run never stopped."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from study_support import cli_env, rows
from support import pinned_config

from jaxlander import cli
from jaxlander.api.training import resume
from jaxlander.api.training import train as train_run
from jaxlander.config import Execution, preset
from jaxlander.runtime import checkpoint, shards
from jaxlander.study import learners as study_learners
from jaxlander.system.learners import CHUNK_AGENTS, balanced, chunk_width, decide


@pytest.mark.parametrize(
    "agents,num_envs,widths",
    [
        (1, 1, (1,)),
        (5, 1, (5,)),
        (6, 1, (3, 3)),
        (8, 1, (4, 4)),
        (10, 1, (5, 5)),
        (11, 1, (4, 4, 3)),
        (64, 1, (5,) * 12 + (4,)),
        (1, 4, (1,)),
        (2, 4, (2,)),
        (10, 4, (5, 5)),
        (3, 8, (2, 1)),
        (2, 16, (1, 1)),
    ],
    ids=lambda v: str(v),
)
def test_chunk_widths_follow_agents_and_envs_not_cores(agents, num_envs, widths):
    plans = [decide(agents, num_envs, cores) for cores in (1, 2, 16)]
    assert {p.widths for p in plans} == {widths}  # the results' shape: the same on every machine
    assert max(widths) <= chunk_width(num_envs) and sum(widths) == agents
    assert [(p.at_once, p.cores_each) for p in plans] == [
        (1, 1),
        (min(2, len(widths)), max(1, 2 // len(widths))),
        (min(16, len(widths)), max(1, 16 // len(widths))),
    ]


def test_one_agent_and_narrow_populations_keep_one_learner():
    assert decide(1, 1, 16).learners == 1
    assert decide(CHUNK_AGENTS, 1, 16).learners == 1
    assert decide(CHUNK_AGENTS + 1, 1, 16).learners == 2


def test_learners_by_hand_and_the_single_reasons():
    assert decide(8, 1, 2, requested=1).widths == (8,)
    assert decide(8, 1, 2, requested=3).widths == (3, 3, 2)
    assert decide(2, 1, 2, requested=5).widths == (1, 1)  # at most one per agent
    assert decide(8, 1, 2, single_because="a GPU").widths == (8,)
    assert "a GPU" in decide(8, 1, 2, single_because="a GPU").why


def test_balanced_cuts_as_the_study_split_does():
    config = preset("report").replace(seeds=tuple(range(10)))
    assert tuple(len(a) for a in shards.split(config, 3)) == balanced(10, 3) == (4, 3, 3)


def test_max_live_keeps_one_learner():
    config = preset("report").replace(seeds=tuple(range(8)), max_live=2)
    assert study_learners.plan(config).widths == (8,)
    assert study_learners.plan(config.replace(max_live=0)).widths == (4, 4)
    assert study_learners.plan(config.replace(max_live=0), learners=1).widths == (8,)


@pytest.mark.parametrize(
    "extra,words",
    [
        (["--shards", "2"], "--learners cuts one run"),
        (["--resume", "somewhere"], "--learners"),
    ],
)
def test_learners_refused_with_a_study_or_a_resume(extra, words, capsys, tmp_path):
    if extra[0] == "--resume":
        extra = ["--resume", str(tmp_path)]
    assert cli.main(["train", "--learners", "2", "--no-progress", *extra]) == 2
    assert words in capsys.readouterr().err


def _train(tmp_path: Path, name: str, cpus: str, *extra) -> Path:
    out = tmp_path / name
    args = [
        "train",
        "--preset",
        "report",
        "--seeds",
        "0-6",
        "--total-steps",
        "300",
        "--buffer-size",
        "2000",
        "--eval-episodes",
        "2",
        "--no-progress",
        "--out",
        str(out),
        *extra,
    ]
    env = cli_env(JAXLANDER_CORES_DIR=str(tmp_path / f"cores-{name}"))
    p = subprocess.run(
        ["taskset", "-c", cpus, sys.executable, "-m", "jaxlander.cli", *args],
        capture_output=True,
        text=True,
        timeout=900,
        env=env,
    )
    assert p.returncode == 0, p.stdout + p.stderr
    return out


@pytest.mark.slow
@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2 or not hasattr(os, "sched_getaffinity"), reason="needs 2 cores")
def test_same_results_on_one_core_and_on_two(tmp_path):
    # 7 report agents: 2 learners (4 + 3 agents), one after the other on core 0, side by side on 0 and 1.
    one, two = _train(tmp_path, "one", "0"), _train(tmp_path, "two", "0,1")
    plans = [json.loads((d / "summary.json").read_text())["placement"] for d in (one, two)]
    assert [p["chunk_widths"] for p in plans] == [[4, 3], [4, 3]]
    assert [(p["at_once"], p["cores"]) for p in plans] == [(1, 1), (2, 2)]
    for name in ("episodes.csv", "metrics.csv"):
        assert rows(one / name) == rows(two / name), name
        assert {r["agent"] for r in rows(one / name)} == {str(i) for i in range(7)}
    agents = [
        [
            {k: v for k, v in a.items() if "wall" not in k}
            for a in json.loads((d / "summary.json").read_text())["agents"]
        ]
        for d in (one, two)
    ]
    assert agents[0] == agents[1]  # the final evaluations too
    p = subprocess.run(
        [sys.executable, "-m", "jaxlander.cli", "evaluate", str(two), "--episodes", "1"],
        capture_output=True,
        text=True,
        timeout=300,
        env=cli_env(),
    )
    assert p.returncode == 0, p.stderr
    assert len(json.loads(p.stdout)["agents"]) == 7  # one run of 7 agents
    p = subprocess.run(
        [sys.executable, "-m", "jaxlander.cli", "train", "--resume", str(two), "--no-progress"],
        capture_output=True,
        text=True,
        timeout=300,
        env=cli_env(),
    )
    assert p.returncode == 0 and "already finished" in p.stdout, p.stdout + p.stderr


@pytest.mark.slow
def test_learners_1_is_one_program_as_jaxlander_train_runs_it(tmp_path):
    out = _train(tmp_path, "single", ",".join(map(str, sorted(os.sched_getaffinity(0)))), "--learners", "1")
    assert not (out / shards.STUDY_FILE).exists() and (out / "checkpoints").is_dir()
    s = json.loads((out / "summary.json").read_text())
    assert s["placement"]["learners"] == 1 and s["placement"]["chunk_widths"] == [7]
    assert s["placement"]["why"] == "--learners 1"


@pytest.mark.slow
@pytest.mark.skipif(not hasattr(os, "killpg"), reason="needs process groups")
@pytest.mark.parametrize("whom", ["group", "launcher"])
def test_a_run_of_learners_killed_with_sigkill_resumes_bit_for_bit(tmp_path, whom):
    # group: the launcher and both learners, mid-run. launcher: the launcher alone; each learner
    # follows it (system/lifeline.py): it saves a checkpoint and exits, and none is left running.
    import signal
    import time

    from jaxlander.runtime import heartbeat

    args = [
        "--preset",
        "report",
        "--seeds",
        "0-5",
        "--total-steps",
        "6000",
        "--buffer-size",
        "5000",
        "--eval-episodes",
        "2",
        "--checkpoint-every",
        "1000",
        "--log-every",
        "500",
        "--no-progress",
    ]
    env = cli_env(JAXLANDER_CORES_DIR=str(tmp_path / "cores"))
    whole = subprocess.run(
        [sys.executable, "-m", "jaxlander.cli", "train", *args, "--out", str(tmp_path / "a")],
        capture_output=True,
        text=True,
        timeout=600,
        env=env,
    )
    assert whole.returncode == 0, whole.stderr
    killed = tmp_path / "b"
    p = subprocess.Popen(
        [sys.executable, "-m", "jaxlander.cli", "train", *args, "--out", str(killed)],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    deadline = time.monotonic() + 300
    beats = []
    while not (list(killed.glob("shards/*/checkpoints/ckpt-*")) and (whom == "group" or len(beats) == 2)):
        assert time.monotonic() < deadline, "no checkpoint"
        beats = [b for d in sorted(killed.glob("shards/*")) if (b := heartbeat.read(d)) and b["phase"] == "training"]
        time.sleep(0.05)
    if whom == "group":
        os.killpg(p.pid, signal.SIGKILL)
    else:
        os.kill(p.pid, signal.SIGKILL)
    p.wait()
    assert not (killed / "summary.json").exists()
    if whom == "launcher":
        learners = [b["pid"] for b in beats]
        while any(_alive(pid) for pid in learners):
            assert time.monotonic() < deadline + 120, f"learners {learners} still running"
            time.sleep(0.05)
        for i, log in enumerate(sorted(killed.glob("launch/*.log"))):
            if not (killed / "shards" / str(i) / "summary.json").exists():
                lines = [x for x in log.read_text().splitlines() if x.startswith("jaxlander: interrupted by")]
                assert len(lines) == 1 and lines[0].startswith("jaxlander: interrupted by SIGTERM: checkpoint"), lines
    again = subprocess.run(
        [sys.executable, "-m", "jaxlander.cli", "train", "--resume", str(killed), "--no-progress"],
        capture_output=True,
        text=True,
        timeout=600,
        env=env,
    )
    assert again.returncode == 0, again.stdout + again.stderr
    study = shards.open_study(killed)
    assert any(a["resumes_from"] for i in range(study.n) for a in shards.attempts(study, i))
    for name in ("episodes.csv", "metrics.csv"):
        assert rows(tmp_path / "a" / name) == rows(killed / name), name


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rpartition(")")[2].split()[0]
    except FileNotFoundError:
        return False
    return state != "Z"  # an orphan that exited is a zombie until its new parent reaps it


def test_a_run_cut_into_learners_prints_each_learners_phase_and_steps(tmp_path):
    """The launcher's progress line of a run cut into learners (each learner runs --no-progress):
    read from each running learner's heartbeat; one with none yet is starting."""
    from jaxlander.config import Config
    from jaxlander.runtime.shards import Study
    from jaxlander.study.local import progress_line

    study = Study(tmp_path, Config(), ((0, 1), (2, 3), (4,)))
    for i, beat in (
        (0, {"phase": "training", "what": None, "env_steps": 12345}),
        (2, {"phase": "compiling", "what": "jit(_step)", "env_steps": 0}),
    ):
        study.shard_dir(i).mkdir(parents=True)
        (study.shard_dir(i) / "heartbeat.json").write_text(json.dumps({"pid": 1, "seq": 3, **beat}))
    assert progress_line(study, [0, 1, 2]) == (
        "jaxlander: learners 0/3 training, 12,345 env steps per agent; 1/3 starting, 0 env steps per agent; "
        "2/3 compiling jit(_step), 0 env steps per agent"
    )


def test_a_one_learner_run_keeps_its_plan_at_its_first_checkpoint_for_its_resume(tmp_path):
    chosen = decide(2, 1, 16, requested=1)  # --learners 1: a resume, which takes no --learners, could not say so
    keep = study_learners.KeepPlan(tmp_path, chosen)
    summary = {"wall_s": 1.0, "agents": []}
    assert study_learners.record_resumed(tmp_path, dict(summary)) == summary  # nothing kept yet: as it was
    keep.on_checkpoint(None, tmp_path / "checkpoints" / "ckpt-000000000100")
    kept = tmp_path / study_learners.PLAN_FILE
    assert json.loads(kept.read_text()) == chosen.describe()
    kept.write_text("{}")
    keep.on_checkpoint(None, tmp_path / "checkpoints" / "ckpt-000000000200")
    assert kept.read_text() == "{}"  # written once, at the first
    kept.write_text(json.dumps(chosen.describe()))
    (tmp_path / "summary.json").write_text(json.dumps(summary))
    resumed = study_learners.record_resumed(tmp_path, dict(summary))
    assert resumed == {**summary, "placement": chosen.describe()}
    assert json.loads((tmp_path / "summary.json").read_text()) == resumed
    assert resumed["placement"]["why"] == "--learners 1" and resumed["placement"]["cores"] == 16


KEPT = pinned_config(
    env_id="CartPole-v1",
    buffer_size=2000,
    learning_starts=100,
    batch_size=32,
    hidden=(16,),
    seeds=(0, 1),
    total_steps=600,
    log_every=150,
)


@pytest.mark.slow
def test_a_one_learner_run_resumed_has_the_plan_and_results_of_the_run_never_stopped(tmp_path):
    """study.train of one learner (with KeepPlan) gives the results of jaxlander.train; stopped after
    its middle checkpoint (a copy without its summary and later checkpoints, as test_resume.py
    rewinds) and resumed, its summary.json records the plan of the run never stopped."""
    every = Execution(checkpoint_every=150, keep_checkpoints=10)
    full = study_learners.train(KEPT, out=tmp_path / "full", learners=1, execution=every)
    plain = train_run(KEPT, out=tmp_path / "plain", execution=every)
    for name in ("episodes.csv", "metrics.csv"):
        assert rows(tmp_path / "full" / name) == rows(tmp_path / "plain" / name), name  # the callback changes nothing
    assert [a["eval_mean"] for a in full["agents"]] == [a["eval_mean"] for a in plain.summary["agents"]]
    assert full["placement"]["why"] == "--learners 1"
    copy = tmp_path / "copy"
    shutil.copytree(tmp_path / "full", copy)
    (copy / "summary.json").unlink()
    for ckpt in checkpoint.checkpoints(copy):
        if int(ckpt.name.split("-")[1]) > 300:
            shutil.rmtree(ckpt)
    result = resume(copy)
    assert "learners" not in result.summary["placement"]  # jaxlander.resume knows no plan; the CLI's resume adds it:
    study_learners.record_resumed(copy, result.summary)
    saved = json.loads((copy / "summary.json").read_text())
    assert result.summary["placement"] == saved["placement"] == full["placement"]
    for name in ("episodes.csv", "metrics.csv"):
        assert rows(copy / name) == rows(tmp_path / "full" / name), name


@pytest.mark.slow
def test_the_cli_resumes_a_one_learner_run_with_the_plan_of_the_run_never_stopped(tmp_path):
    """`jaxlander train --learners 1`, stopped after its middle checkpoint (rewound as test_resume.py
    does) and continued with `jaxlander train --resume`: its summary.json has the uninterrupted
    run's "placement" ("--learners 1" included, a flag the resume does not take) and its results."""
    full, copy = tmp_path / "full", tmp_path / "copy"
    args = [
        "train",
        "--env-id",
        "CartPole-v1",
        "--preset",
        "report",
        "--seeds",
        "0",
        "1",
        "--total-steps",
        "600",
        "--buffer-size",
        "2000",
        "--learning-starts",
        "100",
        "--batch-size",
        "32",
        "--hidden",
        "16",
        "--log-every",
        "150",
        "--checkpoint-every",
        "150",
        "--keep-checkpoints",
        "10",
        "--eval-episodes",
        "2",
        "--learners",
        "1",
        "--no-progress",
        "--out",
        str(full),
    ]
    p = subprocess.run(
        [sys.executable, "-m", "jaxlander.cli", *args], capture_output=True, text=True, timeout=600, env=cli_env()
    )
    assert p.returncode == 0, p.stdout + p.stderr
    placed = json.loads((full / "summary.json").read_text())["placement"]  # the plan, and the env worker choice
    assert json.loads((full / study_learners.PLAN_FILE).read_text()) == {
        k: v for k, v in placed.items() if k != "env_worker"
    }
    shutil.copytree(full, copy)
    (copy / "summary.json").unlink()
    for ckpt in checkpoint.checkpoints(copy):
        if int(ckpt.name.split("-")[1]) > 300:
            shutil.rmtree(ckpt)
    p = subprocess.run(
        [sys.executable, "-m", "jaxlander.cli", "train", "--resume", str(copy), "--no-progress"],
        capture_output=True,
        text=True,
        timeout=600,
        env=cli_env(),
    )
    assert p.returncode == 0, p.stdout + p.stderr
    want = json.loads((full / "summary.json").read_text())["placement"]
    assert json.loads((copy / "summary.json").read_text())["placement"] == want and want["why"] == "--learners 1"
    for name in ("episodes.csv", "metrics.csv"):
        assert rows(copy / name) == rows(full / name), name

"""Sharded studies on this machine: `--shards 2` (the local launcher), `--shard I/N` by hand then
`--merge`, a launcher stopped by SIGUSR2 and continued with `--resume OUT`, evaluate and plot on a
merged study, and the bad input refused before anything is written (see study_support.py for why
the reference is trained with --max-live 2)."""

import json
import os
import signal
import sys
import time

import pytest
from study_support import STUDY, assert_same_results, reference, rows, run_cli, start_cli, summary  # noqa: F401

from jaxlander import cli
from jaxlander.config import ConfigError, grid, preset
from jaxlander.runtime import checkpoint, shards


def run_main(capsys, *argv):
    code = cli.main([str(a) for a in argv])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


@pytest.fixture(scope="module")
def local_study(tmp_path_factory):
    out = tmp_path_factory.mktemp("local") / "study"
    p = run_cli("train", *STUDY, "--shards", "2", "--out", out)
    assert p.returncode == 0, p.stdout + p.stderr
    return out


@pytest.mark.slow
def test_local_shards_equal_one_population(local_study, reference):
    assert_same_results(local_study, reference)
    study = shards.open_study(local_study)
    assert study.agents == ((0, 2), (1, 3))  # seed-major: each shard holds both learning rates
    assert [shards.attempts(study, i)[0]["resumes_from"] for i in range(2)] == [None, None]
    if len(os.sched_getaffinity(0)) >= 2:  # one core each, not the same one
        used = [set(shards.attempts(study, i)[0]["cores"]) for i in range(2)]
        assert all(len(c) == 1 for c in used) and not used[0] & used[1]


@pytest.mark.slow
def test_shards_by_hand_then_merge_give_the_same_directory(local_study, tmp_path, capsys):
    out = tmp_path / "study"
    procs = [start_cli("train", *STUDY, "--shard", f"{i}/2", "--out", out, log=tmp_path / f"{i}.log") for i in range(2)]
    for i, p in enumerate(procs):
        assert p.wait(timeout=600) == 0, (tmp_path / f"{i}.log").read_text()
    assert not (out / "summary.json").exists()  # merged only when asked
    code, stdout, err = run_main(capsys, "train", "--merge", out)
    assert code == 0 and stdout.startswith(f"run: {out}"), err
    for name in ("config.json", "study.json"):
        assert (out / name).read_bytes() == (local_study / name).read_bytes()
    for name in ("episodes.csv", "metrics.csv", "evals.csv"):
        assert rows(out / name) == rows(local_study / name)
    assert summary(out / "summary.json") == summary(local_study / "summary.json")


@pytest.mark.slow
def test_evaluate_and_plot_read_a_merged_study(local_study, reference, tmp_path, capsys):
    code, study_out, err = run_main(capsys, "evaluate", local_study, "--episodes", "3")
    assert code == 0, err
    code, one_out, err = run_main(capsys, "evaluate", reference, "--episodes", "3")
    assert code == 0, err
    ours = json.loads(study_out)
    assert [a["seed"] for a in ours["agents"]] == [0, 1, 0, 1]  # study order: lr-major, as the one run
    assert ours == json.loads(one_out)  # the same final params, evaluated in a program of the same width
    fig = tmp_path / "study.png"
    assert run_main(capsys, "plot", local_study, "--out", fig)[0] == 0 and fig.stat().st_size > 0


@pytest.mark.slow
def test_sigusr2_stops_the_shards_and_resume_finishes_the_study(reference, tmp_path):
    out, log = tmp_path / "study", tmp_path / "launcher.log"
    proc = start_cli("train", *STUDY, "--shards", "2", "--out", out, log=log)
    t = time.time()
    while not all(checkpoint.checkpoints(out / "shards" / str(i)) for i in range(2)):
        assert proc.poll() is None, log.read_text()
        assert time.time() - t < 600, "no checkpoints"
        time.sleep(0.01)
    proc.send_signal(signal.SIGUSR2)
    assert proc.wait(timeout=300) == 128 + signal.SIGUSR2, log.read_text()
    assert "interrupted by SIGUSR2" in log.read_text() and f"--resume {out}" in log.read_text()
    assert not (out / "summary.json").exists()
    stopped = [i for i in range(2) if "interrupted by SIGUSR2" in (out / "launch" / f"{i}.log").read_text()]
    assert stopped, "no shard was stopped by the signal"
    p = run_cli("train", "--resume", out)
    assert p.returncode == 0, p.stdout + p.stderr
    for i in stopped:  # continued from the checkpoint the signal made, not started again
        assert shards.attempts(shards.open_study(out), i)[-1]["resumes_from"] is not None
    assert_same_results(out, reference)


@pytest.mark.slow
def test_a_killed_shard_is_restarted_by_the_local_launcher_from_its_checkpoint(reference, tmp_path):
    out, log = tmp_path / "study", tmp_path / "launcher.log"
    proc = start_cli("train", *STUDY, "--shards", "2", "--out", out, log=log)
    t = time.time()
    while not (out.is_dir() and checkpoint.checkpoints(out / "shards" / "1")):
        assert proc.poll() is None, log.read_text()
        assert time.time() - t < 600, "shard 1 made no checkpoint"
        time.sleep(0.005)
    first = shards.attempts(shards.open_study(out), 1)[0]
    seen = checkpoint.checkpoints(out / "shards" / "1")[0].name
    os.kill(first["pid"], signal.SIGKILL)
    assert not (out / "shards" / "1" / "summary.json").exists(), "shard 1 finished before it was killed"
    assert proc.wait(timeout=600) == 0, log.read_text()
    assert "shard 1/2 died (exit -9); restarting it from its newest checkpoint" in log.read_text()
    tries = shards.attempts(shards.open_study(out), 1)
    assert len(tries) == 2 and tries[1]["resumes_from"] >= seen
    assert_same_results(out, reference)


@pytest.mark.slow
def test_a_second_launch_on_a_study_refuses_or_resumes_and_changes_nothing(local_study, capsys):
    def files():
        return {p: p.read_bytes() for p in local_study.rglob("*") if p.is_file() and p.name != ".lock"}

    before = files()
    code, _, err = run_main(capsys, "train", *STUDY, "--shards", "2", "--out", local_study, "--no-pin-cpu")
    assert code == 2 and err.count("\n") == 1 and "already exists and is not empty" in err, err
    assert f"--resume {local_study}" in err
    code, out, _ = run_main(capsys, "train", "--resume", local_study, "--no-pin-cpu")
    assert code == 0 and "already finished" in out
    code, out, _ = run_main(capsys, "train", *STUDY, "--shard", "1/2", "--out", local_study, "--no-pin-cpu")
    assert code == 0 and "already finished" in out
    code, _, err = run_main(capsys, "train", *STUDY, "--shard", "0/3", "--out", local_study, "--no-pin-cpu")
    assert code == 2 and "holds another study" in err
    code, _, err = run_main(
        capsys, "train", *STUDY, "--lr", "0.01", "--shard", "0/2", "--out", local_study, "--no-pin-cpu"
    )
    assert code == 2 and "holds another study" in err
    assert files() == before


@pytest.mark.parametrize(
    "args, fragment",
    [
        pytest.param(["--shards", "0"], "--shards must be >= 1", id="no-shards"),
        pytest.param(["--shards", "5"], "of a study of 4 agents: at most 4", id="more-shards-than-agents"),
        pytest.param(["--shard", "3/2"], "I must be 0 to N-1", id="shard-beyond-N"),
        pytest.param(["--shard", "1"], "--shard takes I/N", id="shard-without-N"),
        pytest.param(["--shard", "0/5"], "5 shards of a study of 4 agents", id="shard-of-too-many"),
        pytest.param(["--shards", "2", "--shard", "0/2"], "not both", id="both"),
        pytest.param(
            ["--shards", "2", "--ray-address", "localhost:1"], "need --launcher ray", id="address-without-ray"
        ),
        pytest.param(["--shard", "0/2", "--launcher", "local"], "runs one shard in this process", id="shard-launcher"),
        pytest.param(["--shards", "2", "--cpus-per-shard", "0"], "--cpus-per-shard must be >= 1", id="no-cpus"),
        pytest.param(["--launcher", "local"], "--launcher needs --shards N", id="launcher-without-shards"),
    ],
)
def test_bad_shard_flags_are_one_line_and_write_nothing(tmp_path, capsys, args, fragment):
    out = tmp_path / "study"
    code, stdout, err = run_main(capsys, "train", *STUDY, *args, "--out", out, "--no-pin-cpu")
    assert code == 2 and stdout == "" and err.count("\n") == 1 and err.startswith("jaxlander: error:"), err
    assert fragment in err and "Traceback" not in err, err
    assert not out.exists()


def test_launcher_ray_without_ray_names_the_extra(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError
    out = tmp_path / "study"
    code, _, err = run_main(capsys, "train", *STUDY, "--shards", "2", "--launcher", "ray", "--out", out, "--no-pin-cpu")
    assert code == 2 and err.count("\n") == 1 and "pip install 'jaxlander[ray]'" in err, err
    assert not out.exists()


def test_merge_refuses_an_unfinished_study(tmp_path, capsys):
    config = grid(lambda algo: preset("report", algo), {"seeds": (0, 1)}, {"lr": (1e-3, 3e-3)})
    shards.create(tmp_path / "study", config, 2, fresh=True)
    code, _, err = run_main(capsys, "train", "--merge", tmp_path / "study")
    assert code == 2 and err.count("\n") == 1 and "shards 0, 1 of 2 are not finished" in err, err
    assert not (tmp_path / "study" / "summary.json").exists()


def test_split_is_seed_major_with_sizes_within_one():
    config = grid(lambda algo: preset("report", algo), {"seeds": (0, 1, 2)}, {"lr": (1e-3, 3e-3)})
    # Agents are variant-major: 0-2 are lr 0.001 with seeds 0-2, 3-5 lr 0.003.
    assert shards.split(config, 3) == [(0, 3), (1, 4), (2, 5)]
    assert shards.split(config, 4) == [(0, 3), (1, 4), (2,), (5,)]
    assert shards.split(config, 1) == [tuple(range(6))]
    with pytest.raises(ConfigError, match="at most 6"):
        shards.split(config, 7)
    for n in range(1, 7):
        got = shards.split(config, n)
        assert sorted(g for s in got for g in s) == list(range(6))
        assert max(map(len, got)) - min(map(len, got)) <= 1


def test_a_second_launcher_on_a_running_study_stops_at_once(tmp_path, capsys):
    from jaxlander.runtime import rundir

    config = grid(lambda algo: preset("report", algo), {"seeds": (0, 1)}, {"lr": (1e-3, 3e-3)})
    study = shards.create(tmp_path / "study", config, 2, fresh=True)
    with rundir.run_lock(study.out):  # as the first launcher holds it while its shards train
        code, _, err = run_main(capsys, "train", "--resume", study.out, "--no-pin-cpu")
    assert code == 2 and err.count("\n") == 1 and "is in use" in err, err
    assert not (study.out / "shards").exists() and not (study.out / "launch").exists()

"""Populations of several programs (config/programs.py): which agents share one vmapped program,
each program's own config, its shards and learners, and, slow, a mixed run trained by the CLI
whose agents get bit for bit what their programs trained alone get, resumed after a kill, and
evaluated and exported by agent."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from study_support import cli_env, rows

from jaxlander import cli
from jaxlander.cli.args import config_from_args
from jaxlander.cli.parser import build_parser
from jaxlander.config import ConfigError, Execution, members
from jaxlander.config.files import read_config_file
from jaxlander.config.programs import check_one_program, label, program_config, programs
from jaxlander.runtime import shards
from jaxlander.study import learners


def cfg(*argv) -> "object":
    """The Config `jaxlander train ARGV` trains."""
    return config_from_args(build_parser().parse_args(["train", *argv]))


def test_one_family_differing_in_per_agent_hyperparameters_is_one_program():
    for argv in (("--algo", "dqn", "double_dqn"), ("--algo", "c51", "--v-min", "-100", "-300")):
        config = cfg(*argv, "--seeds", "0-1")
        assert len(config.variants) == 2 and len(programs(config)) == 1
        assert check_one_program(config) is config  # jaxlander.train's one program
        assert program_config(config, programs(config)[0]) == config
        assert learners.plan(config).learners == 1 and "programs" not in learners.plan(config).describe()


@pytest.mark.parametrize(
    "mixed, alone",
    [
        (("--algo", "dqn", "c51"), [("--algo", "dqn"), ("--algo", "c51")]),
        (("--algo", "c51", "rainbow"), [("--algo", "c51"), ("--algo", "rainbow")]),
        (("--algo", "rainbow", "dqn", "double_dqn"), [("--algo", "rainbow"), ("--algo", "dqn", "double_dqn")]),
        (
            ("--algo", "dqn", "c51", "--v-min", "-100", "-300", "--atoms", "21"),
            [("--algo", "dqn"), ("--algo", "c51", "--v-min", "-100", "-300", "--atoms", "21")],
        ),
    ],
    ids=lambda v: " ".join(v) if isinstance(v, tuple) else "",
)
def test_each_program_is_configured_as_a_run_of_its_agents_alone(mixed, alone):
    config = cfg(*mixed, "--seeds", "0-1")
    groups = programs(config)
    assert [program_config(config, p) for p in groups] == [cfg(*a, "--seeds", "0-1") for a in alone]
    # each agent's program is a function of its own config, and the groups cover the agents in order
    assert [g for p in groups for g in p.agents] == list(range(len(members(config))))
    with pytest.raises(ConfigError, match=f"train as {len(groups)} programs .*jaxlander.study.train") as err:
        check_one_program(config)
    assert "\n" not in str(err.value)


def test_c51_beside_rainbow_is_two_programs_that_differ_in_rainbows_pieces():
    config = cfg("--algo", "c51", "rainbow", "--seeds", "0-2")
    c51, rainbow = programs(config)
    assert (c51.agents, rainbow.agents) == ((0, 1, 2), (3, 4, 5))
    assert label(config, c51) == "c51 atoms=51 noisy=False n_step=1 prioritized=False dueling=False"
    assert label(config, rainbow) == "rainbow atoms=51 noisy=True n_step=3 prioritized=True dueling=True"
    r = program_config(config, rainbow)
    assert (r.algo, r.prioritized, r.n_step, r.dueling, r.noisy, r.double) == ("rainbow", True, 3, True, True, True)


def test_jaxlander_train_refuses_several_programs_in_one_line_and_writes_nothing(tmp_path):
    from jaxlander.api.training import train

    with pytest.raises(ConfigError, match="jaxlander.study.train"):
        train(cfg("--algo", "dqn", "c51"), out=tmp_path / "run")
    assert not (tmp_path / "run").exists()


def test_shards_of_several_programs_hold_one_program_each():
    config = cfg("--algo", "dqn", "c51", "--seeds", "0-3")  # agents 0-3 dqn, 4-7 c51
    assert shards.split(config, 2) == [(0, 1, 2, 3), (4, 5, 6, 7)]
    assert shards.split(config, 3) == [(0, 1), (2, 3), (4, 5, 6, 7)]  # seed-major within a program
    assert shards.split(config, 4) == [(0, 1), (2, 3), (4, 5), (6, 7)]
    assert shards.program_shards([6, 1], 3) == [2, 1] and shards.program_shards([3, 9], 4) == [1, 3]
    with pytest.raises(ConfigError, match="at least 2, one per program"):
        shards.split(config, 1)
    study = shards.Study(Path("x"), config, tuple(shards.split(config, 3)))
    c51 = study.shard_config(2)
    assert c51 == cfg("--algo", "c51", "--seeds", "0-3").replace(agent_subset=(0, 1, 2, 3))
    assert study.shard_config(1).agent_subset == (2, 3) and study.shard_config(1).algo == "dqn"


def test_the_learner_plan_gives_each_program_learners_of_its_own():
    config = cfg("--algo", "dqn", "c51", "--seeds", "0-5", "--num-envs", "1")  # 6 agents a program: 2 each
    plan = learners.plan(config)
    assert plan.widths == (3, 3, 3, 3) and plan.limit is None
    placed = plan.describe()["programs"]
    assert [(p["program"], p["agents"], p["learners"]) for p in placed] == [
        ("dqn noisy=False", list(range(6)), [0, 1]),
        ("c51 atoms=51 noisy=False", list(range(6, 12)), [2, 3]),
    ]
    one = learners.plan(config, learners=1)  # one learner per program, one after another
    assert one.widths == (6, 6) and one.at_once == 1 and one.describe()["at_most"] == 1
    assert learners.plan(config, learners=3).widths == (3, 3, 6)  # the first of equals gets the extra one
    gpu = learners.plan(config, because="a GPU")
    assert gpu.widths == (6, 6) and gpu.at_once == 1 and "a GPU" in gpu.why
    assert learners.plan(config, Execution(track="csv")).at_once == 1  # a tracker: one learner each, in turn


def test_print_config_names_the_programs_and_reads_back(tmp_path, capsys):
    assert cli.main(["train", "--algo", "c51", "rainbow", "--seeds", "0-1", "--print-config"]) == 0
    text = capsys.readouterr().out
    assert text.splitlines()[:3] == [
        "# the agents train as 2 programs, each as learners of its own in one run directory:",
        "#   c51 atoms=51 noisy=False n_step=1 prioritized=False dueling=False: agents 0, 1",
        "#   rainbow atoms=51 noisy=True n_step=3 prioritized=True dueling=True: agents 2, 3",
    ]
    (tmp_path / "c.toml").write_text(text)
    assert "variants" in read_config_file(tmp_path / "c.toml")
    assert cfg("--config", str(tmp_path / "c.toml")) == cfg("--algo", "c51", "rainbow", "--seeds", "0-1")


def test_a_tune_space_searches_one_familys_algos():
    from jaxlander.config import preset
    from jaxlander.config.space import parse_space

    one = {"algo": {"type": "categorical", "choices": ["dqn", "double_dqn"]}}
    assert [p.choices for p in parse_space(one, preset("fast"))] == [("dqn", "double_dqn")]
    with pytest.raises(ConfigError, match="of 2 families .dqn, c51., which train as separate programs"):
        parse_space({"algo": {"type": "categorical", "choices": ["dqn", "c51"]}}, preset("fast"))


# ---- slow: trained by the CLI ----------------------------------------------------------------
TINY = [
    "--env-id",
    "CartPole-v1",
    "--preset",
    "report",
    "--seeds",
    "0",
    "1",
    "--buffer-size",
    "2000",
    "--learning-starts",
    "100",
    "--batch-size",
    "32",
    "--hidden",
    "16",
    "16",
    "--total-steps",
    "600",
    "--log-every",
    "200",
    "--checkpoint-every",
    "200",
    "--eval-episodes",
    "2",
    "--no-stop-when-solved",
    "--no-progress",
]


def _train(out: Path, *argv, env=None) -> Path:
    done = subprocess.run(
        [sys.executable, "-m", "jaxlander.cli", "train", *TINY, *argv, "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=900,
        env=env or cli_env(JAXLANDER_CORES_DIR=str(out.parent / "cores")),
    )
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    return out


def _agents(run: Path, first: int, count: int, drop=()) -> dict:
    """Agents first..first+count-1 of `run`: their episodes and metrics rows (without timings and
    the columns `drop`, renumbered from 0), and their summary entries (without timings)."""
    out = {}
    for name in ("episodes.csv", "metrics.csv"):
        out[name] = [
            {**{k: v for k, v in r.items() if k not in drop}, "agent": str(int(r["agent"]) - first)}
            for r in rows(run / name)
            if first <= int(r["agent"]) < first + count
        ]
    timing = {"agent", "wall_s", "env_steps_per_s", "solved_wall_s", "started_wall_s", *drop}
    agents = json.loads((run / "summary.json").read_text())["agents"]
    out["summary"] = [{k: v for k, v in a.items() if k not in timing} for a in agents[first : first + count]]
    return out


@pytest.fixture(scope="module")
def mixed_runs(tmp_path_factory):
    """`--algo dqn c51` (2 seeds each) as one CLI run, and each family's 2 seeds alone."""
    root = tmp_path_factory.mktemp("mixed")
    return {
        "mixed": _train(root / "mixed", "--algo", "dqn", "c51"),
        "dqn": _train(root / "dqn", "--algo", "dqn"),
        "c51": _train(root / "c51", "--algo", "c51"),
    }


@pytest.mark.slow
def test_a_mixed_run_gives_each_agent_the_bits_of_its_program_alone(mixed_runs):
    mixed = mixed_runs["mixed"]
    study = shards.open_study(mixed)
    assert study.agents == ((0, 1), (2, 3))
    placed = json.loads((mixed / "summary.json").read_text())["placement"]["programs"]
    assert [p["agents"] for p in placed] == [[0, 1], [2, 3]]
    varied = ("algo", "target_update")  # the mixed run's own columns (report preset: DQN has no target net)
    assert rows(mixed / "episodes.csv")[0]["algo"] == "dqn" and rows(mixed / "episodes.csv")[-1]["algo"] == "c51"
    assert _agents(mixed, 0, 2, varied) == _agents(mixed_runs["dqn"], 0, 2)
    assert _agents(mixed, 2, 2, varied) == _agents(mixed_runs["c51"], 0, 2)
    meta = [json.loads(next((study.shard_dir(i) / "checkpoints").glob("ckpt-*/meta.json")).read_text()) for i in (0, 1)]
    assert [m["algorithm"] for m in meta] == ["dqn", "c51"]  # the family each learner saved


@pytest.mark.slow
def test_evaluate_and_export_of_a_mixed_run_use_each_agents_family(mixed_runs, tmp_path, capsys):
    def evaluated(run):
        assert cli.main(["evaluate", str(run), "--episodes", "2"]) == 0
        return json.loads(capsys.readouterr().out)["agents"]

    both = evaluated(mixed_runs["mixed"])
    assert both == evaluated(mixed_runs["dqn"]) + evaluated(mixed_runs["c51"])
    assert cli.main(["export", str(mixed_runs["mixed"]), str(tmp_path / "e2"), "--agent", "2"]) == 0
    exported = json.loads((tmp_path / "e2" / "config.json").read_text())
    assert exported["algo"] == "c51" and json.loads((tmp_path / "e2" / "policy.json").read_text())["agent"] == 2
    assert cli.main(["export", str(mixed_runs["c51"]), str(tmp_path / "alone"), "--agent", "0"]) == 0
    capsys.readouterr()
    ours, theirs = np.load(tmp_path / "e2" / "params.npz"), np.load(tmp_path / "alone" / "params.npz")
    assert sorted(ours) == sorted(theirs) and all(np.array_equal(ours[k], theirs[k]) for k in ours)


@pytest.mark.slow
def test_c51_beside_rainbow_with_one_learner_runs_the_programs_one_after_another(tmp_path):
    run = _train(tmp_path / "mixed", "--algo", "c51", "rainbow", "--learners", "1", "--total-steps", "400")
    alone = _train(tmp_path / "rainbow", "--algo", "rainbow", "--total-steps", "400")
    placement = json.loads((run / "summary.json").read_text())["placement"]
    assert placement["chunk_widths"] == [2, 2] and placement["at_once"] == 1
    assert [p["program"].split()[0] for p in placement["programs"]] == ["c51", "rainbow"]
    varied = tuple(json.loads((run / "summary.json").read_text())["varied"])
    assert varied == ("algo", "double")  # the mixed run's own columns; the rainbow run alone varies none
    assert _agents(run, 2, 2, varied) == _agents(alone, 0, 2)


@pytest.mark.slow
@pytest.mark.skipif(not hasattr(os, "killpg"), reason="needs process groups")
def test_a_mixed_run_killed_with_sigkill_resumes_bit_for_bit(mixed_runs, tmp_path):
    killed = tmp_path / "killed"
    env = cli_env(JAXLANDER_CORES_DIR=str(tmp_path / "cores"))
    p = subprocess.Popen(
        [sys.executable, "-m", "jaxlander.cli", "train", *TINY, "--algo", "dqn", "c51", "--out", str(killed)],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    deadline = time.monotonic() + 600
    while not list(killed.glob("shards/*/checkpoints/ckpt-*")):
        assert time.monotonic() < deadline and p.poll() is None, "no checkpoint"
        time.sleep(0.05)
    os.killpg(p.pid, signal.SIGKILL)
    p.wait()
    assert not (killed / "summary.json").exists()
    again = subprocess.run(
        [sys.executable, "-m", "jaxlander.cli", "train", "--resume", str(killed), "--no-progress"],
        capture_output=True,
        text=True,
        timeout=900,
        env=env,
    )
    assert again.returncode == 0, again.stdout[-2000:] + again.stderr[-2000:]
    study = shards.open_study(killed)
    assert any(a["resumes_from"] for i in range(study.n) for a in shards.attempts(study, i))
    for name in ("episodes.csv", "metrics.csv"):
        assert rows(killed / name) == rows(mixed_runs["mixed"] / name), name


@pytest.mark.slow
def test_study_train_of_a_mixed_config_is_the_cli_run(mixed_runs, tmp_path, monkeypatch):
    from jaxlander import study

    monkeypatch.setenv("JAXLANDER_CORES_DIR", str(tmp_path / "cores"))
    config = cfg(*TINY, "--algo", "dqn", "c51")  # its run-layout flags are no part of the config
    summary = study.train(config, out=tmp_path / "run", execution=Execution(checkpoint_every=200))
    assert [p["agents"] for p in summary["placement"]["programs"]] == [[0, 1], [2, 3]]
    for name in ("episodes.csv", "metrics.csv"):
        assert rows(tmp_path / "run" / name) == rows(mixed_runs["mixed"] / name), name

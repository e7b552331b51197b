"""docs/concepts/new-algorithm.md: a user's algorithm family from outside the package. Its module
registers Munchausen-DQN; the page's library and command-line blocks run as written from a fresh
directory, and a run of it resumes bit for bit after kill -9, evaluates, exports and loads with
load_policy. Every run is a subprocess in a temporary directory: a registered family stays
registered in its process, and this one's must not leak into the other tests."""

from __future__ import annotations

import csv
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

TESTS = Path(__file__).parent
PAGE = TESTS.parent / "docs" / "concepts" / "new-algorithm.md"
MODULE = "munchausen_dqn"


def block(lang: str, marker: str) -> str:
    """The one ```lang block of the page that contains `marker`."""
    blocks = [b for b in re.findall(rf"```{lang}\n(.*?)```", PAGE.read_text(), re.S) if marker in b]
    assert len(blocks) == 1, marker
    return blocks[0]


def env() -> dict:
    root = str(TESTS.parent)  # this tree's jaxlander, whatever the venv's editable install points at
    path = os.pathsep.join([root, str(TESTS), os.environ.get("PYTHONPATH", "")])
    return dict(os.environ, JAX_PLATFORMS="cpu", PYTHONPATH=path)


def fresh(tmp_path: Path) -> Path:
    """A new working directory holding only the page's module."""
    (tmp_path / f"{MODULE}.py").write_text(block("python", f"# {MODULE}.py"))
    return tmp_path


def run(cmd, cwd: Path, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, cwd=cwd, env=env())


def cli(*args, cwd: Path, timeout: float = 600) -> subprocess.CompletedProcess:
    return run([sys.executable, "-m", "jaxlander.cli", *map(str, args)], cwd, timeout)


# ---- quick: the module's size, its registration, and bad input -------------------------------------


def test_the_module_is_at_most_120_lines_of_public_api():
    code = block("python", f"# {MODULE}.py")
    assert len(code.splitlines()) <= 120
    imported = set(re.findall(r"^(?:from|import) (jaxlander[\w.]*)", code, re.M))
    assert imported == {"jaxlander", "jaxlander.algorithms", "jaxlander.config.families.dqn"}


def test_the_module_registers_its_algo_with_its_hyperparameters(tmp_path):
    code = (
        f"import jaxlander, {MODULE}\n"
        "c = jaxlander.validate(jaxlander.Config(algo='munchausen', imports=('munchausen_dqn',)).replace(m_tau=0.1))\n"
        "d = c.to_dict()\n"
        "print(d['imports'], d['m_tau'], d['m_alpha'], jaxlander.Config.from_dict(d) == c)\n"
        "print('imports' in jaxlander.Config().to_dict())\n"
        "from jaxlander.config import families\n"
        "print(families.unrecorded_import(c), families.unrecorded_import(c.replace(imports=())))\n"
    )
    proc = run([sys.executable, "-c", code], fresh(tmp_path))
    assert proc.returncode == 0, proc.stderr[-2000:]
    lines = proc.stdout.splitlines()
    assert lines[:2] == ["('munchausen_dqn',) 0.1 0.9 True", "False"]
    assert lines[2].startswith("None --algo munchausen is registered by module munchausen_dqn, which the config's")
    assert lines[2].endswith("add imports=('munchausen_dqn',)")


@pytest.mark.parametrize(
    "args, message",
    [
        (["--import", "munchausen_dqm", "--algo", "munchausen"], "cannot import 'munchausen_dqm' (--import)"),
        (["--algo", "munchausen"], "unknown algo 'munchausen' (--algo)"),
        (["--import", "not-a-module"], "--import takes a module name"),
        (["--import", MODULE, "--algo", "munchausen", "--m-tau", "0"], "--m-tau must be > 0, got 0.0"),
        (["--import", MODULE, "--m-tau", "0.1"], "--m-tau is a hyperparameter of munchausen, not of --algo double_dqn"),
    ],
    ids=["misspelled-module", "no-import", "bad-name", "bad-value", "other-family"],
)
def test_a_bad_import_is_one_line_and_exit_2(tmp_path, args, message):
    proc = cli("train", *args, "--out", "runs/x", cwd=fresh(tmp_path))
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert message in proc.stderr and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert not (tmp_path / "runs").exists()


def test_the_modules_hyperparameters_are_flags_in_its_own_help_group(tmp_path):
    proc = cli("train", "--import", MODULE, "--help", cwd=fresh(tmp_path))
    assert proc.returncode == 0, proc.stderr[-2000:]
    group = proc.stdout.split("munchausen (--algo munchausen)", 1)[1]
    assert all(f"--m-{name}" in group for name in ("alpha", "tau", "clip"))


def test_a_module_that_raises_is_one_line_and_exit_2(tmp_path):
    (tmp_path / "broken_algo.py").write_text("raise RuntimeError('no luck')\n")
    proc = cli("train", "--import", "broken_algo", "--algo", "munchausen", cwd=tmp_path)
    assert proc.returncode == 2
    assert proc.stderr.strip() == (
        "jaxlander: error: cannot import 'broken_algo' (--import): it raised RuntimeError: no luck"
    )


# ---- slow: the page's blocks as written, and a run's whole life ------------------------------------


@pytest.mark.slow
def test_the_pages_blocks_run_as_written_from_a_fresh_directory(tmp_path):
    """The library block (two seeds, one population), run twice as a notebook cell would be,
    then the command-line block with the `jaxlander` script (whose sys.path lacks the working
    directory), then load_policy on the export in a process that imported nothing first."""
    cwd = fresh(tmp_path)
    code = block("python", f"import {MODULE}")
    for _ in range(2):
        proc = run([sys.executable, "-c", code], cwd)
        assert proc.returncode == 0, proc.stderr[-2000:]
        lines = proc.stdout.splitlines()
        assert [line.split()[0] for line in lines[:2]] == ["0", "1"]
        assert all(10 <= float(line.split()[1]) <= 500 for line in lines[:2])  # CartPole's bounds, a greedy mean
    assert json.loads((cwd / "runs/munchausen/config.json").read_text())["imports"] == [MODULE]

    script = Path(sys.executable).parent / "jaxlander"
    if not script.is_file():
        pytest.skip("no jaxlander console script next to this Python (pip install -e .)")
    path = f"{script.parent}{os.pathsep}{os.environ.get('PATH', '')}"
    for line in block("bash", f"--import {MODULE}").strip().splitlines():
        proc = subprocess.run(
            line, shell=True, capture_output=True, text=True, timeout=600, cwd=cwd, env={**env(), "PATH": path}
        )
        assert proc.returncode == 0, (line, proc.stderr[-2000:])
    config = json.loads((cwd / "runs/munchausen-cli/config.json").read_text())
    assert (config["algo"], config["imports"], config["m_tau"]) == ("munchausen", [MODULE], 0.05)
    assert json.loads((cwd / "exports/munchausen/config.json").read_text())["imports"] == [MODULE]
    load = (
        "import jaxlander\n"
        "a = jaxlander.load_policy('exports/munchausen')\n"
        "b = jaxlander.load_policy('runs/munchausen-cli', agent=1)\n"
        "obs = [[0.0, 0.0, 0.05, 0.0], [0.01, -0.2, -0.03, 0.3]]\n"
        "print((a.q_values(obs) == b.q_values(obs)).all(), a.config.algo, list(a(obs)) == list(b(obs)))\n"
    )
    proc = run([sys.executable, "-c", load], cwd)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.split() == ["True", "munchausen", "True"]


RUN = [
    "--import",
    MODULE,
    "--algo",
    "munchausen",
    "--env-id",
    "CartPole-v1",
    "--seeds",
    "0",
    "1",
    "--hidden",
    "32",
    "32",
    "--buffer-size",
    "5000",
    "--learning-starts",
    "100",
    "--total-steps",
    "1500",
    "--checkpoint-every",
    "250",
    "--log-every",
    "100",
    "--eval-episodes",
    "3",
    "--no-stop-when-solved",
    "--no-progress",
]


def rows(path: Path, *dropped) -> list:
    with open(path, newline="") as f:
        return [{k: v for k, v in r.items() if k not in dropped} for r in csv.DictReader(f)]


def newest_state(run_dir: Path) -> dict:
    newest = sorted((run_dir / "checkpoints").glob("ckpt-*"))[-1]
    with np.load(newest / "state.npz") as data:
        return {newest.name + "/" + k: data[k] for k in data.files}


@pytest.mark.slow
def test_a_run_resumes_bitwise_after_kill_9_evaluates_exports_and_loads(tmp_path):
    cwd = fresh(tmp_path)
    ref = cli("train", *RUN, "--out", "runs/ref", cwd=cwd)
    assert ref.returncode == 0, ref.stderr[-2000:]
    killed = run([sys.executable, str(TESTS / "faults.py"), "kill-after-save=2", "train", *RUN, "--out", "runs/k"], cwd)
    assert killed.returncode == -9, killed.stderr[-2000:]
    assert not (cwd / "runs/k/summary.json").exists()
    resumed = cli("train", "--resume", "runs/k", "--no-progress", cwd=tmp_path)  # the module from config.json
    assert resumed.returncode == 0, resumed.stderr[-2000:]

    a, b = cwd / "runs/ref", cwd / "runs/k"
    assert rows(a / "episodes.csv", "wall_s") == rows(b / "episodes.csv", "wall_s")
    assert rows(a / "metrics.csv", "wall_s", "env_steps_per_s") == rows(b / "metrics.csv", "wall_s", "env_steps_per_s")
    timed = ("solved_wall_s", "started_wall_s")
    agents = [
        [{k: v for k, v in x.items() if k not in timed} for x in json.loads((r / "summary.json").read_text())["agents"]]
        for r in (a, b)
    ]
    assert agents[0] == agents[1]
    sa, sb = newest_state(a), newest_state(b)
    assert sa.keys() == sb.keys()
    for k in sa:
        np.testing.assert_array_equal(sa[k], sb[k], err_msg=k)

    evaluated = cli("evaluate", "runs/k", "--episodes", "3", cwd=cwd)
    assert evaluated.returncode == 0, evaluated.stderr[-2000:]
    exported = cli("export", "runs/k", "exports/k", "--agent", "1", cwd=cwd)
    assert exported.returncode == 0, exported.stderr[-2000:]
    load = (
        "import jaxlander\n"
        "p = jaxlander.load_policy('exports/k')\n"
        "print(p.config.algo, p.config.seeds, int(p([0.0, 0.0, 0.05, 0.0])) in (0, 1))\n"
    )
    proc = run([sys.executable, "-c", load], cwd)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.split() == ["munchausen", "(1,)", "True"]


@pytest.mark.slow
def test_learner_processes_import_the_module_from_config_json(tmp_path):
    """`--learners 2`: each learner is a `jaxlander train --resume` process of its own, which knows
    the algo only by importing the module that config.json names."""
    cwd = fresh(tmp_path)
    args = [a if a != "1500" else "500" for a in RUN if a not in ("--checkpoint-every", "250")]
    proc = cli("train", *args, "--learners", "2", "--out", "runs/l", cwd=cwd)
    assert proc.returncode == 0, proc.stderr[-2000:]
    shards = sorted((cwd / "runs/l/shards").glob("*/config.json"))
    assert len(shards) == 2
    assert all(json.loads(p.read_text())["imports"] == [MODULE] for p in shards)
    evaluated = cli("evaluate", "runs/l", "--episodes", "2", cwd=cwd)
    assert evaluated.returncode == 0, evaluated.stderr[-2000:]

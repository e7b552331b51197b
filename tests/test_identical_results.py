"""Today's code trains the fixture configs to exactly the results commit 6986649 produced.

XLA compiles for the CPU it runs on, so bit-exact fixtures hold only where the numerics are those
that made them (tests/identical_runs.py, tests/numerics.py). Three kinds of guard:

- **Fixtures**, where this machine's numerics fingerprint (and jax/jaxlib) equals a fixture set's:
  the fresh and resumed runs equal that set exactly. Elsewhere these tests are skipped, saying what
  differs.
- **Same machine**, always: each fixture config trained in two fresh processes gives identical
  results, and a run rewound to a middle checkpoint and resumed equals the uninterrupted run.
- **6986649 beside the working tree**, only where no fixture set matches: 6986649 is extracted with
  `git archive` and trains the same configs on this machine (in the same venv), and the working tree's runs
  must equal its runs exactly: the fixtures' comparison, made here.

The comparison is exact: every CSV cell (wall-clock columns aside) and every summary value (timings
aside). After a few hundred gradient steps a last-bit difference flips an action and the runs part,
so a tolerance would prove nothing.
"""

import csv
import json
import shutil
import subprocess
from pathlib import Path

import pytest
from identical_runs import CASES, SETS, command, reference_env, reference_tree
from numerics import differences, fingerprint

from jaxlander.api.training import resume
from jaxlander.runtime import checkpoint

TIMING_KEYS = {"wall_s", "compile_s", "env_steps_per_s"}
AGENT_TIMING_KEYS = {"solved_wall_s", "started_wall_s"}
RESUMED = ["report", "max_live"]


def rows(path: Path, *drop):
    with open(path, newline="") as f:
        return [{k: v for k, v in r.items() if k not in drop} for r in csv.DictReader(f)]


def summary(path: Path, keys=None) -> dict:
    """summary.json without timings; with `keys` (the fixture's summary), only what 6986649 wrote:
    keys added since (new summary fields) are not part of the comparison."""
    s = json.loads(path.read_text())
    if keys is not None:
        s = {k: s[k] for k in keys}
        s["agents"] = [{k: a[k] for k in keys["agents"][0]} for a in s["agents"]]
    s = {k: v for k, v in s.items() if k not in TIMING_KEYS}
    s["agents"] = [{k: v for k, v in a.items() if k not in AGENT_TIMING_KEYS} for a in s["agents"]]
    return s


def assert_same_results(run: Path, want: Path) -> None:
    """`run`'s logs equal `want`'s (a fixture case or another run), timings aside."""
    assert rows(run / "episodes.csv", "wall_s") == rows(want / "episodes.csv", "wall_s")
    assert rows(run / "metrics.csv", "wall_s", "env_steps_per_s") == rows(
        want / "metrics.csv", "wall_s", "env_steps_per_s"
    )
    wanted = json.loads((want / "summary.json").read_text())
    assert summary(run / "summary.json", keys=wanted) == summary(want / "summary.json")


@pytest.fixture(scope="module")
def numerics():
    """(the fixture set made with this machine's numerics, or None; why none matches)."""
    here = fingerprint()
    found = {s: differences(json.loads((s / "numerics.json").read_text()), here) for s in SETS}
    match = next((s for s, d in found.items() if not d), None)
    closest = min(found, key=lambda s: len(found[s]))
    why = f"fixtures made with other numerics ({closest.name}): {'; '.join(found[closest])}"
    return match, why


def train_in(out: Path, env=None, cwd=None) -> subprocess.Popen:
    """A fresh process that trains every case (from the first set's configs) into `out`."""
    with open(out.parent / f"{out.name}.log", "w") as log:
        return subprocess.Popen(command(SETS[0], out), stdout=log, stderr=subprocess.STDOUT, env=env, cwd=cwd)


def finished(proc: subprocess.Popen, out: Path) -> Path:
    assert proc.wait(timeout=1800) == 0, (out.parent / f"{out.name}.log").read_text()[-3000:]
    return out


@pytest.fixture(scope="module")
def runs(tmp_path_factory, numerics):
    """Every case trained by the working tree's code in two fresh processes at once, and, where no fixture set
    matches this machine, by 6986649 beside them: {"first", "second", "reference"} -> their OUT."""
    root = tmp_path_factory.mktemp("identical")
    procs = {k: (train_in(root / k), root / k) for k in ("first", "second")}
    if numerics[0] is None:
        tree = root / "tree-6986649"
        why = reference_tree(tree)
        procs["reference"] = (
            (why, None) if why else (train_in(root / "reference", reference_env(tree), cwd=root), root / "reference")
        )
    return {k: p if out is None else finished(p, out) for k, (p, out) in procs.items()}


@pytest.fixture(scope="module")
def resumed(runs, tmp_path_factory):
    """The first process's report and max_live runs, rewound to a middle checkpoint (later log rows
    left in place, as after a crash) and resumed: {case: run dir}."""
    done = {}
    for name in RESUMED:
        copy = tmp_path_factory.mktemp("resumed") / name
        shutil.copytree(runs["first"] / "runs" / name, copy)
        (copy / "summary.json").unlink()
        found = sorted(checkpoint.checkpoints(copy), key=lambda p: p.name)
        for later in found[len(found) // 2 :]:
            shutil.rmtree(later)
        resume(copy)
        done[name] = copy
    return done


@pytest.mark.slow
@pytest.mark.parametrize("name", CASES)
def test_fresh_run_equals_the_6986649_fixture(runs, numerics, name):
    if numerics[0] is None:
        pytest.skip(numerics[1])
    assert_same_results(runs["first"] / name, numerics[0] / name)


@pytest.mark.slow
@pytest.mark.parametrize("name", RESUMED)
def test_resumed_run_equals_the_6986649_fixture(resumed, numerics, name):
    if numerics[0] is None:
        pytest.skip(numerics[1])
    assert_same_results(resumed[name], numerics[0] / name)


@pytest.mark.slow
@pytest.mark.parametrize("name", CASES)
def test_two_fresh_processes_train_identically(runs, name):
    assert_same_results(runs["second"] / name, runs["first"] / name)


@pytest.mark.slow
@pytest.mark.parametrize("name", RESUMED)
def test_resumed_run_equals_the_uninterrupted_run(resumed, runs, name):
    assert_same_results(resumed[name], runs["first"] / name)


@pytest.mark.slow
@pytest.mark.parametrize("name", CASES)
def test_6986649_trains_what_this_tree_trains_here(runs, numerics, name):
    """Where no fixture set matches: the fixtures' comparison, with 6986649 run on this machine."""
    if numerics[0] is not None:
        pytest.skip(f"this machine's numerics match {numerics[0].name}: the fixture tests compare exactly")
    if isinstance(runs["reference"], str):
        pytest.skip(f"{numerics[1]}, and {runs['reference']}")
    assert_same_results(runs["first"] / name, runs["reference"] / name)

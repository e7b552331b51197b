"""Today's code trains the fixture configs to exactly the results commit 6986649 produced.

The fixtures (tests/fixtures/identical/, made by `tests/identical_runs.py` at 6986649) were made on
this project's 2-core x86-64 CI machine with jax 0.10.2. The comparison is exact: every CSV cell
(wall-clock columns aside) and every summary value (timings aside). XLA compiles for the CPU it runs
on, so a machine with other vector units (no AVX-512, an ARM CPU) or another jax/XLA release can
round the matmuls differently; there the test would need regenerated fixtures, not a tolerance
(after a few hundred gradient steps a last-bit difference flips an action and the runs part).
"""

import csv
import json
import shutil
from pathlib import Path

import pytest

from jaxlander import checkpoint
from jaxlander.config import Config
from jaxlander.train import resume, train

from identical_runs import FIXTURES

TIMING_KEYS = {"wall_s", "compile_s", "env_steps_per_s"}
AGENT_TIMING_KEYS = {"solved_wall_s", "started_wall_s"}


def fixture_config(name: str) -> Config:
    return Config.from_dict(json.loads((FIXTURES / name / "config.json").read_text()))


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


def assert_matches_fixture(run: Path, name: str) -> None:
    want = FIXTURES / name
    assert rows(run / "episodes.csv", "wall_s") == rows(want / "episodes.csv", "wall_s")
    assert (rows(run / "metrics.csv", "wall_s", "env_steps_per_s")
            == rows(want / "metrics.csv", "wall_s", "env_steps_per_s"))
    fixture = json.loads((want / "summary.json").read_text())
    assert summary(run / "summary.json", keys=fixture) == summary(want / "summary.json")


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Each fixture config trained once by today's code (shared by the fresh and resume tests)."""
    out = tmp_path_factory.mktemp("identical")
    done = {}
    for name in ("report", "fast", "max_live", "compacted"):
        train(fixture_config(name), out=out / name)
        done[name] = out / name
    return done


@pytest.mark.slow
@pytest.mark.parametrize("name", ["report", "fast", "max_live", "compacted"])
def test_fresh_run_equals_the_6986649_fixture(runs, name):
    assert_matches_fixture(runs[name], name)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["report", "max_live"])
def test_resumed_run_equals_the_6986649_fixture(runs, tmp_path, name):
    """Rewound to a middle checkpoint (later log rows left in place, as after a crash) and resumed."""
    copy = tmp_path / name
    shutil.copytree(runs[name], copy)
    (copy / "summary.json").unlink()
    found = sorted(checkpoint.checkpoints(copy), key=lambda p: p.name)
    for later in found[len(found) // 2:]:
        shutil.rmtree(later)
    resume(copy)
    assert_matches_fixture(copy, name)

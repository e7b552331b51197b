"""The runs whose results must stay bit for bit what commit 6986649 produced.

A fixture set, tests/fixtures/identical/<set>/, holds for each case the config.json, episodes.csv,
metrics.csv and summary.json that 6986649 trained, and numerics.json: the fingerprint of the machine
whose numerics made them (tests/numerics.py). The one set today, xeon-avx512-jax0.10.2, was made
by 6986649 on this project's 2-core AVX-512 Xeon CI machine with jax 0.10.2; its numerics.json was
recorded later on the same kind of machine, whose runs still match the set bit for bit.

    python tests/identical_runs.py train SET OUT   # each case of SET, trained by the jaxlander imported
    python tests/identical_runs.py make NAME       # a new fixture set, for a new kind of machine

`train` reads each case's config from SET/<case>/config.json (so a retuned preset cannot move it),
trains it into OUT/runs/<case> and copies the logs to OUT/<case>/. It imports only `Config.from_dict`
and `train`, which 6986649 has too, so it runs under that tree as well (`PYTHONPATH=<tree>`). Where
the tree has `Execution` (the current one), the run-layout keys of config.json (checkpoint cadence and
retention, compaction, ...) are given as one, so each case checkpoints as 6986649 did.

Making fixtures for a new kind of machine (another ISA, ARM, another jax/jaxlib): on that machine, in
a clone with history, run `python tests/identical_runs.py make NAME` (NAME says the machine, e.g.
`epyc-avx2-jax0.10.2`). It extracts 6986649 with `git archive` into a temporary directory, trains
every case of the existing set with that tree's code, and writes the new set with this machine's
numerics.json. Check that `python -m pytest tests/test_identical_results.py` then compares exactly
there, and commit the set. Fixtures are only ever made by 6986649, never by the working tree's code.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

LOGS = ("config.json", "episodes.csv", "metrics.csv", "summary.json")
CASES = ("report", "fast", "max_live", "compacted")
FIXTURES = Path(__file__).parent / "fixtures" / "identical"
SETS = sorted(p for p in FIXTURES.iterdir() if (p / "numerics.json").exists())
REFERENCE = "6986649"  # the commit whose results the fixtures hold
ROOT = Path(__file__).resolve().parent.parent


def train_cases(fixture_set: Path, out: Path) -> None:
    """Train every case of `fixture_set` with the jaxlander this process imports, into `out`."""
    import jaxlander  # the names both trees export (6986649 has no subpackages, nor Execution)

    for name in CASES:
        saved = json.loads((fixture_set / name / "config.json").read_text())
        run = out / "runs" / name
        if hasattr(jaxlander, "Execution"):  # the run layout (checkpoint cadence, ...) is an Execution now
            layout = {k: v for k, v in saved.items() if k in jaxlander.Execution.__dataclass_fields__}
            jaxlander.train(jaxlander.Config.from_dict(saved), out=run, execution=jaxlander.Execution(**layout))
        else:
            jaxlander.train(jaxlander.Config.from_dict(saved), out=run)
        (out / name).mkdir(parents=True, exist_ok=True)
        for f in LOGS:
            shutil.copy(run / f, out / name / f)
        print(name, "done", flush=True)


def command(fixture_set: Path, out: Path) -> list[str]:
    return [sys.executable, str(Path(__file__).resolve()), "train", str(fixture_set), str(out)]


def reference_tree(dest: Path, commit: str = REFERENCE) -> str | None:
    """Extract `commit`'s jaxlander/ (6986649's by default) into `dest`; None, or why it cannot be had here."""
    try:
        found = subprocess.run(
            ["git", "-C", str(ROOT), "cat-file", "-e", f"{commit}^{{commit}}"], capture_output=True, timeout=60
        )
        if found.returncode != 0:
            return f"commit {commit} is not in this checkout (a shallow clone, or no git history)"
        dest.mkdir(parents=True, exist_ok=True)
        archive = subprocess.run(
            ["git", "-C", str(ROOT), "archive", commit, "jaxlander"], capture_output=True, timeout=120, check=True
        ).stdout
        subprocess.run(["tar", "-x", "-C", str(dest)], input=archive, check=True, timeout=120)
    except (OSError, subprocess.SubprocessError) as e:
        return f"cannot extract commit {commit} with git: {e}"
    return None


def reference_env(tree: Path) -> dict:
    """The environment that makes a child import 6986649's jaxlander from `tree` (PYTHONPATH comes
    before the editable install's finder); the rest of the venv (jax, flax, gymnasium) is shared."""
    return dict(os.environ, JAX_PLATFORMS="cpu", PYTHONPATH=str(tree))


def make(name: str) -> None:
    sys.path.insert(0, str(Path(__file__).parent))
    from numerics import fingerprint

    dest = FIXTURES / name
    if dest.exists():
        sys.exit(f"{dest} exists already")
    with tempfile.TemporaryDirectory() as tmp:
        tree = Path(tmp) / "tree"
        why = reference_tree(tree)
        if why:
            sys.exit(why)
        out = Path(tmp) / "out"
        subprocess.run(command(SETS[0], out), env=reference_env(tree), check=True, cwd=tmp)
        for case in CASES:
            shutil.copytree(out / case, dest / case)
    (dest / "numerics.json").write_text(json.dumps(fingerprint(), indent=1) + "\n")
    print(f"wrote {dest}")


if __name__ == "__main__":
    if len(sys.argv) == 4 and sys.argv[1] == "train":
        train_cases(Path(sys.argv[2]), Path(sys.argv[3]))
    elif len(sys.argv) == 3 and sys.argv[1] == "make":
        make(sys.argv[2])
    else:
        sys.exit(__doc__)

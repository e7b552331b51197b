"""`jaxlander train` under two source trees, alternated: the wall time of whole commands (issue 29).

    git archive main | tar -x -C /tmp/tree-old
    python benchmarks/learners_ab.py /tmp/tree-old . --rounds 2 --case report8 --json ab.json

Cases (each a `jaxlander train` command, timed from its start to its exit, which for a
population that stops when solved is the last agent's stop, the final 100-episode evaluation
included):
  report8   --preset report --algo double_dqn --seeds 0-7 --total-steps 15000
  default10 --seeds 0-9 [--total-steps S]       the default command (fast preset)
  one       --total-steps S                      one agent of the fast preset
Each round runs the old tree, then the new one (the next round the other way round), one at a
time on every core, so each sees the whole machine. Reported per run: the wall time, the load
average before it, and each agent's episodes, last-100 mean and final evaluation (summary.json),
so the learning of both can be compared over the same seeds.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

CASES = {
    "report8": ["--preset", "report", "--algo", "double_dqn", "--seeds", "0-7", "--total-steps", "15000"],
    "default10": ["--seeds", "0-9"],
    "one": [],
}


def run(tree: Path, args: list, out: Path, cores_dir: Path | None = None) -> dict:
    # cwd: a directory of neither tree (`python -m` puts the cwd first on sys.path, before PYTHONPATH)
    env = dict(os.environ, PYTHONPATH=str(tree.resolve()))
    if cores_dir is not None:  # core claims of our own: other sessions' jaxlander runs do not take "free" cores
        env["JAXLANDER_CORES_DIR"] = str(cores_dir)
    load = os.getloadavg()
    t = time.perf_counter()
    p = subprocess.run(
        [sys.executable, "-m", "jaxlander.cli", "train", *args, "--out", str(out), "--no-progress"],
        capture_output=True,
        text=True,
        env=env,
        cwd=out.parent,
    )
    wall = time.perf_counter() - t
    if p.returncode != 0:
        raise SystemExit(f"{tree}: exit {p.returncode}\n{p.stdout}\n{p.stderr}")
    s = json.loads((out / "summary.json").read_text())
    code = subprocess.run(
        [sys.executable, "-c", "import jaxlander; print(jaxlander.__file__)"],
        capture_output=True,
        text=True,
        env=env,
        cwd=out.parent,
    ).stdout.strip()
    if not code.startswith(str(tree.resolve())):
        raise SystemExit(f"the run under {tree} imported {code}")
    keys = ("agent", "seed", "episodes", "env_steps", "final_mean100", "solved_env_steps", "eval_mean")
    agents = [{k: a.get(k) for k in keys} for a in s["agents"]]
    return {
        "wall_s": wall,
        "load_before": load,
        "placement": s.get("placement"),
        "agents": agents,
        "env_steps": s.get("env_steps"),
        "env_steps_per_s": s.get("env_steps_per_s"),
        "cores": s.get("cores"),
        "shards": [
            {k: x.get(k) for k in ("agents", "wall_s", "compile_s", "env_steps_per_s", "cores")}
            for x in s.get("shards", [])
        ],
    }


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("old", type=Path)
    ap.add_argument("new", type=Path)
    ap.add_argument("--case", choices=list(CASES), default="report8")
    ap.add_argument("--total-steps", type=int, default=None, help="override the case's --total-steps")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument(
        "--private-cores",
        action="store_true",
        help="claim cores in a directory of this script's own (JAXLANDER_CORES_DIR), so jaxlander "
        "runs of other sessions on a shared machine do not leave a tree without its env worker",
    )
    a = ap.parse_args()
    args = list(CASES[a.case])
    if a.total_steps is not None:
        args = [x for i, x in enumerate(args) if x != "--total-steps" and (i == 0 or args[i - 1] != "--total-steps")]
        args += ["--total-steps", str(a.total_steps)]
    tmp = Path(tempfile.mkdtemp(prefix="learners_ab-"))
    runs = {"old": [], "new": []}
    for r in range(a.rounds):
        for name in ("old", "new") if r % 2 == 0 else ("new", "old"):
            tree = a.old if name == "old" else a.new
            got = run(tree, args, tmp / f"{name}{r}", tmp / "cores" if a.private_cores else None)
            runs[name].append(got)
            print(
                json.dumps(
                    {
                        "round": r,
                        "tree": name,
                        "wall_s": round(got["wall_s"], 1),
                        "load_before": [round(x, 2) for x in got["load_before"]],
                    }
                ),
                flush=True,
            )
    med = {k: statistics.median(x["wall_s"] for x in v) for k, v in runs.items()}
    report = {
        "case": a.case,
        "command": "jaxlander train " + " ".join(args),
        "cpu_count": os.cpu_count(),
        "private_cores": a.private_cores,
        "median_wall_s": med,
        "speedup": med["old"] / med["new"],
        "runs": runs,
    }
    print(json.dumps({k: report[k] for k in ("case", "command", "median_wall_s", "speedup")}), flush=True)
    if a.json:
        a.json.write_text(json.dumps(report, indent=2) + "\n")
    shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()

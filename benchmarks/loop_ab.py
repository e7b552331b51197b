"""The same short training under two source trees, side by side: is a slower study the code or the machine?

    git worktree add --detach /tmp/old 87c6c69          # the code of the 1,752 s study
    python benchmarks/loop_ab.py /tmp/old . --rounds 3 --json ab.json

Each round starts one fresh `jaxlander.train` process per tree at the same time, each pinned to a
core of its own (taskset), and swaps the cores the next round, so both trees share the machine's
state alike. The workload is the report study's second population (its saved config,
`experiments/results/report/runs/shard01/config.json`) cut to `--seeds` and `--total-steps`,
without the final evaluation. Reported per run: the summary's env steps/s (compile excluded), the
wall-clock, and each thread's CPU seconds (the loop's own thread, XLA's). Both trees must train
the same agents to the same episodes: the script checks `episodes.csv`, timings aside.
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
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "experiments" / "results" / "report" / "runs" / "shard01" / "config.json"

CHILD = """
import json, os, sys, time
from jaxlander import Config, train  # both trees export them
cfg = json.load(open(sys.argv[1]))
cfg.update(json.loads(sys.argv[3]))
t = time.perf_counter()
train(Config.from_dict(cfg), out=sys.argv[2])
wall = time.perf_counter() - t
threads = {}
for tid in os.listdir("/proc/self/task"):
    stat = open(f"/proc/self/task/{tid}/stat").read()
    name, fields = stat[stat.index("(") + 1:stat.rindex(")")], stat[stat.rindex(")") + 2:].split()
    cpu = (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    if cpu > 0.5:
        threads["loop" if int(tid) == os.getpid() else f"{name}-{tid}"] = round(cpu, 1)
s = json.load(open(os.path.join(sys.argv[2], "summary.json")))
print(json.dumps({"rate": s["env_steps_per_s"], "wall": wall, "env_steps": s["env_steps"], "threads": threads}))
"""


def episodes(run: Path) -> list:
    """episodes.csv without its wall_s column."""
    return [line.rsplit(",", 1)[0] for line in (run / "episodes.csv").read_text().splitlines()]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("tree_a", type=Path, help="source tree A (a git worktree)")
    ap.add_argument("tree_b", type=Path, help="source tree B")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--seeds", type=int, nargs="+", default=[5, 6])
    ap.add_argument("--total-steps", type=int, default=15_000)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    if len(os.sched_getaffinity(0)) < 2:
        sys.exit("loop_ab: needs two cores (one per tree)")
    cores = sorted(os.sched_getaffinity(0))[:2]
    overrides = json.dumps({"seeds": args.seeds, "total_steps": args.total_steps, "eval_episodes": 0})
    runs, tmp = [], Path(tempfile.mkdtemp(prefix="loop_ab-"))
    for r in range(args.rounds):
        procs = []
        for k, tree in enumerate((args.tree_a, args.tree_b)):
            core, out = cores[(k + r) % 2], tmp / f"{'ab'[k]}{r}"
            env = dict(os.environ, PYTHONPATH=str(tree.resolve()))
            cmd = ["taskset", "-c", str(core), sys.executable, "-c", CHILD, str(CONFIG), str(out), overrides]
            procs.append((k, core, out, subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, text=True)))
        for k, core, out, p in procs:
            row = json.loads(p.communicate()[0].strip().splitlines()[-1])
            runs.append({"tree": "ab"[k], "round": r + 1, "core": core, **row})
            print(json.dumps(runs[-1]), flush=True)
        if episodes(tmp / f"a{r}") != episodes(tmp / f"b{r}"):
            sys.exit(f"loop_ab: the trees trained different episodes (round {r + 1}, kept in {tmp})")
        for k in "ab":
            shutil.rmtree(tmp / f"{k}{r}")  # the runs' checkpoints: tens of MB each
    ratios = [b["rate"] / a["rate"] for a, b in zip(runs[0::2], runs[1::2])]
    print(
        f"B / A env steps/s per round: {', '.join(f'{x:.3f}' for x in ratios)}; median {statistics.median(ratios):.3f}"
    )
    if args.json:
        args.json.write_text(
            json.dumps({"a": str(args.tree_a), "b": str(args.tree_b), "runs": runs, "ratios": ratios}, indent=2) + "\n"
        )
    tmp.rmdir()


if __name__ == "__main__":
    main()

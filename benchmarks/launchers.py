"""The same sharded study under `--launcher local` and `--launcher ray`, alternated, end to end.

    python benchmarks/launchers.py [--rounds 2] [--shards 2] [--json out.json] [-- extra train flags]

Each run is one `jaxlander train ... --shards N --out <tmp>` command, timed from its start to its
exit: start-up (and, for Ray, starting a local Ray), compiles, training, the evaluations and the
merge. Runs alternate local, ray, local, ray, ... so both see the same machine (a shared, noisy
one: only the ratio of one session means anything). Also reported: the merged summary's
env_steps_per_s (the shards' training rates added). Prints a table of medians; --json writes them.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
STUDY = [
    "--env-id",
    "CartPole-v1",
    "--preset",
    "report",
    "--seeds",
    "0",
    "1",
    "--lr",
    "0.001",
    "0.003",
    "--buffer-size",
    "20000",
    "--learning-starts",
    "100",
    "--batch-size",
    "32",
    "--hidden",
    "64",
    "64",
    "--total-steps",
    "5000",
    "--log-every",
    "1000",
    "--checkpoint-every",
    "2500",
    "--eval-episodes",
    "2",
    "--no-stop-when-solved",
    "--no-progress",
]


def one(launcher: str, shards: int, extra: list) -> dict:
    with tempfile.TemporaryDirectory(prefix="jaxlander-launchers-") as tmp:
        out = Path(tmp) / "study"
        cmd = [
            sys.executable,
            "-m",
            "jaxlander.cli",
            "train",
            *STUDY,
            *extra,
            "--shards",
            str(shards),
            "--launcher",
            launcher,
            "--out",
            str(out),
        ]
        env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
        env.pop("RAY_ADDRESS", None)  # a local Ray: this compares launchers on one machine
        t0 = time.perf_counter()
        p = subprocess.run(cmd, capture_output=True, text=True, env=env)
        wall = time.perf_counter() - t0
        if p.returncode != 0:
            sys.exit(f"{launcher}: exit {p.returncode}\n{p.stdout[-2000:]}\n{p.stderr[-2000:]}")
        s = json.loads((out / "summary.json").read_text())
    return {
        "launcher": launcher,
        "wall_s": wall,
        "env_steps_per_s": s["env_steps_per_s"],
        "shard_wall_s": [x["wall_s"] for x in s["shards"]],
        "load": os.getloadavg()[0],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--shards", type=int, default=2)
    ap.add_argument("--json", default=None)
    ap.add_argument("extra", nargs="*", help="further jaxlander train flags (after --)")
    args = ap.parse_args()
    runs = []
    for r in range(args.rounds):
        for launcher in ("local", "ray"):
            runs.append(one(launcher, args.shards, args.extra))
            x = runs[-1]
            print(
                f"round {r + 1} {launcher:5s}: {x['wall_s']:6.1f} s end to end, {x['env_steps_per_s']:7,.0f} env "
                f"steps/s training (shards {', '.join(f'{w:.1f}' for w in x['shard_wall_s'])} s; load "
                f"{x['load']:.1f})",
                flush=True,
            )
    med = {
        la: {k: statistics.median(x[k] for x in runs if x["launcher"] == la) for k in ("wall_s", "env_steps_per_s")}
        for la in ("local", "ray")
    }
    print(
        f"median end to end: local {med['local']['wall_s']:.1f} s, ray {med['ray']['wall_s']:.1f} s "
        f"(ray / local {med['ray']['wall_s'] / med['local']['wall_s']:.3f})"
    )
    if args.json:
        Path(args.json).write_text(json.dumps({"runs": runs, "median": med, "study": STUDY}, indent=2) + "\n")


if __name__ == "__main__":
    main()

"""Try to reproduce the rare hang of a shard's first XLA compile in a Ray worker (issue 28): the
Ray shard study of tests/test_ray_shards.py, run again and again on a two-node
ray.cluster_utils.Cluster while busy processes load the machine, with the watchdog on.

    python benchmarks/ray_compile_hang.py [--minutes 15] [--load 12] [--compile-timeout 120] [--json out.json]

Each run is `jaxlander train <tests/study_support.STUDY> --shards 2 --launcher ray --no-compile-cache`
(2 shard tasks, each compiling its programs afresh: the hang was in a first compile);
a compile that hangs shows as a watchdog line "stalled ... while compiling" in the driver's output,
its Python stacks, thread states and (with gdb installed) native stacks in the run's
launch/<i>.log, which this script copies next to --json. --compile-timeout is set well above the
slowest healthy compile measured under such load (32 s), so only a hang trips it. Prints one line
per run (wall, exit, stalls) and the totals: shard tasks started, compiles timed out.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from study_support import STUDY, cli_env  # noqa: E402 - tests/ on the path first


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--minutes", type=float, default=15.0)
    ap.add_argument("--load", type=int, default=12, help="busy processes beside the study")
    ap.add_argument("--compile-timeout", type=float, default=120.0)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    from ray.cluster_utils import Cluster

    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 0})
    for _ in range(2):
        cluster.add_node(num_cpus=1)
    cluster.wait_for_nodes()
    load = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(args.load)]
    runs, deadline = [], time.time() + args.minutes * 60
    try:
        with tempfile.TemporaryDirectory() as tmp:
            while time.time() < deadline:
                out = Path(tmp) / f"study-{len(runs)}"
                t = time.time()
                p = subprocess.run(
                    [
                        sys.executable,
                        "-m",
                        "jaxlander.cli",
                        "train",
                        *STUDY,
                        "--shards",
                        "2",
                        "--launcher",
                        "ray",
                        "--ray-address",
                        cluster.address,
                        "--cpus-per-shard",
                        "1",
                        "--out",
                        str(out),
                        "--compile-timeout",
                        str(args.compile_timeout),
                        "--no-compile-cache",
                    ],
                    capture_output=True,
                    text=True,
                    env=cli_env(),
                    timeout=3600,
                )
                stalls = [line for line in p.stdout.splitlines() if " stalled: " in line]
                tasks = (
                    sum(1 for i in range(2) for _ in (out / "launch" / f"{i}.jsonl").read_text().splitlines())
                    if (out / "launch").is_dir()
                    else 0
                )
                runs.append(
                    {
                        "wall_s": round(time.time() - t, 1),
                        "exit": p.returncode,
                        "stalls": stalls,
                        "tasks": tasks,
                        "loadavg": os.getloadavg()[0],
                    }
                )
                print(json.dumps(runs[-1]), flush=True)
                if stalls and args.json:
                    shutil.copytree(out / "launch", args.json.with_name(f"{args.json.stem}-run{len(runs)}-launch"))
    finally:
        for p in load:
            p.kill()
        cluster.shutdown()
    totals = {
        "runs": len(runs),
        "shard_tasks": sum(r["tasks"] for r in runs),
        "compile_stalls": sum(" while compiling" in s for r in runs for s in r["stalls"]),
        "other_stalls": sum(" while compiling" not in s for r in runs for s in r["stalls"]),
        "failed_runs": sum(r["exit"] != 0 for r in runs),
    }
    print(json.dumps(totals))
    if args.json:
        args.json.write_text(
            json.dumps({"args": vars(args) | {"json": str(args.json)}, "runs": runs, "totals": totals}, indent=2) + "\n"
        )


if __name__ == "__main__":
    main()

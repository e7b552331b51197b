"""How a learner program's width pays on one core: the aggregate rate of populations of 1, 2, 4
and 8 agents, each trained end to end on one core (envs in-process, as a learner chunk runs),
for the report preset (1 env per agent) and the fast preset (4 envs per agent).

    python benchmarks/widths.py [--widths 1 2 4 8] [--steps 3000] [--presets report fast] [--repeats 1]

A check of system/learners.py's CHUNK_ROWS on a quiet machine: on this shared 2-core one, at load
averages of 3-7, the same width's repeats differed by 2x (BENCHMARKS.md, issue 29), too noisy to
decide; the rule rests on throughput.py's learner-alone rates instead.
Writes results/widths.json beside this file.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

from jaxlander.config import preset

_CHILD = """
import json, sys
from jaxlander import Config, Execution, train
config = Config.from_dict(json.loads(sys.argv[1]))
print(json.dumps(train(config, execution=Execution(checkpoint_every=0, pin_cpu=True)).summary["env_steps_per_s"]))
"""


def one_core_rate(name: str, width: int, steps: int, core: int) -> float:
    config = preset(name, "double_dqn").replace(
        seeds=tuple(range(width)),
        total_steps=steps,
        eval_every=0,
        eval_episodes=0,
        stop_when_solved=False,
        solved_by="train",
    )
    out = subprocess.run(
        ["taskset", "-c", str(core), sys.executable, "-c", _CHILD, json.dumps(config.to_dict())],
        capture_output=True,
        text=True,
        check=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--widths", type=int, nargs="+", default=[1, 2, 4, 8])
    ap.add_argument("--presets", nargs="+", default=["report", "fast"])
    ap.add_argument("--steps", type=int, default=3000, help="env steps per agent")
    ap.add_argument("--repeats", type=int, default=1)
    args = ap.parse_args()
    core = max(os.sched_getaffinity(0))
    out = {"load_before": os.getloadavg(), "steps": args.steps, "rows": []}
    for name in args.presets:
        runs = {w: [] for w in args.widths}
        for _ in range(args.repeats):  # alternated over widths
            for w in args.widths:
                runs[w].append(one_core_rate(name, w, args.steps, core))
        base = statistics.median(runs[args.widths[0]])
        for w in args.widths:
            med = statistics.median(runs[w])
            row = {"preset": name, "width": w, "env_steps_per_s": med, "runs": runs[w], "vs_width_1": med / base}
            out["rows"].append(row)
            print(json.dumps(row), flush=True)
    out["load_after"] = os.getloadavg()
    (Path(__file__).parent / "results" / "widths.json").write_text(json.dumps(out, indent=2) + "\n")


if __name__ == "__main__":
    main()

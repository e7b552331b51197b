"""End-to-end throughput of two source trees of jaxlander, alternated in one session.

    python benchmarks/compare_trees.py OLD_TREE NEW_TREE [--settings report fast pop8] [--steps 20000] [--rounds 3]

Each run is `jaxlander.train` in a fresh process whose PYTHONPATH is the tree's root, placed as
`jaxlander train` places it (pin_cpu="worker": the envs in a worker process on one core, the
learner on the other, where supported; else one pinned core). Runs alternate old, new, old, new...
within each round, so both trees see the same machine; this machine is shared and noisy, so only
ratios measured in the same session mean anything. Compile and evaluation are excluded (the
summary's env_steps_per_s). Prints a table of medians and writes results/compare-trees.json beside this file.
Settings are built from the preset in each tree (its own Config), so trees with different Config
fields compare.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
from pathlib import Path

SETTINGS = {  # name -> (preset, overrides)
    "report": ("report", {}),
    "fast": ("fast", {}),
    "pop8": ("report", {"seeds": list(range(8))}),
}

_CHILD = """
import json, sys
try:
    from jaxlander.envs import envworker
except ImportError:  # a tree from before the subpackages
    from jaxlander import envworker
from jaxlander import preset, train
if __name__ == "__main__":
    name, changes, steps = sys.argv[1], json.loads(sys.argv[2]), int(sys.argv[3])
    if "seeds" in changes:
        changes["seeds"] = tuple(changes["seeds"])
    cfg = preset(name, "double_dqn").replace(total_steps=steps, eval_episodes=0, stop_when_solved=False, **changes)
    if getattr(cfg, "eval_every", 0):  # the training loop's speed: without the fast preset's evaluations
        cfg = cfg.replace(eval_every=0, solved_by="train")
    pin = "worker" if envworker.supported() else True
    try:  # no checkpoints: an Execution's field, a Config's in a tree from before it
        from jaxlander import Execution
        result = train(cfg, execution=Execution(checkpoint_every=0, pin_cpu=pin))
    except ImportError:
        result = train(cfg.replace(checkpoint_every=0), pin_cpu=pin)
    print(json.dumps(result.summary["env_steps_per_s"]))
"""


def run(tree: Path, setting: str, steps: int) -> float:
    name, changes = SETTINGS[setting]
    env = dict(os.environ, PYTHONPATH=str(tree))
    out = subprocess.run(
        [sys.executable, "-c", _CHILD, name, json.dumps(changes), str(steps)],
        env=env,
        capture_output=True,
        text=True,
        check=True,
        cwd=tree,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("old", type=Path)
    ap.add_argument("new", type=Path)
    ap.add_argument("--settings", nargs="+", choices=list(SETTINGS), default=list(SETTINGS))
    ap.add_argument("--steps", type=int, default=20_000, help="env steps per agent per run")
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args()
    results = {}
    for setting in args.settings:
        rates = {"old": [], "new": []}
        for _ in range(args.rounds):
            for which in ("old", "new"):
                rates[which].append(run(getattr(args, which).resolve(), setting, args.steps))
        med = {k: statistics.median(v) for k, v in rates.items()}
        results[setting] = {"runs": rates, "median": med, "new_over_old": med["new"] / med["old"]}
        print(
            f"{setting:<8} old {med['old']:>8,.0f}  new {med['new']:>8,.0f}  new/old {med['new'] / med['old']:.3f}"
            f"   (old {', '.join(f'{x:,.0f}' for x in rates['old'])}; "
            f"new {', '.join(f'{x:,.0f}' for x in rates['new'])})",
            flush=True,
        )
    out = {
        "machine": {
            "cpu": platform.processor() or platform.machine(),
            "cores": os.cpu_count(),
            "python": platform.python_version(),
        },
        "trees": {"old": str(args.old), "new": str(args.new)},
        "steps": args.steps,
        "rounds": args.rounds,
        "results": results,
    }
    path = Path(__file__).parent / "results" / "compare-trees.json"
    path.write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {path}")


if __name__ == "__main__":
    main()

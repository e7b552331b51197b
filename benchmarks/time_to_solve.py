"""Wall-clock and env steps until each preset's stop rule says solved, one seed at a time.

    python benchmarks/time_to_solve.py [--presets fast report] [--seeds 0-4] [--json PATH]

Each seed trains alone (`jaxlander.train`, placed as the CLI places it: the envs in a worker
process on one core and the learner on the other on x86-64 with 2+ cores, else pinned to one core;
Double DQN, stop when solved, at most 1,000 episodes, no final evaluation). Solved: the report
preset's 100-episode training mean reaching 200; the fast preset's greedy evaluation during
training (30 episodes every 10,000 env steps, their mean less 2 standard errors reaching 200; its
evaluations count in the time). `solved_wall_s` counts from the start of the run, compilation
included. Prints the median and range per preset; writes results/time_to_solve.json here (or --json).
"""

from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path

from jaxlander import Execution, preset, train
from jaxlander.system.placement import default_pin_cpu


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--presets", nargs="+", choices=["fast", "report"], default=["fast", "report"])
    ap.add_argument("--seeds", default="0-4", help="inclusive range, e.g. 0-4")
    ap.add_argument("--json", default=None, help="where to write the results (default results/time_to_solve.json here)")
    args = ap.parse_args()
    lo, _, hi = args.seeds.partition("-")
    seeds = list(range(int(lo), int(hi or lo) + 1))
    placement = default_pin_cpu()  # as the CLI places a run
    out = {}
    for name in args.presets:
        runs = []
        for seed in seeds:
            cfg = preset(name, "double_dqn").replace(
                seeds=(seed,), stop_when_solved=True, max_episodes=1000, eval_episodes=0
            )
            a = train(cfg, execution=Execution(checkpoint_every=0, pin_cpu=placement)).summary["agents"][0]
            runs.append(
                {
                    "seed": seed,
                    "solved_episode": a["solved_episode"],
                    "solved_env_steps": a["solved_env_steps"],
                    "solved_wall_s": a["solved_wall_s"],
                }
            )
            print(name, runs[-1], flush=True)
        solved = [r for r in runs if r["solved_wall_s"] is not None]
        summary = {"solved": len(solved), "n": len(runs)}
        for key in ("solved_wall_s", "solved_env_steps", "solved_episode"):
            vals = [r[key] for r in solved]
            if vals:
                summary[key] = {"median": statistics.median(vals), "min": min(vals), "max": max(vals)}
        out[name] = {"runs": runs, "summary": summary}
        s = summary
        if solved:
            print(
                f"{name}: {s['solved']}/{s['n']} solved; wall-clock median {s['solved_wall_s']['median']:.0f} s "
                f"[{s['solved_wall_s']['min']:.0f}, {s['solved_wall_s']['max']:.0f}], env steps median "
                f"{s['solved_env_steps']['median']:,.0f} [{s['solved_env_steps']['min']:,}, "
                f"{s['solved_env_steps']['max']:,}]",
                flush=True,
            )
    path = Path(args.json) if args.json else Path(__file__).parent / "results" / "time_to_solve.json"
    out["placement"] = "env worker + learner, one core each" if placement == "worker" else "one core"
    path.write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {path}")


if __name__ == "__main__":
    main()

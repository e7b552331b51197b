"""Aggregate agent-steps/s of populations on a GPU machine (runs on a CPU too, for a smoke check).

    python benchmarks/gpu.py [--sizes 1 8 64 256 1024] [--steps 5000] [--precisions float32 bfloat16]
                             [--rounds 1] [--out benchmarks/results/gpu.json]
    python benchmarks/gpu.py --sizes 1 8 --steps 500            # CPU smoke check

Each population (the report preset, Double DQN, 1 env per agent, one gradient step per env step)
trains `--steps` env steps per agent in a fresh `jaxlander.train` process placed as `jaxlander
train` places it: on a GPU the learner is not pinned and the env workers take every free core
(--env-workers 0); on a CPU, the usual pinning. The precisions alternate within each size, so both
see the same machine. The figure is the summary's env_steps_per_s (every agent's env steps per
second of training, compile and evaluation excluded): with one env per agent and one gradient step
per env step, that is agent-steps/s. The buffer is sized to the run (--steps rows per agent), so a
1,024-agent population fits in memory; replay size does not change the step's cost (one scatter,
one gather). The device, its count, the env workers and the cores used come from summary.json.
Writes JSON (--out) and prints a table.
"""

from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path

from scaling import machine, run


def measure(sizes, precisions, steps: int, rounds: int) -> list:
    """One row per (size, precision): median agent-steps/s over `rounds` alternated runs."""
    rows = []
    for size in sizes:
        runs = {p: [] for p in precisions}
        for _ in range(rounds):
            for p in precisions:
                changes = {"seeds": list(range(size)), "precision": p, "buffer_size": max(steps, 1000), "max_live": 0}
                runs[p].append(run("report", changes, steps))
        for p in precisions:
            rates = [r["env_steps_per_s"] for r in runs[p]]
            last = runs[p][-1]
            rows.append(
                {
                    "agents": size,
                    "precision": p,
                    "agent_steps_per_s": statistics.median(rates),
                    "runs": rates,
                    "devices": last["devices"],
                    "env_workers": last["env_workers"],
                    "cores": last["cores"],
                }
            )
            print(
                f"{size:>6} agents  {p:<9} {rows[-1]['agent_steps_per_s']:>11,.0f} agent-steps/s  "
                f"(devices {last['devices']['count']} x {last['devices']['kind']}, "
                f"env workers {last['env_workers']})",
                flush=True,
            )
    return rows


def table(rows, precisions) -> str:
    """A markdown table: one line per size, one column per precision, and their ratio."""
    head = "| agents | " + " | ".join(f"{p} agent-steps/s" for p in precisions)
    head += " | bf16 / f32 |" if {"float32", "bfloat16"} <= set(precisions) else " |"
    lines = [head, "|" + " --- |" * (head.count("|") - 1)]
    for size in dict.fromkeys(r["agents"] for r in rows):
        by = {r["precision"]: r["agent_steps_per_s"] for r in rows if r["agents"] == size}
        line = f"| {size:,} | " + " | ".join(f"{by[p]:,.0f}" for p in precisions)
        line += f" | {by['bfloat16'] / by['float32']:.2f} |" if "bfloat16" in by and "float32" in by else " |"
        lines.append(line)
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", nargs="+", type=int, default=[1, 8, 64, 256, 1024])
    ap.add_argument("--steps", type=int, default=5_000, help="env steps per agent per run")
    ap.add_argument("--precisions", nargs="+", default=["float32", "bfloat16"])
    ap.add_argument("--rounds", type=int, default=1)
    ap.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "gpu.json")
    args = ap.parse_args()
    rows = measure(args.sizes, args.precisions, args.steps, args.rounds)
    print(table(rows, args.precisions))
    args.out.write_text(
        json.dumps({"machine": machine(), "steps": args.steps, "rounds": args.rounds, "rows": rows}, indent=2) + "\n"
    )
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()

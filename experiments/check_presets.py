"""Do the presets solve LunarLander-v3? One population per preset, results as a markdown table.

    python experiments/check_presets.py [--out experiments/results/presets] [--only report|fast]

- report preset, Double DQN, seeds 0 1 2, stop when solved, at most 1000 episodes;
- fast preset (Double DQN), seeds 0-4, stop when solved.
Writes each run directory and `presets.md` (solved episode, env steps, wall-clock, greedy eval)
under --out.
"""

from __future__ import annotations

import argparse
import statistics
from pathlib import Path

from jaxlander import preset, train

RUNS = {
    "report": lambda: preset("report", "double_dqn").replace(seeds=(0, 1, 2), stop_when_solved=True, max_episodes=1000),
    "fast": lambda: preset("fast", "double_dqn").replace(seeds=(0, 1, 2, 3, 4), stop_when_solved=True),
}


def table(name: str, summary: dict) -> list[str]:
    lines = [
        f"### {name}",
        "",
        f"{summary['env_steps']:,} env steps in {summary['wall_s']:.0f} s "
        f"({summary['env_steps_per_s']:,.0f} env steps/s over the whole population)",
        "",
        "| seed | solved episode | solved env steps | solved wall s | final mean-100 | greedy eval (100 ep) |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for a in summary["agents"]:
        fmt = lambda v, spec: "—" if v is None else format(v, spec)
        lines.append(
            f"| {a['seed']} | {fmt(a['solved_episode'], 'd')} | {fmt(a['solved_env_steps'], ',d')} | "
            f"{fmt(a['solved_wall_s'], '.0f')} | {fmt(a['final_mean100'], '.1f')} | "
            f"{a['eval_mean']:.1f} ± {a['eval_std']:.1f} |"
        )
    solved = [a for a in summary["agents"] if a["solved_episode"] is not None]
    if solved:
        lines += [
            "",
            f"solved {len(solved)}/{len(summary['agents'])}; median solved env steps "
            f"{statistics.median(a['solved_env_steps'] for a in solved):,.0f}, median episodes "
            f"{statistics.median(a['solved_episode'] for a in solved):.0f}",
        ]
    return lines + [""]


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="experiments/results/presets")
    ap.add_argument("--only", choices=sorted(RUNS), default=None)
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    lines = ["# Preset check", ""]
    for name, make in RUNS.items():
        if args.only and name != args.only:
            continue
        result = train(make(), out=out / name, progress=True, pin_cpu=True)
        lines += table(f"{name} preset", result.summary)
    (out / "presets.md").write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()

"""Rainbow's replay and network pieces on the report preset: Double DQN, each piece alone, all three.

    python experiments/rainbow_pieces.py [--seeds 0-9] [--workers 2] [--configs LABEL ...] [--max-episodes 1000]
                                         [--out experiments/results/pieces] [--analyze-only]

Each configuration is one population of the seeds, trained by `jaxlander train --preset report`
(Double DQN, target copied every 100 gradient steps, 1 env, 1 gradient step per env step, stop
when the mean of the last 100 episodes reaches 200, at most 1,000 episodes, then a 100-episode
greedy evaluation of the final params), `--workers` populations at once, each its own process on
its own cores. The pieces' defaults are jaxlander's (--per-alpha 0.6, --per-beta 0.4 annealed to 1
over 100,000 env steps, --n-step 3 as the issue names it); nothing here is tuned. `--prioritized`,
`--n-step` and `--dueling` shape the agent's state and program, so each configuration is a run of
its own. Writes, under --out: runs/<label>/ (each a run directory), results.md and results.json:
per configuration the seeds solved, the IQM with its 95% CI (rliable's stratified bootstrap, as in
reproduce_report.py) of episodes to solve (an unsolved seed counts as 1,000) and of the final
greedy evaluation, and the median env steps to solve.

Needs the `[experiments]` extra (rliable).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from reproduce_report import episodes_to_solve, iqm_ci, parse_seeds

ROOT = Path(__file__).resolve().parent
CONFIGS = {
    "DDQN": [],
    "+PER": ["--prioritized"],
    "+3-step": ["--n-step", "3"],
    "+dueling": ["--dueling"],
    "all three": ["--prioritized", "--n-step", "3", "--dueling"],
}
MAX_EPISODES = 1000


def slug(label: str) -> str:
    return label.strip("+").replace(" ", "-")


def train_all(labels, seeds, out: Path, workers: int, max_episodes: int = MAX_EPISODES) -> None:
    """Train each configuration's population, `workers` at a time."""
    base = [
        "--preset",
        "report",
        "--algo",
        "double_dqn",
        "--seeds",
        *map(str, seeds),
        "--max-episodes",
        str(max_episodes),
        "--total-steps",
        str(max_episodes * 1000),
        "--eval-episodes",
        "100",
        "--log-every",
        "2000",
        "--checkpoint-every",
        "250000",
        "--no-progress",
    ]
    queue, running = list(labels), {}
    while queue or running:
        while queue and len(running) < workers:
            label = queue.pop(0)
            run_dir = out / "runs" / slug(label)
            if run_dir.exists():
                sys.exit(f"rainbow_pieces: {run_dir} exists; use --analyze-only or another --out")
            cmd = [sys.executable, "-m", "jaxlander.cli", "train", *base, *CONFIGS[label], "--out", str(run_dir)]
            print(" ".join(cmd[2:]), flush=True)
            running[label] = (subprocess.Popen(cmd), time.perf_counter())
        time.sleep(1)
        for label, (proc, start) in list(running.items()):
            if proc.poll() is not None:
                if proc.returncode != 0:
                    sys.exit(f"rainbow_pieces: {label} failed with exit code {proc.returncode}")
                print(f"{label}: done in {time.perf_counter() - start:.0f} s", flush=True)
                del running[label]


def analyze(labels, out: Path, max_episodes: int = MAX_EPISODES) -> dict:
    np.random.seed(0)  # rliable's bootstrap draws from numpy's global RNG: the same CIs every time
    stats = {}
    for label in labels:
        run_dir = out / "runs" / slug(label)
        summary = json.loads((run_dir / "summary.json").read_text())
        agents = sorted(summary["agents"], key=lambda a: a["seed"])
        solved = [a for a in agents if a["solved_episode"] is not None]
        eps = episodes_to_solve(agents, max_episodes)
        evals = np.array([a["eval_mean"] for a in agents], float)
        stats[label] = {
            "flags": CONFIGS[label],
            "seeds": [a["seed"] for a in agents],
            "solved": len(solved),
            "n": len(agents),
            "episodes_iqm": iqm_ci(eps),
            "episodes_per_seed": [a["solved_episode"] for a in agents],
            "env_steps_median": float(np.median([a["solved_env_steps"] for a in solved])) if solved else None,
            "env_steps_per_seed": [a["solved_env_steps"] for a in agents],
            "eval_iqm": iqm_ci(evals),
            "eval_per_seed": evals.tolist(),
            "landed": int((evals >= 200).sum()),
            "wall_s": summary["wall_s"],
            "env_steps_per_s": summary["env_steps_per_s"],
        }
    (out / "results.json").write_text(json.dumps(stats, indent=2) + "\n")
    (out / "results.md").write_text(markdown(stats))
    return stats


def markdown(stats: dict) -> str:
    def ci(t, fmt):
        return f"{t[0]:{fmt}} [{t[1]:{fmt}}, {t[2]:{fmt}}]"

    lines = [
        "# Rainbow's pieces on the report preset (Double DQN, LunarLander-v3)",
        "",
        "`python experiments/rainbow_pieces.py`: one population of 10 seeds per configuration; IQM "
        "[95% CI] over seeds (rliable); an unsolved seed counts as 1,000 episodes.",
        "",
        "| configuration | flags | solved | episodes to solve | env steps to solve (median) "
        "| final greedy eval (100 ep) | eval ≥ 200 | population wall-clock |",
        "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for label, s in stats.items():
        steps = "—" if s["env_steps_median"] is None else f"{s['env_steps_median']:,.0f}"
        lines.append(
            f"| {label} | `{' '.join(s['flags']) or '(none)'}` | {s['solved']}/{s['n']} | "
            f"{ci(s['episodes_iqm'], '.0f')} | {steps} | {ci(s['eval_iqm'], '.1f')} | "
            f"{s['landed']}/{s['n']} | {s['wall_s']:.0f} s |"
        )
    lines += ["", "Per seed (episodes to solve; final greedy eval):", ""]
    for label, s in stats.items():
        eps = ", ".join("—" if e is None else str(e) for e in s["episodes_per_seed"])
        lines.append(f"- {label}: {eps}; {', '.join(f'{v:.0f}' for v in s['eval_per_seed'])}")
    return "\n".join(lines) + "\n"


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", nargs="+", default=["0-9"])
    ap.add_argument("--workers", type=int, default=2, help="populations training at once")
    ap.add_argument("--configs", nargs="+", choices=list(CONFIGS), default=list(CONFIGS), metavar="LABEL")
    ap.add_argument("--max-episodes", type=int, default=MAX_EPISODES, help="episodes before an unsolved agent stops")
    ap.add_argument("--out", type=Path, default=ROOT / "results" / "pieces")
    ap.add_argument("--analyze-only", action="store_true")
    args = ap.parse_args()
    try:
        import rliable  # noqa: F401
    except ImportError:
        sys.exit("rainbow_pieces: needs rliable for the statistics: pip install -e '.[experiments]'")
    labels = [lab for lab in CONFIGS if lab in args.configs]
    if not args.analyze_only:
        train_all(labels, parse_seeds(args.seeds), args.out, args.workers, args.max_episodes)
    print(markdown(analyze(labels, args.out, args.max_episodes)))


if __name__ == "__main__":
    main()

"""The zoo: jaxlander's tuned settings for four classic envs against rl-baselines3-zoo's DQN.

    python experiments/zoo.py [--envs CartPole-v1 ...] [--seeds 0-9] [--out DIR] [--work DIR]
                              [--nice 10] [--report-only]

For each env, trains the packaged zoo file `--config zoo:<env>` (jaxlander/config/zoo/<env>.toml) with 10 seeds (0-9)
as one population in one `jaxlander train` process (under `nice`), to the env-step budget of rl-baselines3-zoo's
published DQN score. Each agent's final score is the greedy evaluation of 100 episodes that
training ends with (summary.json's eval_mean), of the params the config's `params` names: `best`,
those of the agent's best greedy evaluation during training (`eval_every`), or `final`. The table
gives their IQM with a 95% stratified-bootstrap CI (rliable, as experiments/reproduce_report.py),
the final params' IQM beside it, the env steps per agent, and the wall-clock of the whole
population. Writes, under --out (experiments/results/zoo): runs/<env>/ (config.json, summary.json,
episodes.csv, metrics.csv and evals.csv of each run; the checkpoints stay in --work) and
results.md. An env whose runs/<env>/summary.json exists is not trained again; `--report-only`
only rewrites results.md.

"Matches" means the IQM is at least the published mean, or the published mean lies inside the
IQM's 95% CI (the difference is within what 10 seeds can tell apart); results.md says which.

Needs the `[experiments]` extra (rliable).
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent
# rl-baselines3-zoo's published DQN results (its benchmark table): mean ± std of the final
# evaluation, and the env steps of training.
PUBLISHED = {
    "CartPole-v1": (500.0, 0.0, 50_000),
    "Acrobot-v1": (-76.6, 11.8, 100_000),
    "MountainCar-v0": (-100.8, 9.9, 120_000),
    "LunarLander-v3": (154.4, 79.2, 100_000),  # published for LunarLander-v2
}
RUN_FILES = ("config.json", "summary.json", "episodes.csv", "metrics.csv", "evals.csv")
BOOTSTRAP_REPS = 20_000


def train_env(env_id: str, seeds: str, out: Path, work: Path, nice: int) -> None:
    """Train one env's population in one process and keep its logs under out/runs/<env>."""
    run_dir = work / f"{env_id}-{time.strftime('%Y%m%d-%H%M%S')}"
    cmd = [
        "nice",
        "-n",
        str(nice),
        sys.executable,
        "-m",
        "jaxlander.cli",
        "train",
        "--config",
        f"zoo:{env_id}",
        "--seeds",
        seeds,
        "--out",
        str(run_dir),
        "--no-progress",
    ]
    print(" ".join(cmd), flush=True)
    start = time.perf_counter()
    subprocess.run(cmd, check=True)
    collect(env_id, run_dir, out, {"process_wall_s": time.perf_counter() - start, "command": cmd[3:]})


def collect(env_id: str, run_dir: Path, out: Path, process: dict | None = None) -> None:
    """Keep a finished run's logs under out/runs/<env> (`--collect` for a run this script started
    but did not see finish)."""
    if not (run_dir / "summary.json").is_file():
        raise SystemExit(f"zoo: {run_dir} has not finished (no summary.json)")
    config = json.loads((run_dir / "config.json").read_text())
    if config["env_id"] != env_id:
        raise SystemExit(f"zoo: {run_dir} trained {config['env_id']}, not {env_id}")
    keep = out / "runs" / env_id
    keep.mkdir(parents=True, exist_ok=True)
    for name in RUN_FILES:
        if (run_dir / name).is_file():  # evals.csv only where the config evaluates during training
            shutil.copyfile(run_dir / name, keep / name)
    if process is not None:
        (keep / "process.json").write_text(json.dumps(process, indent=2) + "\n")


def iqm_ci(values) -> tuple:
    """(IQM, 95% lower, 95% upper) over seeds, by rliable's stratified bootstrap."""
    from rliable import library as rly
    from rliable import metrics

    np.random.seed(0)  # rliable's bootstrap draws from numpy's global RNG: the same CI every time
    point, interval = rly.get_interval_estimates(
        {"x": np.asarray(values, float).reshape(-1, 1)},
        lambda x: np.array([metrics.aggregate_iqm(x)]),
        reps=BOOTSTRAP_REPS,
    )
    return float(point["x"][0]), float(interval["x"][0, 0]), float(interval["x"][1, 0])


def iqm_point(values) -> float:
    """The IQM over seeds alone (rliable's), without the bootstrap of `iqm_ci`."""
    from rliable import metrics

    return float(metrics.aggregate_iqm(np.asarray(values, float)))


def env_row(env_id: str, out: Path) -> dict | None:
    """The table's numbers for one env, or None if it has not been trained."""
    keep = out / "runs" / env_id
    if not (keep / "summary.json").is_file():
        return None
    summary = json.loads((keep / "summary.json").read_text())
    process = json.loads((keep / "process.json").read_text()) if (keep / "process.json").is_file() else {}
    evals = np.array([a["eval_mean"] for a in summary["agents"]], float)
    iqm, lo, hi = iqm_ci(evals)
    finals = [a.get("final_eval_mean") for a in summary["agents"]]
    sources = sorted({a.get("eval_params") or "final" for a in summary["agents"]})
    mean, std, budget = PUBLISHED[env_id]
    steps = [a["env_steps"] for a in summary["agents"]]
    verdict = "beats" if iqm > mean else "matches" if iqm == mean or lo <= mean <= hi else "falls short"
    if max(steps) > budget:
        verdict = "over budget"
    return {
        "env": env_id,
        "seeds": len(evals),
        "iqm": iqm,
        "lo": lo,
        "hi": hi,
        "mean": float(evals.mean()),
        "per_seed": evals.tolist(),
        "seed_ids": [a["seed"] for a in summary["agents"]],
        "env_steps": max(steps),
        "budget": budget,
        "wall_s": summary["wall_s"],
        "process_s": process.get("process_wall_s"),
        "published": (mean, std),
        "verdict": verdict,
        "gap": iqm - mean,
        "params": "/".join(sources),
        "final_iqm": iqm_point(finals) if None not in finals else None,
    }


def markdown(rows: list, missing=()) -> str:
    lines = [
        "# The zoo: jaxlander's DQN settings against rl-baselines3-zoo",
        "",
        "Written by `experiments/zoo.py`. Each env: one population of seeds (0-9) trained in one "
        "process on a shared 2-core CPU machine, with `--config zoo:<env>` (jaxlander/config/zoo/<env>.toml). "
        "Score: each "
        "agent's greedy evaluation of 100 episodes at the end of training, of the params that column "
        "names: `best`, those of the agent's best greedy evaluation during training (as "
        "Stable-Baselines3's EvalCallback keeps them; evaluation episodes do not count in the "
        "budget), or `final`; IQM over the seeds with its 95% stratified-bootstrap CI (rliable), and "
        "the final params' IQM beside it. Env steps: per agent. Wall-clock: the whole "
        "population's training (summary.json's wall_s; the process, with start-up and the final "
        "evaluation, in brackets). Published: rl-baselines3-zoo's DQN, mean ± std, at the same "
        "budget. Matches: the IQM is at least the published mean, or that mean lies inside the "
        "IQM's CI.",
        "",
        "| env | params | greedy eval IQM [95% CI] | mean over seeds | final params' IQM | env steps / budget "
        "| wall-clock s | rl-baselines3-zoo DQN | verdict |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        proc = f" ({r['process_s']:.0f})" if r["process_s"] is not None else ""
        final = f"{r['final_iqm']:.1f}" if r["final_iqm"] is not None else ""
        lines.append(
            f"| {r['env']} | {r['params']} | {r['iqm']:.1f} [{r['lo']:.1f}, {r['hi']:.1f}] | {r['mean']:.1f} | "
            f"{final} | {r['env_steps']:,} / {r['budget']:,} | {r['wall_s']:.0f}{proc} | "
            f"{r['published'][0]:.1f} ± {r['published'][1]:.1f} | {r['verdict']} ({r['gap']:+.1f}) |"
        )
    for env_id in missing:
        mean, std, budget = PUBLISHED[env_id]
        lines.append(f"| {env_id} | | not trained yet | | | 0 / {budget:,} | | {mean:.1f} ± {std:.1f} | |")
    won = sum(r["verdict"] in ("beats", "matches") for r in rows)
    lines += [
        "",
        f"Matched or beaten on {won} of {len(PUBLISHED)} envs ({len(rows)} trained).",
        "",
        "Per seed (greedy eval):",
        "",
    ]
    lines += [
        f"- {r['env']}: " + ", ".join(f"seed {s} {v:.1f}" for s, v in zip(r["seed_ids"], r["per_seed"])) for r in rows
    ]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--envs", nargs="+", default=list(PUBLISHED), choices=list(PUBLISHED))
    ap.add_argument("--seeds", default="0-9")
    ap.add_argument("--out", type=Path, default=ROOT / "results" / "zoo")
    ap.add_argument("--work", type=Path, default=Path("runs") / "zoo", help="run directories (checkpoints)")
    ap.add_argument("--nice", type=int, default=10)
    ap.add_argument("--report-only", action="store_true")
    ap.add_argument("--collect", nargs=2, metavar=("ENV", "RUN_DIR"), help="keep a finished run of ENV, then report")
    args = ap.parse_args(argv)
    if args.collect:
        collect(args.collect[0], Path(args.collect[1]), args.out)
    elif not args.report_only:
        for env_id in args.envs:
            if not (args.out / "runs" / env_id / "summary.json").is_file():
                train_env(env_id, args.seeds, args.out, args.work, args.nice)
    rows = [r for r in (env_row(e, args.out) for e in PUBLISHED) if r is not None]
    missing = [e for e in PUBLISHED if e not in {r["env"] for r in rows}]
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "results.md").write_text(markdown(rows, missing))
    print(markdown(rows, missing))
    return 0


if __name__ == "__main__":
    sys.exit(main())

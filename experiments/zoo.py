"""The zoo: jaxlander's tuned settings for four classic envs against rl-baselines3-zoo's DQN.

    python experiments/zoo.py [--envs CartPole-v1 ...] [--seeds 2000-2009] [--out DIR] [--work DIR]
                              [--nice 10] [--report-only]

For each env, trains the packaged zoo file `--config zoo:<env>` (jaxlander/config/zoo/<env>.toml) on
its held-out seeds (the file's `# held-out seeds:` line; `--seeds` for others), as one population in
one `jaxlander train` process (under `nice`), to the env-step budget of rl-baselines3-zoo's
published DQN score. Each file's header names the seeds that chose its settings (`# tuning
seeds:`); they never score it, and a `--seeds` that overlaps them is refused. Each agent's final
score is the greedy evaluation of 100 episodes that training ends with (summary.json's
eval_mean), of the params the config's `params` names: `best`, those of the agent's best greedy
evaluation during training (`eval_every`), or `final`. The table gives their IQM with a 95%
stratified-bootstrap CI (rliable, as experiments/reproduce_report.py), the final params' IQM
beside it, the env steps per agent, and the wall-clock of the whole
population. Writes, under --out (experiments/results/zoo): runs/<env>/seeds-<first>-<last>/
(config.json, summary.json, episodes.csv, metrics.csv and evals.csv of each run; the checkpoints
stay in --work) and results.md. A run already kept is not trained again, unless it trained other
settings than its file now holds (a kept run is scored only as the file it trained); `--report-only`
only rewrites results.md.

The verdict against the published mean: "beats" where the IQM's 95% CI lies above it, "matches"
where the CI holds it, "below" otherwise.

Needs the `[experiments]` extra (rliable).
"""

from __future__ import annotations

import argparse
import json
import re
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
# Each zoo file's header says which seeds chose its settings and which score it, one line each.
HEADER = re.compile(r"^# (tuning seeds|held-out seeds|held-out score): (.+)$", re.M)
BOOTSTRAP_REPS = 20_000


def parse_seeds(text: str) -> list[int]:
    """Seeds as a header or `--seeds` writes them: "1000-1009", "3 5 8" or "0-4, 7"."""
    seeds = []
    for part in re.split(r"[,\s]+", text.strip()):
        a, _, b = part.partition("-")
        seeds += list(range(int(a), int(b) + 1)) if b else [int(a)]
    return seeds


def provenance(env_id: str) -> dict:
    """The zoo file's tuning seeds, held-out seeds and held-out score, from its header lines."""
    from jaxlander.config.files import zoo_file

    found = dict(HEADER.findall(zoo_file(env_id).read_text()))
    missing = [k for k in ("tuning seeds", "held-out seeds", "held-out score") if k not in found]
    if missing:
        raise SystemExit(f"zoo: {zoo_file(env_id)} has no '# {missing[0]}:' line")
    return {
        "tuning_seeds": parse_seeds(found["tuning seeds"]),
        "heldout_seeds": parse_seeds(found["held-out seeds"]),
        "heldout_score": found["held-out score"],
    }


def span(seeds: list[int]) -> str:
    return f"{seeds[0]}-{seeds[-1]}" if seeds == list(range(seeds[0], seeds[-1] + 1)) else " ".join(map(str, seeds))


def keep_dir(out: Path, env_id: str, seeds: list[int]) -> Path:
    return out / "runs" / env_id / f"seeds-{span(seeds).replace(' ', '_')}"


def differs(env_id: str, keep: Path) -> list[str]:
    """The settings of the zoo file that the run kept at `keep` did not train with (its config.json
    against the file, over the keys both name)."""
    import tomllib

    from jaxlander.config.files import zoo_file

    want = tomllib.loads(zoo_file(env_id).read_text())
    got = json.loads((keep / "config.json").read_text())
    return [k for k, v in want.items() if k in got and got[k] != v]


def verdict(lo: float, hi: float, published: float) -> str:
    """Against a published mean: the CI above it beats, a CI that holds it matches, else below."""
    return "beats" if lo > published else "matches" if lo <= published <= hi else "below"


def train_env(env_id: str, seeds: list[int], out: Path, work: Path, nice: int) -> None:
    """Train one env's population in one process and keep its logs under out/runs/<env>/seeds-…"""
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
        *map(str, seeds),
        "--out",
        str(run_dir),
        "--no-progress",
    ]
    print(" ".join(cmd), flush=True)
    start = time.perf_counter()
    subprocess.run(cmd, check=True)
    collect(env_id, run_dir, out, {"process_wall_s": time.perf_counter() - start, "command": cmd[3:]})


def kept_runs(env_id: str, out: Path) -> list[Path]:
    """The kept runs of `env_id`, by their first seed."""
    found = sorted((out / "runs" / env_id).glob("seeds-*/summary.json"))
    return sorted((p.parent for p in found), key=lambda d: json.loads((d / "config.json").read_text())["seeds"][0])


def collect(env_id: str, run_dir: Path, out: Path, process: dict | None = None) -> None:
    """Keep a finished run's logs under out/runs/<env> (`--collect` for a run this script started
    but did not see finish)."""
    if not (run_dir / "summary.json").is_file():
        raise SystemExit(f"zoo: {run_dir} has not finished (no summary.json)")
    config = json.loads((run_dir / "config.json").read_text())
    if config["env_id"] != env_id:
        raise SystemExit(f"zoo: {run_dir} trained {config['env_id']}, not {env_id}")
    keep = keep_dir(out, env_id, config["seeds"])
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


def env_row(env_id: str, keep: Path) -> dict:
    """The table's numbers for one env's kept run."""
    summary = json.loads((keep / "summary.json").read_text())
    process = json.loads((keep / "process.json").read_text()) if (keep / "process.json").is_file() else {}
    evals = np.array([a["eval_mean"] for a in summary["agents"]], float)
    iqm, lo, hi = iqm_ci(evals)
    finals = [a.get("final_eval_mean") for a in summary["agents"]]
    sources = sorted({a.get("eval_params") or "final" for a in summary["agents"]})
    mean, std, budget = PUBLISHED[env_id]
    steps = [a["env_steps"] for a in summary["agents"]]
    seeds = [a["seed"] for a in summary["agents"]]
    about = provenance(env_id)
    return {
        "env": env_id,
        "seeds": len(evals),
        "iqm": iqm,
        "lo": lo,
        "hi": hi,
        "mean": float(evals.mean()),
        "per_seed": evals.tolist(),
        "seed_ids": seeds,
        "heldout": sorted(seeds) == sorted(about["heldout_seeds"]),
        "tuning": sorted(set(seeds) & set(about["tuning_seeds"])),
        "env_steps": max(steps),
        "budget": budget,
        "wall_s": summary["wall_s"],
        "process_s": process.get("process_wall_s"),
        "published": (mean, std),
        "verdict": "over budget" if max(steps) > budget else verdict(lo, hi, mean),
        "gap": iqm - mean,
        "params": "/".join(sources),
        "final_iqm": iqm_point(finals) if None not in finals else None,
    }


def markdown(rows: list, missing=()) -> str:
    """results.md: a row per env scored on seeds no tuning saw (its file's held-out seeds, or
    others given with --seeds); runs on a file's tuning seeds are kept but never scored here."""
    lines = [
        "# The zoo: jaxlander's DQN settings against rl-baselines3-zoo, on held-out seeds",
        "",
        "Written by `experiments/zoo.py`. Each env: one population trained in one process with "
        "`--config zoo:<env>` (jaxlander/config/zoo/<env>.toml), on seeds that did not choose its "
        "settings: each file's header names its tuning seeds and its held-out seeds. Score: each "
        "agent's greedy evaluation of 100 episodes at the end of training, of the params that column "
        "names: `best`, those of the agent's best greedy evaluation during training (as "
        "Stable-Baselines3's EvalCallback keeps them; evaluation episodes do not count in the "
        "budget), or `final`; IQM over the seeds with its 95% stratified-bootstrap CI (rliable), and "
        "the final params' IQM beside it. Env steps: per agent. Wall-clock: the whole "
        "population's training (the process, with start-up and the final evaluation, in brackets). "
        "Published: rl-baselines3-zoo's DQN, mean ± std, at the same budget (its one published "
        "agent). Verdict: **beats** where the CI lies above the published mean, **matches** where the "
        "CI holds it, **below** otherwise.",
        "",
        "| env | seeds | params | greedy eval IQM [95% CI] | mean over seeds | final params' IQM "
        "| env steps / budget | wall-clock s | rl-baselines3-zoo DQN | verdict |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        proc = f" ({r['process_s']:.0f})" if r["process_s"] is not None else ""
        final = f"{r['final_iqm']:.1f}" if r["final_iqm"] is not None else ""
        which = "held-out" if r["heldout"] else "other"
        lines.append(
            f"| {r['env']} | {span(r['seed_ids'])} ({which}) | {r['params']} | {r['iqm']:.1f} "
            f"[{r['lo']:.1f}, {r['hi']:.1f}] | {r['mean']:.1f} | {final} | {r['env_steps']:,} / {r['budget']:,} | "
            f"{r['wall_s']:.0f}{proc} | {r['published'][0]:.1f} ± {r['published'][1]:.1f} | "
            f"{r['verdict']} ({r['gap']:+.1f}) |"
        )
    for env_id in missing:
        mean, std, budget = PUBLISHED[env_id]
        seeds = span(provenance(env_id)["heldout_seeds"])
        lines.append(
            f"| {env_id} | {seeds} (held-out) | | not scored on held-out seeds yet | | | 0 / {budget:,} | "
            f"| {mean:.1f} ± {std:.1f} | |"
        )
    lines += ["", "Per seed (greedy eval):", ""]
    lines += [
        f"- {r['env']}: " + ", ".join(f"seed {s} {v:.1f}" for s, v in zip(r["seed_ids"], r["per_seed"])) for r in rows
    ]
    return "\n".join(lines) + "\n"


def scored(out: Path) -> tuple[list, list]:
    """(rows of the kept runs of each file as it stands, on seeds no tuning chose; envs with no
    such run on their held-out seeds)."""
    rows = [env_row(e, keep) for e in PUBLISHED for keep in kept_runs(e, out) if not differs(e, keep)]
    rows = [r for r in rows if not r["tuning"]]
    missing = [e for e in PUBLISHED if not any(r["env"] == e and r["heldout"] for r in rows)]
    return rows, missing


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--envs", nargs="+", default=list(PUBLISHED), choices=list(PUBLISHED))
    ap.add_argument("--seeds", default=None, help="seeds to score on (default: each file's held-out seeds)")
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
            about = provenance(env_id)
            seeds = parse_seeds(args.seeds) if args.seeds else about["heldout_seeds"]
            if set(seeds) & set(about["tuning_seeds"]):
                raise SystemExit(
                    f"zoo: seeds {span(sorted(set(seeds) & set(about['tuning_seeds'])))} chose {env_id}'s settings "
                    f"(its file's tuning seeds are {span(about['tuning_seeds'])}); score it on others"
                )
            keep = keep_dir(args.out, env_id, seeds)
            if not (keep / "summary.json").is_file() or differs(env_id, keep):
                train_env(env_id, seeds, args.out, args.work, args.nice)
    rows, missing = scored(args.out)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "results.md").write_text(markdown(rows, missing))
    print(markdown(rows, missing))
    return 0


if __name__ == "__main__":
    sys.exit(main())

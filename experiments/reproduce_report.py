"""Rerun the report's whole comparison, with 10 seeds per configuration, in one command.

    python experiments/reproduce_report.py [--seeds 0-9] [--workers 2] [--seeds-per-shard N] [--max-live 6]
                                           [--launcher local|ray] [--ray-address ADDR]
                                           [--eps-decay-unit update] [--configs ...] [--out DIR] [--analyze-only]

Trains, with the report preset (1 env, 1 update per step, buffer 1,000,000, stop when the
100-episode mean reaches 200, at most 1,000 episodes):
  DQN            the report's Algorithm 1: no target network, bootstrapping from the online net
  DDQN hard 100  Double DQN, target copied every 100 gradient steps (the report's best)
  DDQN hard 200  ... every 200
  DDQN hard 400  ... every 400
  DDQN soft      Double DQN with Polyak target updates, tau = 0.005 (the report's future work)
All configurations × seeds are one sharded study (`jaxlander train --shards N --launcher local|ray`):
each shard of about `--seeds-per-shard` seeds (by default the seeds split evenly over the workers:
5 on a 2-core machine, so 2 populations of 25 agents) is one vmapped program of every configuration
× those seeds, in its own process on its own cores (`--launcher local`, `--workers` at once) or a
Ray task (`--launcher ray`). Each program trains `--max-live` of its agents at a time, and a
waiting agent starts in the slot of each one that solves (jaxlander's --max-live), so the program
stays at its most efficient width (6 here) until its last agents. Writes, under --out: runs/study/
(the study: its merged logs and summary, and shards/<i>/, each a jaxlander run directory),
results.md, results.json and figures. `--analyze-only` redoes the tables and figures from existing
runs (older results hold runs/shard*/ instead, one run directory per population; both are read).

Needs the `[experiments]` extra (rliable) for the IQM and its bootstrap confidence intervals.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import sys
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent
CONFIGS = {  # label -> the variant's hyperparameters (the rest is the report preset)
    "DQN": (("algo", "dqn"), ("target_update", "none")),
    "DDQN hard 100": (("algo", "double_dqn"), ("target_update", "hard"), ("target_period", 100)),
    "DDQN hard 200": (("algo", "double_dqn"), ("target_update", "hard"), ("target_period", 200)),
    "DDQN hard 400": (("algo", "double_dqn"), ("target_update", "hard"), ("target_period", 400)),
    "DDQN soft 0.005": (("algo", "double_dqn"), ("target_update", "soft"), ("tau", 0.005)),
}
# The report's own figures (one run each). None where it gives no number.
REPORT = {
    "DQN": {"episodes": 451, "eval": 208, "words": "solved in 451 episodes, evaluation 208"},
    "DDQN hard 100": {"episodes": 387, "eval": 230, "words": "solved in 387 episodes, evaluation 230"},
    "DDQN hard 200": {"episodes": None, "eval": None, "words": "about as good as DQN"},
    "DDQN hard 400": {"episodes": None, "eval": 120, "words": "evaluation 120, high variance"},
    "DDQN soft 0.005": {"episodes": None, "eval": None, "words": "future work (not run)"},
}
BOOTSTRAP_REPS = 20_000


def parse_seeds(values) -> list[int]:
    seeds = []
    for v in values:
        lo, _, hi = v.partition("-")
        seeds.extend(range(int(lo), int(hi) + 1) if hi else [int(lo)])
    return seeds


def study_config(labels, seeds, eps_unit: str, max_episodes: int, eval_episodes: int, max_live: int = 0):
    from jaxlander import preset

    variants = tuple(CONFIGS[label] + (("eps_decay_unit", eps_unit),) for label in labels)
    return preset("report", "double_dqn").replace(
        seeds=tuple(seeds),
        variants=variants,
        stop_when_solved=True,
        max_episodes=max_episodes,
        total_steps=max_episodes * 1000,
        eval_episodes=eval_episodes,
        log_every=2_000,
        max_live=max_live,
    )


# Checkpoints every 250,000 steps of each slot: a checkpoint writes every agent of the program
# (25 replay buffers here), so the default 50,000 would spend about a minute per worker saving.
CHECKPOINT_EVERY = 250_000


def _last_rate(run_dir: Path):
    """The env steps/s of the newest row of a running shard's metrics.csv (None before its first)."""
    path = run_dir / "metrics.csv"
    if not path.exists():
        return None
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    return float(rows[-1]["env_steps_per_s"]) if rows else None


def run(args, labels, seeds) -> float:
    """Train every (configuration, seed); returns the wall-clock seconds.

    The study is one `jaxlander.study.run` (`jaxlander train --shards N`) in runs/study/: its agents
    (every configuration × every seed) are cut seed by seed into shards of about
    `--seeds-per-shard` seeds × every configuration, each one mixed population and run directory.
    `--launcher local` runs them as processes on this machine, `--workers` at once, each on its own
    cores; `--launcher ray` as Ray tasks. Within a shard, `--max-live` agents train at once and the
    next waiting agent takes the slot of each that stops: a program whose agents stop one by one
    shrinks (a population of 2 runs at ~2,300 env steps/s a core here, one of 5 or 6 at ~2,900).
    The merged runs/study/ reads as one run directory (study-wide agent indices).
    """
    from jaxlander import Execution, errors, study

    runs = args.out / "runs"
    if runs.exists() and any(runs.iterdir()):
        sys.exit(f"reproduce_report: {runs} already holds runs; use --analyze-only or another --out")
    runs.mkdir(parents=True, exist_ok=True)
    k = max(1, args.seeds_per_shard or -(-len(seeds) // max(1, args.workers)))
    n = -(-len(seeds) // k)
    cfg = study_config(labels, seeds, args.eps_decay_unit, args.max_episodes, args.eval_episodes, args.max_live)
    (args.out / "study-config.json").write_text(json.dumps(cfg.to_dict(), indent=2) + "\n")
    cpus = max(1, len(os.sched_getaffinity(0)) // max(1, args.workers))
    print(
        f"training {len(labels)} configurations x {len(seeds)} seeds = {len(labels) * len(seeds)} agents "
        f"in {n} mixed populations of about {len(labels) * k} ({args.max_live or 'all'} training at once), "
        f"launcher {args.launcher}, {cpus} core{'s' * (cpus != 1)} each",
        flush=True,
    )
    t0 = time.perf_counter()
    done = threading.Event()

    def report_progress():  # every 30 s while the launcher (in the main thread, for its signals) waits
        while not done.wait(30):
            shard_dirs = sorted((runs / "study" / "shards").glob("*"))
            running = [d for d in shard_dirs if not (d / "summary.json").exists()]
            rates = [_last_rate(d) for d in running]
            print(
                f"[{time.perf_counter() - t0:6.0f} s] aggregate {sum(r or 0 for r in rates):,.0f} env steps/s "
                f"(per shard: {', '.join('-' if r is None else f'{r:,.0f}' for r in rates)}; "
                f"{len(shard_dirs) - len(running)}/{n} populations done)",
                flush=True,
            )

    threading.Thread(target=report_progress, daemon=True).start()
    launch = dict(cpus_per_shard=cpus, **({"ray_address": args.ray_address} if args.ray_address else {}))
    try:
        study.run(
            cfg,
            shards=n,
            out=runs / "study",
            launcher=args.launcher,
            execution=Execution(checkpoint_every=CHECKPOINT_EVERY, pin_cpu="auto"),
            **launch,
        )
    except (errors.StudyFailed, errors.StudyInterrupted) as exc:
        sys.exit(
            f"reproduce_report: the study in {runs / 'study'} stopped: {exc} "
            f"(continue it with: jaxlander train --resume {runs / 'study'})"
        )
    finally:
        done.set()
    wall = time.perf_counter() - t0
    (args.out / "study.json").write_text(
        json.dumps(
            {
                "wall_s": wall,
                "workers": args.workers,
                "seeds": seeds,
                "seeds_per_shard": k,
                "shards": n,
                "launcher": args.launcher,
                "max_live": args.max_live,
                "configs": labels,
            },
            indent=2,
        )
        + "\n"
    )
    return wall


# ---- analysis -------------------------------------------------------------------------------------


def label_of(variant) -> str:
    """The CONFIGS label of a run's variant ((name, value) pairs)."""
    fields = dict(variant)
    for label, want in CONFIGS.items():
        if all(fields.get(k) == v for k, v in want):
            return label
    raise ValueError(f"variant {fields} is none of the study's configurations")


def collect(out: Path):
    """{label: [agent dicts with 'returns']} from each run's summary.json and episodes.csv: the merged
    study (runs/study/, study-wide agent indices) or older results' one run per population."""
    groups: dict = {}
    walls, steps = [], 0
    for summary_path in sorted((out / "runs").glob("*/summary.json")):
        run_dir = summary_path.parent
        summary = json.loads(summary_path.read_text())
        walls.append(summary["wall_s"])
        steps += summary["env_steps"]
        config = json.loads((run_dir / "config.json").read_text())
        per_variant = len(config["seeds"])  # agents are variant-major (jaxlander.config.members)
        returns: dict = {}
        with open(run_dir / "episodes.csv", newline="") as f:
            for row in csv.DictReader(f):
                returns.setdefault(int(row["agent"]), []).append(float(row["return"]))
        for a in summary["agents"]:
            a = dict(a, returns=np.array(returns.get(a["agent"], [])), run=run_dir.name)
            groups.setdefault(label_of(config["variants"][a["agent"] // per_variant]), []).append(a)
    return groups, walls, steps


def iqm_ci(values: np.ndarray):
    """(IQM, 95% lower, 95% upper) over runs, by rliable's stratified bootstrap."""
    from rliable import library as rly
    from rliable import metrics

    point, interval = rly.get_interval_estimates(
        {"x": np.asarray(values, float).reshape(-1, 1)},
        lambda x: np.array([metrics.aggregate_iqm(x)]),
        reps=BOOTSTRAP_REPS,
    )
    return float(point["x"][0]), float(interval["x"][0, 0]), float(interval["x"][1, 0])


def iqm_difference_ci(a: np.ndarray, b: np.ndarray, seed: int = 0):
    """95% percentile-bootstrap CI of IQM(a) - IQM(b), resampling each group's seeds."""
    from scipy import stats

    rng = np.random.default_rng(seed)
    a, b = np.asarray(a, float), np.asarray(b, float)
    ia = rng.integers(0, len(a), (BOOTSTRAP_REPS, len(a)))
    ib = rng.integers(0, len(b), (BOOTSTRAP_REPS, len(b)))
    diff = stats.trim_mean(a[ia], 0.25, axis=1) - stats.trim_mean(b[ib], 0.25, axis=1)
    return float(np.percentile(diff, 2.5)), float(np.percentile(diff, 97.5))


def episodes_to_solve(agents, cap: int) -> np.ndarray:
    """Episodes to solve per seed; an unsolved seed counts as `cap` (a lower bound on its value)."""
    return np.array([a["solved_episode"] if a["solved_episode"] is not None else cap for a in agents], float)


def machine_here() -> dict:
    """The CPU the agents trained on: its floats are those of its kind (AVX-512 or not)."""
    from jaxlander.api.bench import cpu_name

    try:
        flags = next((ln for ln in open("/proc/cpuinfo") if ln.startswith("flags")), "").split()
    except OSError:
        flags = []
    return {"cpu": cpu_name(), "avx512": "avx512f" in flags, "cores": os.cpu_count()}


def analyze(
    out: Path, cap: int, wall_s: float | None, eps_unit: str, eval_episodes: int, machine: dict | None = None
) -> dict:
    """The tables, verdicts and figures of the runs under `out`. machine: the CPU they trained on
    (None: the one results.json already names, for --analyze-only)."""
    from jaxlander.api.plot import plot_study

    np.random.seed(0)  # rliable's bootstrap draws from numpy's global RNG: the same CIs every time
    groups, walls, steps = collect(out)
    if not groups:
        sys.exit(f"reproduce_report: no finished runs under {out / 'runs'}")
    study = out / "study.json"
    if wall_s is None:  # --analyze-only: the wall-clock the training run measured
        wall_s = json.loads(study.read_text())["wall_s"] if study.exists() else max(walls)
    wall = wall_s
    stats: dict = {}
    for label in (lab for lab in CONFIGS if lab in groups):
        agents = sorted(groups[label], key=lambda a: a["seed"])
        solved = [a for a in agents if a["solved_episode"] is not None]
        eps = episodes_to_solve(agents, cap)
        evals = np.array([a["eval_mean"] for a in agents], float)
        stats[label] = {
            "seeds": [a["seed"] for a in agents],
            "solved": len(solved),
            "n": len(agents),
            "episodes_median": float(np.median(eps)),
            "episodes_iqm": iqm_ci(eps),
            "episodes_per_seed": [a["solved_episode"] for a in agents],
            "env_steps_median": float(np.median([a["solved_env_steps"] for a in solved])) if solved else None,
            "wall_median": float(np.median([a["solved_wall_s"] for a in solved])) if solved else None,
            "eval_iqm": iqm_ci(evals),
            "eval_per_seed": evals.tolist(),
            "eval_iqr": [float(np.percentile(evals, 25)), float(np.percentile(evals, 75))],
        }
    verdicts = judge(groups, stats, cap)
    figures = plot_study(
        {lab: [a["returns"] for a in sorted(groups[lab], key=lambda a: a["seed"])] for lab in stats},
        {lab: stats[lab]["episodes_per_seed"] for lab in stats},
        out,
        cap=cap,
    )
    if machine is None and (out / "results.json").exists():
        machine = json.loads((out / "results.json").read_text()).get("machine")
    result = {
        "machine": machine,
        "wall_s": wall,
        "env_steps": steps,
        "env_steps_per_s": steps / wall if wall else None,
        "eps_decay_unit": eps_unit,
        "max_episodes": cap,
        "eval_episodes": eval_episodes,
        "configs": stats,
        "verdicts": verdicts,
        "figures": [f.name for f in figures],
    }
    result["eps_comparison"] = eps_comparison(result, out)
    (out / "results.json").write_text(json.dumps(result, indent=2) + "\n")
    (out / "results.md").write_text(markdown(result))
    return result


def judge(groups, stats, cap) -> list[dict]:
    """A verdict for each of the report's four statements, from the bootstrap CIs of differences."""
    out = []

    def diff(metric, x, y):
        f = (
            (lambda ags: episodes_to_solve(ags, cap))
            if metric == "episodes"
            else (lambda ags: np.array([a["eval_mean"] for a in ags], float))
        )
        return iqm_difference_ci(f(groups[x]), f(groups[y]))

    def has(*labels):
        return all(lab in stats for lab in labels)

    if has("DQN"):
        s = stats["DQN"]
        lo, hi = s["episodes_iqm"][1:]
        elo, ehi = s["eval_iqm"][1:]
        if s["solved"] == 0:
            v, why = "refutes", f"no DQN seed solved within {cap} episodes"
        elif lo <= 451 <= hi and elo <= 208 <= ehi:
            v, why = "supports", "both 451 episodes and evaluation 208 lie inside our 95% CIs"
        else:
            v = "refutes" if not (lo <= 451 <= hi) and not (elo <= 208 <= ehi) else "partly supports"
            why = (
                f"episodes to solve IQM 95% CI [{lo:.0f}, {hi:.0f}] vs 451; "
                f"evaluation IQM 95% CI [{elo:.0f}, {ehi:.0f}] vs 208"
            )
        out.append(
            {
                "claim": "DQN (no target network) solves LunarLander, in 451 episodes, evaluating at 208",
                "verdict": v,
                "why": f"{s['solved']}/{s['n']} seeds solved; {why}",
                "cis": {"episodes IQM": [lo, hi], "evaluation IQM": [elo, ehi]},
            }
        )
    if has("DQN", "DDQN hard 100"):
        e_lo, e_hi = diff("episodes", "DDQN hard 100", "DQN")
        v_lo, v_hi = diff("eval", "DDQN hard 100", "DQN")
        faster = e_hi < 0
        slower = e_lo > 0
        better = v_lo > 0
        worse = v_hi < 0
        if faster and better:
            v = "supports"
        elif slower or worse:
            v = "refutes"
        elif faster or better:
            v = "partly supports"
        else:
            v = "cannot tell"
        out.append(
            {
                "claim": "Double DQN with target update 100 beats DQN: fewer episodes (387 vs 451) and a "
                "higher evaluation (230 vs 208)",
                "verdict": v,
                "why": f"IQM difference DDQN-100 minus DQN, 95% CI: episodes [{e_lo:+.0f}, {e_hi:+.0f}], "
                f"evaluation [{v_lo:+.1f}, {v_hi:+.1f}]",
                "cis": {"episodes IQM difference": [e_lo, e_hi], "evaluation IQM difference": [v_lo, v_hi]},
            }
        )
    if has("DQN", "DDQN hard 200"):
        e_lo, e_hi = diff("episodes", "DDQN hard 200", "DQN")
        v_lo, v_hi = diff("eval", "DDQN hard 200", "DQN")
        same = e_lo <= 0 <= e_hi and v_lo <= 0 <= v_hi
        v = "supports (no difference found)" if same else "refutes"
        out.append(
            {
                "claim": "Double DQN with target update 200 is about as good as DQN",
                "verdict": v,
                "why": f"IQM difference DDQN-200 minus DQN, 95% CI: episodes [{e_lo:+.0f}, {e_hi:+.0f}], "
                f"evaluation [{v_lo:+.1f}, {v_hi:+.1f}]; 'no difference found' is not proof of equality",
                "cis": {"episodes IQM difference": [e_lo, e_hi], "evaluation IQM difference": [v_lo, v_hi]},
            }
        )
    if has("DDQN hard 100", "DDQN hard 400"):
        v_lo, v_hi = diff("eval", "DDQN hard 400", "DDQN hard 100")
        e_lo, e_hi = diff("episodes", "DDQN hard 400", "DDQN hard 100")
        s400 = stats["DDQN hard 400"]
        iqr400 = s400["eval_iqr"][1] - s400["eval_iqr"][0]
        iqr100 = stats["DDQN hard 100"]["eval_iqr"][1] - stats["DDQN hard 100"]["eval_iqr"][0]
        lo400, hi400 = s400["eval_iqm"][1:]
        if v_hi < 0 and iqr400 > iqr100:
            v = "supports"
        elif lo400 > 120 and (v_lo > 0 or iqr400 <= iqr100):  # 120 is excluded, and no sign of more spread
            v = "refutes"
        else:
            v = "cannot tell"
        out.append(
            {
                "claim": "Double DQN with target update 400 is worse (evaluation 120) and has high variance",
                "verdict": v,
                "why": f"DDQN-400 evaluation IQM {s400['eval_iqm'][0]:.0f}, 95% CI [{lo400:.0f}, {hi400:.0f}] "
                f"(120 {'lies below it' if lo400 > 120 else 'is inside it'}); IQM difference DDQN-400 "
                f"minus DDQN-100, 95% CI: evaluation [{v_lo:+.1f}, {v_hi:+.1f}], episodes to solve "
                f"[{e_lo:+.0f}, {e_hi:+.0f}]; interquartile range of evaluations across seeds "
                f"{iqr400:.0f} (DDQN-400) vs {iqr100:.0f} (DDQN-100)",
                "cis": {
                    "DDQN-400 evaluation IQM": [lo400, hi400],
                    "evaluation IQM difference": [v_lo, v_hi],
                    "episodes IQM difference": [e_lo, e_hi],
                },
            }
        )
    return out


def markdown(r: dict) -> str:
    fmt = lambda x, spec=",.0f": "—" if x is None else format(x, spec)
    lines = [
        f"# The report's comparison, rerun with {max(c['n'] for c in r['configs'].values())} seeds per configuration",
        "",
        f"Report preset (1 env, 1 gradient step per env step, buffer 1,000,000, MSE, Adam 1e-3, batch 64, "
        f"ε 1.0 × 0.996 per {'gradient step' if r['eps_decay_unit'] == 'update' else 'episode'} to 0.01), "
        f"stop at mean-100 ≥ 200 or {r['max_episodes']:,} episodes; "
        f"greedy evaluation over {r['eval_episodes']} episodes per agent.",
        f"All agents trained in {fmt(r['wall_s'])} s wall-clock, {r['env_steps']:,} env steps in all "
        f"({fmt(r['env_steps_per_s'])} env steps/s aggregate).",
        *(
            [f"Trained on {m['cpu']} ({'AVX-512' if m['avx512'] else 'no AVX-512'}), {m['cores']} cores."]
            if (m := r.get("machine"))
            else []
        ),
        "",
        "Episodes to solve count an unsolved seed as the cap (a lower bound on its true value). "
        "IQM = interquartile mean over seeds; [CI] = 95% stratified-bootstrap interval (rliable). "
        "Env steps and wall-clock are medians over the seeds that solved; wall-clock is from the agent's "
        "own start, while it shared its core with the other agents training at once.",
        "",
        "| configuration | solved | episodes to solve: median | IQM [95% CI] | env steps to solve | "
        "wall-clock to solve (s) | greedy eval IQM [95% CI] | the report |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | --- |",
    ]
    for label, s in r["configs"].items():
        e, v = s["episodes_iqm"], s["eval_iqm"]
        lines.append(
            f"| {label} | {s['solved']}/{s['n']} | {s['episodes_median']:.0f} | "
            f"{e[0]:.0f} [{e[1]:.0f}, {e[2]:.0f}] | {fmt(s['env_steps_median'])} | {fmt(s['wall_median'])} | "
            f"{v[0]:.1f} [{v[1]:.1f}, {v[2]:.1f}] | {REPORT[label]['words']} |"
        )
    lines += ["", "Per seed (episodes to solve; — = not solved; greedy evaluation):", ""]
    for label, s in r["configs"].items():
        cells = ", ".join(
            f"{seed}: {'—' if ep is None else ep} / {ev:.0f}"
            for seed, ep, ev in zip(s["seeds"], s["episodes_per_seed"], s["eval_per_seed"])
        )
        lines.append(f"- **{label}**: {cells}")
    lines += ["", "## The report's claims", ""]
    for v in r["verdicts"]:
        lines.append(f"- *{v['claim']}*: **{v['verdict']}**. {v['why']}.")
    if r.get("eps_comparison"):
        lines += ["", *eps_section(r["eps_comparison"])]
    lines += ["", "## Figures", ""] + [f"![{f}]({f})" for f in r["figures"]]
    return "\n".join(lines) + "\n"


def eps_comparison(ours: dict, out: Path):
    """Our configurations under the other reading of the report's ε decay, if that study was run."""
    other_unit = "episode" if ours["eps_decay_unit"] == "update" else "update"
    path = ROOT / "results" / ("report" if other_unit == "update" else "report-eps-episode") / "results.json"
    if not path.exists() or path.resolve().parent == out.resolve():
        return None
    other = json.loads(path.read_text())
    runs = {ours["eps_decay_unit"]: ours["configs"], other_unit: other["configs"]}
    rows = []
    for label in CONFIGS:
        want = REPORT[label]["episodes"]
        if want is None or not all(label in runs[u] for u in runs):
            continue
        cells, inside = {}, []
        for unit in ("update", "episode"):
            c = runs[unit][label]
            iqm, lo, hi = c["episodes_iqm"]
            cells[unit] = (
                f"{c['episodes_median']:.0f}; IQM {iqm:.0f} [{lo:.0f}, {hi:.0f}] ({c['solved']}/{c['n']} solved)"
            )
            if lo <= want <= hi:
                inside.append(unit)
        rows.append({"config": label, "report": want, "cells": cells, "inside": inside})
    link = os.path.relpath(path.parent / "results.md", out)
    return {"other_dir": str(path.parent.relative_to(ROOT.parent)), "link": link, "rows": rows}


def eps_section(cmp: dict) -> list:
    link = cmp.get("link") or f"../{Path(cmp['other_dir']).name}/results.md"
    lines = [
        "## ε decay: per gradient step or per episode?",
        "",
        "The report multiplies ε by 0.996 without saying per what. Episodes to solve under each reading "
        f"(the other reading: [{cmp['other_dir']}]({link})):",
        "",
        "| configuration | the report | ε per gradient step: median; IQM [95% CI] | "
        "ε per episode: median; IQM [95% CI] | "
        "report's count inside the CI of |",
        "| --- | ---: | --- | --- | --- |",
    ]
    for row in cmp["rows"]:
        lines.append(
            f"| {row['config']} | {row['report']} | {row['cells']['update']} | {row['cells']['episode']} | "
            f"{', '.join('per ' + u for u in row['inside']) or 'neither'} |"
        )
    units = {u for row in cmp["rows"] for u in row["inside"]}
    if units == {"update"} and all(row["inside"] for row in cmp["rows"]):
        verdict = (
            "Decaying ε per gradient step reproduces the report's episode counts; per episode, ε is still "
            "0.13 at episode 500 and the agents need far more episodes."
        )
    elif units == {"update"}:
        inside = [row["config"] for row in cmp["rows"] if row["inside"]]
        outside = [row["config"] for row in cmp["rows"] if not row["inside"]]
        verdict = (
            f"Decaying ε per gradient step is the reading the report's counts support: they lie inside its "
            f"CI for {', '.join(inside)}, and inside neither reading's for {', '.join(outside)}. "
            f"Per episode, ε is still 0.13 at episode 500 and the agents need far more episodes."
        )
    elif units == {"episode"}:
        verdict = "Decaying ε per episode reproduces the report's episode counts; per gradient step does not."
    else:
        verdict = "Neither reading is singled out by the report's episode counts."
    return lines + ["", verdict]


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", nargs="+", default=["0-9"], help="seeds per configuration (default 0-9)")
    ap.add_argument(
        "--configs",
        nargs="+",
        choices=list(CONFIGS),
        default=list(CONFIGS),
        metavar="LABEL",
        help=f"configurations to train (default all: {', '.join(CONFIGS)})",
    )
    ap.add_argument(
        "--workers",
        type=int,
        default=min(2, os.cpu_count() or 1),
        help="populations training at once with --launcher local, each on its share of the cores (default 2)",
    )
    ap.add_argument(
        "--launcher",
        choices=["local", "ray"],
        default="local",
        help="run the shards as local processes or as Ray tasks (jaxlander train --launcher)",
    )
    ap.add_argument("--ray-address", default=None, help="the Ray cluster (default $RAY_ADDRESS, else a local Ray)")
    ap.add_argument(
        "--seeds-per-shard",
        type=int,
        default=None,
        help="seeds per population: each is every configuration x this many seeds "
        "(default: the seeds split evenly over the workers)",
    )
    ap.add_argument(
        "--max-live",
        type=int,
        default=6,
        help="agents of a population training at once; a waiting one starts in the slot of "
        "each that stops (default 6; 0: all at once)",
    )
    ap.add_argument(
        "--eps-decay-unit",
        choices=["update", "episode"],
        default="update",
        help="what the report's ε decay of 0.996 is applied per (default update)",
    )
    ap.add_argument("--max-episodes", type=int, default=1000)
    ap.add_argument("--eval-episodes", type=int, default=100)
    ap.add_argument(
        "--out",
        type=Path,
        default=None,
        help="results folder (default experiments/results/report, or report-eps-episode)",
    )
    ap.add_argument("--analyze-only", action="store_true", help="only redo results.md and figures")
    ap.add_argument(
        "--machine",
        default=None,
        help='the CPU the runs trained on, as JSON (e.g. \'{"cpu": "Intel Xeon", "avx512": true, "cores": 2}\'; '
        "default: this CPU when training, results.json's with --analyze-only)",
    )
    args = ap.parse_args()
    try:
        import rliable  # noqa: F401
    except ImportError:
        sys.exit("reproduce_report: needs rliable for the statistics: pip install -e '.[experiments]'")
    if args.out is None:
        args.out = ROOT / "results" / ("report" if args.eps_decay_unit == "update" else "report-eps-episode")
    labels = [lab for lab in CONFIGS if lab in args.configs]
    seeds = parse_seeds(args.seeds)
    wall = None
    if not args.analyze_only:
        args.out.mkdir(parents=True, exist_ok=True)
        wall = run(args, labels, seeds)
        print(f"trained in {wall:.0f} s", flush=True)
    machine = None if args.analyze_only else machine_here()
    if args.machine:
        machine = json.loads(args.machine)
    result = analyze(args.out, args.max_episodes, wall, args.eps_decay_unit, args.eval_episodes, machine)
    print((args.out / "results.md").read_text())
    print(f"wrote {args.out / 'results.md'}")
    return result


if __name__ == "__main__":
    main()

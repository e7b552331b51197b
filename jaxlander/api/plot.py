"""Figures of training runs: per-episode return with its 100-episode moving average for each agent
(the report's Figures 2-3), and all moving averages overlaid (its Figure 4).

Each panel is titled by its run, seed and the hyperparameters its agent varies in a grid (the
columns episodes.csv has between `seed` and `episode`), and draws its run's own solved threshold
(config.json's `solved_threshold`, the env's reward_threshold where none was given), not
LunarLander's 200.
"""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from jaxlander.runtime.rundir import shape_groups


def runs_of(paths) -> list:
    """The run directories `paths` name: a tune directory of shape groups (jaxlander tune with
    shape fields) stands for its group-<j> runs, in order; any other path for itself."""
    return [run for path in map(Path, paths) for run in (shape_groups(path) or [path])]


def moving_average(x: np.ndarray, window: int = 100) -> np.ndarray:
    """Mean of the last `window` values at each index (fewer at the start)."""
    x = np.asarray(x, float)
    c = np.cumsum(np.insert(x, 0, 0.0))
    idx = np.arange(1, len(x) + 1)
    lo = np.maximum(idx - window, 0)
    return (c[idx] - c[lo]) / (idx - lo)


def read_episodes(run_dir: Path) -> dict:
    """{(agent, seed): returns array} from a run's episodes.csv."""
    return {k: returns for k, (_, returns) in read_episode_table(run_dir).items()}


def read_episode_table(run_dir: Path) -> dict:
    """{(agent, seed): (env_steps array, returns array)} from a run's episodes.csv: each episode's
    end in the agent's own env steps, and its return."""
    path = Path(run_dir) / "episodes.csv"
    if not path.exists():
        raise FileNotFoundError(f"{path} not found: is {run_dir} a jaxlander run directory?")
    series: dict = {}
    with open(path, newline="") as f:
        for row in csv.DictReader(f):
            steps, returns = series.setdefault((int(row["agent"]), int(row["seed"])), ([], []))
            steps.append(int(row["env_steps"]))
            returns.append(float(row["return"]))
    return {k: (np.array(s, int), np.array(r, float)) for k, (s, r) in series.items()}


def run_threshold(run_dir: Path) -> float | None:
    """The solved threshold a run used (its config.json), or None (none, or no config.json)."""
    try:
        value = json.loads((Path(run_dir) / "config.json").read_text()).get("solved_threshold")
    except (OSError, ValueError):
        return None
    return None if value is None else float(value)


def agent_labels(run_dir: Path) -> dict:
    """{(agent, seed): "seed 0 lr=0.001"}: the seed and the varied hyperparameters of each agent."""
    labels = {}
    with open(Path(run_dir) / "episodes.csv", newline="") as f:
        reader = csv.reader(f)
        header = next(reader, [])
        varied = header[2 : header.index("episode")] if "episode" in header else []
        for row in reader:
            key = (int(row[0]), int(row[1]))
            if key not in labels:
                labels[key] = " ".join([f"seed {row[1]}"] + [f"{c}={v}" for c, v in zip(varied, row[2:])])
    return labels


@dataclass(frozen=True)
class RunCurve:
    """One panel of `plot_runs`: an agent's episode returns, its title and its run's threshold."""

    label: str
    returns: np.ndarray
    threshold: float | None


def run_curves(run_dirs) -> list:
    """What `plot_runs` draws: a RunCurve per agent of each run, in run then agent order."""
    curves = []
    for d in run_dirs:
        series = read_episodes(d)
        labels, threshold = agent_labels(d), run_threshold(d)
        for key, returns in sorted(series.items()):
            curves.append(RunCurve(f"{Path(d).name} {labels[key]}", returns, threshold))
    return curves


def plot_runs(run_dirs, out: Path, threshold: float | None = None) -> Path:
    """Write the figure for `run_dirs` to `out` (PNG); returns `out`. threshold: the solved line to
    draw (default: each run's own, from its config.json)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    curves = [(c.label, c.returns, c.threshold if threshold is None else threshold) for c in run_curves(run_dirs)]
    if not curves:
        raise FileNotFoundError(f"no episodes recorded in {', '.join(str(d) for d in run_dirs)}")
    n = len(curves)
    cols = min(n, 3)
    rows = -(-n // cols) + 1
    fig = plt.figure(figsize=(5 * cols, 3.4 * rows), constrained_layout=True)
    grid = fig.add_gridspec(rows, cols)
    for i, (label, returns, line) in enumerate(curves):
        ax = fig.add_subplot(grid[i // cols, i % cols])
        ep = np.arange(1, len(returns) + 1)
        ax.plot(ep, returns, lw=0.6, alpha=0.45, color="tab:blue", label="episode return")
        ax.plot(ep, moving_average(returns), lw=2, color="tab:orange", label="100-episode mean")
        if line is not None:
            ax.axhline(line, ls="--", lw=1, color="gray", label=f"solved ({line:g})")
        ax.set(title=label, xlabel="episode", ylabel="return")
        ax.legend(loc="lower right", fontsize=8)
    ax = fig.add_subplot(grid[rows - 1, :])
    for label, returns, _ in curves:
        ax.plot(np.arange(1, len(returns) + 1), moving_average(returns), lw=1.6, label=label)
    for line in sorted({c[2] for c in curves if c[2] is not None}):
        ax.axhline(line, ls="--", lw=1, color="gray")
    ax.set(title="100-episode moving average, all runs", xlabel="episode", ylabel="mean return (last 100)")
    ax.legend(loc="lower right", fontsize=8, ncol=max(1, n // 6))
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out


def _median_curve(curves: list) -> np.ndarray:
    """Median over seeds of their moving averages. A seed that stopped (it solved, or ran out of
    episodes) keeps its last value, so seeds that solved early still count as solved later."""
    if not curves:
        return np.array([])
    length = max(len(c) for c in curves)
    stacked = np.stack([np.concatenate([c, np.full(length - len(c), c[-1])]) for c in curves])
    return np.median(stacked, axis=0)


@dataclass(frozen=True)
class StudyCurves:
    """What `plot_study` draws, per configuration label (in `labels` order)."""

    labels: list
    seed_curves: dict  # label -> [(episodes,) 100-episode moving average of each seed that played]
    medians: dict  # label -> (longest,) median of seed_curves, a stopped seed held at its last value
    solved: dict  # label -> (k,) episodes to solve of the seeds that solved, in seed order
    unsolved: dict  # label -> how many seeds did not solve (drawn at the episode cap)
    last_solve: int | None  # the latest solve of any seed: past it every median is flat


def study_curves(groups: dict, solved_episodes: dict) -> StudyCurves:
    """The arrays of a multi-seed comparison's figures (see `plot_study` for the arguments)."""
    labels = list(groups)
    seed_curves = {lab: [moving_average(r) for r in groups[lab] if len(r)] for lab in labels}
    solved = {lab: np.array([e for e in solved_episodes[lab] if e is not None], float) for lab in labels}
    every_solve = [e for lab in labels for e in solved[lab]]
    return StudyCurves(
        labels=labels,
        seed_curves=seed_curves,
        medians={lab: _median_curve(seed_curves[lab]) for lab in labels},
        solved=solved,
        unsolved={lab: len(solved_episodes[lab]) - len(solved[lab]) for lab in labels},
        last_solve=int(max(every_solve)) if every_solve else None,
    )


def plot_study(groups: dict, solved_episodes: dict, out_dir: Path, cap: int, threshold: float = 200.0) -> list:
    """The figures of a multi-seed comparison; returns their paths.

    groups: {configuration: [per-seed episode returns]}; solved_episodes: {configuration: [episode
    solved at, or None, per seed]}. Writes `returns_per_config.png` (every seed's 100-episode moving
    average faint, the median bold: the report's Figures 2-3), `moving_averages.png` (the medians
    overlaid: its Figure 4) and `episodes_to_solve.png` (one point per seed). The plotted arrays
    are `study_curves(groups, solved_episodes)`.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    curves = study_curves(groups, solved_episodes)
    colors = {lab: plt.cm.tab10(i % 10) for i, lab in enumerate(curves.labels)}
    paths = [out_dir / "returns_per_config.png", out_dir / "moving_averages.png", out_dir / "episodes_to_solve.png"]
    for draw, path in zip((_draw_returns_per_config, _draw_median_overlay, _draw_episodes_to_solve), paths):
        fig = draw(plt, curves, colors, cap=cap, threshold=threshold)
        fig.savefig(path, dpi=110)
        plt.close(fig)
    return paths


def _draw_returns_per_config(plt, curves: StudyCurves, colors: dict, cap: int, threshold: float):
    """One panel per configuration: each seed's moving average faint, their median bold."""
    labels = curves.labels
    cols = min(len(labels), 3)
    rows = -(-len(labels) // cols)
    fig, axes = plt.subplots(
        rows, cols, figsize=(5.2 * cols, 3.8 * rows), squeeze=False, sharey=True, constrained_layout=True
    )
    for ax, lab in zip(axes.flat, labels):
        for c in curves.seed_curves[lab]:
            ax.plot(np.arange(1, len(c) + 1), c, lw=0.8, alpha=0.3, color=colors[lab])
        median = curves.medians[lab]
        ax.plot(
            np.arange(1, len(median) + 1),
            median,
            lw=2.4,
            color=colors[lab],
            label=f"median of {len(curves.seed_curves[lab])} seeds (a stopped seed keeps its last value)",
        )
        ax.plot([], [], lw=0.8, alpha=0.5, color=colors[lab], label="each seed")
        ax.axhline(threshold, ls="--", lw=1, color="gray", label=f"solved ({threshold:g})")
        ax.set(title=lab, xlabel="episode", ylabel="100-episode mean return", ylim=(-400, 300))
        ax.grid(alpha=0.3)
        ax.legend(loc="lower right", fontsize=8)
    for ax in list(axes.flat)[len(labels) :]:
        ax.axis("off")
    return fig


def _draw_median_overlay(plt, curves: StudyCurves, colors: dict, cap: int, threshold: float):
    """Every configuration's median moving average on one axis."""
    fig, ax = plt.subplots(figsize=(8, 5), constrained_layout=True)
    for lab in curves.labels:
        median = curves.medians[lab]
        ax.plot(np.arange(1, len(median) + 1), median, lw=2, color=colors[lab], label=lab)
    if curves.last_solve is not None:  # past the last solve every median is flat (stopped seeds keep their value)
        ax.set_xlim(0, curves.last_solve * 1.05)
    ax.axhline(threshold, ls="--", lw=1, color="gray", label=f"solved ({threshold:g})")
    ax.set(
        title="100-episode mean return, median over seeds",
        xlabel="episode",
        ylabel="100-episode mean return",
        ylim=(-400, 300),
    )
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right")
    return fig


def _draw_episodes_to_solve(plt, curves: StudyCurves, colors: dict, cap: int, threshold: float):
    """One point per seed (an unsolved one as an x at the cap), a bar at the solved seeds' median."""
    fig, ax = plt.subplots(figsize=(8, 4.5), constrained_layout=True)
    rng = np.random.default_rng(0)  # the jitter: the same figure every time
    for i, lab in enumerate(curves.labels):
        got, missing = curves.solved[lab], curves.unsolved[lab]
        jitter = rng.uniform(-0.15, 0.15, len(got) + missing)
        ax.scatter(i + jitter[: len(got)], got, color=colors[lab], s=36, zorder=3)
        if missing:
            ax.scatter(i + jitter[len(got) :], np.full(missing, cap), marker="x", color=colors[lab], s=44, zorder=3)
        if len(got):
            ax.hlines(np.median(got), i - 0.3, i + 0.3, color="black", lw=1.5, zorder=2)
    ax.scatter([], [], marker="x", color="gray", label=f"not solved in {cap:,} episodes")
    ax.hlines([], 0, 0, color="black", lw=1.5, label="median of solved seeds")
    ax.set_xticks(range(len(curves.labels)), curves.labels)
    ax.set(
        ylabel="episodes to solve (mean-100 ≥ 200)", title="Episodes to solve, one point per seed", ylim=(0, cap * 1.15)
    )
    ax.grid(alpha=0.3, axis="y")
    ax.legend(loc="upper right", fontsize=8)
    return fig

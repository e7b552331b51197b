"""Curves over seeds (`jaxlander plot --aggregate`): per configuration, the IQM or the median over
its seeds of the 100-episode moving average, with rliable's stratified-bootstrap 95% band, over env
steps or episodes, and the run's solved threshold (Agarwal et al., 2021; the `[experiments]` extra).

- A configuration is the agents of a run that differ only by seed: one per variant of a grid
  (episodes.csv's columns between `seed` and `episode`), per run directory when several are given.
- A seed's value at x is its moving average at its last episode ended by x. A seed that stopped
  keeps its last value, as in `plot_study`, so a seed that solved early still counts as solved.
- A point is drawn only where every seed of the configuration has a value, so the statistic never
  jumps as seeds join.
- The drawn values are written beside the figure (FIG.csv: label, x, value, low, high) and returned
  by `aggregate_curves`."""

from __future__ import annotations

import csv
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from jaxlander.api.plot import agent_labels, moving_average, read_episode_table, run_threshold
from jaxlander.errors import MissingDependency, UsageError

STATS = ("iqm", "median")
AXES = ("steps", "episodes")
NEEDS = "plot --aggregate needs rliable for its statistics: pip install 'jaxlander[experiments]'"


@dataclass(frozen=True)
class Aggregate:
    """One configuration's curve: at each x, the statistic over its seeds and its 95% band."""

    label: str
    seeds: int
    x: np.ndarray  # (points,) env steps or episodes
    value: np.ndarray  # (points,) NaN where a seed has no value yet
    low: np.ndarray
    high: np.ndarray
    threshold: float | None


def configurations(run_dirs) -> dict:
    """{label: (threshold, [(env_steps, returns) of each seed])}, in run then first-agent order."""
    run_dirs = [Path(d) for d in run_dirs]
    groups: dict = {}
    for d in run_dirs:
        labels, threshold = agent_labels(d), run_threshold(d)
        for key, series in sorted(read_episode_table(d).items()):
            variant = labels[key].split(" ", 2)[2:]  # "seed 3 lr=0.001" -> ["lr=0.001"]
            parts = ([d.name] if len(run_dirs) > 1 or not variant else []) + variant
            groups.setdefault(" ".join(parts), (threshold, []))[1].append(series)
    return groups


def seed_values(series: list, x: np.ndarray, axis: str, window: int = 100) -> np.ndarray:
    """(seeds, points): each seed's moving average at its last episode ended by each x (NaN before
    its first; a stopped seed holds its last value)."""
    out = np.full((len(series), len(x)), np.nan)
    for i, (steps, returns) in enumerate(series):
        if not len(returns):
            continue
        ma = moving_average(returns, window)
        ends = steps if axis == "steps" else np.arange(1, len(returns) + 1)
        k = np.searchsorted(ends, x, side="right") - 1  # the last episode ended at or before x
        out[i, k >= 0] = ma[k[k >= 0]]
    return out


def aggregate_curves(
    run_dirs, stat: str = "iqm", axis: str = "steps", points: int = 50, window: int = 100, reps: int = 2000
) -> list:
    """An Aggregate per configuration of `run_dirs` (see the module docstring), on one grid of
    `points` x values from the longest seed's end down, the band by `reps` bootstrap draws."""
    if stat not in STATS:
        raise UsageError(f"--stat must be one of {', '.join(STATS)}, got {stat!r}")
    if axis not in AXES:
        raise UsageError(f"--x must be one of {', '.join(AXES)}, got {axis!r}")
    if points < 2 or window < 1 or reps < 1:
        raise UsageError(f"--points must be >= 2, --window and --reps >= 1 (got {points}, {window}, {reps})")
    try:
        from rliable import library as rly
        from scipy.stats import trim_mean
    except ImportError:
        raise MissingDependency(NEEDS) from None
    groups = configurations(run_dirs)
    if not any(len(r) for _, series in groups.values() for _, r in series):
        raise FileNotFoundError(f"no episodes recorded in {', '.join(str(d) for d in run_dirs)}")
    end = max((s[-1] if axis == "steps" else len(s)) for _, series in groups.values() for s, _ in series if len(s))
    x = np.linspace(0, end, points + 1)[1:]
    if axis == "episodes":
        x = np.unique(np.maximum(np.round(x), 1)).astype(int)

    # Each point's statistic over seeds, every point at once (rliable calls it once per bootstrap
    # draw): the IQM is rliable's aggregate_iqm (scipy's 25%-trimmed mean) per point; rliable's
    # aggregate_median is the median over tasks of the mean over runs, so over seeds (one task
    # here) it is the plain median.
    def aggregate(s):  # s: (seeds, 1, points)
        return trim_mean(s[:, 0], 0.25, axis=0) if stat == "iqm" else np.median(s[:, 0], axis=0)

    out = []
    for label, (threshold, series) in groups.items():
        values = seed_values(series, x, axis, window)
        every = ~np.isnan(values).any(axis=0)
        value, low, high = (np.full(len(x), np.nan) for _ in range(3))
        if every.any():
            scores = values[:, every][:, None, :]  # (seeds, 1 task, points): rliable's learning-curve shape
            with warnings.catch_warnings():  # arch's FutureWarning about rliable's random_state
                warnings.simplefilter("ignore", FutureWarning)
                point, band = rly.get_interval_estimates(
                    {label: scores}, aggregate, reps=reps, random_state=np.random.RandomState(0)
                )  # the same band
            value[every], (low[every], high[every]) = point[label], band[label]
        out.append(Aggregate(label, len(series), x, value, low, high, threshold))
    return out


def plot_aggregate(
    run_dirs, out: Path, stat: str = "iqm", axis: str = "steps", points: int = 50, window: int = 100, reps: int = 2000
) -> Path:
    """Draw `aggregate_curves(...)` to `out` (PNG) and write its values to `out` with .csv; returns `out`."""
    curves = aggregate_curves(run_dirs, stat, axis, points, window, reps)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 5), constrained_layout=True)
    name = "IQM" if stat == "iqm" else "median"
    for i, c in enumerate(curves):
        color = plt.cm.tab10(i % 10)
        ax.plot(c.x, c.value, lw=2, color=color, label=f"{c.label} ({c.seeds} seeds)")
        ax.fill_between(c.x, c.low, c.high, color=color, alpha=0.2, lw=0)
    for line in sorted({c.threshold for c in curves if c.threshold is not None}):
        ax.axhline(line, ls="--", lw=1, color="gray", label=f"solved ({line:g})")
    ax.set(
        title=f"{window}-episode mean return: {name} over seeds, 95% stratified-bootstrap band",
        xlabel="env steps (per agent)" if axis == "steps" else "episode",
        ylabel=f"{window}-episode mean return",
    )
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right", fontsize=8)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    with open(out.with_suffix(".csv"), "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["label", "seeds", "x", stat, "low", "high"])
        for c in curves:
            for row in zip(c.x, c.value, c.low, c.high):
                if not np.isnan(row[1]):
                    w.writerow([c.label, c.seeds, f"{row[0]:g}", *(f"{v:.6g}" for v in row[1:])])
    return out

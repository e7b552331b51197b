"""Figures of training runs: per-episode return with its 100-episode moving average for each agent
(the report's Figures 2-3), and all moving averages overlaid (its Figure 4)."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np


def moving_average(x: np.ndarray, window: int = 100) -> np.ndarray:
    """Mean of the last `window` values at each index (fewer at the start)."""
    x = np.asarray(x, float)
    c = np.cumsum(np.insert(x, 0, 0.0))
    idx = np.arange(1, len(x) + 1)
    lo = np.maximum(idx - window, 0)
    return (c[idx] - c[lo]) / (idx - lo)


def read_episodes(run_dir: Path) -> dict:
    """{(agent, seed): returns array} from a run's episodes.csv."""
    path = Path(run_dir) / "episodes.csv"
    if not path.exists():
        raise FileNotFoundError(f"{path} not found: is {run_dir} a jaxlander run directory?")
    series: dict = {}
    with open(path, newline="") as f:
        for row in csv.DictReader(f):
            series.setdefault((int(row["agent"]), int(row["seed"])), []).append(float(row["return"]))
    return {k: np.array(v) for k, v in series.items()}


def plot_runs(run_dirs, out: Path, threshold: float = 200.0) -> Path:
    """Write the figure for `run_dirs` to `out` (PNG); returns `out`."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    curves = []
    for d in run_dirs:
        for (agent, seed), returns in sorted(read_episodes(d).items()):
            curves.append((f"{Path(d).name} seed {seed}", returns))
    if not curves:
        raise FileNotFoundError(f"no episodes recorded in {', '.join(str(d) for d in run_dirs)}")
    n = len(curves)
    cols = min(n, 3)
    rows = -(-n // cols) + 1
    fig = plt.figure(figsize=(5 * cols, 3.4 * rows), constrained_layout=True)
    grid = fig.add_gridspec(rows, cols)
    for i, (label, returns) in enumerate(curves):
        ax = fig.add_subplot(grid[i // cols, i % cols])
        ep = np.arange(1, len(returns) + 1)
        ax.plot(ep, returns, lw=0.6, alpha=0.45, color="tab:blue", label="episode return")
        ax.plot(ep, moving_average(returns), lw=2, color="tab:orange", label="100-episode mean")
        ax.axhline(threshold, ls="--", lw=1, color="gray", label=f"solved ({threshold:g})")
        ax.set(title=label, xlabel="episode", ylabel="return")
        ax.legend(loc="lower right", fontsize=8)
    ax = fig.add_subplot(grid[rows - 1, :])
    for label, returns in curves:
        ax.plot(np.arange(1, len(returns) + 1), moving_average(returns), lw=1.6, label=label)
    ax.axhline(threshold, ls="--", lw=1, color="gray")
    ax.set(title="100-episode moving average, all runs", xlabel="episode", ylabel="mean return (last 100)")
    ax.legend(loc="lower right", fontsize=8, ncol=max(1, n // 6))
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out

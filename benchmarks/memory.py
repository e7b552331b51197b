"""Peak resident memory of a report-preset run with its 1,000,000-transition replay buffer.

    python benchmarks/memory.py [--steps 30000] [--seeds 1]

Runs `jaxlander train --preset report` (Double DQN, checkpoints included) in a child process and
reads the child's peak RSS from the kernel (ru_maxrss: the largest process, the training one).
The CLI steps the envs in a worker process of its own (x86-64, 2+ cores), so the env worker's peak
(VmHWM of an EnvWorker of the same env stepped 2,000 times) is measured too and added: the run's
total is the sum. Writes results/memory.json beside this file.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
from pathlib import Path

from jaxlander.envs import envworker


def env_worker_peak_mib(num_envs: int) -> float:
    """Peak RSS (VmHWM) of the env worker process the CLI starts, after 2,000 random steps."""
    import numpy as np

    worker = envworker.EnvWorker("LunarLander-v3", num_envs)
    try:
        worker.reset(seed=list(range(num_envs)))
        rng = np.random.default_rng(0)
        for _ in range(2000):
            worker.step(rng.integers(0, 4, size=num_envs))
        status = Path(f"/proc/{worker._process.pid}/status").read_text()
        return next(int(line.split()[1]) for line in status.splitlines() if line.startswith("VmHWM:")) / 1024
    finally:
        worker.close()


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=30_000)
    ap.add_argument("--seeds", type=int, default=1)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [
            sys.executable,
            "-m",
            "jaxlander.cli",
            "train",
            "--preset",
            "report",
            "--total-steps",
            str(args.steps),
            "--checkpoint-every",
            str(args.steps // 3),
            "--eval-episodes",
            "10",
            "--no-stop-when-solved",
            "--seeds",
            f"0-{args.seeds - 1}",
            "--no-progress",
            "--out",
            str(Path(tmp) / "run"),
        ]
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    peak_mb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024  # KiB on Linux
    worker_mb = env_worker_peak_mib(args.seeds) if envworker.supported() else 0.0
    buffer_mb = args.seeds * 1_000_000 * 19 * 4 / 2**20
    result = {
        "command": " ".join(cmd[1:]),
        "peak_rss_mib": peak_mb,
        "env_worker_peak_rss_mib": worker_mb,
        "total_peak_rss_mib": peak_mb + worker_mb,
        "replay_mib": buffer_mb,
    }
    print(
        f"report preset, {args.seeds} agent(s) with a 1,000,000 buffer ({buffer_mb:.0f} MiB of replay): "
        f"peak RSS {peak_mb:,.0f} MiB (training process) + {worker_mb:,.0f} MiB (env worker) = "
        f"{peak_mb + worker_mb:,.0f} MiB"
    )
    out = Path(__file__).parent / "results" / "memory.json"
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()

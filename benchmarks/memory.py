"""Peak resident memory of a report-preset run with its 1,000,000-transition replay buffer.

    python benchmarks/memory.py [--steps 30000] [--seeds 1]

Runs `jaxlander train --preset report` (Double DQN, checkpoints included) in a child process and
reads the child's peak RSS from the kernel (ru_maxrss). Writes memory.json next to this file.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
from pathlib import Path


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=30_000)
    ap.add_argument("--seeds", type=int, default=1)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [sys.executable, "-m", "jaxlander.cli", "train", "--preset", "report", "--total-steps", str(args.steps),
               "--checkpoint-every", str(args.steps // 3), "--eval-episodes", "10", "--no-stop-when-solved",
               "--seeds", f"0-{args.seeds - 1}", "--no-progress", "--out", str(Path(tmp) / "run")]
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    peak_mb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024  # KiB on Linux
    buffer_mb = args.seeds * 1_000_000 * 19 * 4 / 2**20
    result = {"command": " ".join(cmd[1:]), "peak_rss_mib": peak_mb, "replay_mib": buffer_mb}
    print(f"report preset, {args.seeds} agent(s) with a 1,000,000 buffer ({buffer_mb:.0f} MiB of replay): "
          f"peak RSS {peak_mb:,.0f} MiB")
    out = Path(__file__).with_name("memory.json")
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()

"""Where the host loop's time goes: cProfile of `jaxlander.train` for a preset, on one core.

    python benchmarks/profile_loop.py --preset report [--steps 6000] [--top 30] [--out FILE]

One run of the preset (Double DQN, no evaluations, no checkpoints, everything pinned to one core
as `--no-env-worker` runs it, so the envs' own time is in the profile too), profiled after a
warm-up run of the same config in the same process (so compiles are cached and left out).
Prints the wall time per vector step and the functions with the most own time (tottime), and
writes the same text to `--out` (default results/profile_loop-<preset>.txt beside this file).
"""

from __future__ import annotations

import argparse
import cProfile
import io
import os
import pstats
import time
from pathlib import Path

from jaxlander import Execution, train
from jaxlander.config import preset


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--preset", choices=["report", "fast"], default="report")
    ap.add_argument("--steps", type=int, default=6000, help="env steps per agent of the profiled run")
    ap.add_argument("--top", type=int, default=30)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    config = preset(args.preset, "double_dqn").replace(
        total_steps=args.steps, eval_episodes=0, eval_every=0, stop_when_solved=False, solved_by="train"
    )  # the loop without evaluations (it runs on an older tree too: PYTHONPATH=OLD_TREE)
    execution = Execution(checkpoint_every=0, pin_cpu=True)
    train(config.replace(total_steps=1000), execution=execution)  # compiles, warms the caches
    prof = cProfile.Profile()
    t = time.perf_counter()
    prof.enable()
    summary = train(config, execution=execution).summary
    prof.disable()
    wall = time.perf_counter() - t
    vector_steps = args.steps // config.num_envs
    text = io.StringIO()
    text.write(
        f"{args.preset} preset, {config.num_envs} env(s), {args.steps} env steps ({vector_steps} vector steps), "
        f"one core, load {os.getloadavg()[0]:.1f}: {wall:.2f} s profiled, "
        f"{1e6 * config.num_envs / summary['env_steps_per_s']:.0f} us per vector step of training "
        "(compile excluded, the profiler's overhead included)\n\n"
    )
    pstats.Stats(prof, stream=text).sort_stats("tottime").print_stats(args.top)
    out = args.out or Path(__file__).parent / "results" / f"profile_loop-{args.preset}.txt"
    out.write_text(text.getvalue())
    print(text.getvalue())
    print(f"wrote {out}")


if __name__ == "__main__":
    main()

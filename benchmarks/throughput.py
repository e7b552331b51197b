"""End-to-end training throughput against measured ceilings, all in one run.

    python benchmarks/throughput.py [--settings report env8 pop8 fast] [--steps 30000] [--repeats 3] [--no-pin]

Settings (Double DQN, the report preset unless named):
  report   1 env, 1 gradient step per env step
  env8     8 envs, 8 gradient steps per vector step (the same replay ratio)
  pop8     a population of 8 seeds x 1 env, 1 gradient step per env step (aggregate env steps/s)
  fast     the fast preset (4 envs, 4 gradient steps per vector step)
For each, the median of `--repeats` runs of what jaxlander/api/ceilings.py measures (env-only,
learner-only, act-only, device-only, end to end with an env worker and on 1 core) and the serial
and overlapped ceilings derived from them; `jaxlander bench` prints the same for its presets.
The ceilings are measured pinned to one core, as `jaxlander train` runs its learner (--no-pin to compare).
Writes results/throughput-<settings>[-unpinned].json beside this file.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
from pathlib import Path

import jax

from jaxlander.api.ceilings import SETTINGS, Machine, measure, pin_process_to_one_core
from jaxlander.envs.vector import check_env

MACHINE = Machine.here()  # before this process pins itself


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--settings", nargs="+", choices=list(SETTINGS), default=["report", "env8", "pop8"])
    ap.add_argument("--steps", type=int, default=30_000, help="env steps (per agent) per end-to-end repeat")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--no-pin", action="store_true", help="let JAX's threads use every core (the CLI pins)")
    args = ap.parse_args()
    if not args.no_pin:
        pin_process_to_one_core()
    spec = check_env("LunarLander-v3")
    results = [measure(SETTINGS[name](), name, args.steps, args.repeats, spec, MACHINE) for name in args.settings]
    single = next((r["median"]["end_to_end"] for r in results if r["setting"] == "report"), None)
    header = (
        f"{'setting':<8}{'env-only':>10}{'learner':>10}{'act':>9}{'device':>9}{'serial':>9}{'overlap':>9}"
        f"{'e2e 1core':>10}{'e2e':>9}{'e2e/ser':>9}{'e2e/ovl':>9}"
    )
    print(header)
    for r in results:
        m, f = r["median"], r["end_to_end_fraction"]
        print(
            f"{r['setting']:<8}{m['env_only']:>10,.0f}{m['learner_grad_steps_per_s']:>10,.0f}{m['act_calls_per_s']:>9,.0f}"
            f"{m['device_only']:>9,.0f}{m['serial_ceiling']:>9,.0f}{m['overlapped_ceiling']:>9,.0f}"
            f"{m['end_to_end_one_core']:>10,.0f}{m['end_to_end']:>9,.0f}{f['serial']:>9.2f}{f['overlapped']:>9.2f}"
        )
        if single and r["setting"] == "pop8":
            r["aggregate_over_single_seed"] = m["end_to_end"] / single
            print(f"  population of 8 / single seed (end to end): {r['aggregate_over_single_seed']:.2f}x")
    out = {
        "machine": {
            "cpu": platform.processor() or platform.machine(),
            "cores": os.cpu_count(),
            "python": platform.python_version(),
            "jax": jax.__version__,
        },
        "pinned_to_one_core": not args.no_pin,
        "steps": args.steps,
        "repeats": args.repeats,
        "results": results,
    }
    name = f"throughput-{'-'.join(args.settings)}{'-unpinned' if args.no_pin else ''}.json"
    path = Path(__file__).parent / "results" / name
    path.write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {path}")


if __name__ == "__main__":
    main()

"""End-to-end throughput of config variants, alternated in one session (precision, env workers,
devices): each run is `jaxlander.train` in a fresh process, placed as `jaxlander train` places it.

    python benchmarks/scaling.py --variants '{"precision": "float32"}' '{"precision": "bfloat16"}' \
        [--preset report] [--base '{"seeds": [0, 1]}'] [--steps 10000] [--rounds 3] [--xla-devices 2]

Runs alternate A, B, A, B... within each round, so every variant sees the same machine (this one
is shared and noisy: only ratios of one session mean anything). The figure is the summary's
env_steps_per_s (all agents, compile and evaluation excluded). --xla-devices N forces N host
devices (XLA_FLAGS) in every child, for --devices comparisons on a CPU. Prints a table of medians
and ratios to the first variant; --json writes them.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

_CHILD = """
import json, sys
from jaxlander import Execution, preset, train
from jaxlander.envs import envworker
if __name__ == "__main__":
    name, changes, steps = sys.argv[1], json.loads(sys.argv[2]), int(sys.argv[3])
    changes = {k: tuple(v) if isinstance(v, list) else v for k, v in changes.items()}
    layout = {k: changes.pop(k) for k in list(changes) if k in Execution.__dataclass_fields__}  # env_workers, devices
    cfg = preset(name, "double_dqn").replace(total_steps=steps, eval_episodes=0, stop_when_solved=False,
                                             **{"eval_every": 0, "solved_by": "train", **changes})
    pin = "worker" if envworker.supported() else True
    s = train(cfg, execution=Execution(checkpoint_every=0, pin_cpu=pin, **layout)).summary
    print(json.dumps({k: s[k] for k in ("env_steps_per_s", "devices", "env_workers", "cores")}))
"""


def run(preset: str, changes: dict, steps: int, xla_devices: int = 0) -> dict:
    """One training run in a fresh process; its summary's rate, devices, env workers and cores."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    if xla_devices:
        env["XLA_FLAGS"] = f"--xla_force_host_platform_device_count={xla_devices}"
    out = subprocess.run(
        [sys.executable, "-c", _CHILD, preset, json.dumps(changes), str(steps)],
        env=env,
        capture_output=True,
        text=True,
        check=True,
        cwd=ROOT,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def compare(preset: str, base: dict, variants: list, steps: int, rounds: int, xla_devices: int = 0) -> list:
    """Alternate the variants `rounds` times; one result dict per variant, in order."""
    runs = [[] for _ in variants]
    for _ in range(rounds):
        for i, v in enumerate(variants):
            runs[i].append(run(preset, {**base, **v}, steps, xla_devices))
    results = []
    for v, rs in zip(variants, runs):
        rates = [r["env_steps_per_s"] for r in rs]
        results.append(
            {
                "variant": v,
                "rates": rates,
                "median": statistics.median(rates),
                "devices": rs[-1]["devices"],
                "env_workers": rs[-1]["env_workers"],
                "cores": rs[-1]["cores"],
            }
        )
    for r in results:
        r["ratio_to_first"] = r["median"] / results[0]["median"]
    return results


def machine() -> dict:
    import jax

    return {
        "cpu": platform.processor() or platform.machine(),
        "cores": os.cpu_count(),
        "python": platform.python_version(),
        "jax": jax.__version__,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--variants", nargs="+", type=json.loads, required=True)
    ap.add_argument("--base", type=json.loads, default={})
    ap.add_argument("--preset", default="report")
    ap.add_argument("--steps", type=int, default=10_000, help="env steps per agent per run")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--xla-devices", type=int, default=0)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    results = compare(args.preset, args.base, args.variants, args.steps, args.rounds, args.xla_devices)
    for r in results:
        print(
            f"{json.dumps(r['variant']):<40} median {r['median']:>8,.0f} env steps/s  x{r['ratio_to_first']:.3f}  "
            f"({', '.join(f'{x:,.0f}' for x in r['rates'])}; devices {r['devices']['count']}, "
            f"env workers {r['env_workers']}, cores {r['cores']})",
            flush=True,
        )
    if args.json:
        args.json.write_text(
            json.dumps(
                {"machine": machine(), "args": vars(args) | {"json": str(args.json)}, "results": results}, indent=2
            )
            + "\n"
        )


if __name__ == "__main__":
    main()

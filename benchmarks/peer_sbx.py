"""Training throughput of jaxlander against SBX's DQN (Stable-Baselines3 in JAX), same run, same settings.

    python benchmarks/peer_sbx.py [--steps 20000] [--repeats 3]

Measures env steps/s on one LunarLander-v3 env with the report preset's learner (MLP 128x128,
Adam 1e-3, batch 64, 1M buffer, learning_starts 64, gamma 0.99, one gradient step per env step,
hard target copy every 100, epsilon 1.0 -> 0.01), each as the median of `--repeats` runs, alternated:
  jaxlander       `train(preset("report", "double_dqn"), pin_cpu="worker")` in a child process, as
                  `jaxlander train` runs: envs in a worker process on one core, the learner on the
                  other (summary["env_steps_per_s"]: the compiling first step excluded, no eval)
  jaxlander 1 core  the same with pin_cpu=True (everything on one core, --no-env-worker)
  sbx pinned      `sbx.DQN("MlpPolicy", ...).learn(steps)` after a 1,000-step warm-up learn (JIT
                  excluded), the child pinned to one core before JAX starts, as jaxlander is
  sbx unpinned    the same with JAX and torch free to use every core
and the ratios jaxlander / SBX (median over median). SBX is never a project dependency: it lives in
its own virtualenv .venv-sbx at the repository root, created on first use (`python -m venv`, then
`pip install sbx-rl "gymnasium[box2d]>=1.1"`, a few minutes: it pulls torch via stable-baselines3).
Its side runs benchmarks/_sbx_child.py there. Differences left in: SBX's DQN bootstraps with the
target net's max (plain DQN) and a Huber loss, jaxlander's Double DQN with MSE (one more 64-row
forward pass per update); SBX's epsilon is linear over the first 1% of the steps, jaxlander's
multiplies by 0.996 per update (at 0.01 after ~1,150 updates): both sit at 0.01 for >93% of 20k steps.
Writes results/peer_sbx.json beside this file.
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

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
SBX_VENV = ROOT / ".venv-sbx"
SBX_CHILD = HERE / "_sbx_child.py"
SBX_PACKAGES = ["sbx-rl", "gymnasium[box2d]>=1.1"]
WARMUP_STEPS = 1000
EXPLORATION_FRACTION = 0.01

# Run with this (the project's) Python. pin_cpu=True pins inside train(), before JAX has run
# anything in this fresh process, so XLA's threads start on that core too.
JAXLANDER_CHILD = r"""
import json, sys
import gymnasium, jax
from jaxlander import Execution, preset, train
if __name__ == "__main__":  # the env worker's process is spawned
    steps, pin = int(sys.argv[1]), {"worker": "worker", "pinned": True}[sys.argv[2]]
    cfg = preset("report", "double_dqn").replace(total_steps=steps, eval_episodes=0, stop_when_solved=False)
    result = train(cfg, execution=Execution(checkpoint_every=0, pin_cpu=pin))
    print(json.dumps({"env_steps_per_s": result.summary["env_steps_per_s"], "config": cfg.to_dict(),
                      "versions": {"python": sys.version.split()[0], "jax": jax.__version__,
                                   "gymnasium": gymnasium.__version__}}), flush=True)
"""


def ensure_sbx_venv() -> Path:
    """The Python of .venv-sbx, with SBX installed there (created and installed if missing)."""
    python = SBX_VENV / "bin" / "python"
    if not python.exists():
        print(f"creating {SBX_VENV}", file=sys.stderr, flush=True)
        subprocess.run([sys.executable, "-m", "venv", str(SBX_VENV)], check=True)
    probe = subprocess.run(
        [str(python), "-c", "import sbx, stable_baselines3, gymnasium, Box2D"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    if probe.returncode != 0:
        print(
            f"installing {' '.join(SBX_PACKAGES)} into {SBX_VENV} (a few minutes: it pulls torch)",
            file=sys.stderr,
            flush=True,
        )
        subprocess.run([str(SBX_VENV / "bin" / "pip"), "install", *SBX_PACKAGES], check=True)
    return python


def run_child(name: str, cmd: list[str]) -> dict:
    """Run one measurement; its result is the last JSON line on its stdout."""
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    lines = [line for line in proc.stdout.splitlines() if line.startswith("{")]
    if proc.returncode != 0 or not lines:
        sys.stderr.write(proc.stdout[-4000:] + proc.stderr[-4000:])
        raise SystemExit(f"{name} run failed (exit {proc.returncode}): {' '.join(cmd[:3])} ...")
    return json.loads(lines[-1])


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=20_000, help="env steps per timed run")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    sbx_python = ensure_sbx_venv()

    jl_cmd = [sys.executable, "-c", JAXLANDER_CHILD, str(args.steps)]
    from jaxlander.envs import envworker

    jl = {
        "jaxlander": jl_cmd + ["worker" if envworker.supported() else "pinned"],
        "jaxlander 1 core": jl_cmd + ["pinned"],
    }
    sbx_cmd = [
        str(sbx_python),
        str(SBX_CHILD),
        "--steps",
        str(args.steps),
        "--warmup",
        str(WARMUP_STEPS),
        "--exploration-fraction",
        str(EXPLORATION_FRACTION),
    ]
    measures = {**jl, "sbx pinned": sbx_cmd + ["--pin"], "sbx unpinned": sbx_cmd}
    runs: dict[str, list[dict]] = {name: [] for name in measures}
    load_before = os.getloadavg()
    for i in range(args.repeats):  # alternated, so drift in the machine's load hits all alike
        for name, cmd in measures.items():
            r = run_child(name, cmd)
            runs[name].append(r)
            print(
                f"[{i + 1}/{args.repeats}] {name:<13}{r['env_steps_per_s']:>10,.0f} env steps/s",
                file=sys.stderr,
                flush=True,
            )
    rates = {name: [r["env_steps_per_s"] for r in rs] for name, rs in runs.items()}
    median = {name: statistics.median(x) for name, x in rates.items()}
    ratio = {
        "jaxlander / sbx pinned": median["jaxlander"] / median["sbx pinned"],
        "jaxlander / sbx unpinned": median["jaxlander"] / median["sbx unpinned"],
        "jaxlander 1 core / sbx pinned": median["jaxlander 1 core"] / median["sbx pinned"],
    }
    jl, sb = runs["jaxlander"][0], runs["sbx pinned"][0]
    result = {
        "machine": {
            "platform": platform.platform(),
            "cpu": platform.processor() or platform.machine(),
            "cpu_count": os.cpu_count(),
            "cores_allowed": len(os.sched_getaffinity(0)),
            "loadavg_before": load_before,
            "loadavg_after": os.getloadavg(),
        },
        "versions": {"jaxlander_side": jl["versions"], "sbx_side": sb["versions"]},
        "settings": {
            "env": "LunarLander-v3, 1 env",
            "steps": args.steps,
            "repeats": args.repeats,
            "sbx_warmup_steps": WARMUP_STEPS,
            "jaxlander_config": jl["config"],
            "sbx_dqn_kwargs": sb["settings"],
            "jaxlander_placement": "as the CLI: env worker process on one core, learner on "
            "the other (x86-64, 2+ cores); 'jaxlander 1 core': --no-env-worker",
            "differences": "SBX DQN: target-net max bootstrap (no Double DQN), Huber loss, linear "
            "epsilon; jaxlander: Double DQN, MSE, epsilon x0.996 per update",
        },
        "runs_env_steps_per_s": rates,
        "runs": runs,
        "median": median,
        "ratio": ratio,
    }
    for rs in runs.values():  # the settings and versions are kept once above
        for r in rs:
            for k in ("config", "settings", "versions"):
                r.pop(k, None)
    print(f"{'name':<16}{'median env steps/s':>20}   runs")
    for name in measures:
        print(f"{name:<16}{median[name]:>20,.0f}   {', '.join(f'{r:,.0f}' for r in rates[name])}")
    for k, v in ratio.items():
        print(f"{k}: {v:.2f}")
    out = HERE / "results" / "peer_sbx.json"
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()

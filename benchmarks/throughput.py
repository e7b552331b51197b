"""End-to-end training throughput against measured ceilings, all in one run.

    python benchmarks/throughput.py [--preset report|fast] [--steps 30000] [--repeats 3] [--no-pin]

Measures, each as the median of `--repeats` runs after a warm-up:
  env-only      the same vector env with random actions (steps/s)
  device-only   the fused jitted step (add + updates + act) with the host waiting on every call,
                as the training loop does (as env steps/s: calls/s x envs per agent)
  end-to-end    `jaxlander.train` with the report preset (env steps/s, compile and eval excluded)
and the serial ceiling 1 / (1/env + 1/device) that a loop with no overlap can reach.
The process is pinned to one core, as `jaxlander train` does for in-process envs (--no-pin to
compare). Writes throughput-<preset>[-unpinned].json next to this file.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time
from pathlib import Path

import jax
import numpy as np

from jaxlander.agent import Population, host_rows, make_agent
from jaxlander.config import preset
from jaxlander.envs import check_env, make_vector_env
from jaxlander.replay import Transition
from jaxlander.train import train


def env_only(env_id: str, num_envs: int, steps: int) -> float:
    envs = make_vector_env(env_id, num_envs)
    envs.reset(seed=list(range(num_envs)))
    actions = np.random.default_rng(0).integers(0, envs.single_action_space.n, size=(steps, num_envs))
    t = time.perf_counter()
    for a in actions:
        envs.step(a)
    rate = steps * num_envs / (time.perf_counter() - t)
    envs.close()
    return rate


def device_only(config, obs_dim: int, num_actions: int, calls: int) -> float:
    """Calls/s of the fused step, waiting on each call's output as the training loop does."""
    p, n = len(config.seeds), config.num_envs
    pop = Population(make_agent(config, obs_dim, num_actions), p)
    packed = pop.pack(pop.init_from_seeds(config.seeds))
    rng = np.random.default_rng(0)
    batch = Transition(
        obs=rng.normal(size=(p, n, obs_dim)).astype(np.float32),
        action=rng.integers(0, num_actions, size=(p, n)),
        reward=rng.normal(size=(p, n)).astype(np.float32),
        next_obs=rng.normal(size=(p, n, obs_dim)).astype(np.float32),
        terminated=np.zeros((p, n), bool),
    )
    rows = host_rows(batch, np.zeros((p, n), bool), batch.next_obs)
    active = np.ones(p, bool)
    for _ in range(max(config.learning_starts // n + 10, 200)):  # fill past learning_starts, compile
        packed, out = pop.step(packed, rows, active)
    np.asarray(out)
    t = time.perf_counter()
    for _ in range(calls):
        packed, out = pop.step(packed, rows, active)
        np.asarray(out)
    return calls / (time.perf_counter() - t)


def end_to_end(config, steps: int) -> float:
    cfg = config.replace(total_steps=steps, eval_episodes=0, stop_when_solved=False)
    return train(cfg).summary["env_steps_per_s"]


def pin_process_to_one_core() -> None:
    """What `jaxlander train` does for in-process envs; must run before JAX starts its threads."""
    cores = sorted(os.sched_getaffinity(0))
    os.sched_setaffinity(0, {cores[-1]})


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=30_000, help="env steps per end-to-end repeat")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--no-pin", action="store_true", help="let JAX's threads use every core (the CLI pins)")
    ap.add_argument("--preset", choices=["report", "fast"], default="report")
    args = ap.parse_args()
    if not args.no_pin:
        pin_process_to_one_core()

    spec = check_env("LunarLander-v3")
    config = preset(args.preset, "double_dqn")
    n = config.num_envs
    env_only(spec.env_id, n, 2000)  # warm-up
    env_rates = [env_only(spec.env_id, n, 10_000 // n) for _ in range(args.repeats)]
    # calls/s x env steps per call = the env steps/s the device alone could sustain
    dev_rates = [n * device_only(config, spec.obs_dim, spec.num_actions, 3000) for _ in range(args.repeats)]
    e2e_rates = [end_to_end(config, args.steps) for _ in range(args.repeats)]
    env_r, dev_r, e2e_r = (statistics.median(x) for x in (env_rates, dev_rates, e2e_rates))
    serial = 1.0 / (1.0 / env_r + 1.0 / dev_r)
    result = {
        "machine": {"cpu": platform.processor() or platform.machine(), "cores": os.cpu_count(),
                    "python": platform.python_version(), "jax": jax.__version__},
        "config": f"{args.preset} preset, double_dqn, 1 seed, {n} env(s), {config.updates_per_step} update(s) per vector step",
        "pinned_to_one_core": not args.no_pin,
        "env_only_steps_per_s": env_rates,
        "device_only_calls_per_s": dev_rates,
        "end_to_end_env_steps_per_s": e2e_rates,
        "median": {"env_only": env_r, "device_only": dev_r, "end_to_end": e2e_r, "serial_ceiling": serial},
        "end_to_end_fraction_of_serial_ceiling": e2e_r / serial,
    }
    print(f"{'measure':<28}{'median':>12}   runs")
    for name, med, runs in (("env-only steps/s", env_r, env_rates), ("device-only env steps/s", dev_r, dev_rates),
                            ("end-to-end env steps/s", e2e_r, e2e_rates)):
        print(f"{name:<28}{med:>12,.0f}   {', '.join(f'{r:,.0f}' for r in runs)}")
    print(f"{'serial ceiling':<28}{serial:>12,.0f}")
    print(f"end-to-end / serial ceiling: {e2e_r / serial:.2f}")
    out = Path(__file__).with_name(f"throughput-{args.preset}{'-unpinned' if args.no_pin else ''}.json")
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()

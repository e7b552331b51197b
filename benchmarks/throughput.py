"""End-to-end training throughput against measured ceilings, all in one run.

    python benchmarks/throughput.py [--settings report env8 pop8 fast] [--steps 30000] [--repeats 3] [--no-pin]

Settings (Double DQN, the report preset unless named):
  report   1 env, 1 gradient step per env step
  env8     8 envs, 8 gradient steps per vector step (the same replay ratio)
  pop8     a population of 8 seeds x 1 env, 1 gradient step per env step (aggregate env steps/s)
  fast     the fast preset (4 envs, 4 gradient steps per vector step)
For each, the median of `--repeats` runs after a warm-up of:
  env-only      the same vector env with random actions (env steps/s)
  learner-only  the jitted gradient steps over a full buffer (gradient steps/s, all agents)
  act-only      the jitted ε-greedy action call (calls/s)
  device-only   the fused step (add + gradient steps + act) with the host waiting on every call,
                as the training loop does (in env steps/s)
  end-to-end    `jaxlander.train` in a fresh process (env steps/s, compile and evaluation excluded),
                placed as `jaxlander train` places it: the envs in a worker process on one core and
                the learner on the other (x86-64, 2+ cores), and, as "1 core", with --no-env-worker
and the ceilings derived from them, per vector step of N env steps and U gradient steps:
  serial      N / (N/env + U/learner + 1/act)        envs, then learner, then act, one after the other
  overlapped  N / max(N/env, U/learner + 1/act)      the envs hidden behind the device work
The ceilings are measured pinned to one core, as `jaxlander train` runs its learner (--no-pin to compare).
Writes throughput-<settings>[-unpinned].json next to this file.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxlander.config import preset
from jaxlander.envs import envworker
from jaxlander.envs.vector import check_env, make_vector_env
from jaxlander.learn.agent import make_agent
from jaxlander.population.vmapped import Population, host_rows
from jaxlander.replay.buffer import Transition

SETTINGS = {
    "report": lambda: preset("report", "double_dqn"),
    "env8": lambda: preset("report", "double_dqn").replace(num_envs=8, updates_per_step=8),
    "pop8": lambda: preset("report", "double_dqn").replace(seeds=tuple(range(8))),
    "fast": lambda: preset("fast", "double_dqn").replace(
        eval_every=0, solved_by="train"
    ),  # the loop without evaluations
}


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


def _random_rows(p: int, n: int, obs_dim: int, num_actions: int):
    rng = np.random.default_rng(0)
    batch = Transition(
        obs=rng.normal(size=(p, n, obs_dim)).astype(np.float32),
        action=rng.integers(0, num_actions, size=(p, n)),
        reward=rng.normal(size=(p, n)).astype(np.float32),
        next_obs=rng.normal(size=(p, n, obs_dim)).astype(np.float32),
        terminated=np.zeros((p, n), bool),
    )
    return host_rows(batch, np.zeros((p, n), bool), batch.next_obs), batch.next_obs


def _full_population(config, obs_dim, num_actions):
    """A population whose buffers are full of random transitions (sampling spans 1M rows)."""
    p = len(config.seeds)
    pop = Population(make_agent(config, obs_dim, num_actions), p)
    state = pop.init_from_seeds(config.seeds)
    rows = jax.random.normal(jax.random.PRNGKey(1), state.buffer.rows.shape, jnp.float32)
    rows = rows.at[..., obs_dim].set(jnp.floor(jnp.abs(rows[..., obs_dim])) % num_actions)  # valid actions
    rows = rows.at[..., 2 * obs_dim + 2].set(0.0)  # not terminated
    full = jnp.full(state.buffer.size.shape, config.buffer_size, jnp.int32)
    state = state.replace(buffer=state.buffer.replace(rows=rows, size=full))
    return pop, pop.pack(state)


def _rate(fn, calls: int, warmup: int = 50) -> float:
    for _ in range(warmup):
        fn()
    t = time.perf_counter()
    for _ in range(calls):
        fn()
    return calls / (time.perf_counter() - t)


def device_rates(config, obs_dim: int, num_actions: int, calls: int) -> dict:
    """learner-only gradient steps/s, act-only calls/s, device-only env steps/s, over full buffers."""
    p, n, u = len(config.seeds), config.num_envs, config.updates_per_step
    pop, packed = _full_population(config, obs_dim, num_actions)
    rows, next_obs = _random_rows(p, n, obs_dim, num_actions)
    active = np.ones(p, bool)
    box = {"packed": packed}

    def learner():
        box["packed"], out = pop.train(box["packed"], active)
        out.host() if hasattr(out, "host") else np.asarray(out)

    def act():
        box["packed"], out = pop.act(box["packed"], next_obs)
        out.host() if hasattr(out, "host") else np.asarray(out)

    def fused():
        box["packed"], out = pop.step(box["packed"], rows, active)
        out.host() if hasattr(out, "host") else np.asarray(out)

    return {
        "learner_grad_steps_per_s": _rate(learner, calls) * u * p,
        "act_calls_per_s": _rate(act, calls),
        "device_env_steps_per_s": _rate(fused, calls) * n * p,
    }


_E2E_CHILD = """
import json, os, sys
os.sched_setaffinity(0, set(json.loads(sys.argv[3])))  # every core again, before JAX starts
from jaxlander import Config, Execution, train
if __name__ == "__main__":
    config = Config.from_dict(json.loads(sys.argv[1]))
    pin = {"worker": "worker", "pinned": True}[sys.argv[2]]
    print(json.dumps(train(config, execution=Execution(checkpoint_every=0, pin_cpu=pin)).summary["env_steps_per_s"]))
"""
ALL_CORES = sorted(os.sched_getaffinity(0))  # before this process pins itself
WORKER_OK = envworker.supported()  # likewise: pinned, this process sees one core


def end_to_end(config, steps: int, placement: str) -> float:
    """`jaxlander.train` in a fresh process with every core allowed, placed as the CLI places it:
    "worker" (envs in a worker process on one core, the learner on the other: the CLI's default
    on x86-64 with 2+ cores) or "pinned" (everything on one core: --no-env-worker)."""
    cfg = config.replace(total_steps=steps, eval_episodes=0, stop_when_solved=False)
    out = subprocess.run(
        [sys.executable, "-c", _E2E_CHILD, json.dumps(cfg.to_dict()), placement, json.dumps(ALL_CORES)],
        capture_output=True,
        text=True,
        check=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def ceilings(env: float, learner: float, act: float, n: int, u: int) -> dict:
    """Ideal env steps/s for N env steps and U gradient steps per vector step (rates in their units)."""
    env_t, learn_t, act_t = n / env, u / learner, 1.0 / act
    return {"serial": n / (env_t + learn_t + act_t), "overlapped": n / max(env_t, learn_t + act_t)}


def pin_process_to_one_core() -> None:
    """What `jaxlander train` does for in-process envs; must run before JAX starts its threads."""
    cores = sorted(os.sched_getaffinity(0))
    os.sched_setaffinity(0, {cores[-1]})


def measure(name: str, steps: int, repeats: int, spec) -> dict:
    config = SETTINGS[name]()
    p, n, u = len(config.seeds), config.num_envs, config.updates_per_step
    env_only(spec.env_id, p * n, 500)  # warm-up
    env = [env_only(spec.env_id, p * n, max(10_000 // (p * n), 200)) for _ in range(repeats)]
    dev = [device_rates(config, spec.obs_dim, spec.num_actions, max(2000 // p, 200)) for _ in range(repeats)]
    placements = ["worker", "pinned"] if WORKER_OK else ["pinned"]
    runs = {k: [] for k in placements}
    for _ in range(repeats):  # alternated, so both see the same machine
        for k in placements:
            runs[k].append(end_to_end(config, steps, k))
    e2e, e2e_pinned = runs[placements[0]], runs["pinned"]
    med = lambda xs: statistics.median(xs)
    learner = med([d["learner_grad_steps_per_s"] for d in dev])
    act = med([d["act_calls_per_s"] for d in dev])
    device = med([d["device_env_steps_per_s"] for d in dev])
    # Per vector step: p*n env steps, p*u gradient steps, one act call.
    ceil = ceilings(med(env), learner, act, p * n, p * u)
    return {
        "setting": name,
        "config": f"{config.preset} preset, double_dqn, {p} seed(s), {n} env(s) each, {u} update(s) per vector step",
        "end_to_end_placement": placements[0],
        "runs": {"env_only": env, "device": dev, "end_to_end": e2e, "end_to_end_one_core": e2e_pinned},
        "median": {
            "env_only": med(env),
            "learner_grad_steps_per_s": learner,
            "act_calls_per_s": act,
            "device_only": device,
            "end_to_end": med(e2e),
            "end_to_end_one_core": med(e2e_pinned),
            **{f"{k}_ceiling": v for k, v in ceil.items()},
        },
        "end_to_end_fraction": {k: med(e2e) / v for k, v in ceil.items()},
    }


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
    results = [measure(name, args.steps, args.repeats, spec) for name in args.settings]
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
    path = Path(__file__).with_name(f"throughput-{'-'.join(args.settings)}{'-unpinned' if args.no_pin else ''}.json")
    path.write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {path}")


if __name__ == "__main__":
    main()

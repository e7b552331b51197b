"""Training throughput against its ceilings: what `jaxlander bench` and benchmarks/throughput.py measure.

For a setting (a Config), per vector step of N env steps and U gradient steps:
  env-only      the same vector env with random actions (env steps/s)
  learner       the jitted gradient steps over a full buffer (gradient steps/s, all agents)
  act           the jitted ε-greedy action call (calls/s)
  device-only   the fused step (add + gradient steps + act), the host waiting on every call (env steps/s)
  end to end    `jaxlander.train` in a fresh process (env steps/s, compile and evaluation excluded):
                with an env worker on another core where that is supported, and on 1 core
and the ceilings derived from them:
  device        N / (U/learner + 1/act)           the device work alone (device-only's ceiling)
  serial        N / (N/env + U/learner + 1/act)   envs, then learner, then act, one after the other
  overlapped    N / max(N/env, U/learner + 1/act) the envs hidden behind the device work
The ceilings are measured pinned to one core, as `jaxlander train` runs its learner.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import time
from dataclasses import dataclass

import jax
import numpy as np

from jaxlander.config import Config, preset
from jaxlander.envs import envworker
from jaxlander.envs.vector import make_vector_env
from jaxlander.algorithms import registry
from jaxlander.population.vmapped import Population, host_rows
from jaxlander.replay.buffer import Transition

SETTINGS = {
    "report": lambda: preset("report", "double_dqn"),  # 1 env, 1 gradient step per env step
    "env8": lambda: preset("report", "double_dqn").replace(num_envs=8, updates_per_step=8),
    "pop8": lambda: preset("report", "double_dqn").replace(seeds=tuple(range(8))),
    "fast": lambda: preset("fast", "double_dqn").replace(eval_every=0, solved_by="train"),  # no evaluations
}


@dataclass(frozen=True)
class Machine:
    """What this process may use, read before it pins itself to one core."""

    cores: tuple  # the cores a fresh end-to-end process may use
    env_worker: bool  # whether `jaxlander train` steps the envs in a worker process here

    @staticmethod
    def here() -> "Machine":
        return Machine(tuple(sorted(os.sched_getaffinity(0))), envworker.supported())


def pin_process_to_one_core() -> None:
    """What `jaxlander train` does for in-process envs; must run before JAX starts its threads."""
    os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[-1]})


def env_only(env_id: str, num_envs: int, steps: int) -> float:
    """Env steps/s of `num_envs` envs stepped with random actions."""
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


def _full_population(config: Config, obs_dim: int, num_actions: int):
    """A population whose replay buffers are full of random transitions (sampling spans every row)."""
    algorithm = registry.build(config, obs_dim, num_actions)
    if algorithm.fill is None:
        raise ValueError(f"--algo {config.algo}: its family cannot fill a replay buffer for the learner's ceiling")
    pop = Population(algorithm, len(config.seeds))
    state = pop.init_from_seeds(config.seeds)
    keys = jax.random.split(jax.random.PRNGKey(1), len(config.seeds))
    state = jax.vmap(algorithm.fill)(state, keys)
    return pop, pop.pack(state)


def _rate(fn, calls: int, warmup: int) -> float:
    for _ in range(warmup):
        fn()
    t = time.perf_counter()
    for _ in range(calls):
        fn()
    return calls / (time.perf_counter() - t)


def _fetch(out) -> None:
    out.host() if hasattr(out, "host") else np.asarray(out)


def device_rates(config: Config, obs_dim: int, num_actions: int, calls: int, warmup: int = 50) -> dict:
    """learner gradient steps/s, act calls/s and device-only env steps/s, over full buffers."""
    p, n, u = len(config.seeds), config.num_envs, config.updates_per_step
    pop, packed = _full_population(config, obs_dim, num_actions)
    rows, next_obs = _random_rows(p, n, obs_dim, num_actions)
    active = np.ones(p, bool)
    box = {"packed": packed}

    def call(method, *args):
        def once():
            box["packed"], out = method(box["packed"], *args)
            _fetch(out)

        return once

    return {
        "learner_grad_steps_per_s": _rate(call(pop.learn, active), calls, warmup) * u * p,
        "act_calls_per_s": _rate(call(pop.act, next_obs), calls, warmup),
        "device_env_steps_per_s": _rate(call(pop.step, rows, active), calls, warmup) * n * p,
    }


_CHILD = """
import json, os, sys
os.sched_setaffinity(0, set(json.loads(sys.argv[3])))  # every core again, before JAX starts
from jaxlander import Config, Execution, train
if __name__ == "__main__":
    execution = Execution(checkpoint_every=0, **json.loads(sys.argv[2]))
    s = train(Config.from_dict(json.loads(sys.argv[1])), execution=execution).summary
    print(json.dumps({k: s[k] for k in ("env_steps_per_s", "compile_s", "wall_s")}))
"""


def train_child(config: Config, machine: Machine, **execution) -> dict:
    """`jaxlander.train(config)` in a fresh process allowed every core of `machine`, with these
    Execution fields (and no checkpoints): its summary's env_steps_per_s, compile_s and wall_s."""
    args = [json.dumps(config.to_dict()), json.dumps(execution), json.dumps(list(machine.cores))]
    out = subprocess.run([sys.executable, "-c", _CHILD, *args], capture_output=True, text=True)
    if out.returncode != 0:
        tail = (out.stderr.strip().splitlines() or ["no output"])[-1]
        raise RuntimeError(f"the end-to-end run failed (exit {out.returncode}): {tail}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def end_to_end(config: Config, steps: int, placement: str, machine: Machine) -> float:
    """Env steps/s of `jaxlander.train`, placed as the CLI places it: "worker" (the envs in a worker
    process on one core, the learner on another: the CLI's default on x86-64 with 2+ cores) or
    "pinned" (everything on one core: --no-env-worker)."""
    cfg = config.replace(total_steps=steps, eval_episodes=0, stop_when_solved=False)
    pin = {"worker": "worker", "pinned": True}[placement]
    return train_child(cfg, machine, pin_cpu=pin)["env_steps_per_s"]


def ceilings(env: float, learner: float, act: float, n: int, u: int) -> dict:
    """Ideal env steps/s for N env steps and U gradient steps per vector step (rates in their units)."""
    env_t, learn_t, act_t = n / env, u / learner, 1.0 / act
    return {
        "device": n / (learn_t + act_t),
        "serial": n / (env_t + learn_t + act_t),
        "overlapped": n / max(env_t, learn_t + act_t),
    }


def measure(config: Config, name: str, steps: int, repeats: int, spec, machine: Machine, calls: int = 2000) -> dict:
    """Every rate of one setting (medians of `repeats`), its ceilings and end to end's fractions of them.
    `calls` device calls per repeat (shared by the agents), env-only over about 5 times as many env steps."""
    p, n = len(config.seeds), config.num_envs
    env_only(spec.env_id, p * n, max(calls // 4, 10))  # warm-up
    env = [env_only(spec.env_id, p * n, max(5 * calls // (p * n), 50)) for _ in range(repeats)]
    dev = [
        device_rates(config, spec.obs_dim, spec.num_actions, max(calls // p, 20), min(50, calls))
        for _ in range(repeats)
    ]
    placements = ["worker", "pinned"] if machine.env_worker else ["pinned"]
    runs = {k: [] for k in placements}
    for _ in range(repeats):  # alternated, so both see the same machine
        for k in placements:
            runs[k].append(end_to_end(config, steps, k, machine))
    return setting_result(config, name, env, dev, runs[placements[0]], runs["pinned"], placements[0])


def setting_result(
    config: Config, name: str, env: list, dev: list, e2e_runs: list, one_core_runs: list, placement: str
):
    """One setting's record from its repeated rates: the medians, the ceilings, and each measured rate
    as a fraction of its ceiling (device-only of the device's, end to end on 1 core of the serial
    one, end to end of both)."""
    p, n, u = len(config.seeds), config.num_envs, config.updates_per_step
    med = statistics.median
    learner = med([d["learner_grad_steps_per_s"] for d in dev])
    act = med([d["act_calls_per_s"] for d in dev])
    device = med([d["device_env_steps_per_s"] for d in dev])
    ceil = ceilings(med(env), learner, act, p * n, p * u)  # per vector step: p*n env steps, p*u gradient steps
    e2e, one_core = med(e2e_runs), med(one_core_runs)
    return {
        "setting": name,
        "config": f"{config.preset} preset, {config.algo}, {p} seed(s), {n} env(s) each, {u} update(s) per vector step",
        "end_to_end_placement": placement,
        "runs": {"env_only": env, "device": dev, "end_to_end": e2e_runs, "end_to_end_one_core": one_core_runs},
        "median": {
            "env_only": med(env),
            "learner_grad_steps_per_s": learner,
            "act_calls_per_s": act,
            "device_only": device,
            "end_to_end": e2e,
            "end_to_end_one_core": one_core,
            **{f"{k}_ceiling": v for k, v in ceil.items()},
        },
        "end_to_end_fraction": {k: e2e / ceil[k] for k in ("serial", "overlapped")},
        "fraction_of_ceiling": {
            "device_only": device / ceil["device"],
            "end_to_end_one_core": one_core / ceil["serial"],
            "end_to_end": e2e / ceil["overlapped"],
        },
    }

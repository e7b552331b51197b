"""The host loop: step the vector envs, feed the fused device step, log, stop, evaluate, save.

One jitted call per vector step: the host sends the transition batch and gets back the actions for
the next observations (and ε); loss and Q are fetched only every `log_every` env steps.
"""

from __future__ import annotations

import contextlib
import csv
import json
import os
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium.vector import AutoresetMode

from jaxlander import checkpoint
from jaxlander.agent import OUT_FIELDS, AgentState, Population, host_rows, make_agent
from jaxlander.config import Config, ConfigError, members, relevant, validate, varied
from jaxlander.envs import EnvSpec, EpisodeTracker, check_env, env_seeds, make_vector_env, true_next_obs
from jaxlander.evaluate import evaluate
from jaxlander.replay import Transition

EPISODE_COLUMNS = ["agent", "seed", "episode", "env_steps", "return", "length", "epsilon", "wall_s"]
# Every agent is evaluated on the same seeded episodes, whatever population it trained in.
EVAL_SEED = 10_000
METRIC_COLUMNS = ["agent", "seed", "env_steps", "grad_steps", "loss", "q_mean", "epsilon", "env_steps_per_s", "wall_s"]


@dataclass
class AgentRecord:
    """Host-side bookkeeping of one agent."""

    index: int
    seed: int
    config: Config  # this agent's variant (single seed)
    returns: list = field(default_factory=list)
    env_steps: int = 0
    active: bool = True
    solved_episode: int | None = None
    solved_env_steps: int | None = None
    solved_wall_s: float | None = None
    last100: deque = field(default_factory=lambda: deque(maxlen=100))

    @property
    def mean100(self) -> float | None:
        return float(np.mean(self.last100)) if self.last100 else None


@dataclass
class TrainResult:
    """What `train` returns: the config, final stacked state, per-agent records and the summary."""

    config: Config
    spec: EnvSpec
    population: Population
    state: AgentState
    agents: list
    summary: dict
    run_dir: Path | None


def prepare_run_dir(out) -> Path:
    """Create `out` for a new run; refuse one that already holds files (nothing is overwritten)."""
    run_dir = Path(out)
    if run_dir.exists() and (not run_dir.is_dir() or any(run_dir.iterdir())):
        raise ConfigError(f"--out {run_dir} already exists and is not empty; choose a new run directory")
    run_dir.mkdir(parents=True, exist_ok=True)
    return run_dir


class _Logs:
    """episodes.csv and metrics.csv, appended as training goes (or nothing without a run dir)."""

    def __init__(self, run_dir: Path | None, varied_columns=()):
        self.files = []
        self.episodes = self.metrics = None
        if run_dir is not None:
            for name, cols in (("episodes.csv", EPISODE_COLUMNS), ("metrics.csv", METRIC_COLUMNS)):
                cols = cols[:2] + list(varied_columns) + cols[2:]  # after agent, seed
                f = open(run_dir / name, "w", newline="")
                w = csv.writer(f)
                w.writerow(cols)
                self.files.append(f)
                setattr(self, name.split(".")[0], w)

    def flush(self):
        for f in self.files:
            f.flush()

    def close(self):
        for f in self.files:
            f.close()


def _progress(config: Config, num_agents: int, enabled: bool):
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=config.total_steps * num_agents, unit="step", unit_scale=True, dynamic_ncols=True,
                mininterval=0.5, desc="train")


def _postfix(records, eps, rate, by_index: bool) -> str:
    parts = [f"{rate:,.0f} steps/s", f"{sum(r.active for r in records)}/{len(records)} training"]
    for r in records[:8]:
        m = r.mean100
        name = f"a{r.index}" if by_index else f"s{r.seed}"
        parts.append(f"{name}: ep {len(r.returns)} ε {eps[r.index]:.2f} m100 {m:.0f}" if m is not None
                     else f"{name}: ep 0 ε {eps[r.index]:.2f}")
    if len(records) > 8:
        parts.append(f"... {len(records) - 8} more")
    return " | ".join(parts)


def varied_values(rec: "AgentRecord", fields) -> list:
    """The agent's value of each varied hyperparameter; empty where it has no effect for it."""
    return [getattr(rec.config, f) if relevant(rec.config, f) else "" for f in fields]


def train(config: Config, out=None, progress: bool = False, pin_cpu: bool | int = False) -> TrainResult:
    """Train one agent per seed in `config.seeds` (and per variant in `config.variants`) together,
    as one vmapped program; write the run to `out` if given.

    pin_cpu: run this thread (and the threads JAX starts from it) on one core for the duration
    (True: the last allowed core; an int: that one of the allowed cores).
    The loop is serial (envs, then device), and on a 2-core machine cross-core hand-offs cost more
    than XLA's parallel kernels gain (BENCHMARKS.md). It only reaches JAX's threads if JAX has not
    run anything yet in this process; the CLI sets it for in-process envs without --overlap.
    Returns a TrainResult whose `summary` is what summary.json holds.
    """
    with _pinned(pin_cpu):
        return _train(validate(config), out, progress)


@contextlib.contextmanager
def _pinned(enabled):
    """Pin to one core: the last one allowed for `True`, core `enabled` for an int."""
    if enabled is False or enabled is None or not hasattr(os, "sched_setaffinity"):
        yield
        return
    before = os.sched_getaffinity(0)
    core = max(before) if enabled is True else sorted(before)[int(enabled) % len(before)]
    os.sched_setaffinity(0, {core})
    try:
        yield
    finally:
        os.sched_setaffinity(0, before)


def _train(config: Config, out, progress: bool) -> TrainResult:
    spec = check_env(config.env_id)
    run_dir = prepare_run_dir(out) if out is not None else None
    if run_dir is not None:
        (run_dir / "config.json").write_text(json.dumps(config.to_dict(), indent=2) + "\n")

    agent_configs, columns = members(config), varied(config)
    num_agents, n = len(agent_configs), config.num_envs
    population = Population(make_agent(config, spec.obs_dim, spec.num_actions), num_agents)
    records = [AgentRecord(i, m.seeds[0], m) for i, m in enumerate(agent_configs)]
    logs = _Logs(run_dir, columns)
    bar = _progress(config, num_agents, progress)
    envs = make_vector_env(config.env_id, num_agents * n, config.async_envs)
    # The agents still in the vmapped program, by global index; see _compact.
    live = _Live(population, list(range(num_agents)), envs)
    try:
        t_start = time.perf_counter()
        obs, _ = envs.reset(seed=env_seeds([r.seed for r in records], n))
        packed = population.pack(population.init_members(agent_configs))
        packed, actions = population.act(packed, obs.reshape(num_agents, n, -1))
        actions = np.asarray(actions)
        tracker = EpisodeTracker(num_agents * n)
        active = np.ones(num_agents, bool)
        compile_s = None
        t_timed = steps_timed = 0
        next_log = config.log_every
        last_postfix = 0.0
        eps = np.full(num_agents, config.eps_start)
        learn_out = None
        while active.any():
            pop, p_now, envs = live.population, len(live.index), live.envs
            if config.overlap:  # the learner works on the device while the host steps the envs
                packed, learn_out = pop.train(packed, active)
            next_obs, reward, term, trunc, info = envs.step(actions.reshape(-1) + spec.action_start)
            done = term | trunc
            batch = Transition(
                obs=obs.reshape(p_now, n, -1),
                action=actions,
                reward=reward.astype(np.float32).reshape(p_now, n),
                next_obs=true_next_obs(next_obs, done, info).reshape(p_now, n, -1),
                terminated=term.reshape(p_now, n),
            )
            rows = host_rows(batch, done.reshape(p_now, n), next_obs.reshape(p_now, n, -1))
            if config.overlap:
                packed, out = pop.observe_act(packed, rows, active)
            else:
                packed, out = pop.step(packed, rows, active)  # returns at once; the device works on
            finished = tracker.step(reward, done)  # host bookkeeping overlaps the device step
            obs = next_obs
            out = np.asarray(out)  # waits for the step: the next actions are needed now
            actions = out[:, :n].astype(np.int64)
            eps = out[:, n + OUT_FIELDS.index("epsilon")]
            now = time.perf_counter()
            if compile_s is None:
                compile_s = now - t_start
                t_timed = now
            else:
                steps_timed += int(active.sum()) * n
            wall = now - t_start

            stepped = active.copy()
            for i, ret, length in finished:
                p = i // n
                rec = records[live.index[p]]
                if not rec.active:  # stopped before this step, or earlier in it
                    continue
                rec.returns.append(ret)
                rec.last100.append(ret)
                if logs.episodes:
                    logs.episodes.writerow([rec.index, rec.seed, *varied_values(rec, columns), len(rec.returns),
                                            rec.env_steps + n, f"{ret:.3f}", length, f"{float(eps[p]):.5f}",
                                            f"{wall:.3f}"])
                if (rec.solved_episode is None and len(rec.last100) == 100
                        and rec.mean100 >= config.solved_threshold):
                    rec.solved_episode, rec.solved_env_steps, rec.solved_wall_s = (
                        len(rec.returns), rec.env_steps + n, wall)
                    if config.stop_when_solved:
                        rec.active = False
                if config.max_episodes is not None and len(rec.returns) >= config.max_episodes:
                    rec.active = False
            for p, g in enumerate(live.index):
                rec = records[g]
                if stepped[p]:
                    rec.env_steps += n
                    if rec.env_steps >= config.total_steps:
                        rec.active = False
                active[p] = rec.active

            if bar is not None:
                bar.update(int(stepped.sum()) * n)
                if now - last_postfix > 0.5:
                    rate = steps_timed / max(now - t_timed, 1e-9)
                    bar.set_postfix_str(_postfix(records, _global(eps, live, num_agents), rate, bool(columns)),
                                        refresh=False)
                    last_postfix = now
            if max(r.env_steps for r in records) >= next_log or not active.any():
                next_log += config.log_every
                extra = out[:, n:] if learn_out is None else np.concatenate([out[:, n:], np.asarray(learn_out)], axis=1)
                live_records = [records[g] for g in live.index]
                _log_metrics(logs, live_records, columns, extra, steps_timed / max(now - t_timed, 1e-9), wall)
                logs.flush()
            if config.compact and not config.async_envs and 2 * active.sum() <= p_now and p_now >= 4:
                packed, keep = _compact(live, packed, active)
                obs, actions, active, eps = obs.reshape(p_now, n, -1)[keep].reshape(-1, obs.shape[-1]), \
                    actions[keep], active[keep], eps[keep]
                tracker.returns = tracker.returns.reshape(p_now, n)[keep].reshape(-1)
                tracker.lengths = tracker.lengths.reshape(p_now, n)[keep].reshape(-1)
                learn_out = None
        train_end = time.perf_counter()
    finally:
        live.envs.close()
        if bar is not None:
            bar.close()
        logs.close()

    packed = live.state_of_all(packed)
    state = packed
    wall_train = train_end - t_start
    timed = train_end - t_timed
    if run_dir is not None:
        checkpoint.save(run_dir / "checkpoint", state, config, spec)
    eval_returns = None
    if config.eval_episodes > 0:
        eval_returns = evaluate(population, state.params, spec, config.eval_episodes, seed=EVAL_SEED)
    summary = {
        "wall_s": wall_train,
        "compile_s": compile_s,
        "env_steps_per_s": steps_timed / timed if timed > 0 else None,
        "env_steps": int(sum(r.env_steps for r in records)),
        "varied": columns,
        "agents": [
            {
                "agent": r.index,
                "seed": r.seed,
                **dict(zip(columns, varied_values(r, columns))),
                "episodes": len(r.returns),
                "env_steps": r.env_steps,
                "solved_episode": r.solved_episode,
                "solved_env_steps": r.solved_env_steps,
                "solved_wall_s": r.solved_wall_s,
                "final_mean100": r.mean100,
                "eval_mean": float(np.mean(eval_returns[r.index])) if eval_returns is not None else None,
                "eval_std": float(np.std(eval_returns[r.index])) if eval_returns is not None else None,
            }
            for r in records
        ],
    }
    if run_dir is not None:
        (run_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return TrainResult(config, spec, population, state, records, summary, run_dir)


class _Live:
    """The part of the population still in the vmapped program: its Population, the global index
    of each of its agents, its vector env, and the final states of the agents compacted away."""

    def __init__(self, population: Population, index: list, envs):
        self.full = self.population = population
        self.index, self.envs = index, envs
        self.dropped: dict = {}  # global index -> that agent's unstacked AgentState

    def state_of_all(self, packed) -> AgentState:
        """The stacked AgentState of every agent, in global order."""
        state = self.population.unpack(packed)
        if not self.dropped:
            return state
        per_agent = dict(self.dropped)
        per_agent.update({g: jax.tree.map(lambda x, i=i: x[i], state) for i, g in enumerate(self.index)})
        return jax.tree.map(lambda *xs: jnp.stack(xs), *(per_agent[g] for g in range(len(per_agent))))


def _compact(live: _Live, packed, active: np.ndarray):
    """Drop stopped agents from the vmapped program once at most half are still training.

    Every agent in the program costs the same whether it trains or is frozen, so compaction makes a
    population's cost follow the agents still training. At least 2 stay, so the program remains
    vmapped: a population of one runs un-vmapped, with different float rounding (see Population),
    and the results stay bitwise those of the uncompacted run. Their sub-envs move to a new vector
    env as they are, mid-episode. Returns (packed state of the kept agents, kept local indices).
    """
    keep = list(np.flatnonzero(active))
    keep += [i for i in range(len(active)) if not active[i]][: max(0, 2 - len(keep))]
    keep = np.array(sorted(keep))
    state = live.population.unpack(packed)
    for i in set(range(len(active))) - set(keep.tolist()):
        live.dropped[live.index[i]] = jax.tree.map(lambda x, i=i: x[i], state)
    kept = jax.tree.map(lambda x: x[keep], state)
    del state, packed
    n = live.envs.num_envs // len(active)
    old_envs = live.envs.envs
    sub = [old_envs[i * n + j] for i in keep for j in range(n)]
    for k, e in enumerate(old_envs):
        if k // n not in set(keep.tolist()):
            e.close()
    live.envs = gym.vector.SyncVectorEnv([lambda e=e: e for e in sub], autoreset_mode=AutoresetMode.SAME_STEP)
    live.population = Population(live.full.agent, len(keep))
    live.index = [live.index[i] for i in keep]
    return live.population.pack(kept), keep


def _global(values: np.ndarray, live: _Live, num_agents: int) -> np.ndarray:
    """Per-agent values of the live agents spread to global indices (NaN for the dropped)."""
    full = np.full(num_agents, np.nan)
    full[live.index] = values
    return full


def _log_metrics(logs: _Logs, records, columns, extra: np.ndarray, rate: float, wall: float) -> None:
    """One metrics.csv row per agent; `extra` (P, len(OUT_FIELDS)) holds the latest step's outputs."""
    if logs.metrics is None:
        return
    loss, q_mean, eps, grad_steps = (extra[:, OUT_FIELDS.index(f)] for f in ("loss", "q_mean", "epsilon", "grad_steps"))
    for p, r in enumerate(records):
        logs.metrics.writerow([r.index, r.seed, *varied_values(r, columns), r.env_steps, int(grad_steps[p]), f"{float(loss[p]):.6g}",
                               f"{float(q_mean[p]):.6g}", f"{float(eps[p]):.5f}", f"{rate:.1f}", f"{wall:.3f}"])

"""The host loop: step the vector envs, feed the fused device step, log, stop, checkpoint, evaluate.

One jitted call per vector step: the host sends the transition batch and gets back the actions for
the next observations (and ε); loss and Q are fetched only every `log_every` env steps.

A run killed at any moment resumes exactly (`resume`): a checkpoint holds the whole AgentState,
the host loop's bookkeeping, each sub-env's replayable snapshot (see envs.Replayable) and the byte
length of each log, so a resumed run repeats nothing, loses nothing, and reaches the same result
as an uninterrupted one.
"""

from __future__ import annotations

import contextlib
import csv
import functools
import json
import math
import os
import signal
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium.vector import AutoresetMode

from jaxlander import checkpoint, envworker
from jaxlander.agent import OUT_FIELDS, AgentState, Population, host_rows, make_agent
from jaxlander.config import Config, ConfigError, members, relevant, validate, varied
from jaxlander.envs import (
    EnvSpec, EpisodeTracker, check_env, env_seeds, failed_sub_env, make_vector_env, restart, restore,
    snapshot,
    true_next_obs,
)
from jaxlander.evaluate import evaluate
from jaxlander.replay import Transition

EPISODE_COLUMNS = ["agent", "seed", "episode", "env_steps", "return", "length", "epsilon", "wall_s"]
# Every agent is evaluated on the same seeded episodes, whatever population it trained in.
EVAL_SEED = 10_000
METRIC_COLUMNS = ["agent", "seed", "env_steps", "grad_steps", "loss", "q_mean", "epsilon", "env_steps_per_s", "wall_s"]
LOG_FILES = ("episodes.csv", "metrics.csv")


class TrainingError(RuntimeError):
    """Training stopped on a failure (an env raised, every agent diverged); one line; exit 1."""


class Interrupted(Exception):
    """SIGINT or SIGTERM arrived: a checkpoint was saved and training stopped."""

    def __init__(self, signum: int, path):
        self.signum, self.path = signum, path
        saved = f"checkpoint saved to {path}" if path is not None else "no new checkpoint (see the warning above)"
        super().__init__(f"interrupted by {signal.Signals(signum).name}: {saved}")


class AlreadyFinished(Exception):
    """`resume` of a run that has finished (its summary.json is written)."""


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
    solved_wall_s: float | None = None  # seconds from this agent's start to its solve
    started_wall_s: float = 0.0  # the run's wall-clock when this agent started (later than 0 with --max-live)
    diverged_at: int | None = None  # env step at which a non-finite loss, gradient or reward stopped it
    diverged_reason: str | None = None
    last100: deque = field(default_factory=lambda: deque(maxlen=100))

    @property
    def mean100(self) -> float | None:
        return float(np.mean(self.last100)) if self.last100 else None

    STATE = ("returns", "env_steps", "active", "solved_episode", "solved_env_steps", "solved_wall_s",
             "started_wall_s", "diverged_at", "diverged_reason")

    def to_json(self) -> dict:
        return {k: getattr(self, k) for k in self.STATE}

    def load_json(self, d: dict) -> None:
        for k in self.STATE:
            setattr(self, k, d.get(k, 0.0) if k == "started_wall_s" else d[k])
        self.last100 = deque(self.returns[-100:], maxlen=100)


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
        raise ConfigError(f"--out {run_dir} already exists and is not empty; choose a new run directory "
                          f"(or continue it with --resume {run_dir})")
    run_dir.mkdir(parents=True, exist_ok=True)
    return run_dir


class _Logs:
    """episodes.csv and metrics.csv, appended as training goes (or nothing without a run dir).

    With `offsets` (from a checkpoint) each file is first cut back to that many bytes, so rows
    written after the checkpoint are dropped and the resumed run appends from there.
    """

    def __init__(self, run_dir: Path | None, varied_columns=(), offsets: dict | None = None):
        self.files = {}
        self.episodes = self.metrics = None
        if run_dir is None:
            return
        for name, cols in zip(LOG_FILES, (EPISODE_COLUMNS, METRIC_COLUMNS)):
            path = run_dir / name
            if offsets is not None:
                if not path.exists() or path.stat().st_size < offsets[name]:
                    raise checkpoint.CheckpointError(
                        f"{path} is shorter than at the checkpoint ({offsets[name]} bytes); cannot resume")
                os.truncate(path, offsets[name])
                f = open(path, "a", newline="")
                w = csv.writer(f)
            else:
                f = open(path, "w", newline="")
                w = csv.writer(f)
                w.writerow(cols[:2] + list(varied_columns) + cols[2:])  # varied columns after agent, seed
            self.files[name] = f
            setattr(self, name.split(".")[0], w)

    def flush(self):
        for f in self.files.values():
            f.flush()

    def offsets(self) -> dict:
        """Flush, fsync and return each file's length: what a checkpoint records."""
        out = {}
        for name, f in self.files.items():
            f.flush()
            os.fsync(f.fileno())
            out[name] = f.tell()
        return out

    def close(self):
        for f in self.files.values():
            f.close()


def _progress(config: Config, num_agents: int, enabled: bool, initial: int = 0):
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=config.total_steps * num_agents, initial=initial, unit="step", unit_scale=True,
                dynamic_ncols=True, mininterval=0.5, desc="train")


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


def _warn(msg: str) -> None:
    print(f"jaxlander: warning: {msg}", file=sys.stderr, flush=True)


def train(config: Config, out=None, progress: bool = False, pin_cpu: bool | int = False) -> TrainResult:
    """Train one agent per seed in `config.seeds` (and per variant in `config.variants`) together,
    as one vmapped program; write the run to `out` if given (with checkpoints to resume from).

    pin_cpu: run this thread (and the threads JAX starts from it) on one core for the duration
    (True: the last allowed core; an int: that one of the allowed cores); "worker": as True, with
    the envs in a child process on the first allowed core, handed each step through shared memory
    (see envworker: both cores stay busy, and neither side evicts the other's caches); "split":
    this thread on one core and JAX's threads on the others (for --overlap).
    The loop is serial (envs, then device), and on a 2-core machine cross-core hand-offs cost more
    than XLA's parallel kernels gain (BENCHMARKS.md). It only reaches JAX's threads if JAX has not
    run anything yet in this process; the CLI sets it for in-process envs without --overlap.
    Returns a TrainResult whose `summary` is what summary.json holds. Raises TrainingError when an
    env fails or every agent diverges, Interrupted after SIGINT/SIGTERM (a checkpoint saved).
    """
    config = validate(config)
    env_core = _env_worker_core(pin_cpu, config)
    with _pinned(pin_cpu):
        spec = check_env(config.env_id)
        run_dir = prepare_run_dir(out) if out is not None else None
        if run_dir is not None:
            (run_dir / "config.json").write_text(json.dumps(config.to_dict(), indent=2) + "\n")
        return _fresh(config, spec, run_dir, progress, pin_cpu, env_core)


def _fresh(config: Config, spec: EnvSpec, run_dir, progress: bool, pin_cpu, env_core=None) -> TrainResult:
    """Start `config` from the beginning in `run_dir` and train it to the end."""
    run = _Run(config, spec, run_dir)
    run.split, run.env_core = pin_cpu == "split", env_core
    run.start()
    return run.execute(progress)


def resume(run_dir, progress: bool = False, pin_cpu: bool | int = False, check=None) -> TrainResult:
    """Continue the run in `run_dir` from its newest good checkpoint, exactly as if never stopped.

    check(saved_config): called before anything is changed; raise ConfigError there to refuse a
    resume with other settings. Raises AlreadyFinished for a finished run, CheckpointError when
    no checkpoint is usable.
    """
    run_dir = Path(run_dir)
    if not (run_dir / "config.json").exists():
        raise checkpoint.CheckpointError(f"{run_dir} is not a jaxlander run directory (no config.json)")
    if (run_dir / "summary.json").exists():
        raise AlreadyFinished(f"{run_dir} has already finished (summary.json is written); nothing to resume")
    saved = validate(Config.from_dict(json.loads((run_dir / "config.json").read_text())))
    env_core = _env_worker_core(pin_cpu, saved)  # before pinning, which hides the other cores
    with _pinned(pin_cpu):
        if (run_dir / "checkpoint").is_dir():
            raise checkpoint.CheckpointError(f"{run_dir} was written by jaxlander 0.1 (checkpoint/ without host "
                                             f"state); it cannot be resumed")
        if not checkpoint.checkpoints(run_dir, clean=True):
            # Stopped before its first checkpoint: nothing was kept, so it starts over, and says so.
            if check is not None:
                check(saved)
            _warn(f"{run_dir} has no checkpoint yet (it stopped before the first); starting it from the beginning")
            return _fresh(saved, check_env(saved.env_id), run_dir, progress, pin_cpu, env_core)
        loaded = checkpoint.load_latest(run_dir, warn=_warn)
        if checkpoint.config_hash(saved) != checkpoint.config_hash(loaded.config):
            raise checkpoint.CheckpointError(f"{loaded.path} was written with another config than {run_dir}/config.json")
        if check is not None:
            check(saved)
        run = _Run(saved, loaded.spec, run_dir, population=loaded.population)
        run.split, run.env_core = pin_cpu == "split", env_core
        run.restore(loaded)
        return run.execute(progress)


def default_pin_cpu(env_worker: bool = True):
    """What `jaxlander train` passes as pin_cpu for in-process envs: "worker" where the env worker
    is supported (x86-64, 2+ cores) and wanted, else True (everything on one core)."""
    return "worker" if env_worker and envworker.supported() else True


def _env_worker_core(pin_cpu, config: Config):
    """For pin_cpu="worker": the core of the envs' process (the first allowed; this one takes the
    last). Called before pinning."""
    if pin_cpu != "worker":
        return None
    if not envworker.supported():
        raise ConfigError("the env worker (pin_cpu=\"worker\") needs an x86-64 CPU with at least 2 usable cores")
    if config.async_envs:
        raise ConfigError("the env worker (pin_cpu=\"worker\") steps the envs in one process of its own; "
                          "it cannot be combined with --async-envs")
    return min(os.sched_getaffinity(0))


@contextlib.contextmanager
def _pinned(enabled):
    """Pin to one core: the last one allowed for `True` (and "worker"), core `enabled` for an int.
    "split" is applied later, by _split_threads, once JAX has started its threads."""
    if enabled in (False, None, "split") or not hasattr(os, "sched_setaffinity"):
        yield
        return
    before = os.sched_getaffinity(0)
    core = max(before) if enabled in (True, "worker") else sorted(before)[int(enabled) % len(before)]
    os.sched_setaffinity(0, {core})
    try:
        yield
    finally:
        os.sched_setaffinity(0, before)


@contextlib.contextmanager
def _split_threads(enabled: bool):
    """The host loop's thread on one core, every other thread (JAX's dispatch and compute) on
    another: with --overlap the envs step on the first while the learner runs on the second."""
    cores = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_setaffinity") else []
    if not enabled or len(cores) < 2:
        yield
        return
    main = threading.get_native_id()
    tids = [int(t) for t in os.listdir("/proc/self/task")]

    def set_all(main_cores, other_cores):
        for tid in tids:
            with contextlib.suppress(OSError):  # a thread may have exited
                os.sched_setaffinity(tid, main_cores if tid == main else other_cores)

    set_all({cores[0]}, set(cores[1:]))
    try:
        yield
    finally:
        set_all(set(cores), set(cores))


@contextlib.contextmanager
def _signals_to(run: "_Run"):
    """SIGINT and SIGTERM set a flag the loop checks once per vector step (main thread only)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    def handler(signum, frame):
        run.stop_signal = signum

    old = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)


class _Run:
    """One training run's loop state: everything a checkpoint must hold to continue it exactly."""

    def __init__(self, config: Config, spec: EnvSpec, run_dir: Path | None, population: Population | None = None):
        self.config, self.spec, self.run_dir = config, spec, run_dir
        self.agent_configs, self.columns = members(config), varied(config)
        self.num_agents, self.n = len(self.agent_configs), config.num_envs
        self.num_live = min(config.max_live, self.num_agents) if config.max_live else self.num_agents
        self.population = population or Population(make_agent(config, spec.obs_dim, spec.num_actions), self.num_agents)
        self.records = [AgentRecord(i, m.seeds[0], m) for i, m in enumerate(self.agent_configs)]
        self.next_log = config.log_every
        self.next_checkpoint = config.checkpoint_every if config.checkpoint_every > 0 else math.inf
        self.wall_before = 0.0  # wall-clock seconds of the sessions before a resume
        self.compile_s = None
        self.finished = False
        self.stop_signal = None
        self.logs = None
        self.split = False
        self.env_core = None  # set: the envs run in an EnvWorker process on this core
        self.waiting: list = []  # --max-live: global indices of the agents not started yet, in order
        self.slot_steps = 0  # env steps of each slot of the program: the loop's steps x num_envs
        self._solo = None  # a Population of one, for a waiting agent's first action

    def _make_envs(self, num_envs: int):
        if self.env_core is not None:
            return envworker.EnvWorker(self.config.env_id, num_envs, core=self.env_core,
                                       timeout=self.config.env_step_timeout)
        return make_vector_env(self.config.env_id, num_envs, self.config.async_envs)

    # ---- starting ------------------------------------------------------------------------------
    def start(self) -> None:
        c, n, k = self.config, self.n, self.num_live
        envs = self._make_envs(k * n)
        self.live = _Live(self.population, list(range(k)), envs)
        self.t_start = time.perf_counter()
        obs, _ = envs.reset(seed=env_seeds([r.seed for r in self.records[:k]], n))
        if k < self.num_agents:  # the waiting agents' initial states wait with the stopped ones'
            self.live.population = Population(self.population.agent, k)
            self.live.dropped = {g: jax.tree.map(lambda x: x[0], self.population.init_members([self.agent_configs[g]]))
                                 for g in range(k, self.num_agents)}
            self.waiting = list(range(k, self.num_agents))
        pop = self.live.population
        packed = pop.pack(self.population.init_members(self.agent_configs[:k]))
        packed, actions = pop.act(packed, obs.reshape(k, n, -1))
        self.packed, self.obs, self.actions = packed, obs, np.asarray(actions)
        self.tracker = EpisodeTracker(k * n)
        self.active = np.ones(k, bool)
        self.eps = np.full(k, c.eps_start)
        self.logs = _Logs(self.run_dir, self.columns)

    def restore(self, loaded: checkpoint.Loaded) -> None:
        h, arrays, n = loaded.host, loaded.host_arrays, self.n
        for rec, d in zip(self.records, h["records"]):
            rec.load_json(d)
        self.next_log, self.wall_before, self.compile_s = h["next_log"], h["wall_s"], h["compile_s"]
        self.next_checkpoint = h["next_checkpoint"] if h["next_checkpoint"] is not None else math.inf
        self.finished = h["finished"]
        live_index = h["live"]
        self.slot_steps = h.get("slot_steps", max(r.env_steps for r in self.records))
        self.waiting = [g for g in range(self.num_agents) if g not in live_index and self.records[g].active]
        envs = self._make_envs(len(live_index) * n)
        self.live = _Live(self.population, list(range(self.num_agents)), envs)
        self.t_start = time.perf_counter()
        obs = restore(envs, h["envs"])
        if not np.array_equal(obs, arrays["obs"]):
            _warn(f"replaying the envs of {loaded.path.name} did not reproduce their observations: "
                  f"{self.config.env_id} is not deterministic, so the resumed run will differ")
        state = loaded.state
        if live_index != list(range(self.num_agents)):
            self.live.dropped = {g: jax.tree.map(lambda x, g=g: x[g], state)
                                 for g in range(self.num_agents) if g not in live_index}
            self.live.population = Population(self.population.agent, len(live_index))
            self.live.index = list(live_index)
            state = jax.tree.map(lambda x: x[np.array(live_index)], state)
        self.packed = self.live.population.pack(state)
        self.obs, self.actions = arrays["obs"], arrays["actions"]
        self.active, self.eps = arrays["active"], arrays["eps"]
        self.tracker = EpisodeTracker(len(live_index) * n)
        self.tracker.returns, self.tracker.lengths = arrays["tracker_returns"], arrays["tracker_lengths"]
        self.logs = _Logs(self.run_dir, self.columns, offsets=h["logs"]) if self.run_dir is not None else _Logs(None)

    # ---- checkpoints ---------------------------------------------------------------------------
    def save_checkpoint(self, finished: bool = False):
        if self.run_dir is None:
            return None
        step = self.slot_steps
        host = {
            "records": [r.to_json() for r in self.records],
            "next_log": self.next_log,
            "next_checkpoint": None if math.isinf(self.next_checkpoint) else self.next_checkpoint,
            "wall_s": self.wall(),
            "compile_s": self.compile_s,
            "finished": finished,
            "live": list(self.live.index),
            "slot_steps": self.slot_steps,
            "envs": snapshot(self.live.envs),
            "logs": self.logs.offsets(),
        }
        arrays = {"obs": np.asarray(self.obs), "actions": np.asarray(self.actions), "active": self.active,
                  "eps": np.asarray(self.eps), "tracker_returns": self.tracker.returns,
                  "tracker_lengths": self.tracker.lengths}
        state = self.live.state_of_all(self.packed)
        learner = jax.device_get((state.params, state.target_params, state.opt_state))
        if not all(np.isfinite(x).all() for x in jax.tree.leaves(learner) if np.issubdtype(x.dtype, np.floating)):
            _warn(f"not saving the checkpoint at env step {step}: an agent's parameters are not finite; "
                  f"the previous checkpoint is kept")
            return None
        return checkpoint.save(self.run_dir, state, self.config, self.spec, host, arrays, step,
                               keep=self.config.keep_checkpoints)

    def wall(self) -> float:
        return self.wall_before + time.perf_counter() - self.t_start

    # ---- the loop ------------------------------------------------------------------------------
    def execute(self, progress: bool) -> TrainResult:
        c = self.config
        bar = _progress(c, self.num_agents, progress, initial=sum(r.env_steps for r in self.records))
        try:
            if not self.finished:
                with _signals_to(self), _split_threads(self.split):
                    self._loop(bar)
                    self.save_checkpoint(finished=True)
                    self.finished = True
        finally:
            self.live.envs.close()
            if bar is not None:
                bar.close()
            self.logs.close()
        return self._finish()

    def _env_step(self, actions):
        envs = self.live.envs
        quiet = self.config.async_envs  # gymnasium logs a worker's traceback before re-raising it
        level = gym.logger.min_level
        try:
            if quiet:
                gym.logger.min_level = gym.logger.ERROR + 10  # above ERROR: silent
            if getattr(envs, "in_flight", False):  # started by _prefetch with these actions
                return envs.step_wait()
            return envs.step(actions)
        except Exception as exc:
            i = failed_sub_env(exc)
            who = ""
            if i is not None:
                rec = self.records[self.live.index[i // self.n]]
                who = f" of agent {rec.index} (seed {rec.seed}) at its env step {rec.env_steps}"
            kept = ("; the last checkpoint is kept" if self.run_dir is not None and checkpoint.checkpoints(self.run_dir)
                    else "")
            msg = " ".join(str(exc).split())
            if self.config.async_envs or self.env_core is not None:
                with contextlib.suppress(Exception):
                    envs.close(terminate=True)
            raise TrainingError(f"env {self.config.env_id}{who} failed: {msg}{kept}") from None
        finally:
            gym.logger.min_level = level

    def _prefetch(self) -> None:
        """With the env worker, start the next env step now, so the child steps while this process
        does the step's bookkeeping. Only when this step can change nothing the envs depend on: no
        episode ended (so no agent stops), no agent diverged or reaches --total-steps, no checkpoint
        is due (a snapshot needs the envs at rest), no stop signal, no waiting agent to start
        (--max-live). So the loop never ends with a step in flight. Called after this step's
        slot_steps are counted and before its per-agent bookkeeping."""
        c, n, active = self.config, self.n, self.active
        if self.slot_steps >= self.next_checkpoint or (self.waiting and not active.all()):
            return  # a checkpoint or a waiting agent's start needs the envs at rest
        for p, g in enumerate(self.live.index):
            if active[p] and self.records[g].env_steps + n >= c.total_steps:
                return
        self.live.envs.step_async(self.actions.reshape(-1) + self.spec.action_start)

    def _start_waiting(self) -> None:
        """--max-live: start the next waiting agents in the slots of stopped ones, each from its
        initial state and freshly reset envs, as it would start alone. The envs must be at rest."""
        live, n = self.live, self.n
        slots = list(np.flatnonzero(~self.active))[: len(self.waiting)]
        state = live.population.unpack(self.packed)
        wall = self.wall()
        self.obs, self.eps = np.array(self.obs), np.array(self.eps)  # writable copies
        if self._solo is None:
            self._solo = Population(self.population.agent, 1)
        for p in slots:
            p, g = int(p), self.waiting.pop(0)
            live.dropped[live.index[p]] = jax.tree.map(lambda x, p=p: x[p], state)
            obs = restart(live.envs, p * n, env_seeds([self.records[g].seed], n))
            solo = self._solo.pack(jax.tree.map(lambda x: x[None], live.dropped.pop(g)))
            solo, actions = self._solo.act(solo, obs[None])
            state = _put_agent(state, jax.tree.map(lambda x: x[0], self._solo.unpack(solo)), p)
            live.index[p] = g
            self.obs[p * n:(p + 1) * n] = obs
            self.actions[p] = np.asarray(actions)[0]
            self.active[p] = True
            self.eps[p] = self.agent_configs[g].eps_start
            self.tracker.returns[p * n:(p + 1) * n] = 0.0
            self.tracker.lengths[p * n:(p + 1) * n] = 0
            self.records[g].started_wall_s = wall
        self.packed = live.population.pack(state)

    def _freeze(self, p: int, reason: str) -> None:
        rec = self.records[self.live.index[p]]
        if rec.active:
            rec.active = False
            rec.diverged_at, rec.diverged_reason = rec.env_steps, reason
            self.active[p] = False
            _warn(f"agent {rec.index} (seed {rec.seed}) diverged at env step {rec.env_steps} ({reason}); "
                  f"it is frozen at its last finite state")

    def _loop(self, bar) -> None:
        c, spec, n, records, logs = self.config, self.spec, self.n, self.records, self.logs
        t_timed, steps_timed, last_postfix = None, 0, 0.0
        learn_out = None
        prefetch = self.env_core is not None and not c.overlap
        while self.active.any():
            if self.stop_signal is not None and not getattr(self.live.envs, "in_flight", False):
                raise Interrupted(self.stop_signal, self.save_checkpoint())
            pop, p_now = self.live.population, len(self.live.index)
            active = self.active
            if c.overlap:  # the learner works on the device while the host steps the envs
                self.packed, learn_out = pop.train(self.packed, active)
            next_obs, reward, term, trunc, info = self._env_step(self.actions.reshape(-1) + spec.action_start)
            if not math.isfinite(reward.sum()):  # one cheap check a step; the per-agent one only on failure
                bad_reward = ~np.isfinite(reward).reshape(p_now, n).all(axis=1)
                for p in np.flatnonzero(bad_reward & active):
                    self._freeze(int(p), "non-finite reward from its env")
                if not active.any():
                    if not self.waiting:
                        break
                    self._start_waiting()  # the envs are at rest: nothing was prefetched
                    continue
            done = term | trunc
            batch = Transition(
                obs=self.obs.reshape(p_now, n, -1),
                action=self.actions,
                reward=reward.astype(np.float32).reshape(p_now, n),
                next_obs=true_next_obs(next_obs, done, info).reshape(p_now, n, -1),
                terminated=term.reshape(p_now, n),
            )
            rows = host_rows(batch, done.reshape(p_now, n), next_obs.reshape(p_now, n, -1))
            if c.overlap:
                self.packed, out = pop.observe_act(self.packed, rows, active)
            else:
                self.packed, out = pop.step(self.packed, rows, active)  # returns at once; the device works on
            finished = self.tracker.step(reward, done)  # host bookkeeping overlaps the device step
            self.obs = next_obs
            self.slot_steps += n
            out = np.asarray(out)  # waits for the step: the next actions are needed now
            self.actions = out[:, :n].astype(np.int64)
            finite = out[:, n + OUT_FIELDS.index("finite")] if learn_out is None else np.asarray(learn_out)[:, 3]
            if prefetch and not done.any() and self.stop_signal is None and finite.min() >= 0.5:
                self._prefetch()
            self.eps = out[:, n + OUT_FIELDS.index("epsilon")]
            now = time.perf_counter()
            if t_timed is None:  # the first call compiles
                if self.compile_s is None:
                    self.compile_s = now - self.t_start
                t_timed = now
            else:
                steps_timed += int(active.sum()) * n
            wall = self.wall()

            stepped = active.copy()
            for i, ret, length in finished:
                p = i // n
                rec = records[self.live.index[p]]
                if not rec.active:  # stopped before this step, or earlier in it
                    continue
                rec.returns.append(ret)
                rec.last100.append(ret)
                if logs.episodes:
                    logs.episodes.writerow([rec.index, rec.seed, *varied_values(rec, self.columns), len(rec.returns),
                                            rec.env_steps + n, f"{ret:.3f}", length, f"{float(self.eps[p]):.5f}",
                                            f"{wall:.3f}"])
                if (rec.solved_episode is None and len(rec.last100) == 100
                        and rec.mean100 >= c.solved_threshold):
                    rec.solved_episode, rec.solved_env_steps, rec.solved_wall_s = (
                        len(rec.returns), rec.env_steps + n, wall - rec.started_wall_s)
                    if c.stop_when_solved:
                        rec.active = False
                if c.max_episodes is not None and len(rec.returns) >= c.max_episodes:
                    rec.active = False
            for p, g in enumerate(self.live.index):
                rec = records[g]
                if stepped[p]:
                    rec.env_steps += n
                    if rec.env_steps >= c.total_steps:
                        rec.active = False
                active[p] = rec.active
            if finite.min() < 0.5:
                for p in np.flatnonzero(stepped & (finite < 0.5)):
                    self._freeze(int(p), "non-finite loss; the step was discarded")

            rate = steps_timed / max(now - t_timed, 1e-9)
            if bar is not None:
                bar.update(int(stepped.sum()) * n)
                if now - last_postfix > 0.5:
                    bar.set_postfix_str(_postfix(records, _global(self.eps, self.live, self.num_agents), rate,
                                                 bool(self.columns)), refresh=False)
                    last_postfix = now
            top = self.slot_steps
            if top >= self.next_log or not active.any():
                self.next_log += c.log_every
                extra = out[:, n:] if learn_out is None else np.concatenate([out[:, n:], np.asarray(learn_out)], axis=1)
                _log_metrics(logs, [records[g] for g in self.live.index], self.columns, extra, rate, wall)
                logs.flush()
            if self.waiting and not active.all():
                self._start_waiting()
            elif (c.compact and not c.async_envs and self.env_core is None
                    and 2 * active.sum() <= p_now and p_now >= 4):
                self.packed, keep = _compact(self.live, self.packed, active)
                self.obs = self.obs.reshape(p_now, n, -1)[keep].reshape(-1, self.obs.shape[-1])
                self.actions, self.active, self.eps = self.actions[keep], active[keep], self.eps[keep]
                self.tracker.returns = self.tracker.returns.reshape(p_now, n)[keep].reshape(-1)
                self.tracker.lengths = self.tracker.lengths.reshape(p_now, n)[keep].reshape(-1)
                learn_out = None
            if top >= self.next_checkpoint and self.active.any():
                while self.next_checkpoint <= top:
                    self.next_checkpoint += c.checkpoint_every
                self.save_checkpoint()
        self.rate = steps_timed / max(time.perf_counter() - t_timed, 1e-9) if t_timed is not None else None

    # ---- the end -------------------------------------------------------------------------------
    def _finish(self) -> TrainResult:
        c, records = self.config, self.records
        state = self.live.state_of_all(self.packed)
        wall_train = self.wall()
        eval_returns = None
        if c.eval_episodes > 0:
            eval_returns = evaluate(self.population, state.params, self.spec, c.eval_episodes, seed=EVAL_SEED)
        summary = {
            "wall_s": wall_train,
            "compile_s": self.compile_s,
            "env_steps_per_s": getattr(self, "rate", None),
            "env_steps": int(sum(r.env_steps for r in records)),
            "varied": self.columns,
            "agents": [
                {
                    "agent": r.index,
                    "seed": r.seed,
                    **dict(zip(self.columns, varied_values(r, self.columns))),
                    "episodes": len(r.returns),
                    "env_steps": r.env_steps,
                    "solved_episode": r.solved_episode,
                    "solved_env_steps": r.solved_env_steps,
                    "solved_wall_s": r.solved_wall_s,
                    "started_wall_s": r.started_wall_s,
                    "final_mean100": r.mean100,
                    "diverged_at": r.diverged_at,
                    "eval_mean": float(np.mean(eval_returns[r.index])) if eval_returns is not None else None,
                    "eval_std": float(np.std(eval_returns[r.index])) if eval_returns is not None else None,
                }
                for r in records
            ],
        }
        if self.run_dir is not None:
            tmp = self.run_dir / "summary.json.tmp"
            tmp.write_text(json.dumps(summary, indent=2) + "\n")
            os.replace(tmp, self.run_dir / "summary.json")
        diverged = [r for r in records if r.diverged_at is not None]
        if diverged and len(diverged) == len(records):
            r = diverged[0]
            raise TrainingError(f"training stopped: every agent diverged (agent {r.index}, seed {r.seed}, at env step "
                                f"{r.diverged_at}: {r.diverged_reason})")
        return TrainResult(c, self.spec, self.population, state, records, summary, self.run_dir)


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
    kept_set = set(keep.tolist())
    state = live.population.unpack(packed)
    for i in set(range(len(active))) - kept_set:
        live.dropped[live.index[i]] = jax.tree.map(lambda x, i=i: x[i], state)
    kept = jax.tree.map(lambda x: x[keep], state)
    del state, packed
    n = live.envs.num_envs // len(active)
    old_envs = live.envs.envs
    sub = [old_envs[i * n + j] for i in keep for j in range(n)]
    for k, e in enumerate(old_envs):
        if k // n not in kept_set:
            e.close()
    live.envs = gym.vector.SyncVectorEnv([lambda e=e: e for e in sub], autoreset_mode=AutoresetMode.SAME_STEP)
    live.population = Population(live.full.agent, len(keep))
    live.index = [live.index[i] for i in keep]
    return live.population.pack(kept), keep


@functools.partial(jax.jit, donate_argnums=0)
def _put_agent(state: AgentState, one: AgentState, p) -> AgentState:
    """`state` (stacked) with agent `p` replaced by `one`, in place."""
    return jax.tree.map(lambda x, y: x.at[p].set(y), state, one)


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

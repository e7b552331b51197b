"""The host loop: act, step the envs, feed the fused device step, account, log, schedule, checkpoint.

One jitted call per vector step (population.Population.step): the host sends the transition
batch and gets back the actions for the next observations, with ε, loss and Q read by name. The
loop body (`_Run._loop`) is that sequence of calls; each piece lives in a module of its own:
slots (per-slot host state and envs), records (episode accounting and stop rules), runlog (CSV
logs, progress, sinks), admission (--max-live starts, compaction), prefetch (the env worker's step
ahead), checkpoint (the saved run state), callbacks, evaluation (evaluations during training, the
best params, the final evaluation, Q's divergence); placement pins the CPU.

A run killed at any moment resumes exactly (`resume`): a checkpoint holds the whole AgentState,
the host state (checkpoint.HostState: records, schedule, each sub-env's replayable snapshot, the
byte length of each log), so a resumed run repeats nothing, loses nothing, and reaches the same
result as an uninterrupted one.
"""

from __future__ import annotations

import contextlib
import math
import signal
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from jaxlander.config import Config, Execution, members, varied
from jaxlander.envs import workerpool
from jaxlander.envs.vector import EnvSpec, failed_sub_env, make_vector_env, snapshot
from jaxlander.errors import Interrupted, TrainingError, warn
from jaxlander.algorithms import registry
from jaxlander.population.vmapped import Population
from jaxlander.runtime import checkpoint, tracking
from jaxlander.runtime.admission import Admission
from jaxlander.runtime.callbacks import EpisodeView, RunView, notify
from jaxlander.runtime.evaluation import Evaluation
from jaxlander.runtime.heartbeat import Heartbeat
from jaxlander.runtime.prefetch import Prefetch
from jaxlander.runtime.records import AgentRecord, StopRules, account, freeze, summary
from jaxlander.runtime.runlog import CsvSink, ProgressBar, RunLog, write_summary
from jaxlander.runtime.schedule import Clock, Schedule
from jaxlander.runtime.slots import EnvStep, Slots
from jaxlander.runtime.tuning import Tuning
from jaxlander.system.lifeline import stop_signals
from jaxlander.system.placement import split_threads

# Every agent is evaluated on the same seeded episodes, whatever population it trained in.
EVAL_SEED = 10_000


@dataclass
class TrainResult:
    """What `train` returns: the config, final stacked state, per-agent records and the summary."""

    config: Config
    spec: EnvSpec
    population: Population
    state: Any  # the stacked state of the run's algorithm (algorithms.protocol)
    agents: list
    summary: dict
    run_dir: Path | None


@contextlib.contextmanager
def _signals_to(run: "_Run"):
    """The stop signals (system/lifeline.py: SIGINT, SIGTERM, SIGUSR2, SIGHUP unless ignored) set a
    flag the loop checks once per vector step (main thread only); one that comes twice is one stop."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame):
        run.stop_signal = signum

    old = {s: signal.signal(s, handler) for s in stop_signals()}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)


class _Run:
    """One training run: its slots, records, logs and schedule, and the loop that advances them."""

    def __init__(
        self,
        config: Config,
        execution: Execution,
        spec: EnvSpec,
        run_dir: Path | None,
        split: bool,
        where,
        callbacks=(),
        track: tracking.Tracking = tracking.Tracking(),
        heartbeat: Heartbeat | None = None,
        trials=None,
    ):
        self.config, self.execution, self.spec, self.run_dir = config, execution, spec, run_dir  # execution: resolved
        self.agent_configs, self.columns = members(config), varied(config)
        self.num_agents, self.n = len(self.agent_configs), config.num_envs
        # trials (api/trials.py's Trials, or None): each agent's config is decided as it starts (runtime/tuning.py)
        program = trials.program(config) if trials is not None else config  # the choices it compiles in
        self.population = Population(
            registry.build(program, spec.obs_dim, spec.num_actions), self.num_agents, devices=execution.devices
        )
        self.records = [AgentRecord(i, m.seeds[0], m) for i, m in enumerate(self.agent_configs)]
        self.rules = StopRules.of(config)
        self.split, self.where = split, where  # where.env_cores: the envs run in EnvWorkers on them
        self.schedule, self.clock = Schedule.of(config, execution.checkpoint_every), Clock()
        self.finished, self.stop_signal = False, None
        self.slots: Slots | None = None  # set by start() or restore(), with the log
        self.log: RunLog | None = None
        self.callbacks, self.track = list(callbacks), track
        self.latest_metrics: dict = {}  # agent -> its latest metrics row, for the callbacks' view
        self.view = RunView(self.records, self.latest_metrics, lambda g: self.slots.params_of(g))
        self.heartbeat = heartbeat if heartbeat is not None else Heartbeat(None)  # None: beats go nowhere
        self.evals = Evaluation(config, self.population, spec, self.records, self.agent_configs, warn, self.heartbeat)
        self.tuning = Tuning(self, trials) if trials is not None else None
        self.admission = Admission(self)
        self.prefetch = Prefetch(self) if where.env_cores and not config.overlap else None

    def _make_envs(self, num_envs: int):
        with self.heartbeat.during("starting"):  # env workers spawn (seconds each under load): a blocking phase
            if self.where.env_cores:
                return workerpool.make(
                    self.spec.make_recipe(), num_envs, self.where.env_cores, self.execution.env_step_timeout
                )
            return make_vector_env(self.spec.make_recipe(), num_envs, self.execution.async_envs)

    # ---- starting ------------------------------------------------------------------------------
    def start(self) -> None:
        c = self.config
        k = min(c.max_live, self.num_agents) if c.max_live else self.num_agents
        envs = self._make_envs(k * self.n)
        for g in range(k if self.tuning is not None else 0):
            self.tuning.configure(g)
        self.clock.restart()
        self.slots = Slots.fresh(self.population, self.agent_configs, k, envs, self.n, c.eps_start)
        self.schedule.waiting = list(range(k, self.num_agents))  # --max-live: they start as slots free
        sink = CsvSink(self.run_dir, self.columns, evals=c.eval_every > 0) if self.run_dir is not None else None
        self.log = RunLog(
            sink, self.columns, tracking.open_sinks(self.track, self.run_dir, self.records, self.columns, resumed=False)
        )
        if self.tuning is not None and self.schedule.waiting and not self._active().all():
            self.admission.start_waiting()  # a trial that failed at its ask leaves its slot to the next

    def restore(self, loaded: checkpoint.Loaded) -> None:
        h = checkpoint.HostState.of(loaded)
        for rec, d in zip(self.records, h.records):
            rec.load_json(d)
        self.schedule.restore(h, [g for g in range(self.num_agents) if g not in h.live and self.records[g].active])
        self.clock.wall_before, self.clock.compile_s, self.finished = h.wall_s, h.compile_s, h.finished
        self.evals.restore(h.arrays)
        if self.tuning is not None:
            self.tuning.restore(h.trials)
        envs = self._make_envs(len(h.live) * self.n)
        self.clock.restart()
        self.slots, same = Slots.restore(self.population, h.live, envs, loaded.state, h.arrays, h.envs, self.n)
        if not same:
            warn(
                f"replaying the envs of {loaded.path.name} did not reproduce their observations: "
                f"{self.config.env_id} is not deterministic, so the resumed run will differ"
            )
        logs = CsvSink(self.run_dir, self.columns, offsets=h.logs) if self.run_dir is not None else None
        sinks = tracking.open_sinks(self.track, self.run_dir, self.records, self.columns, True)  # after the cut
        self.log = RunLog(logs, self.columns, sinks)

    def save_checkpoint(self, finished: bool = False):
        if self.run_dir is None:
            return None
        with self.heartbeat.during("checkpointing"):
            path = checkpoint.save_run(
                self.run_dir,
                self.slots.state_of_all(),
                self.config,
                self.spec,
                _host_state(self, finished),
                keep=self.execution.keep_checkpoints,
                warn=warn,
                progress=self.heartbeat.beat,
            )
        if path is not None:
            notify(self.callbacks, "on_checkpoint", self.view, path)
        return path

    # ---- the loop ------------------------------------------------------------------------------
    def execute(self, progress: bool) -> TrainResult:
        if progress:
            self.log.bar = ProgressBar.of(self.config, self.num_agents, self.view.env_steps, bool(self.columns))
        try:
            if not self.finished:
                with _signals_to(self), split_threads(self.split):
                    self._loop()
                    self.save_checkpoint(finished=True)
                    self.finished = True
        finally:
            self.slots.envs.close()
            self.log.close()
        return _finish(self)

    def _loop(self) -> None:
        s, overlap, beat = self.slots, self.config.overlap, self.heartbeat
        beat.set("training")
        while (active := self._active()).any():
            if self.stop_signal is not None and not getattr(s.envs, "in_flight", False):
                raise Interrupted(self.stop_signal, self.save_checkpoint())
            learned = s.population.learn(s.packed, active) if overlap else None  # learner works during the env step
            if learned is not None:
                s.packed, learned = learned
            try:
                step = s.step_envs(s.actions.reshape(-1) + self.spec.action_start, quiet=self.execution.async_envs)
            except Exception as exc:  # noqa: BLE001 - any error of the user's env ends the run in one line
                raise _env_failure(self, exc) from None
            if not _rewards_finite(self, step, active):
                continue
            call = s.population.observe_act if overlap else s.population.step
            s.packed, out = call(s.packed, s.rows(step), active)  # returns at once; the device works on
            finished = s.tracker.step(step.reward, step.done)  # host bookkeeping overlaps the device step
            s.obs = step.next_obs
            self.schedule.advance(self.n, int(active.sum()))
            out = out.joined(learned)  # waits for the device step
            s.actions, finite = out.actions, out["finite"]
            if self.prefetch is not None and self.prefetch.may(step, finite, active):
                s.envs.step_async(s.actions.reshape(-1) + self.spec.action_start)
            s.eps = out["epsilon"]
            rate, wall = self.clock.tick(int(active.sum()) * self.n), self.clock.wall()
            events = account(self.records, s.index, finished, active, self.n, self.rules, wall)
            if finite.min() < 0.5:  # the common case tested first: one call
                for p in np.flatnonzero(active & (finite < 0.5)):
                    _freeze(self, int(p), "non-finite loss; the step was discarded")
            self._log(events, out, active, rate, wall)
            self.evals.after_step(s, step.reward, out, active, self.log, wall)
            if self.tuning is not None:
                self.tuning.tell_stopped()
            self.admission.after_step()
            self._checkpoint_if_due()
            beat.beat(self.schedule.slot_steps)  # a clock check; a write at most once a second
        if self.tuning is not None:
            self.tuning.tell_stopped()
        self.clock.stop()

    def _active(self) -> np.ndarray:
        """Whether each slot's agent trains: the records decide, the device gets the mask."""
        return np.fromiter((self.records[g].active for g in self.slots.index), bool, len(self.slots.index))

    def _log(self, events, out, stepped: np.ndarray, rate: float, wall: float) -> None:
        """Episode rows and callbacks; metrics rows every --log-every slot steps; the progress bar."""
        s = self.slots
        for ep in events.episodes:
            rec = self.records[ep.agent]
            self.log.episode(rec, ep, float(s.eps[ep.slot]), wall)
            notify(
                self.callbacks,
                "on_episode",
                self.view,
                EpisodeView(rec.index, rec.seed, ep.number, ep.ret, ep.length, ep.env_steps),
            )
        if self.log.bar is not None:
            self.log.progress(int(stepped.sum()) * self.n, self.records, s.index, s.eps, rate)
        if self.schedule.log_due(any(self.records[g].active for g in s.index)):
            for p, g in enumerate(s.index):
                self.latest_metrics[g] = self.log.metrics(self.records[g], out, p, rate, wall)
            self.log.flush()
            notify(self.callbacks, "on_log", self.view)
        if self.callbacks:
            self.view.apply_requests(self.schedule.waiting)

    def _checkpoint_if_due(self) -> None:
        due = self.schedule.slot_steps >= self.schedule.next_checkpoint  # cheap test first
        if due and self.schedule.checkpoint_due(self._active().any()):
            self.save_checkpoint()


def _host_state(run: _Run, finished: bool) -> checkpoint.HostState:
    """What a checkpoint keeps of the run's host side (records, schedule, clock, slots, logs, envs)."""
    return checkpoint.HostState(
        records=[r.to_json() for r in run.records],
        **run.schedule.to_host(),
        wall_s=run.clock.wall(),
        compile_s=run.clock.compile_s,
        finished=finished,
        live=list(run.slots.index),
        logs=run.log.offsets(),
        envs=snapshot(run.slots.envs),
        arrays={**run.slots.host_arrays(), **run.evals.host_arrays()},
        trials=run.tuning.host_state() if run.tuning is not None else None,
    )


def _rewards_finite(run: _Run, step: EnvStep, active: np.ndarray) -> bool:
    """Freeze the agents whose env gave a non-finite reward (one cheap check a step). False:
    skip the rest of this step (none is left training; the next waiting agents start)."""
    if math.isfinite(step.reward.sum()):
        return True
    bad = ~np.isfinite(step.reward).reshape(len(active), run.n).all(axis=1)
    for p in np.flatnonzero(bad & active):
        _freeze(run, int(p), "non-finite reward from its env")
        active[p] = False
    if active.any():
        return True
    if run.schedule.waiting:
        run.admission.start_waiting()  # the envs are at rest: nothing was prefetched
    return False


def _freeze(run: _Run, p: int, reason: str) -> None:
    rec = run.records[run.slots.index[p]]
    if freeze(rec, reason):
        warn(
            f"agent {rec.index} (seed {rec.seed}) diverged at env step {rec.env_steps} ({reason}); "
            f"it is frozen at its last finite state"
        )


def _env_failure(run: _Run, exc: Exception) -> TrainingError:
    """One line naming the env, and the agent, seed and env step of the sub-env that failed."""
    i = failed_sub_env(exc)
    who = ""
    if i is not None:
        rec = run.records[run.slots.index[i // run.n]]
        who = f" of agent {rec.index} (seed {rec.seed}) at its env step {rec.env_steps}"
    kept = "; the last checkpoint is kept" if run.run_dir is not None and checkpoint.checkpoints(run.run_dir) else ""
    if run.execution.async_envs or run.where.env_cores:
        with contextlib.suppress(Exception):
            run.slots.envs.close(terminate=True)
    return TrainingError(f"env {run.config.env_id}{who} failed: {' '.join(str(exc).split())}{kept}")


def _finish(run: _Run) -> TrainResult:
    """The end of a run: the final evaluation, summary.json, and an error if every agent diverged."""
    records, state, wall_train = run.records, run.slots.state_of_all(), run.clock.wall()
    result = summary(
        records,
        run.columns,
        run.evals.final(run.population.params(state), EVAL_SEED),
        {
            "wall_s": wall_train,
            "compile_s": run.clock.compile_s,
            "env_steps_per_s": run.clock.rate(),
            "peak_training_agents": run.schedule.peak_training,
            "devices": run.population.devices(),
            "env_workers": len(run.where.env_cores),
            "cores": run.where.describe(),
            **({"placement": run.where.placement()} if run.where.placement() else {}),
            "precision": run.config.precision,
        },
    )
    if run.run_dir is not None:
        write_summary(run.run_dir, result)
    diverged = [r for r in records if r.diverged_at is not None]
    if diverged and len(diverged) == len(records):
        r = diverged[0]
        raise TrainingError(
            f"training stopped: every agent diverged (agent {r.index}, seed {r.seed}, at env step "
            f"{r.diverged_at}: {r.diverged_reason})"
        )
    return TrainResult(run.config, run.spec, run.population, state, records, result, run.run_dir)

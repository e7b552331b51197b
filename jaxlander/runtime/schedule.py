"""When the loop logs, checkpoints and starts waiting agents, and the run's wall-clock.

Everything is counted in slot steps: each slot's env steps, the loop's vector steps × num_envs
(with --max-live a slot trains several agents one after another, so the furthest agent's count
would not do). A checkpoint saves the schedule (checkpoint.HostState), so a resumed run logs and
checkpoints at the same steps as an uninterrupted one.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from jaxlander.config import Config


@dataclass
class Schedule:
    """The loop's counters and due points."""

    log_every: int
    checkpoint_every: int
    next_log: int
    next_checkpoint: float  # math.inf: no periodic checkpoints
    slot_steps: int = 0
    waiting: list = field(default_factory=list)  # --max-live: agents not started yet, in start order
    peak_training: int = 0  # the most agents trained in one vector step (--max-live caps it)

    @classmethod
    def of(cls, c: Config, checkpoint_every: int) -> "Schedule":
        return cls(c.log_every, checkpoint_every, c.log_every, checkpoint_every if checkpoint_every > 0 else math.inf)

    def advance(self, n: int, training: int) -> None:
        """One vector step of `n` env steps per slot, `training` agents of which trained."""
        self.slot_steps += n
        self.peak_training = max(self.peak_training, training)

    def log_due(self, any_training: bool) -> bool:
        """Metrics rows are due now (every log_every slot steps, and when the last agent stops)."""
        if self.slot_steps >= self.next_log or not any_training:
            self.next_log += self.log_every
            return True
        return False

    def checkpoint_due(self, any_training: bool) -> bool:
        """A periodic checkpoint is due now (the final one is saved by the run's end)."""
        if self.slot_steps >= self.next_checkpoint and any_training:
            while self.next_checkpoint <= self.slot_steps:
                self.next_checkpoint += self.checkpoint_every
            return True
        return False

    def envs_may_run_ahead(self, active: np.ndarray) -> bool:
        """No checkpoint (a snapshot) and no waiting agent's start (a reset) needs the envs at rest
        after this step."""
        return self.slot_steps < self.next_checkpoint and not (self.waiting and not active.all())

    def to_host(self) -> dict:
        """The fields checkpoint.HostState keeps."""
        return {
            "next_log": self.next_log,
            "slot_steps": self.slot_steps,
            "peak_training": self.peak_training,
            "next_checkpoint": None if math.isinf(self.next_checkpoint) else self.next_checkpoint,
            "checkpoint_every": self.checkpoint_every,
        }

    def restore(self, host, waiting: list) -> None:
        """Continue from a checkpoint's HostState; `waiting` are the agents that never started."""
        self.next_log, self.slot_steps, self.peak_training = host.next_log, host.slot_steps, host.peak_training
        self.next_checkpoint = host.next_checkpoint if host.next_checkpoint is not None else math.inf
        if host.checkpoint_every not in (None, self.checkpoint_every):  # resumed with another cadence
            every = self.checkpoint_every
            self.next_checkpoint = (self.slot_steps // every + 1) * every if every > 0 else math.inf
        self.waiting = list(waiting)


class Clock:
    """The run's wall-clock (across resumes) and its env steps per second, from the loop's second
    step on (the first compiles)."""

    def __init__(self, wall_before: float = 0.0):
        self.wall_before = wall_before  # wall-clock seconds of the sessions before a resume
        self.t_start = time.perf_counter()
        self.t0, self.steps, self.compile_s, self.final = None, 0, None, None

    def restart(self) -> None:
        """Start this session's clock now (the envs are made)."""
        self.t_start = time.perf_counter()

    def wall(self) -> float:
        return self.wall_before + time.perf_counter() - self.t_start

    def tick(self, steps: int) -> float:
        """Count a loop step of `steps` env steps (after its device call returned); the rate so far."""
        now = time.perf_counter()
        if self.t0 is None:
            if self.compile_s is None:
                self.compile_s = now - self.t_start
            self.t0 = now
        else:
            self.steps += steps
        return self.steps / max(now - self.t0, 1e-9)

    def stop(self) -> None:
        """The loop ended: freeze the rate (a final checkpoint and the evaluation do not count)."""
        self.final = self.rate()

    def rate(self) -> float | None:
        if self.final is not None:
            return self.final
        return self.steps / max(time.perf_counter() - self.t0, 1e-9) if self.t0 is not None else None

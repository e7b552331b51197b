"""Episode accounting: each agent's record, the stop rules, and what one vector step changes.

A vector step changes the records through `account` (and `freeze` for a diverged agent), which
touch nothing else: no envs, no device, no files. Finished episodes and the slots that stepped go
in; the episodes closed, the agents that solved and the agents that stopped come out, for the logs,
callbacks and the schedule to act on. (The loop also sets an agent's start time, and a callback's
stop request stops an agent as a stop rule would.) `summary` turns the records into summary.json.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from jaxlander.config import Config, relevant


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
    evals: int = 0  # evaluations during training so far (--eval-every)
    eval_mean: float | None = None  # the latest evaluation's mean and std
    eval_std: float | None = None
    best_eval_mean: float | None = None  # the best evaluation so far, and the env step it was at
    best_eval_env_steps: int | None = None
    best_eval_score: float | None = None  # its score (--eval-lcb-z; the mean when 0)
    last100: deque = field(default_factory=lambda: deque(maxlen=100))

    @property
    def mean100(self) -> float | None:
        return float(np.mean(self.last100)) if self.last100 else None

    STATE = (
        "returns",
        "env_steps",
        "active",
        "solved_episode",
        "solved_env_steps",
        "solved_wall_s",
        "started_wall_s",
        "diverged_at",
        "diverged_reason",
        "evals",
        "eval_mean",
        "eval_std",
        "best_eval_mean",
        "best_eval_env_steps",
        "best_eval_score",
    )

    def to_json(self) -> dict:
        return {k: getattr(self, k) for k in self.STATE}

    def load_json(self, d: dict) -> None:
        older = {"started_wall_s": 0.0, "best_eval_score": d.get("best_eval_mean")}  # what older checkpoints lack
        for k in self.STATE:
            setattr(self, k, d[k] if k in d else older[k])
        self.last100 = deque(self.returns[-100:], maxlen=100)


@dataclass(frozen=True)
class StopRules:
    """When an agent stops training."""

    total_steps: int
    max_episodes: int | None
    stop_when_solved: bool
    solved_threshold: float | None  # None: the env has no reward_threshold and none was given
    solved_by: str = "train"  # `eval`: evaluation.Evaluation marks the solve, not the mean-100

    @classmethod
    def of(cls, c: Config) -> "StopRules":
        return cls(c.total_steps, c.max_episodes, c.stop_when_solved, c.solved_threshold, c.solved_by)


class Episode(NamedTuple):
    """An episode that ended: agent, its slot, its number (1-based), the env step it ended at."""

    agent: int
    slot: int
    number: int
    env_steps: int
    ret: float
    length: int


class Events(NamedTuple):
    """What one vector step changed in the records."""

    episodes: list  # Episode, in the order they were closed
    solved: list  # agents that reached the solved threshold
    stopped: list  # agents that stopped (solved, an episode or step limit)


def account(
    records: list, index: list, finished: list, stepped: np.ndarray, n: int, rules: StopRules, wall: float
) -> Events:
    """Close the finished episodes [(sub_env, return, length)] of the slots' agents (`index`: the
    agent of each slot, `n` sub-envs each), count the env steps of the slots that `stepped`, and
    apply the stop rules. An agent stopped earlier in the same step closes no more episodes."""
    episodes, solved = [], []
    was_active = [records[g].active for g in index]
    for i, ret, length in finished:
        p = i // n
        rec = records[index[p]]
        if not rec.active:
            continue
        rec.returns.append(ret)
        rec.last100.append(ret)
        episodes.append(Episode(rec.index, p, len(rec.returns), rec.env_steps + n, ret, length))
        if (
            rules.solved_by == "train"
            and rec.solved_episode is None
            and len(rec.last100) == 100
            and rules.solved_threshold is not None
            and rec.mean100 >= rules.solved_threshold
        ):
            mark_solved(rec, rules, rec.env_steps + n, wall)
            solved.append(rec.index)
        if rules.max_episodes is not None and len(rec.returns) >= rules.max_episodes:
            rec.active = False
    for p, g in enumerate(index):
        if stepped[p]:
            records[g].env_steps += n
            if records[g].env_steps >= rules.total_steps:
                records[g].active = False
    stopped = [g for p, g in enumerate(index) if was_active[p] and not records[g].active]
    return Events(episodes, solved, stopped)


def mark_solved(rec: AgentRecord, rules: StopRules, env_steps: int, wall: float) -> None:
    """Agent `rec` solved at `env_steps` (wall-clock `wall`); it stops if the rules say so."""
    rec.solved_episode, rec.solved_env_steps = len(rec.returns), env_steps
    rec.solved_wall_s = wall - rec.started_wall_s
    if rules.stop_when_solved:
        rec.active = False


def freeze(rec: AgentRecord, reason: str) -> bool:
    """Stop a diverged agent at its last finite state; False if it had stopped already."""
    if not rec.active:
        return False
    rec.active = False
    rec.diverged_at, rec.diverged_reason = rec.env_steps, reason
    return True


def varied_values(rec: AgentRecord, fields) -> list:
    """The agent's value of each varied hyperparameter; empty where it has no effect for it."""
    return [getattr(rec.config, f) if relevant(rec.config, f) else "" for f in fields]


def summary(records: list, columns: list, final_eval, run: dict) -> dict:
    """summary.json: `run` (timings, the peak of agents training at once), totals and one entry per agent.
    final_eval: evaluation.FinalEval (the returns of the params --params selects, and of the final
    params), or None without a final evaluation."""

    def agent(r: AgentRecord) -> dict:
        ev = final_eval.returns[r.index] if final_eval is not None else None
        return {
            "agent": r.index,
            "seed": r.seed,
            **dict(zip(columns, varied_values(r, columns))),
            "episodes": len(r.returns),
            "env_steps": r.env_steps,
            "solved_episode": r.solved_episode,
            "solved_env_steps": r.solved_env_steps,
            "solved_wall_s": r.solved_wall_s,
            "started_wall_s": r.started_wall_s,
            "final_mean100": r.mean100,
            "diverged_at": r.diverged_at,
            "eval_mean": float(np.mean(ev)) if ev is not None else None,
            "eval_std": float(np.std(ev)) if ev is not None else None,
            "eval_params": final_eval.sources[r.index] if final_eval is not None else None,
            "final_eval_mean": float(np.mean(final_eval.final[r.index])) if final_eval is not None else None,
            "best_eval_mean": r.best_eval_mean,
            "best_eval_env_steps": r.best_eval_env_steps,
        }

    return {
        **run,
        "env_steps": int(sum(r.env_steps for r in records)),
        "varied": columns,
        "agents": [agent(r) for r in records],
    }

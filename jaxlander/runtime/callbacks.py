"""User code called during training: `train(config, callbacks=[...])`.

A callback subclasses `Callback` and overrides any of its hooks. Each hook gets a `RunView`, a
read-only view of the run (every agent's progress, its latest metrics and, on request, a host copy
of its current params), and may ask the run or one agent to stop through it. Hooks run at
deterministic points of the loop (after the episode accounting of a vector step, after a metrics
row, after a checkpoint), and a stop takes effect as the stop rules do, so a run with a callback
that stops agents still resumes exactly.
"""

from __future__ import annotations

from pathlib import Path
from types import MappingProxyType
from typing import NamedTuple


class AgentView(NamedTuple):
    """One agent's progress, as the run's records hold it."""

    agent: int
    seed: int
    episodes: int
    env_steps: int
    mean100: float | None
    training: bool
    solved_episode: int | None
    metrics: object  # its latest metrics.csv row (a read-only mapping), or None before the first


class EpisodeView(NamedTuple):
    """An episode that just ended."""

    agent: int
    seed: int
    episode: int
    ret: float
    length: int
    env_steps: int


class RunView:
    """Read-only view of a run for callbacks, with the two requests a callback may make."""

    def __init__(self, records, latest_metrics: dict, params_of=None):
        self._records, self._metrics, self._params_of = records, latest_metrics, params_of
        self.stop_requested = False
        self.agents_to_stop: set = set()

    @property
    def agents(self) -> list:
        return [
            AgentView(
                r.index,
                r.seed,
                len(r.returns),
                r.env_steps,
                r.mean100,
                r.active,
                r.solved_episode,
                MappingProxyType(self._metrics[r.index]) if r.index in self._metrics else None,
            )
            for r in self._records
        ]

    @property
    def env_steps(self) -> int:
        """Env steps of all agents together."""
        return sum(r.env_steps for r in self._records)

    def params(self, agent: int):
        """Agent `agent`'s current Q-network params (what `Agent.q_values` takes), copied to the
        host: a snapshot that later training steps do not change, and reading it changes nothing."""
        if self._params_of is None:
            raise RuntimeError("this RunView has no params (it is not attached to a training run)")
        if not 0 <= agent < len(self._records):
            raise IndexError(f"the run has agents 0 to {len(self._records) - 1}, not {agent}")
        return self._params_of(int(agent))

    def stop(self) -> None:
        """Stop every agent after this vector step; the run then finishes as usual."""
        self.stop_requested = True

    def stop_agent(self, agent: int) -> None:
        """Stop agent `agent` after this vector step."""
        self.agents_to_stop.add(int(agent))

    def apply_requests(self, waiting: list) -> None:
        """Stop the agents asked for since the last call (every agent after `stop()`) and clear the
        requests; an agent still `waiting` for a slot (--max-live) is taken off that list."""
        stop = set(range(len(self._records))) if self.stop_requested else set(self.agents_to_stop)
        for g in stop:
            self._records[g].active = False
            if g in waiting:
                waiting.remove(g)
        self.stop_requested, self.agents_to_stop = False, set()


class Callback:
    """Override any hook; the defaults do nothing."""

    def on_episode(self, run: RunView, episode: EpisodeView) -> None:
        """An episode of an agent ended (called once per episode, in the logs' order)."""

    def on_log(self, run: RunView) -> None:
        """A metrics row of every live agent was just written (each `--log-every` env steps)."""

    def on_checkpoint(self, run: RunView, path: Path) -> None:
        """A checkpoint was saved to `path`."""


def notify(callbacks, hook: str, view: RunView, *args) -> None:
    """Call `hook` of each callback that has it (duck typing: a subclass of Callback is not required)."""
    for cb in callbacks:
        fn = getattr(cb, hook, None)
        if fn is not None:
            fn(view, *args)

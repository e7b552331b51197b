"""The divergence watch's cost per vector step (`Evaluation._watch`): 30,000 calls of 6 slots out of
25 agents (the report study's shard: 19 agents waiting under --max-live), synthetic rewards and
Q-values, on whatever core it is given.

    taskset -c 0 python benchmarks/watch.py
"""

from __future__ import annotations

import time
from types import SimpleNamespace

import numpy as np

from jaxlander.runtime.evaluation import Evaluation

CALLS, SLOTS, AGENTS = 30_000, 6, 25


def watch(gamma: float = 0.99) -> Evaluation:
    """An Evaluation with only what `_watch` reads (no population, no evaluations during training)."""
    ev = Evaluation.__new__(Evaluation)
    ev.records = [SimpleNamespace(seed=i, env_steps=0) for i in range(AGENTS)]
    ev.warn = print
    ev.horizon = np.full(AGENTS, 10.0 / (1.0 - gamma))
    ev.max_reward, ev.warned = np.zeros(AGENTS), np.zeros(AGENTS, bool)
    ev.limit = ev._limits()
    return ev


def main() -> None:
    rng = np.random.default_rng(0)
    rewards, q = rng.standard_normal((CALLS, SLOTS)) * 5, rng.standard_normal((CALLS, SLOTS)).astype(np.float32) * 50
    index, stepped = list(range(SLOTS)), np.ones(SLOTS, bool)
    for rep in range(3):
        ev = watch()
        t = time.perf_counter()
        for i in range(CALLS):
            ev._watch(index, rewards[i], q[i], stepped)
        us = (time.perf_counter() - t) / CALLS * 1e6
        print(f"repeat {rep + 1}: {us:.2f} us per call; max|r| of the slots {ev.max_reward[:SLOTS].round(2).tolist()}")


if __name__ == "__main__":
    main()

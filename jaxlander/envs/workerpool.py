"""Several env worker processes presented to the training loop as one vector env (`--env-workers K`).

Worker i steps a contiguous slice of the sub-envs (all agents' sub-envs in one flat range, so a
slice may hold parts of several agents). A step hands each worker its slice of the actions, and
collects them in order: the workers step at once, so a step costs the slowest slice plus K
spin-waited hand-overs (~10 µs each). Each sub-env keeps its global index (`env_index`), so
errors name the same sub-env, hence the same agent and seed, as with one worker, and every
result is bitwise one worker's: the sub-envs, their seeds and their order are the same. Resets,
snapshots and restores go to the workers one after another (they are rare).
"""

from __future__ import annotations

import re

import gymnasium as gym
import numpy as np

from jaxlander.envs.envworker import EnvStepTimeout, EnvWorker


def slices(num_envs: int, k: int) -> list:
    """K contiguous, nearly equal slices of range(num_envs), the larger ones first."""
    sizes = [num_envs // k + (i < num_envs % k) for i in range(k)]
    starts = np.cumsum([0] + sizes[:-1])
    return [slice(int(a), int(a) + n) for a, n in zip(starts, sizes)]


def merge_infos(parts: list, sizes: list) -> dict:
    """One vector-env info dict of per-worker ones (gymnasium's layout: each key an array over the
    sub-envs, `_key` its mask; nested dicts alike). A worker without a key gets zeros / None."""
    total, out = sum(sizes), {}
    keys = list(dict.fromkeys(k for p in parts for k in p))
    for key in keys:
        vals = [p.get(key) for p in parts]
        if any(isinstance(v, dict) for v in vals):
            out[key] = merge_infos([v if isinstance(v, dict) else {} for v in vals], sizes)
            continue
        ref = np.asarray(next(v for v in vals if v is not None))
        arr = np.full(total, None, object) if ref.dtype == object else np.zeros((total,) + ref.shape[1:], ref.dtype)
        pos = 0
        for v, n in zip(vals, sizes):
            if v is not None:
                arr[pos : pos + n] = v
            pos += n
        out[key] = arr
    return out


def make(env_id, num_envs: int, cores, timeout: float | None = None):
    """The env workers of `num_envs` sub-envs on `cores` (one per core, at most one per sub-env):
    an EnvWorker for one, EnvWorkers for several."""
    if len(cores) == 1 or num_envs == 1:
        return EnvWorker(env_id, num_envs, core=cores[0], timeout=timeout)
    return EnvWorkers(env_id, num_envs, cores, timeout=timeout)


class EnvWorkers(gym.vector.VectorEnv):
    """`num_envs` sub-envs of `env_id` over one EnvWorker per entry of `cores` (None: unpinned),
    at most one per sub-env; a VectorEnv like a single EnvWorker."""

    def __init__(self, env_id, num_envs: int, cores, timeout: float | None = None, **make_kwargs):
        k = min(len(cores), num_envs)
        self.slices = slices(num_envs, k)
        self.workers = []
        try:
            for core, sl in zip(cores, self.slices):
                worker = EnvWorker(env_id, sl.stop - sl.start, core=core, timeout=timeout, **make_kwargs)
                self.workers.append(worker)
                worker.set_attr("env_index", list(range(sl.start, sl.stop)))  # errors name the global index
        except BaseException:
            self.close(terminate=True)
            raise
        first = self.workers[0]
        self.single_observation_space, self.single_action_space = (
            first.single_observation_space,
            first.single_action_space,
        )
        self.metadata, self.render_mode, self.spec, self.closed = dict(first.metadata), first.render_mode, None, False
        self.num_envs = num_envs
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space, num_envs)
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, num_envs)

    @property
    def sizes(self) -> list:
        return [sl.stop - sl.start for sl in self.slices]

    def step(self, actions):
        self.step_async(actions)
        return self.step_wait()

    def step_async(self, actions) -> None:
        for worker, sl in zip(self.workers, self.slices):
            worker.step_async(np.asarray(actions)[sl])

    def step_wait(self):
        """Every worker's results, joined; the first error is raised once all have answered."""
        results, error = [], None
        for worker, sl in zip(self.workers, self.slices):
            try:
                results.append(worker.step_wait())
            except EnvStepTimeout as exc:  # its header names the local index: make it global
                error = error or EnvStepTimeout(
                    re.sub(r"^sub-env (\d+)", lambda m: f"sub-env {int(m[1]) + sl.start}", str(exc))
                )
            except Exception as exc:  # noqa: BLE001 - re-raised below, after the others are collected
                error = error or exc
        if error is not None:
            raise error
        obs, rew, term, trunc, infos = zip(*results)
        return (
            np.concatenate(obs),
            np.concatenate(rew),
            np.concatenate(term),
            np.concatenate(trunc),
            merge_infos(list(infos), self.sizes),
        )

    @property
    def in_flight(self) -> bool:
        return any(w.in_flight for w in self.workers)

    def reset(self, *, seed=None, options=None):
        seeds = [seed + i for i in range(self.num_envs)] if isinstance(seed, int) else seed
        parts = [
            w.reset(seed=None if seeds is None else list(seeds[sl]), options=options)
            for w, sl in zip(self.workers, self.slices)
        ]
        return np.concatenate([o for o, _ in parts]), merge_infos([i for _, i in parts], self.sizes)

    def call(self, name: str, *args, **kwargs):
        return tuple(r for w in self.workers for r in w.call(name, *args, **kwargs))

    def get_attr(self, name: str):
        return tuple(r for w in self.workers for r in w.get_attr(name))

    def set_attr(self, name: str, values):
        for w, sl in zip(self.workers, self.slices):
            w.set_attr(name, list(values)[sl] if isinstance(values, (list, tuple)) else values)

    def close(self, **kwargs):
        """Close every worker (at once with terminate=True)."""
        for w in self.workers:
            w.close(**kwargs)
        self.closed = True

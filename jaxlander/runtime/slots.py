"""The per-slot state of a training population: which agent each slot of the vmapped program holds,
its sub-envs and their host arrays, and the slots' agent states on the device.

A slot is one agent's place in the program: `n` sub-envs of the vector env, their current
observations, the pending actions, ε, and each sub-env's running episode return and length.
Whether a slot's agent trains is its record's (records.AgentRecord.active), read fresh each step.
Agents outside the program (stopped and compacted away, or waiting for a slot
under --max-live) are parked as unstacked states. Compaction (`take`), a waiting agent's start
(`put`) and a checkpoint's restore (`Slots.restore`) are each one call here, and work with every
env placement: `take` rebuilds the kept sub-envs in new envs from their replayable snapshots
(envs.Replayable), which in-process, async and env-worker envs all support.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import gymnasium as gym
import jax
import numpy as np

from jaxlander import replay
from jaxlander.envs import vector as envs_lib
from jaxlander.envs.vector import EpisodeTracker
from jaxlander.population.vmapped import Population, member, put_member, stack


class EnvStep(NamedTuple):
    """One vector-env step of every sub-env (num_slots * n of them), as the env returned it."""

    next_obs: np.ndarray
    reward: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    info: dict
    done: np.ndarray  # terminated | truncated

    @classmethod
    def of(cls, next_obs, reward, terminated, truncated, info) -> "EnvStep":
        """What a vector env's `step` returns, with `done` computed once."""
        return cls(next_obs, reward, terminated, truncated, info, terminated | truncated)


class Slots:
    """Per-slot host arrays, envs and device states of the agents in the vmapped program."""

    def __init__(
        self,
        full: Population,
        index: list,
        envs,
        packed,
        obs,
        actions,
        eps,
        n: int,
        population: Population | None = None,
    ):
        self.full = full  # the Population of every agent (its Agent builds the smaller ones)
        if population is None:
            population = (
                full if len(index) == full.num_agents else Population(full.algorithm, len(index), full.max_devices)
            )
        self.population = population  # the program of the agents in the slots
        self.index = list(index)  # global agent index of each slot
        self.envs, self.packed, self.n = envs, packed, n
        self.obs, self.actions = np.asarray(obs), np.asarray(actions)  # (slots*n, obs_dim), (slots, n)
        self.eps = np.asarray(eps)  # (slots,) ε of each slot's last actions
        self.tracker = EpisodeTracker(len(index) * n)
        self.parked: dict = {}  # global index -> unstacked AgentState of an agent outside the program

    @classmethod
    def fresh(cls, full: Population, members: list, k: int, envs, n: int, eps_start: float) -> "Slots":
        """The first `k` of `members` (config.members) in the slots, from their initial states and
        freshly seeded envs, with their first actions taken; the others parked until a slot frees."""
        obs, _ = envs.reset(seed=envs_lib.env_seeds([m.seeds[0] for m in members[:k]], n))
        live = full if k == full.num_agents else Population(full.algorithm, k, full.max_devices)
        packed, actions = live.act(live.pack(full.init_members(members[:k])), obs.reshape(k, n, -1))
        slots = cls(full, list(range(k)), envs, packed, obs, actions, np.full(k, eps_start), n, population=live)
        for g in range(k, len(members)):
            slots.parked[g] = member(full.init_members([members[g]]), 0)
        return slots

    @classmethod
    def restore(cls, full: Population, index: list, envs, state, arrays: dict, snapshots: list, n: int):
        """The slots a checkpoint saved: `state` holds every agent (stacked, global order),
        `arrays` the host arrays of `host_arrays`; the envs are rebuilt from `snapshots`.
        Returns (slots, whether the replayed envs reproduced the saved observations)."""
        slots = cls(full, index, envs, None, arrays["obs"], arrays["actions"], arrays["eps"], n)
        replayed = envs_lib.restore(envs, snapshots)
        slots.parked = {g: member(state, g) for g in range(full.num_agents) if g not in index}
        if slots.parked:
            state = stack([member(state, g) for g in index])
        slots.packed = slots.population.pack(state)
        slots.tracker.returns, slots.tracker.lengths = arrays["tracker_returns"], arrays["tracker_lengths"]
        return slots, np.array_equal(replayed, arrays["obs"])

    def host_arrays(self) -> dict:
        """What a checkpoint saves of the slots' host state (see `restore`)."""
        return {
            "obs": np.asarray(self.obs),
            "actions": np.asarray(self.actions),
            "eps": np.asarray(self.eps),
            "tracker_returns": self.tracker.returns,
            "tracker_lengths": self.tracker.lengths,
        }

    def state_of_all(self):
        """The stacked AgentState of every agent, in global order."""
        state = self.population.unpack(self.packed)
        if not self.parked:
            return state
        per_agent = dict(self.parked)
        per_agent.update({g: member(state, i) for i, g in enumerate(self.index)})
        return stack([per_agent[g] for g in range(len(per_agent))])

    def params_of(self, g: int):
        """Agent `g`'s current flat params (num_params,) as a host numpy copy (the device arrays are
        donated to the next step, so a caller keeps a copy, never a view)."""
        if g in self.parked:
            params = self.population.params(self.parked[g])
        else:  # the params only, not the agent's whole buffer
            params = member(self.population.params(self.population.unpack(self.packed)), self.index.index(g))
        return jax.tree.map(lambda x: np.array(x, copy=True), params)

    def step_envs(self, actions: np.ndarray, quiet: bool = False) -> EnvStep:
        """Step every sub-env with `actions`, or collect the step already started with them
        (`envs.step_async`). quiet: silence gymnasium's log of a worker's traceback (it re-raises)."""
        level = gym.logger.min_level
        try:
            if quiet:
                gym.logger.min_level = gym.logger.ERROR + 10  # above ERROR: silent
            if getattr(self.envs, "in_flight", False):
                return EnvStep.of(*self.envs.step_wait())
            return EnvStep.of(*self.envs.step(actions))
        finally:
            gym.logger.min_level = level

    def rows(self, step: EnvStep) -> np.ndarray:
        """The device step's input (slots, n, ...) for `step`, taken with the pending actions: what
        `host_rows` makes of the step's Transition (next_obs the true one where an episode ended),
        written column by column into one array, with no intermediate copies (this runs every step)."""
        d = self.obs.shape[-1]
        w = replay.row_width(d)
        rows = np.empty((len(self.obs), w + 1 + d), np.float32)
        rows[:, :d] = self.obs
        rows[:, d] = self.actions.reshape(-1)
        rows[:, d + 1] = step.reward
        rows[:, d + 2 : 2 * d + 2] = step.next_obs
        rows[:, 2 * d + 2] = step.terminated
        rows[:, w] = step.done
        rows[:, w + 1 :] = step.next_obs
        if step.done.any():
            for i in np.flatnonzero(step.done):
                rows[i, d + 2 : 2 * d + 2] = step.info["final_obs"][i]
        return rows.reshape(len(self.index), self.n, -1)

    def take(self, keep: np.ndarray, make_envs: Callable[[int], object]) -> None:
        """Keep only slots `keep` (sorted local indices): park the others' states, shrink the
        program, and move the kept sub-envs, mid-episode, into new envs from `make_envs`."""
        state = self.population.unpack(self.packed)
        kept = set(keep.tolist())
        for i in set(range(len(self.index))) - kept:
            self.parked[self.index[i]] = member(state, i)
        state = stack([member(state, int(i)) for i in keep])
        del self.packed
        snapshots = envs_lib.snapshot(self.envs)
        n = self.n
        self.envs.close()
        self.envs = make_envs(len(keep) * n)
        envs_lib.restore(self.envs, [snapshots[int(i) * n + j] for i in keep for j in range(n)])
        self.population = Population(self.full.algorithm, len(keep), self.full.max_devices)
        self.packed = self.population.pack(state)
        self.index = [self.index[int(i)] for i in keep]
        sub = lambda x: x.reshape((-1, n) + x.shape[1:])[keep].reshape((-1,) + x.shape[1:])
        self.obs, self.actions, self.eps = sub(self.obs), self.actions[keep], self.eps[keep]
        self.tracker.returns, self.tracker.lengths = sub(self.tracker.returns), sub(self.tracker.lengths)

    def put(self, p: int, g: int, seed: int, eps: float, solo: Population) -> None:
        """Start waiting agent `g` in slot `p` (whose agent is parked) from its initial state and
        freshly seeded sub-envs, its first actions from `solo` (a Population of one), exactly as
        when it trains alone. The envs must be at rest."""
        n = self.n
        state = self.population.unpack(self.packed)
        self.parked[self.index[p]] = member(state, p)
        obs = envs_lib.restart(self.envs, p * n, envs_lib.env_seeds([seed], n))
        one, actions = solo.act(solo.pack(stack([self.parked.pop(g)])), obs[None])
        self.packed = self.population.pack(put_member(state, member(solo.unpack(one), 0), p))
        self.index[p] = g
        self.obs, self.eps = np.array(self.obs), np.array(self.eps)  # writable copies
        self.obs[p * n : (p + 1) * n] = obs
        self.actions = np.array(self.actions)
        self.actions[p] = np.asarray(actions)[0]
        self.eps[p] = eps
        self.tracker.returns[p * n : (p + 1) * n] = 0.0
        self.tracker.lengths[p * n : (p + 1) * n] = 0

"""Host side: Gymnasium vector envs, autoreset handling, transition batches and episode stats.

We rely on Gymnasium's SAME_STEP autoreset: when a sub-env's episode ends, `step` returns the
first observation of the next episode and puts the true last observation in
`info["final_obs"]`. Every step is then one valid transition, and none spans an episode boundary.
"""

from __future__ import annotations

import copy
import re
import signal
from dataclasses import dataclass, field

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode
from gymnasium.vector.async_vector_env import _async_worker

from jaxlander.envs.recipe import EnvRecipe
from jaxlander.errors import EnvError, SubEnvError


@dataclass(frozen=True)
class EnvSpec:
    """What the agent needs to know about an env."""

    env_id: str
    obs_dim: int
    num_actions: int
    action_start: int  # Discrete(n, start): actions sent to the env are agent actions + start
    recipe: EnvRecipe | None = field(default=None, compare=False)
    """How to make the env (None: gym.make(env_id)); not saved in checkpoints: the config holds it."""
    reward_threshold: float | None = field(default=None, compare=False)
    """The env's own `spec.reward_threshold` (None where it has none)."""

    def make_recipe(self) -> EnvRecipe:
        return self.recipe if self.recipe is not None else EnvRecipe(self.env_id)


def as_recipe(env) -> EnvRecipe:
    """An EnvRecipe, from an env id or a recipe."""
    return env if isinstance(env, EnvRecipe) else EnvRecipe(str(env))


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


def check_env(env) -> EnvSpec:
    """The spec of `env` (an id or an EnvRecipe), or EnvError if it is unknown, cannot be made or is
    not flat-Box -> Discrete."""
    recipe = as_recipe(env)
    env_id = recipe.env_id
    env = recipe.checked_make()
    try:
        obs_space, act_space = env.observation_space, env.action_space
        threshold = getattr(env.spec, "reward_threshold", None) if env.spec is not None else None
    finally:
        env.close()
    if not isinstance(act_space, gym.spaces.Discrete):
        raise EnvError(f"env {env_id!r} has action space {act_space}; jaxlander needs a Discrete action space")
    if not isinstance(obs_space, gym.spaces.Box) or len(obs_space.shape) != 1:
        raise EnvError(
            f"env {env_id!r} has observation space {obs_space}; jaxlander needs a flat (1-D) Box observation"
        )
    return EnvSpec(
        env_id,
        int(obs_space.shape[0]),
        int(act_space.n),
        int(act_space.start),
        recipe,
        None if threshold is None else float(threshold),
    )


def failed_sub_env(exc: BaseException) -> int | None:
    """The index of the sub-env a SubEnvError (possibly re-raised by an async worker) names."""
    m = re.match(r"sub-env (\d+)", str(exc))
    return int(m.group(1)) if m else None


class Replayable(gym.Wrapper):
    """Keeps what rebuilds this env's exact state: the seed or RNG state its current episode was
    reset from, and the actions taken since. Box2D and classic-control physics are deterministic,
    so replaying them restores the episode mid-way (a resumed run continues it bit for bit).
    Errors from the env are re-raised as SubEnvError naming this sub-env."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self.env_index = -1
        self.pending = None
        self._seed = None
        self._rng_state = None
        self._actions: list = []

    def _guard(self, fn, *args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except SubEnvError:
            raise
        except Exception as exc:
            name = self.env.spec.id if self.env.spec is not None else type(self.env.unwrapped).__name__
            raise SubEnvError(
                f"sub-env {self.env_index} ({name}) raised {type(exc).__name__}: {' '.join(str(exc).split())}"
            ) from exc

    def reset(self, *, seed=None, options=None):
        self._rng_state = None if seed is not None else copy.deepcopy(self.env.unwrapped.np_random.bit_generator.state)
        self._seed, self._actions = seed, []
        return self._guard(self.env.reset, seed=seed, options=options)

    def step(self, action):
        self._actions.append(int(action))
        return self._guard(self.env.step, action)

    def snapshot(self) -> dict:
        """JSON-able: how to rebuild the current episode up to now."""
        return {"seed": self._seed, "rng_state": self._rng_state, "actions": list(self._actions)}

    def restore_pending(self):
        """Rebuild the episode of the snapshot in `self.pending` (set per sub-env with
        `set_attr`); returns the observation it is at, or None (unchanged) without a snapshot."""
        snap, self.pending = self.pending, None
        if snap is None:
            return None
        if snap["seed"] is None:
            self.env.unwrapped.np_random.bit_generator.state = snap["rng_state"]
        obs, _ = self.reset(seed=snap["seed"])
        for a in snap["actions"]:
            obs, *_ = self.step(a)
        return obs


def make_vector_env(env, num_envs: int, async_envs: bool = False, **make_kwargs) -> gym.vector.VectorEnv:
    """A vector env of `num_envs` sub-envs of `env` (an id or an EnvRecipe) with SAME_STEP autoreset
    (asserted), each wrapped in Replayable. `make_kwargs` are added to the recipe's kwargs."""
    recipe = as_recipe(env)
    env_id = recipe.env_id
    recipe.prepare()  # its imports, here: a missing module is one line, not a traceback from a sub-env
    mode = "async" if async_envs else "sync"
    vector_kwargs = {"autoreset_mode": AutoresetMode.SAME_STEP}
    if async_envs:  # forking a process that runs JAX's threads can deadlock; spawn fresh workers
        vector_kwargs.update(context="spawn", worker=_deaf_worker)
    if recipe.fn is not None:  # a user function: no registry entry, so make_vec cannot build it
        make_one = _SubEnv(recipe, make_kwargs)
        cls = gym.vector.AsyncVectorEnv if async_envs else gym.vector.SyncVectorEnv
        envs = cls([make_one] * num_envs, **vector_kwargs)
    else:
        envs = gym.make_vec(
            env_id,
            num_envs=num_envs,
            vectorization_mode=mode,
            vector_kwargs=vector_kwargs,
            wrappers=[Replayable],
            **{**recipe.make_kwargs, **make_kwargs},
        )
    if envs.metadata.get("autoreset_mode") != AutoresetMode.SAME_STEP:
        envs.close()
        raise EnvError(f"vector env for {env_id!r} does not use SAME_STEP autoreset")
    envs.set_attr("env_index", list(range(num_envs)))
    return envs


# The signals a run stops on (system/lifeline.py's stop signals), which a sub-env's worker ignores.
_STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGUSR2, signal.SIGHUP)


def _deaf_worker(*args) -> None:
    """AsyncVectorEnv's worker, deaf to the stop signals. A signal to the whole process group
    (Ctrl-C, a closed terminal, a scheduler's SIGTERM) then reaches the run alone: it saves a
    checkpoint, which snapshots the sub-envs through these workers, and closes them. A worker whose
    run dies reads the end of its pipe and exits."""
    for s in _STOP_SIGNALS:
        signal.signal(s, signal.SIG_IGN)
    _async_worker(*args)


class _SubEnv:
    """A picklable thunk (AsyncVectorEnv's workers): one Replayable sub-env of `recipe`."""

    def __init__(self, recipe: EnvRecipe, extra: dict):
        self.recipe, self.extra = recipe, extra

    def __call__(self) -> gym.Env:
        return Replayable(self.recipe.make(**self.extra))


def snapshot(envs: gym.vector.VectorEnv) -> list:
    """Every sub-env's Replayable snapshot."""
    return list(envs.call("snapshot"))


def restore(envs: gym.vector.VectorEnv, snapshots: list) -> np.ndarray:
    """Rebuild every sub-env from its snapshot; returns the stacked observations (num_envs, obs_dim)."""
    envs.set_attr("pending", list(snapshots))
    return np.stack([np.asarray(o, np.float32) for o in envs.call("restore_pending")])


def restart(envs: gym.vector.VectorEnv, first: int, seeds: list) -> np.ndarray:
    """Reset sub-envs first, first+1, ... from `seeds` (one each) as if freshly made; the others are
    left as they are. Returns the new observations (len(seeds), obs_dim)."""
    fresh = {first + j: {"seed": int(s), "rng_state": None, "actions": []} for j, s in enumerate(seeds)}
    envs.set_attr("pending", [fresh.get(i) for i in range(envs.num_envs)])
    obs = envs.call("restore_pending")
    return np.stack([np.asarray(obs[first + j], np.float32) for j in range(len(seeds))])


def env_seeds(seeds, num_envs: int, stream: int = 0) -> list[int]:
    """Reset seeds for sub-env j of agent `seeds[i]`, flattened agent-major.

    Each depends only on (agent seed, j, stream), so an agent's envs are the same whether it trains
    alone or in a population. `stream` separates training (0) from evaluation (1).
    """
    return [
        int(np.random.SeedSequence([int(s), j, stream]).generate_state(1)[0]) for s in seeds for j in range(num_envs)
    ]


def true_next_obs(next_obs: np.ndarray, done: np.ndarray, info: dict) -> np.ndarray:
    """The observation each transition really ended in: `final_obs` where an episode ended."""
    if not done.any():
        return next_obs
    fixed = next_obs.copy()
    for i in np.flatnonzero(done):
        fixed[i] = info["final_obs"][i]
    return fixed


class EpisodeTracker:
    """Running return and length of each sub-env's unfinished episode."""

    def __init__(self, num_envs: int):
        self.returns = np.zeros(num_envs, np.float64)
        self.lengths = np.zeros(num_envs, np.int64)

    def step(self, rewards: np.ndarray, done: np.ndarray):
        """Add one step; return [(sub_env, return, length)] for the episodes that ended."""
        self.returns += rewards
        self.lengths += 1
        if not done.any():
            return []
        finished = [(int(i), float(self.returns[i]), int(self.lengths[i])) for i in np.flatnonzero(done)]
        self.returns[done] = 0.0
        self.lengths[done] = 0
        return finished

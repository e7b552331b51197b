"""Episodes played by fixed params: greedy or ε-greedy evaluation of trained agents, and a video."""

from __future__ import annotations

import math
import warnings

import jax
import jax.numpy as jnp
import numpy as np

from jaxlander.config.programs import program_key
from jaxlander.envs.vector import EnvSpec, env_seeds, make_vector_env
from jaxlander.errors import MissingDependency
from jaxlander.learn import exploration
from jaxlander.population.vmapped import Population

EVAL_ENVS_PER_AGENT = 10


def evaluate(
    population: Population,
    params,
    spec: EnvSpec,
    episodes: int,
    seed: int = 0,
    epsilon: float = 0.0,
    envs_per_agent: int = EVAL_ENVS_PER_AGENT,
    agent_seeds=None,
    stream: int = 1,
    act=None,
    beat=None,
) -> np.ndarray:
    """Returns (P, episodes) float: the return of each evaluation episode of each of P agents.

    `params` is stacked over agents. Every agent plays the same seeded start states; each sub-env
    plays a fixed quota of episodes, so short episodes are not over-represented. A sub-env that has
    played its quota stops stepping (a vector env would step it on to the slowest one's end); the
    others autoreset as the vector env does, so the returns are the same.

    agent_seeds (one per agent) and `stream` give each agent start states of its own (the
    evaluations during training); act: a jitted `make_eval_act(population)`, kept to compile once;
    beat(): called each step (the run's heartbeat: a long final evaluation is not silent).
    """
    num_agents = jax.tree.leaves(params)[0].shape[0]
    m = max(1, min(episodes, envs_per_agent))
    quota = np.array([episodes // m + (j < episodes % m) for j in range(m)])
    envs = make_vector_env(spec.make_recipe(), num_agents * m)
    key = jax.random.PRNGKey(seed)
    act = act or make_eval_act(population)
    try:
        starts = agent_seeds if agent_seeds is not None else [seed] * num_agents
        obs, _ = envs.reset(seed=env_seeds(starts, m, stream=stream))
        obs = np.array(obs)
        subs = envs.envs  # stepped one by one: only those with episodes left
        left = np.tile(quota, num_agents)
        returns = [[] for _ in range(num_agents * m)]
        running = np.zeros(num_agents * m)
        while left.any():
            if beat is not None:
                beat()
            k = key
            if epsilon:  # greedy actions do not read the key: no split per step (a dispatch each)
                key, k = jax.random.split(key)
            actions = np.asarray(act(params, obs.reshape(num_agents, m, -1), k, epsilon)).reshape(-1)
            for i in np.flatnonzero(left):
                o, reward, term, trunc, _ = subs[i].step(actions[i] + spec.action_start)
                running[i] += reward
                if term or trunc:
                    returns[i].append(running[i])
                    running[i], left[i] = 0.0, left[i] - 1
                    if left[i]:
                        o, _ = subs[i].reset()
                obs[i] = o
    finally:
        envs.close()
    return np.array([[r for j in range(m) for r in returns[p * m + j]] for p in range(num_agents)])


def make_eval_act(population: Population):
    """act(params (P, ...), obs (P, M, obs_dim), key, epsilon) -> (P, M) ε-greedy actions, jitted."""
    q_values = population.algorithm.q_values

    @jax.jit
    def act(params, obs, key, epsilon):
        q = jax.vmap(q_values)(params, obs)
        return exploration.epsilon_greedy(key, q, epsilon)

    return act


def summarize(returns: np.ndarray) -> dict:
    """Mean, std, min, max and count of a 1-D array of episode returns."""
    return {
        "mean": float(np.mean(returns)),
        "std": float(np.std(returns)),
        "min": float(np.min(returns)),
        "max": float(np.max(returns)),
        "episodes": int(len(returns)),
    }


def evaluate_policies(policies, episodes: int, seed: int = 0, epsilon: float = 0.0) -> np.ndarray:
    """`evaluate` of trained.Policy objects of one run (the same env), vmapped together: those of
    one program at a time where the run's agents train as several (config/programs.py), each on
    the same start states. Returns (len(policies), episodes) in the order of `policies`."""
    groups: dict = {}
    for i, p in enumerate(policies):
        groups.setdefault(program_key(p.config), []).append(i)
    returns = [None] * len(policies)
    for own in groups.values():
        group = [policies[i] for i in own]
        params = jax.tree.map(lambda *x: jnp.stack(x), *[p.params for p in group])
        population = Population(group[0].algorithm, len(group))
        found = evaluate(population, params, policies[0].spec, episodes, seed=seed, epsilon=epsilon)
        if len(groups) == 1:
            return found
        for j, i in enumerate(own):
            returns[i] = found[j]
    return np.stack(returns)


def record_video(policy, path, seed: int = 0, epsilon: float = 0.0, reset_seed: int | None = None) -> float:
    """Render one episode of trained.Policy `policy` to an mp4 at `path`; returns the episode return.
    The env is reset with `reset_seed` (default: `seed`'s evaluation-video stream)."""
    try:
        import imageio.v2 as imageio
    except ImportError:
        raise MissingDependency("video needs imageio and imageio-ffmpeg: pip install 'jaxlander[video]'") from None
    env = policy.spec.make_recipe().checked_make(render_mode="rgb_array")
    key = jax.random.PRNGKey(seed)
    fps = env.metadata.get("render_fps", 30) or 30
    total = 0.0
    # Frames stream to ffmpeg (a 1,000-step LunarLander episode held whole would be 720 MB). The
    # writer starts ffmpeg at the first frame; it forks only to exec it, so JAX's fork warning does not apply.
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=r"os\.fork\(\) was called", category=RuntimeWarning)
        writer = imageio.get_writer(str(path), fps=fps, macro_block_size=1)
        try:
            obs, _ = env.reset(seed=env_seeds([seed], 1, stream=2)[0] if reset_seed is None else reset_seed)
            writer.append_data(env.render())
            done = False
            while not done:
                key, k = jax.random.split(key)
                q = jnp.asarray(policy.q_values(obs))[None]
                a = int(exploration.epsilon_greedy(k, q, epsilon)[0]) + policy.spec.action_start
                obs, reward, term, trunc, _ = env.step(a)
                total += float(reward)
                writer.append_data(env.render())
                done = term or trunc
        finally:
            env.close()
            writer.close()
    return total if math.isfinite(total) else float("nan")

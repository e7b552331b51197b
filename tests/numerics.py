"""A fingerprint of this machine's numerics, to tell whether exactness fixtures made elsewhere can hold.

XLA compiles for the CPU it runs on, and its matmuls round differently with other vector units or
kernels (an AVX-512 Xeon and an AVX2 EPYC part at the 5th episode of the report fixture), as does
another jax/jaxlib release. Bit-exact fixtures are therefore a fact about the numerics that made
them. The fingerprint records those numerics without running any jaxlander code, so that a change
of jaxlander's results can never pass itself off as "another machine" (it would change the
fixtures' runs, not the fingerprint):

- `learner`: the bits of two Q-networks of the fixtures' shapes (8-128-128-4 at batch 64, and
  4-32-32-2 at batch 32: the LunarLander and CartPole fixtures) after 24 Double-DQN-like Adam steps
  on fixed data made from integers (exact everywhere), vmapped over two agents with the steps in a `lax.scan`, as the
  library
  runs them;
- `physics`: the bits of 300 LunarLander-v3 observations under a fixed action sequence (Box2D
  compiled code and libm);
- the jax and jaxlib versions.

`python tests/numerics.py` prints it as JSON (what a fixture set's numerics.json records).
Note: `XLA_FLAGS=--xla_cpu_max_isa=AVX2` does not reproduce the AVX2 EPYC's numerics on the AVX-512
Xeon (the report fixture is trained bit for bit the same with and without it, Dec 2026), so it
cannot stand in for another machine here.
"""

from __future__ import annotations

import hashlib
import json

KEYS = ("jax", "jaxlib", "learner", "physics")
WHAT = {
    "jax": "the jax version",
    "jaxlib": "the jaxlib version",
    "learner": "a fused Q-network update (XLA's CPU numerics)",
    "physics": "LunarLander-v3's physics",
}


def _digest(arrays) -> str:
    import numpy as np

    h = hashlib.sha256()
    for x in arrays:
        h.update(np.ascontiguousarray(np.asarray(x)).tobytes())
    return h.hexdigest()[:16]


def _learner(obs_dim: int, hidden: int, actions: int, batch: int, seed: int):
    import jax
    import jax.numpy as jnp
    import numpy as np
    import optax

    # Inputs from integers (exact on every machine), for two agents.
    rng = np.random.default_rng(seed)

    def uniform(*shape, scale=1.0):
        return (rng.integers(-1000, 1001, size=(2, *shape)) * (scale / 1000)).astype(np.float32)

    sizes = (obs_dim, hidden, hidden, actions)
    params = [
        (uniform(a, b, scale=np.sqrt(6.0 / a)), np.zeros((2, b), np.float32)) for a, b in zip(sizes[:-1], sizes[1:])
    ]
    n = 24
    data = (
        uniform(n, batch, obs_dim),
        rng.integers(0, actions, size=(2, n, batch)).astype(np.int32),
        uniform(n, batch),
        uniform(n, batch, obs_dim),
        (rng.integers(0, 10, size=(2, n, batch)) == 0).astype(np.float32),
    )

    def q(params, x):
        for i, (w, b) in enumerate(params):
            x = x @ w + b[None, :]
            x = jax.nn.relu(x) if i < len(params) - 1 else x
        return x

    opt = optax.adam(1e-3)

    def loss(params, target, data):
        s, a, r, s2, done = data
        a2 = jnp.argmax(q(params, s2), axis=-1)
        y = r + 0.99 * (1.0 - done) * jnp.take_along_axis(q(target, s2), a2[:, None], axis=-1)[:, 0]
        qa = jnp.take_along_axis(q(params, s), a[:, None], axis=-1)[:, 0]
        return jnp.mean((qa - jax.lax.stop_gradient(y)) ** 2)

    def step(carry, data):
        params, target, opt_state = carry
        grads = jax.grad(loss)(params, target, data)
        updates, opt_state = opt.update(grads, opt_state)
        return (optax.apply_updates(params, updates), target, opt_state), None

    def agent(params, data):
        (params, _, _), _ = jax.lax.scan(step, (params, params, opt.init(params)), data)
        return jax.tree.leaves(params)

    return jax.jit(jax.vmap(agent))(params, data)


def _physics() -> str:
    import gymnasium as gym
    import numpy as np

    env = gym.make("LunarLander-v3")
    obs, _ = env.reset(seed=0)
    seen = [obs]
    for t in range(300):
        obs, _, terminated, truncated, _ = env.step((t * 7 + t // 13) % 4)
        seen.append(obs)
        if terminated or truncated:
            obs, _ = env.reset(seed=t)
            seen.append(obs)
    env.close()
    return _digest(np.stack(seen))


def fingerprint() -> dict:
    """This process's numerics: {"jax", "jaxlib", "learner", "physics"} (versions and digests)."""
    import jax
    import jaxlib

    learner = _learner(8, 128, 4, 64, 0) + _learner(4, 32, 2, 32, 1)
    return {"jax": jax.__version__, "jaxlib": jaxlib.__version__, "learner": _digest(learner), "physics": _physics()}


def differences(recorded: dict, here: dict) -> list[str]:
    """What differs between a recorded fingerprint and this machine's, in words ([] when they match)."""
    return [f"{WHAT[k]} differs ({recorded.get(k)} there, {here[k]} here)" for k in KEYS if recorded.get(k) != here[k]]


if __name__ == "__main__":
    print(json.dumps(fingerprint(), indent=1))

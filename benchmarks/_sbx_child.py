"""One timed SBX DQN run on LunarLander-v3; run by peer_sbx.py with .venv-sbx's Python.

    .venv-sbx/bin/python benchmarks/_sbx_child.py --steps 20000 [--warmup 1000] [--pin]

Prints one JSON line on stdout: env steps/s of `model.learn(total_timesteps=steps)` after a warm-up
`learn` of `--warmup` steps on the same model (so JIT compilation is not timed), and the versions.
It cannot import jaxlander (it lives in another virtualenv) and needs nothing from it.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, required=True)
    ap.add_argument("--warmup", type=int, default=1000)
    ap.add_argument("--pin", action="store_true", help="pin to the last allowed core, as jaxlander's pin_cpu=True")
    ap.add_argument("--exploration-fraction", type=float, default=0.01)
    args = ap.parse_args()
    if args.pin:  # before JAX (or torch) is imported, so every thread they start inherits it
        os.sched_setaffinity(0, {max(os.sched_getaffinity(0))})

    import gymnasium as gym
    import jax
    import sbx
    import stable_baselines3
    import torch

    settings = dict(
        policy_kwargs=dict(net_arch=[128, 128]),
        learning_rate=1e-3,
        batch_size=64,
        buffer_size=1_000_000,
        learning_starts=64,
        gamma=0.99,
        train_freq=1,
        gradient_steps=1,
        target_update_interval=100,  # tau=1.0 (the default): a hard copy
        exploration_initial_eps=1.0,
        exploration_final_eps=0.01,
        exploration_fraction=args.exploration_fraction,
        seed=0,
        verbose=0,
    )
    env = gym.make("LunarLander-v3")
    model = sbx.DQN("MlpPolicy", env, **settings)
    model.learn(total_timesteps=args.warmup)  # compiles act and the update; not timed
    # reset_num_timesteps=True (the default): the timed run starts as a fresh one (env reset,
    # epsilon from 1.0, learning_starts again), only with the JIT caches warm.
    t = time.perf_counter()
    model.learn(total_timesteps=args.steps)
    wall = time.perf_counter() - t
    steps = int(model.num_timesteps)
    print(
        json.dumps(
            {
                "env_steps": steps,
                "wall_s": wall,
                "env_steps_per_s": steps / wall,
                "pinned": args.pin,
                "affinity": sorted(os.sched_getaffinity(0)),
                "settings": settings,
                "versions": {
                    "python": sys.version.split()[0],
                    "jax": jax.__version__,
                    "sbx": sbx.__version__,
                    "stable_baselines3": stable_baselines3.__version__,
                    "gymnasium": gym.__version__,
                    "torch": torch.__version__,
                },
            }
        ),
        flush=True,
    )


if __name__ == "__main__":
    main()

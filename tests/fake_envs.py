"""Faulty envs for the reliability tests. Importing this module registers them, so they can be
made as `fake_envs:<id>` by name, in this process and in async env workers alike."""

import time

import gymnasium as gym
import numpy as np
from gymnasium.envs.classic_control.cartpole import CartPoleEnv

CRASH_ID = "jaxlander-test/Crash-v0"
NAN_REWARD_ID = "jaxlander-test/NanReward-v0"
IMAGE_ID = "jaxlander-test/ImageObs-v0"
HANG_ID = "jaxlander-test/Hang-v0"
CRASH_AT = 400  # the env's own step count (over all its episodes) at which it raises
NAN_AT = 150
HANG_AT = 300  # the env's own step count at which an env reset from an odd seed hangs


class CountingCartPole(CartPoleEnv):
    """CartPole that counts its steps over all its episodes."""

    def __init__(self, **kw):
        super().__init__(**kw)
        self.total_steps = 0

    def step(self, action):
        self.total_steps += 1
        return super().step(action)


class CrashEnv(CountingCartPole):
    """CartPole that raises mid-episode on its CRASH_AT-th step."""

    def step(self, action):
        if self.total_steps + 1 == CRASH_AT:
            raise RuntimeError(f"simulated physics failure at step {CRASH_AT}")
        return super().step(action)


class NanRewardEnv(CountingCartPole):
    """CartPole whose NAN_AT-th step returns a NaN reward."""

    def step(self, action):
        obs, reward, terminated, truncated, info = super().step(action)
        return obs, (np.nan if self.total_steps == NAN_AT else reward), terminated, truncated, info


class HangEnv(CountingCartPole):
    """CartPole that, reset from an odd seed, sleeps (a stuck simulator) on its HANG_AT-th step."""

    def reset(self, *, seed=None, options=None):
        if seed is not None:
            self.odd_seed = seed % 2 == 1
        return super().reset(seed=seed, options=options)

    def step(self, action):
        if self.total_steps + 1 == HANG_AT and getattr(self, "odd_seed", False):
            time.sleep(3600)
        return super().step(action)


class ImageObsEnv(CartPoleEnv):
    """Discrete actions, but 16x16 RGB image observations."""

    def __init__(self, **kw):
        super().__init__(**kw)
        self.observation_space = gym.spaces.Box(0, 255, (16, 16, 3), np.uint8)


if CRASH_ID not in gym.registry:
    gym.register(id=CRASH_ID, entry_point=CrashEnv, max_episode_steps=500)
    gym.register(id=NAN_REWARD_ID, entry_point=NanRewardEnv, max_episode_steps=500)
    gym.register(id=IMAGE_ID, entry_point=ImageObsEnv, max_episode_steps=500)
    gym.register(id=HANG_ID, entry_point=HangEnv, max_episode_steps=500)

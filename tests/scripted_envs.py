"""Scripted envs whose returns depend on the actions, so a test can see the policy. Importing this
module registers them, so they can be made as `scripted_envs:<id>` by name, in this process and in
async env workers alike."""

import gymnasium as gym
import numpy as np

REWARDED_ID = "jaxlander-test/RewardedAction-v0"
NUM_ACTIONS = 4
REWARDED_ACTION = 2  # not 0: an argmax over all-equal Q-values (params ignored) picks 0
EPISODE_LENGTH = 10


class RewardedActionEnv(gym.Env):
    """Reward 1 for REWARDED_ACTION, 0 for any other; every episode terminates after EPISODE_LENGTH
    steps, so a return counts the rewarded actions of its episode (at most EPISODE_LENGTH).
    obs = [t / EPISODE_LENGTH, 1]: the same in every episode, whatever the seed."""

    metadata = {"render_modes": []}

    def __init__(self):
        self.observation_space = gym.spaces.Box(0.0, 1.0, (2,), np.float32)
        self.action_space = gym.spaces.Discrete(NUM_ACTIONS)
        self.t = 0

    def _obs(self):
        return np.array([self.t / EPISODE_LENGTH, 1.0], np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return self._obs(), {}

    def step(self, action):
        assert self.action_space.contains(int(action)), action
        self.t += 1
        reward = 1.0 if int(action) == REWARDED_ACTION else 0.0
        return self._obs(), reward, self.t == EPISODE_LENGTH, False, {}


COUNTING_ID = "jaxlander-test/Counting-v0"  # terminates after COUNTING_LENGTH steps
COUNTING_TRUNCATED_ID = "jaxlander-test/CountingTruncated-v0"  # the same, truncated after COUNTING_TRUNCATE
COUNTING_LENGTH, COUNTING_TRUNCATE = 5, 3


class CountingEnv(gym.Env):
    """Step t (1, 2, ...) of an episode rewards t whatever the action; the episode terminates after
    COUNTING_LENGTH steps. obs = [t, 1]: a transition's obs tells the step it starts from."""

    metadata = {"render_modes": []}

    def __init__(self):
        self.observation_space = gym.spaces.Box(0.0, 100.0, (2,), np.float32)
        self.action_space = gym.spaces.Discrete(2)
        self.t = 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.array([0.0, 1.0], np.float32), {}

    def step(self, action):
        self.t += 1
        return np.array([self.t, 1.0], np.float32), float(self.t), self.t == COUNTING_LENGTH, False, {}


for _id, _limit in ((COUNTING_ID, None), (COUNTING_TRUNCATED_ID, COUNTING_TRUNCATE)):
    if _id not in gym.registry:
        gym.register(id=_id, entry_point=CountingEnv, max_episode_steps=_limit)

if REWARDED_ID not in gym.registry:
    gym.register(id=REWARDED_ID, entry_point=RewardedActionEnv)

LOUD_ID = "jaxlander-test/LoudObservation-v0"
LOUD_SCALE = 1000.0


class LoudObservationEnv(RewardedActionEnv):
    """RewardedActionEnv with observations LOUD_SCALE times larger and episodes that only truncate
    (so every target bootstraps): with a large learning rate its Q-values run away (the deadly triad)."""

    def __init__(self):
        super().__init__()
        self.observation_space = gym.spaces.Box(0.0, LOUD_SCALE, (2,), np.float32)

    def _obs(self):
        return super()._obs() * np.float32(LOUD_SCALE)

    def step(self, action):
        obs, reward, _, _, info = super().step(action)
        return obs, reward, False, self.t == EPISODE_LENGTH, info


if LOUD_ID not in gym.registry:
    gym.register(id=LOUD_ID, entry_point=LoudObservationEnv)

"""Host-side env handling: the autoreset boundary, env checks, seeds, episode bookkeeping."""

import gymnasium as gym
import jax
import numpy as np
import pytest
from support import pinned_config

from jaxlander import envs, replay
from jaxlander.api.training import train
from jaxlander.config import Config, Execution

COUNTER_ID = "jaxlander-test/Counter-v0"
IMAGE_ID = "jaxlander-test/Image-v0"
SHIFTED_ID = "jaxlander-test/Shifted-v0"
TERM_AT, TRUNC_AT = 5, 7


class CounterEnv(gym.Env):
    """obs = [episode index, t]; reward 1 a step. Even episodes terminate at t == 5; odd ones never
    terminate, so the registered TimeLimit truncates them at t == 7."""

    metadata = {"render_modes": []}

    def __init__(self):
        self.observation_space = gym.spaces.Box(0.0, np.inf, (2,), np.float32)
        self.action_space = gym.spaces.Discrete(2)
        self.episode = -1
        self.t = 0

    def _obs(self):
        return np.array([self.episode, self.t], np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.episode += 1
        self.t = 0
        return self._obs(), {}

    def step(self, action):
        assert self.action_space.contains(int(action)), action
        self.t += 1
        terminated = self.episode % 2 == 0 and self.t == TERM_AT
        return self._obs(), 1.0, terminated, False, {}


class ImageEnv(CounterEnv):
    def __init__(self):
        super().__init__()
        self.observation_space = gym.spaces.Box(0, 255, (4, 4, 3), np.uint8)

    def _obs(self):
        return np.zeros((4, 4, 3), np.uint8)


class ShiftedEnv(CounterEnv):
    def __init__(self):
        super().__init__()
        self.action_space = gym.spaces.Discrete(3, start=-1)


gym.register(id=COUNTER_ID, entry_point=CounterEnv, max_episode_steps=TRUNC_AT)
gym.register(id=IMAGE_ID, entry_point=ImageEnv, max_episode_steps=TRUNC_AT)
gym.register(id=SHIFTED_ID, entry_point=ShiftedEnv, max_episode_steps=TRUNC_AT)


def small_config(**kw):
    base = dict(
        env_id=COUNTER_ID,
        buffer_size=1000,
        learning_starts=10,
        batch_size=4,
        hidden=(8,),
        total_steps=200,
        eval_episodes=0,
        stop_when_solved=False,
        seeds=(0,),
        log_every=50,
    )
    base.update(kw)
    return pinned_config(**base)


HAS_OVERLAP = "overlap" in Config.__dataclass_fields__


@pytest.mark.slow
@pytest.mark.parametrize(
    "num_envs, overlap",
    [
        (1, False),
        (2, False),
        pytest.param(2, True, marks=pytest.mark.skipif(not HAS_OVERLAP, reason="no overlap option")),
    ],
)
def test_no_transition_spans_an_autoreset_boundary(num_envs, overlap, tmp_path):
    cfg = small_config(num_envs=num_envs)
    if overlap:
        cfg = cfg.replace(overlap=True)
    result = train(cfg, out=tmp_path / "run")
    buffer = jax.tree.map(lambda x: x[0], result.state.buffer)
    stored = replay.contents(buffer)
    obs, next_obs = np.asarray(stored.obs), np.asarray(stored.next_obs)
    terminated = np.asarray(stored.terminated)
    assert len(obs) == 200  # every env step was stored (buffer not yet full)
    assert np.all(np.asarray(stored.reward) == 1.0)

    episode, t = obs[:, 0], obs[:, 1]
    # The true next observation: same episode, one step later (never the next episode's reset obs).
    np.testing.assert_array_equal(next_obs[:, 0], episode)
    np.testing.assert_array_equal(next_obs[:, 1], t + 1)
    even = episode % 2 == 0
    assert t[even].max() == TERM_AT - 1 and t[~even].max() == TRUNC_AT - 1
    # Terminated exactly where an even episode reached t == 5; truncation at t == 7 is not terminal.
    np.testing.assert_array_equal(terminated, even & (t + 1 == TERM_AT))
    truncated_steps = ~even & (t + 1 == TRUNC_AT)
    assert terminated.sum() > 0 and truncated_steps.sum() > 0
    assert not terminated[truncated_steps].any()

    # Episode returns: 5 for even episodes, 7 for odd ones; sub-envs run in lockstep.
    returns = result.agents[0].returns
    if num_envs == 1:  # 200 steps = 16 (5 + 7) pairs + one more 5-step episode
        assert returns == [5.0, 7.0] * 16 + [5.0]
    else:  # 100 steps per sub-env = 8 pairs + 4 steps of an unfinished episode
        assert returns == [5.0, 5.0, 7.0, 7.0] * 8
    assert result.agents[0].env_steps == 200
    assert int(result.state.env_steps[0]) == 200
    assert int(result.state.episodes[0]) == len(returns)
    # Learning started (>= learning_starts rows) and took one gradient step per vector step from then.
    steps = 200 // num_envs
    first_learn = -(-10 // num_envs)  # vector step (1-based) at which the buffer reaches 10 rows
    if overlap:  # the gradient steps of vector step k see the buffer as it was after step k - 1
        first_learn += 1
    assert int(result.state.grad_steps[0]) == steps - first_learn + 1


@pytest.mark.slow
def test_async_envs_give_the_same_run():
    cfg = small_config(num_envs=2, total_steps=60)
    sync, asyn = train(cfg), train(cfg, execution=Execution(async_envs=True))
    # 30 steps per sub-env: episodes of 5, 7, 5, 7, 5 (29 steps), in lockstep.
    assert asyn.agents[0].returns == sync.agents[0].returns == [5.0, 5.0, 7.0, 7.0] * 2 + [5.0, 5.0]
    np.testing.assert_array_equal(np.asarray(asyn.state.buffer.rows), np.asarray(sync.state.buffer.rows))


@pytest.mark.slow
def test_actions_are_shifted_by_discrete_start(tmp_path):
    """Discrete(3, start=-1): the agent's actions 0..2 reach the env as -1..1 (the env asserts)."""
    spec = envs.check_env(SHIFTED_ID)
    assert (spec.obs_dim, spec.num_actions, spec.action_start) == (2, 3, -1)
    result = train(small_config(env_id=SHIFTED_ID, total_steps=40, learning_starts=8))
    actions = np.asarray(replay.contents(jax.tree.map(lambda x: x[0], result.state.buffer)).action)
    assert actions.min() >= 0 and actions.max() <= 2


def test_check_env_accepts_flat_box_discrete():
    spec = envs.check_env("CartPole-v1")
    assert spec == envs.EnvSpec("CartPole-v1", 4, 2, 0)
    assert envs.check_env(COUNTER_ID) == envs.EnvSpec(COUNTER_ID, 2, 2, 0)


@pytest.mark.parametrize(
    "env_id, fragment",
    [
        ("NoSuchEnvAtAll-v0", "cannot make env"),
        ("Pendulum-v1", "Discrete action space"),
        ("MountainCarContinuous-v0", "Discrete action space"),
        (IMAGE_ID, "flat (1-D) Box observation"),
        ("FrozenLake-v1", "flat (1-D) Box observation"),  # Discrete observations
    ],
)
def test_check_env_rejects(env_id, fragment):
    with pytest.raises(envs.EnvError) as info:
        envs.check_env(env_id)
    message = str(info.value)
    assert fragment in message
    assert env_id in message
    assert "\n" not in message and message.strip() == message


def test_env_seeds():
    assert envs.env_seeds([3], 2) == envs.env_seeds([3], 2)
    pop = envs.env_seeds([1, 3], 2)
    assert len(pop) == 4
    assert pop[2:4] == envs.env_seeds([3], 2)  # agent-major: seed 3's sub-envs are the last two
    assert pop[0:2] == envs.env_seeds([1], 2)
    assert envs.env_seeds([3], 3)[:2] == envs.env_seeds([3], 2)  # sub-env j does not depend on n
    assert len(set(pop)) == 4
    assert envs.env_seeds([3], 2, stream=1) != envs.env_seeds([3], 2)  # eval stream differs
    assert all(isinstance(s, int) and s >= 0 for s in pop)


def test_restart_resets_only_the_named_sub_envs_as_if_fresh():
    vec = envs.make_vector_env("CartPole-v1", 3)
    fresh = envs.make_vector_env("CartPole-v1", 1)
    try:
        vec.reset(seed=[10, 11, 12])
        for _ in range(5):
            vec.step(np.zeros(3, np.int64))
        before = vec.call("snapshot")
        obs = envs.restart(vec, 1, [99])
        want, _ = fresh.reset(seed=[99])
        assert obs.shape == (1, 4)
        np.testing.assert_array_equal(obs, want)
        after = vec.call("snapshot")
        assert after[1] == {"seed": 99, "rng_state": None, "actions": []}
        assert after[0] == before[0] and after[2] == before[2]  # the others untouched
        got, *_ = vec.step(np.ones(3, np.int64))
        want, *_ = fresh.step(np.ones(1, np.int64))
        np.testing.assert_array_equal(got[1], want[0])
    finally:
        vec.close()
        fresh.close()


def test_make_vector_env_uses_same_step_autoreset():
    vec = envs.make_vector_env(COUNTER_ID, 2)
    try:
        obs, _ = vec.reset(seed=[0, 1])
        np.testing.assert_array_equal(obs, [[0, 0], [0, 0]])
        for step in range(1, TERM_AT + 1):
            obs, reward, term, trunc, info = vec.step(np.zeros(2, np.int64))
        # Episode 0 terminated on this very step: obs is already the reset of episode 1.
        assert term.all() and not trunc.any()
        np.testing.assert_array_equal(obs, [[1, 0], [1, 0]])
        fixed = envs.true_next_obs(obs, term | trunc, info)
        np.testing.assert_array_equal(fixed, [[0, TERM_AT], [0, TERM_AT]])
        np.testing.assert_array_equal(obs, [[1, 0], [1, 0]])  # not modified in place
    finally:
        vec.close()


def test_true_next_obs_without_done_is_identity():
    obs = np.ones((2, 3))
    assert envs.true_next_obs(obs, np.zeros(2, bool), {}) is obs
    final_obs = np.empty(2, object)  # gymnasium's layout: None where the episode did not end
    final_obs[1] = np.zeros(3)
    fixed = envs.true_next_obs(obs, np.array([False, True]), {"final_obs": final_obs})
    np.testing.assert_array_equal(fixed, [[1, 1, 1], [0, 0, 0]])


def test_episode_tracker():
    tr = envs.EpisodeTracker(2)
    assert tr.step(np.array([1.0, 2.0]), np.array([False, False])) == []
    assert tr.step(np.array([0.5, 1.0]), np.array([False, True])) == [(1, 3.0, 2)]
    assert tr.step(np.array([1.0, 4.0]), np.array([True, True])) == [(0, 2.5, 3), (1, 4.0, 1)]
    assert tr.step(np.array([1.0, 1.0]), np.array([True, False])) == [(0, 1.0, 1)]

"""`Slots.rows`, the device step's input written column by column, equals `host_rows` of the step's
Transition (the reference layout), bit for bit: float64 rewards and observations cast once, the
true next observation (`final_obs`) only on the rows whose episode ended."""

import numpy as np
import pytest

from jaxlander.config import preset
from jaxlander.envs.vector import true_next_obs
from jaxlander.algorithms.dqn import make_agent
from jaxlander.population.vmapped import Population, host_rows
from jaxlander.replay.buffer import Transition
from jaxlander.runtime.slots import EnvStep, Slots


@pytest.mark.parametrize("slots, n, obs_dtype", [(1, 1, np.float32), (2, 4, np.float32), (3, 2, np.float64)])
def test_rows_equal_host_rows_of_the_transition(slots, n, obs_dtype):
    rng = np.random.default_rng(slots * 10 + n)
    d, k = 5, slots * n
    pop = Population(make_agent(preset("report", "double_dqn").replace(hidden=(8,), buffer_size=64), d, 3), slots)
    obs = rng.normal(size=(k, d)).astype(obs_dtype)
    actions = rng.integers(0, 3, size=(slots, n))
    s = Slots(pop, list(range(slots)), None, None, obs, actions, np.zeros(slots), n)
    terminated, truncated = np.arange(k) % 3 == 0, np.arange(k) % 3 == 1  # done on 2 rows of 3
    next_obs = rng.normal(size=(k, d)).astype(obs_dtype)
    final = rng.normal(size=(k, d)).astype(obs_dtype)
    step = EnvStep.of(next_obs, rng.normal(size=k) * 1e3, terminated, truncated, {"final_obs": final})
    assert step.done.any() and (k < 3 or not step.done.all())
    expected = host_rows(
        Transition(
            obs=obs.reshape(slots, n, -1),
            action=actions,
            reward=step.reward.astype(np.float32).reshape(slots, n),
            next_obs=true_next_obs(next_obs, step.done, step.info).reshape(slots, n, -1),
            terminated=terminated.reshape(slots, n),
        ),
        step.done.reshape(slots, n),
        next_obs.reshape(slots, n, -1),
    )
    rows = s.rows(step)
    assert rows.dtype == np.float32 and rows.shape == expected.shape
    assert rows.tobytes() == expected.tobytes()
    # the done rows carry final_obs as their next observation, the act-on observation is next_obs
    i = int(np.flatnonzero(step.done)[0])
    assert np.array_equal(rows.reshape(k, -1)[i, d + 2 : 2 * d + 2], final[i].astype(np.float32))
    assert np.array_equal(rows.reshape(k, -1)[i, -d:], next_obs[i].astype(np.float32))

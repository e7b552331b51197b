"""The ring buffer: wrap-around order, no-op writes, sampling range, row encoding."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxlander import replay

OBS_DIM = 2


def transitions(values, terminated=None):
    """Transitions whose every field encodes `values` (one per row), so rows are recognisable."""
    v = np.asarray(values, np.float32)
    term = np.zeros(len(v), bool) if terminated is None else np.asarray(terminated, bool)
    return replay.Transition(
        obs=np.stack([v, v + 0.5], -1),
        action=(np.asarray(values) % 4).astype(np.int32),
        reward=v * 10.0,
        next_obs=np.stack([v + 1, v + 1.5], -1),
        terminated=term,
    )


def rewards(buffer):
    return np.asarray(replay.contents(buffer).reward)


def test_row_width_and_layout():
    assert replay.row_width(OBS_DIM) == 7
    rows = replay.to_rows(transitions([3.0], terminated=[True]))
    np.testing.assert_array_equal(rows, [[3.0, 3.5, 3.0, 30.0, 4.0, 4.5, 1.0]])
    buf = replay.init(5, OBS_DIM)
    assert buf.capacity == 5 and buf.obs_dim == OBS_DIM
    assert int(buf.size) == 0 and int(buf.index) == 0


@pytest.mark.parametrize("jit", [False, True], ids=["eager", "jit"])
def test_single_adds_keep_last_capacity_in_order(jit):
    add = jax.jit(replay.add) if jit else replay.add
    buf = replay.init(10, OBS_DIM)
    for i in range(31):
        buf = add(buf, transitions([i]))
    assert int(buf.size) == 10
    assert int(buf.index) == 31 % 10
    got = replay.contents(buf)
    np.testing.assert_array_equal(np.asarray(got.reward), np.arange(21, 31) * 10.0)
    np.testing.assert_array_equal(np.asarray(got.obs)[:, 0], np.arange(21, 31))
    np.testing.assert_array_equal(np.asarray(got.next_obs)[:, 1], np.arange(21, 31) + 1.5)
    np.testing.assert_array_equal(np.asarray(got.action), np.arange(21, 31) % 4)


def test_partial_fill_contents():
    buf = replay.init(10, OBS_DIM)
    buf = replay.add(buf, transitions([0, 1, 2]))
    assert int(buf.size) == 3 and int(buf.index) == 3
    np.testing.assert_array_equal(rewards(buf), [0.0, 10.0, 20.0])


def test_batches_wrap_around():
    buf = replay.init(10, OBS_DIM)
    sizes, indices = [], []
    for start in range(0, 15, 3):  # 5 batches of 3 = 15 rows into capacity 10
        buf = replay.add(buf, transitions(range(start, start + 3)))
        sizes.append(int(buf.size))
        indices.append(int(buf.index))
    assert sizes == [3, 6, 9, 10, 10]
    assert indices == [3, 6, 9, 2, 5]  # the 4th batch wrote rows 9, 0, 1
    np.testing.assert_array_equal(rewards(buf), np.arange(5, 15) * 10.0)
    # Physical layout: rows 0-4 hold 10..14, rows 5-9 hold 5..9.
    np.testing.assert_array_equal(np.asarray(buf.rows)[:, 0], [10, 11, 12, 13, 14, 5, 6, 7, 8, 9])


def test_add_accepts_rows():
    buf = replay.add(replay.init(4, OBS_DIM), replay.to_rows(transitions([7, 8])))
    np.testing.assert_array_equal(rewards(buf), [70.0, 80.0])


@pytest.mark.parametrize("jit", [False, True], ids=["eager", "jit"])
def test_write_false_is_a_noop(jit):
    add = jax.jit(replay.add) if jit else replay.add
    buf = replay.init(10, OBS_DIM)
    buf = add(buf, transitions(range(8)), True)
    rows_before = np.asarray(buf.rows).copy()
    for write in (False, jnp.asarray(False)):
        after = add(buf, transitions([100, 101, 102]), write)  # would wrap if written
        assert int(after.index) == int(buf.index) == 8
        assert int(after.size) == int(buf.size) == 8
        np.testing.assert_array_equal(np.asarray(after.rows), rows_before)


def test_sample_only_from_filled_rows():
    buf = replay.init(100, OBS_DIM)
    buf = replay.add(buf, transitions([1, 2, 3, 4]))
    sample = jax.jit(replay.sample, static_argnums=2)(buf, jax.random.PRNGKey(0), (50, 40))
    batch = sample.batch
    assert batch.reward.shape == (50, 40)
    # Each sample says where it came from (row i holds reward 10 * (i + 1)) and with what probability.
    np.testing.assert_array_equal(np.asarray(sample.indices), np.asarray(batch.reward) / 10.0 - 1)
    np.testing.assert_allclose(np.asarray(sample.probs), np.full((50, 40), 1 / 4))
    assert batch.obs.shape == (50, 40, OBS_DIM)
    got = np.unique(np.asarray(batch.reward))
    np.testing.assert_array_equal(got, [10.0, 20.0, 30.0, 40.0])  # only filled rows, and all of them
    # Each sampled row is a whole transition.
    np.testing.assert_array_equal(np.asarray(batch.obs)[..., 0] * 10.0, np.asarray(batch.reward))
    np.testing.assert_array_equal(np.asarray(batch.next_obs)[..., 0], np.asarray(batch.obs)[..., 0] + 1)


def test_terminated_round_trips():
    t = transitions([0, 1, 2, 3], terminated=[True, False, False, True])
    back = replay.from_rows(replay.to_rows(t), OBS_DIM)
    assert back.terminated.dtype == jnp.bool_
    assert back.action.dtype == jnp.int32
    np.testing.assert_array_equal(np.asarray(back.terminated), [True, False, False, True])
    for name in ("obs", "action", "reward", "next_obs"):
        np.testing.assert_array_equal(np.asarray(getattr(back, name)), np.asarray(getattr(t, name)))
    # numpy on the host gives the same rows.
    np.testing.assert_array_equal(replay.to_rows(t, xp=np), np.asarray(replay.to_rows(t)))
    buf = replay.add(replay.init(8, OBS_DIM), t)
    np.testing.assert_array_equal(np.asarray(replay.contents(buf).terminated), [True, False, False, True])


def test_truncated_steps_are_stored_not_terminated():
    """A truncated step is an ordinary transition: terminated False, with its true next_obs."""
    last_obs = np.array([[5.0, 6.0]], np.float32)
    t = replay.Transition(
        obs=np.array([[4.0, 5.0]], np.float32),
        action=np.array([1], np.int32),
        reward=np.array([1.0], np.float32),
        next_obs=last_obs,
        terminated=np.array([False]),
    )
    buf = replay.add(replay.init(4, OBS_DIM), t)
    got = replay.contents(buf)
    assert not bool(got.terminated[0])
    np.testing.assert_array_equal(np.asarray(got.next_obs), last_obs)


def test_sample_is_uniform_over_filled_rows():
    """Every filled row is drawn equally often (chi-square), and never an empty one."""
    buf = replay.init(64, OBS_DIM)
    buf = replay.add(buf, transitions(list(range(37))))  # 37 of 64 rows filled
    draws = 37 * 2000
    batch = jax.jit(replay.sample, static_argnums=2)(buf, jax.random.PRNGKey(5), (draws,)).batch
    counts = np.bincount(np.round(np.asarray(batch.reward) / 10.0).astype(int), minlength=37)
    assert counts.shape == (37,) and counts.sum() == draws
    expected = draws / 37
    chi2 = float(np.sum((counts - expected) ** 2 / expected))
    assert chi2 < 80.0  # 36 degrees of freedom: P(chi2 > 80) < 1e-4 for a uniform sampler


def test_uniform_record_and_checkpoint_trim_round_trip():
    """The Replay record wraps the pure functions; trim keeps the rows up to the fullest of a stacked
    buffer and untrim restores the capacity with zero rows, leaving index and size alone."""
    rec = replay.uniform(capacity=8, obs_dim=OBS_DIM, min_size=3)
    buf = rec.add(rec.init(), transitions([1, 2]))
    assert not bool(rec.can_sample(buf))
    buf = rec.add(buf, transitions([3]))
    assert bool(rec.can_sample(buf)) and int(buf.size) == 3
    other = rec.add(rec.init(), transitions([4, 5, 6, 7, 8]))
    stacked = jax.tree.map(lambda a, b: jnp.stack([a, b]), buf, other)
    trimmed = rec.trim(stacked)
    assert trimmed.rows.shape == (2, 5, replay.row_width(OBS_DIM))
    back = rec.untrim(jax.device_get(trimmed))
    np.testing.assert_array_equal(np.asarray(back.rows), np.asarray(stacked.rows))
    np.testing.assert_array_equal(np.asarray(back.size), [3, 5])
    with pytest.raises(ValueError, match="do not fit"):
        replay.untrim(jax.device_get(trimmed), capacity=4)

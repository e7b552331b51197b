"""Packer: few-array packing of a stacked AgentState round-trips exactly."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from support import pinned_config

from jaxlander import Population
from jaxlander.algorithms.dqn import make_agent
from jaxlander.population.packing import LARGE, Packer


def randomized(tree, seed=0):
    """`tree` with every leaf replaced by distinct random values of the same shape and dtype."""
    rng = np.random.default_rng(seed)

    def fill(x):
        dt = np.dtype(x.dtype)
        if dt == np.bool_:
            return jnp.asarray(rng.random(x.shape) < 0.5)
        if np.issubdtype(dt, np.integer):
            info = np.iinfo(dt)
            return jnp.asarray(rng.integers(info.min, info.max, x.shape, dtype=dt, endpoint=True))
        return jnp.asarray(rng.normal(size=x.shape).astype(dt))

    return jax.tree.map(fill, tree)


def assert_trees_identical(a, b):
    assert jax.tree.structure(a) == jax.tree.structure(b)
    for (path, x), y in zip(jax.tree_util.tree_flatten_with_path(a)[0], jax.tree.leaves(b)):
        name = jax.tree_util.keystr(path)
        assert x.shape == y.shape and x.dtype == y.dtype, name
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y), err_msg=name)


@pytest.mark.parametrize("num_agents, buffer_size", [(3, 10_000), (3, 50), (1, 10_000)])
def test_agent_state_round_trip(num_agents, buffer_size):
    cfg = pinned_config(buffer_size=buffer_size, batch_size=8, hidden=(16, 8), seeds=tuple(range(num_agents)))
    pop = Population(make_agent(cfg, 4, 2), num_agents)
    state = randomized(pop.init_from_seeds(cfg.seeds))
    packed = pop.pack(state)
    assert isinstance(packed, tuple)
    # Far fewer arrays than leaves: one per small-leaf dtype, plus the large buffer when it is large.
    n_leaves = len(jax.tree.leaves(state))
    large = buffer_size * 11 >= LARGE
    assert len(packed) == len(pop.packer.group_dtypes) + int(large) < n_leaves
    if large:
        assert packed[0].shape == ((num_agents,) if num_agents > 1 else ()) + (buffer_size, 11)
    assert_trees_identical(pop.unpack(packed), state)
    assert_trees_identical(jax.jit(pop.unpack)(jax.jit(pop.pack)(state)), state)


def test_packer_groups_by_dtype():
    tree = {
        "a": jnp.arange(6, dtype=jnp.int32).reshape(2, 3),
        "b": jnp.array([1.5, -2.5], jnp.float32),
        "big": jnp.ones((2, LARGE), jnp.float32),
        "c": jnp.array([[7, 8], [9, 10]], jnp.uint32),
        "d": jnp.array([[[0.25]], [[0.75]]], jnp.float32),
    }
    packer = Packer(jax.eval_shape(lambda: tree), batch_ndim=1)
    packed = packer.pack(tree)
    assert len(packed) == 4  # big, float32 group, int32 group, uint32 group
    big, f32, i32, u32 = packed
    np.testing.assert_array_equal(big, tree["big"])
    np.testing.assert_array_equal(f32, [[1.5, 0.25], [-2.5, 0.75]])  # leaves in tree order: b, d
    np.testing.assert_array_equal(i32, [[0, 1, 2], [3, 4, 5]])
    np.testing.assert_array_equal(u32, [[7, 8], [9, 10]])
    assert_trees_identical(packer.unpack(packed), tree)


def test_packer_without_batch_axis():
    tree = (jnp.float32(3.0), jnp.arange(4, dtype=jnp.int32), jnp.zeros((2, 2), jnp.float32))
    packer = Packer(jax.eval_shape(lambda: tree), batch_ndim=0)
    packed = packer.pack(tree)
    np.testing.assert_array_equal(packed[0], [3.0, 0, 0, 0, 0])
    assert_trees_identical(packer.unpack(packed), tree)

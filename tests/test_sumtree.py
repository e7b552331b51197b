"""The sum tree: its sums by hand, the descent, repeated indices, and the rebuild from the leaves."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxlander.replay import sumtree


def test_layout_and_sums_by_hand():
    assert sumtree.num_leaves(5) == 8 and sumtree.num_leaves(8) == 8 and sumtree.num_leaves(1) == 1
    tree = sumtree.update(sumtree.init(5), jnp.array([0, 1, 2, 3, 4]), jnp.array([1.0, 2.0, 3.0, 4.0, 10.0]))
    t = np.asarray(tree)
    assert t.shape == (16,)
    np.testing.assert_array_equal(t[8:], [1, 2, 3, 4, 10, 0, 0, 0])  # the leaves
    np.testing.assert_array_equal(t[4:8], [3, 7, 10, 0])  # 1+2, 3+4, 10+0, 0+0
    np.testing.assert_array_equal(t[2:4], [10, 10])  # 3+7, 10+0
    assert t[1] == 20 == float(sumtree.total(tree))
    # One leaf changed: its path is recomputed (4 -> 0.5: 7 -> 3.5, 10 -> 6.5, 20 -> 16.5).
    t = np.asarray(sumtree.update(tree, jnp.array([3]), jnp.array([0.5])))
    assert (t[11], t[5], t[2], t[1]) == (0.5, 3.5, 6.5, 16.5)


def test_repeated_indices_take_the_largest_value():
    tree = sumtree.update(sumtree.init(4), jnp.array([0, 1, 2, 3]), jnp.ones(4))
    tree = sumtree.update(tree, jnp.array([2, 0, 2, 2]), jnp.array([5.0, 0.25, 7.0, 6.0]))
    np.testing.assert_array_equal(np.asarray(sumtree.leaves(tree)), [0.25, 1.0, 7.0, 1.0])
    assert float(sumtree.total(tree)) == 9.25


def test_no_indices_leave_the_tree_as_it_is():
    tree = sumtree.update(sumtree.init(4), jnp.array([0, 1, 2, 3]), jnp.arange(4.0))
    same = sumtree.update(tree, jnp.zeros((0,), jnp.int32), jnp.zeros((0,)))
    np.testing.assert_array_equal(np.asarray(same), np.asarray(tree))


def test_find_by_hand():
    tree = sumtree.update(sumtree.init(5), jnp.arange(5), jnp.array([1.0, 2.0, 3.0, 4.0, 10.0]))
    # cumulative intervals: [0,1) [1,3) [3,6) [6,10) [10,20)
    targets = jnp.array([0.0, 0.99, 1.0, 2.5, 3.0, 9.99, 10.0, 19.99, 20.0])
    np.testing.assert_array_equal(np.asarray(sumtree.find(tree, targets)), [0, 0, 1, 1, 2, 3, 4, 4, 4])


def test_find_never_lands_on_an_empty_leaf():
    tree = sumtree.update(sumtree.init(8), jnp.array([0, 1]), jnp.array([1.0, 1.0]))
    # A target at (or, by rounding, past) the total stays on the last positive leaf.
    np.testing.assert_array_equal(np.asarray(sumtree.find(tree, jnp.array([2.0, 2.5]))), [1, 1])


@pytest.mark.parametrize("jit", [False, True], ids=["eager", "jit"])
def test_build_from_leaves_is_bitwise_the_updated_tree(jit):
    update = jax.jit(sumtree.update) if jit else sumtree.update
    key = jax.random.PRNGKey(3)
    tree = sumtree.init(37)
    for _ in range(50):
        key, k1, k2 = jax.random.split(key, 3)
        idx = jax.random.randint(k1, (16,), 0, 37)
        tree = update(tree, idx, jax.random.uniform(k2, (16,)) * 100.0)
    rebuilt = sumtree.build(np.asarray(sumtree.leaves(tree)))
    np.testing.assert_array_equal(rebuilt, np.asarray(tree))
    stacked = sumtree.build(np.stack([np.asarray(sumtree.leaves(tree))] * 2))  # leading agent axis
    np.testing.assert_array_equal(stacked[1], np.asarray(tree))

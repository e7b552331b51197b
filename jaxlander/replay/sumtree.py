"""A sum tree of priorities as one flat array, for proportional prioritized replay.

`tree` has 2L entries for L = the next power of two >= capacity: entry 1 is the root, node i has
children 2i and 2i+1, and the leaves (one per buffer row) are entries L..2L-1. An update
recomputes each touched parent as the sum of its children, so the tree is a function of its
leaves (`build` gives it bitwise; a checkpoint stores the leaves) and float error never
accumulates; a leaf repeated in one update gets its largest value.

XLA updates the donated tree in place only when every read of it in the call comes before the
first write, else it copies it twice a step (BENCHMARKS.md, "Algorithms"). Hence, checked on the
compiled HLO: `update` sorts its indices, the leaves are written by one scatter of the values, and
callers make every other read of the tree feed what they write."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np


def num_leaves(capacity: int) -> int:
    """L: the leaf count of the tree of a buffer of `capacity` rows (a power of two)."""
    return 1 << max(int(capacity) - 1, 0).bit_length()


def depth(tree: jnp.ndarray) -> int:
    """Levels below the root (log2 L)."""
    return (tree.shape[-1] // 2).bit_length() - 1


def init(capacity: int) -> jnp.ndarray:
    """An all-zero tree (2L,) float32: nothing can be drawn yet."""
    return jnp.zeros((2 * num_leaves(capacity),), jnp.float32)


def leaves(tree: jnp.ndarray) -> jnp.ndarray:
    """The leaf values (L,)."""
    return tree[tree.shape[-1] // 2 :]


def total(tree: jnp.ndarray) -> jnp.ndarray:
    """() the sum of all leaves."""
    return tree[1]


def update(tree: jnp.ndarray, indices: jnp.ndarray, values: jnp.ndarray) -> jnp.ndarray:
    """The tree with leaves `indices` (any shape, int32 rows) set to `values` (same shape, >= 0),
    and every ancestor recomputed. A leaf named twice gets the larger value.

    In place under jit only if every other read of `tree` in the same call feeds `values` (see the
    module docstring)."""
    half = tree.shape[-1] // 2
    if indices.size == 0:
        return tree
    nodes, values = jax.lax.sort((indices.reshape(-1) + half, values.reshape(-1).astype(jnp.float32)), num_keys=2)
    # Sorted by leaf, then value: every copy of a repeated leaf takes the last (largest) of its run,
    # so the duplicates of the one scatter all write the same value.
    run_ends = jnp.append(nodes[1:] != nodes[:-1], True)
    position = jnp.arange(nodes.shape[0])
    tree = tree.at[nodes].set(values[jax.lax.cummin(jnp.where(run_ends, position, nodes.shape[0]), reverse=True)])
    for _ in range(depth(tree)):
        nodes = nodes // 2
        tree = tree.at[nodes].set(tree[2 * nodes] + tree[2 * nodes + 1])
    return tree


def build(leaf_values) -> np.ndarray:
    """The tree (..., 2L) of leaves (..., L), L a power of two, bottom-up on the host (numpy
    float32); leading axes (agents) are kept."""
    leaf_values = np.asarray(leaf_values, np.float32)
    half = leaf_values.shape[-1]
    tree = np.zeros(leaf_values.shape[:-1] + (2 * half,), np.float32)
    tree[..., half:] = leaf_values
    start = half
    while start > 1:
        start //= 2
        tree[..., start : 2 * start] = tree[..., 2 * start : 4 * start : 2] + tree[..., 2 * start + 1 : 4 * start : 2]
    return tree


def find(tree: jnp.ndarray, targets: jnp.ndarray) -> jnp.ndarray:
    """The leaf whose cumulative-sum interval holds each of `targets` (any shape, in [0, total)):
    int32 leaf indices of the same shape. Descends right only into a subtree of positive sum, so a
    target rounded up to the total still lands on a leaf of positive value."""
    node = jnp.ones(targets.shape, jnp.int32)
    for _ in range(depth(tree)):
        left = 2 * node
        left_sum = tree[left]
        right = (targets >= left_sum) & (tree[left + 1] > 0)
        targets = jnp.where(right, targets - left_sum, targets)
        node = jnp.where(right, left + 1, left)
    return node - tree.shape[-1] // 2


def sample(tree: jnp.ndarray, key: jax.Array, shape: tuple) -> tuple:
    """Leaves drawn with replacement, each with probability value / total: (indices int32, probs
    float32), both of `shape`."""
    targets = jax.random.uniform(key, shape, jnp.float32) * total(tree)
    indices = find(tree, targets)
    return indices, leaves(tree)[indices] / total(tree)

"""Few-array packing of a pytree, for cheap calls across the jit boundary.

A jitted call costs about a microsecond per argument leaf before any work, so the many leaves of
an AgentState would cost as much as a third of a gradient step (BENCHMARKS.md, "Speed and
ceilings"). `Packer` groups the small leaves by dtype into one flat array each; the jitted step
unpacks them with static slices. Large leaves (replay storage, the flat param, target and Adam
vectors) travel as they are: they are updated in place under donation, and slicing them out and
concatenating them back cost more (kernels and copies of every weight) than an argument.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

LARGE = 1024  # elements per agent from which a leaf travels on its own


class Packer:
    """Packs trees shaped like `template` with `batch_ndim` leading batch axes (e.g. agents)."""

    def __init__(self, template, batch_ndim: int = 1):
        leaves, self.treedef = jax.tree.flatten(template)
        self.batch_ndim = batch_ndim
        self.shapes = [tuple(x.shape[batch_ndim:]) for x in leaves]
        self.dtypes = [jnp.dtype(x.dtype) for x in leaves]
        self.large = [i for i, s in enumerate(self.shapes) if math.prod(s) >= LARGE]
        groups: dict = {}
        self.slots = {}  # leaf index -> (group dtype, start, stop)
        for i, (shape, dtype) in enumerate(zip(self.shapes, self.dtypes)):
            if i in self.large:
                continue
            start = groups.get(dtype, 0)
            groups[dtype] = start + math.prod(shape)
            self.slots[i] = (dtype, start, groups[dtype])
        self.group_dtypes = sorted(groups, key=str)

    def pack(self, tree):
        """(large leaves..., one flat array per small-leaf dtype...): a tuple of arrays."""
        leaves = jax.tree.leaves(tree)
        batch = leaves[0].shape[: self.batch_ndim]
        flat = {d: [] for d in self.group_dtypes}
        for i, x in enumerate(leaves):
            if i not in self.large:
                flat[self.dtypes[i]].append(jnp.reshape(x, batch + (-1,)))
        groups = tuple(jnp.concatenate(flat[d], axis=-1) for d in self.group_dtypes)
        return tuple(leaves[i] for i in self.large) + groups

    def unpack(self, packed):
        """The tree that `pack` packed."""
        large, groups = packed[: len(self.large)], packed[len(self.large) :]
        by_dtype = dict(zip(self.group_dtypes, groups))
        batch = (groups or large)[0].shape[: self.batch_ndim]
        leaves = []
        for i, shape in enumerate(self.shapes):
            if i in self.large:
                leaves.append(large[self.large.index(i)])
            else:
                dtype, start, stop = self.slots[i]
                leaves.append(jnp.reshape(by_dtype[dtype][..., start:stop], batch + shape))
        return jax.tree.unflatten(self.treedef, leaves)

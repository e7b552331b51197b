"""A pure ring buffer of explicit transitions held in one device array.

Each row is one whole transition `(obs, action, reward, next_obs, terminated)`, so a sampled row can
never pair steps from two episodes. The fields share one float32 matrix, `[obs | action | reward |
next_obs | terminated]`, so adding and sampling are one scatter and one gather (per-op cost, not
bytes, dominates at these sizes). `init`, `add` and `sample` are pure: they take a buffer state and
return a new one; `add` under `jit` with the state donated writes in place.

`uniform` bundles them as a `Replay` record (flashbax's shape: `init / add / sample / can_sample`,
plus the `trim / untrim` that checkpoints use). `sample` returns the rows with their indices and
the probability each had of being drawn, so a prioritized buffer is another record of the same
shape (with `set_priorities`) and the learner's importance weights come from `probs`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, NamedTuple

import warnings

import chex
import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxlander.replay import sumtree


class Transition(struct.PyTreeNode):
    """A batch of transitions; every field shares the leading batch shape."""

    obs: jnp.ndarray  # (..., obs_dim) float32
    action: jnp.ndarray  # (...,) int32
    reward: jnp.ndarray  # (...,) float32
    next_obs: jnp.ndarray  # (..., obs_dim) float32: the true next obs, also at episode ends
    terminated: jnp.ndarray  # (...,) bool: no bootstrapping from next_obs (not set on truncation)
    # (...,) float32: the bootstrap discount of an n-step transition (gamma^k, k the steps it spans);
    # None: a one-step transition, discounted by the agent's gamma. Stored as one more column.
    discount: jnp.ndarray | None = None


def row_width(obs_dim: int, discount: bool = False) -> int:
    """Floats per stored transition (one more where rows carry an n-step discount)."""
    return 2 * obs_dim + 3 + int(discount)


def to_rows(batch: Transition, xp=jnp) -> jnp.ndarray:
    """Transitions (..., fields) as rows (..., row_width) float32; `xp` may be numpy on the host."""
    f32 = lambda x: xp.asarray(x, xp.float32)
    extra = [] if batch.discount is None else [f32(batch.discount)[..., None]]
    return xp.concatenate(
        [
            f32(batch.obs),
            f32(batch.action)[..., None],
            f32(batch.reward)[..., None],
            f32(batch.next_obs),
            f32(batch.terminated)[..., None],
        ]
        + extra,
        axis=-1,
    )


def write_rows(batch: Transition, out: np.ndarray) -> np.ndarray:
    """`to_rows` on the host into `out[..., :row_width]` by slices (no concatenate); returns `out`."""
    d = np.shape(batch.obs)[-1]
    out[..., :d] = batch.obs
    out[..., d] = batch.action
    out[..., d + 1] = batch.reward
    out[..., d + 2 : 2 * d + 2] = batch.next_obs
    out[..., 2 * d + 2] = batch.terminated
    return out


def from_rows(rows: jnp.ndarray, obs_dim: int) -> Transition:
    """Inverse of `to_rows` (actions are small integers, exact in float32); rows one column wider
    than `row_width(obs_dim)` carry the n-step discount."""
    d = obs_dim
    return Transition(
        obs=rows[..., :d],
        action=rows[..., d].astype(jnp.int32),
        reward=rows[..., d + 1],
        next_obs=rows[..., d + 2 : 2 * d + 2],
        terminated=rows[..., 2 * d + 2] > 0.5,
        discount=rows[..., 2 * d + 3] if rows.shape[-1] > row_width(d) else None,
    )


class ReplayState(struct.PyTreeNode):
    """Ring-buffer state: `rows` of transitions, the next write position and the filled count."""

    rows: jnp.ndarray  # (capacity, row_width) float32
    index: jnp.ndarray  # () int32, next row to write
    size: jnp.ndarray  # () int32, filled rows, <= capacity

    @property
    def capacity(self) -> int:
        return self.rows.shape[0]

    @property
    def obs_dim(self) -> int:
        return (self.rows.shape[-1] - 3) // 2  # also for rows with the n-step discount column (2d+4)


def init(capacity: int, obs_dim: int, discount: bool = False) -> ReplayState:
    """An empty buffer of `capacity` rows of `obs_dim`-dimensional observations (and, with
    `discount`, the n-step discount column)."""
    return ReplayState(
        rows=jnp.zeros((capacity, row_width(obs_dim, discount)), jnp.float32),
        index=jnp.zeros((), jnp.int32),
        size=jnp.zeros((), jnp.int32),
    )


def add(buffer: ReplayState, batch: Transition | jnp.ndarray, write: jnp.ndarray | bool = True) -> ReplayState:
    """Append the n transitions of `batch` (a Transition or rows (n, row_width)), overwriting the oldest.

    `write` (a scalar bool, may be traced) turns the whole add into a no-op without a Python branch.
    """
    new = to_rows(batch) if isinstance(batch, Transition) else batch
    n = new.shape[0]
    chex.assert_shape(new, (n, buffer.rows.shape[1]))
    capacity = buffer.capacity
    write = jnp.asarray(write, jnp.bool_)
    idx = (buffer.index + jnp.arange(n, dtype=jnp.int32)) % capacity
    # A frozen writer rewrites the rows' old contents: every index stays in range, which keeps the
    # scatter in place under donation (an out-of-range "drop" scatter made XLA copy the buffer).
    new = jnp.where(write, new, buffer.rows[idx])
    added = jnp.where(write, n, 0).astype(jnp.int32)
    return buffer.replace(  # a prioritized buffer keeps its tree (see `prioritized`)
        rows=buffer.rows.at[idx].set(new, unique_indices=True),
        index=(buffer.index + added) % capacity,
        size=jnp.minimum(buffer.size + added, capacity),
    )


class Sample(NamedTuple):
    """Sampled transitions with where they came from; every field leads with the sample shape."""

    batch: Transition
    indices: jnp.ndarray  # int32: the buffer row of each sample
    probs: jnp.ndarray  # float32: the probability that row had of being drawn (1/size, uniform)


def sample(buffer: ReplayState, key: jax.Array, shape: tuple[int, ...]) -> Sample:
    """Transitions drawn uniformly with replacement from the filled rows; fields lead with `shape`.

    The buffer must hold at least one row; callers gate learning on `size` (see `agent.step`).
    Indices are 32 random bits modulo `size`: one threefry call, where `jax.random.randint` makes
    three (a split and two draws), each a 5-round loop of small kernels on the CPU. Rows then
    differ in probability by at most size / 2**32 relative (2.3e-4 for a 1,000,000-row buffer).
    """
    bits = jax.random.bits(key, shape, jnp.uint32)
    size = jnp.maximum(buffer.size, 1)
    idx = (bits % size.astype(jnp.uint32)).astype(jnp.int32)
    probs = jnp.broadcast_to(1.0 / size.astype(jnp.float32), shape)
    return Sample(from_rows(buffer.rows[idx], buffer.obs_dim), idx, probs)


def can_sample(buffer: ReplayState, min_size: int) -> jnp.ndarray:
    """() bool: the buffer holds at least `min_size` transitions."""
    return buffer.size >= min_size


def trim(buffer: ReplayState) -> ReplayState:
    """The buffer (possibly stacked over agents) without the rows past the fullest one: those were
    never written, so a checkpoint need not store them. `untrim` restores the capacity."""
    filled = int(np.max(np.asarray(buffer.size))) if buffer.size.size else 0
    return buffer.replace(rows=buffer.rows[..., : max(filled, 1), :])


def untrim(buffer: ReplayState, capacity: int) -> ReplayState:
    """Inverse of `trim`: zero rows appended up to `capacity` (host arrays in, host arrays out)."""
    rows = np.asarray(buffer.rows)
    if rows.shape[-2] > capacity:
        raise ValueError(f"{rows.shape[-2]} replay rows do not fit a capacity of {capacity}")
    full = np.zeros(rows.shape[:-2] + (capacity, rows.shape[-1]), rows.dtype)
    full[..., : rows.shape[-2], :] = rows
    return buffer.replace(rows=full)


def filled_at_random(buffer: ReplayState, key: jax.Array, obs_dim: int, num_actions: int) -> ReplayState:
    """`buffer` full of random transitions with valid actions and none terminated, so sampling spans
    every row: what a benchmark of the learner's ceiling trains on (api/ceilings.py)."""
    rows = jax.random.normal(key, buffer.rows.shape, jnp.float32)
    rows = rows.at[..., obs_dim].set(jnp.floor(jnp.abs(rows[..., obs_dim])) % num_actions)
    rows = rows.at[..., 2 * obs_dim + 2].set(0.0)
    return buffer.replace(rows=rows, size=jnp.full(buffer.size.shape, buffer.rows.shape[-2], jnp.int32))


@dataclass(frozen=True)
class Replay:
    """A replay buffer as a record of pure functions over its state (see `uniform`)."""

    init: Callable[[], ReplayState]
    add: Callable[..., ReplayState]  # (state, transitions or rows (n, row_width), write) -> state
    sample: Callable[..., Sample]  # (state, key, shape) -> Sample
    can_sample: Callable[[ReplayState], jnp.ndarray]  # state -> () bool: learning may start
    trim: Callable[[ReplayState], ReplayState]  # what a checkpoint stores (host side)
    untrim: Callable[[ReplayState], ReplayState]  # a stored buffer back to its full shape
    # (state, indices, priorities, write) -> state, for a prioritized buffer; None: the learner need
    # not compute per-sample TD errors (the uniform buffer's program then has no priority updates)
    set_priorities: Callable[..., ReplayState] | None = None


def uniform(capacity: int, obs_dim: int, min_size: int, discount: bool = False) -> Replay:
    """The uniform ring buffer of `capacity` rows; learning may start from `min_size` rows.
    `discount`: rows carry an n-step discount column."""
    return Replay(
        init=lambda: init(capacity, obs_dim, discount),
        add=add,
        sample=sample,
        can_sample=lambda buffer: can_sample(buffer, min_size),
        trim=trim,
        untrim=lambda buffer: untrim(buffer, capacity),
    )


def contents(buffer: ReplayState) -> Transition:
    """The filled rows, oldest first (for tests and inspection; not for the hot path)."""
    start = jnp.where(buffer.size < buffer.capacity, 0, buffer.index)
    order = (start + jnp.arange(buffer.capacity)) % buffer.capacity
    return from_rows(buffer.rows[order[: int(buffer.size)]], buffer.obs_dim)


# ---- prioritized replay (Schaul et al. 2016, proportional) --------------------------------------


class PrioritizedState(ReplayState):
    """A ring buffer with a sum tree of the rows' priorities (sumtree.py): row i is drawn with
    probability tree leaf i / total. Leaves hold p_i^alpha (the agent applies alpha), so sampling is
    one descent of the tree."""

    tree: jnp.ndarray  # (2L,) float32, L = sumtree.num_leaves(capacity)
    max_priority: jnp.ndarray  # () float32: the largest leaf value set so far, given to new rows


def init_prioritized(capacity: int, obs_dim: int, discount: bool = False) -> PrioritizedState:
    """An empty prioritized buffer; the first rows get priority 1."""
    b = init(capacity, obs_dim, discount)
    return PrioritizedState(
        rows=b.rows, index=b.index, size=b.size, tree=sumtree.init(capacity), max_priority=jnp.ones((), jnp.float32)
    )


def add_prioritized(buffer: PrioritizedState, batch, write=True) -> PrioritizedState:
    """`add`, and the new rows get the largest priority so far (so each is likely drawn soon)."""
    n = batch.shape[0] if not isinstance(batch, Transition) else batch.reward.shape[0]
    idx = (buffer.index + jnp.arange(n, dtype=jnp.int32)) % buffer.capacity
    values = jnp.where(write, buffer.max_priority, sumtree.leaves(buffer.tree)[idx])
    return add(buffer, batch, write).replace(tree=sumtree.update(buffer.tree, idx, values))


def sample_prioritized(buffer: PrioritizedState, key: jax.Array, shape: tuple[int, ...]) -> Sample:
    """Rows drawn with replacement in proportion to their tree leaves; fields lead with `shape`.
    `probs` are leaf / total, for the importance weights."""
    idx, probs = sumtree.sample(buffer.tree, key, shape)
    idx = jnp.minimum(idx, jnp.maximum(buffer.size, 1) - 1)  # only rounding could pass the filled rows
    return Sample(from_rows(buffer.rows[idx], buffer.obs_dim), idx, probs)


def set_priorities(buffer: PrioritizedState, indices, priorities, write=True) -> PrioritizedState:
    """The buffer with rows `indices` given leaf values `priorities` (same shape, p^alpha). Where
    `write` is False or a priority is not finite, the row keeps its value."""
    old = sumtree.leaves(buffer.tree)[indices]
    values = jnp.where(jnp.asarray(write, jnp.bool_) & jnp.isfinite(priorities), priorities, old)
    return buffer.replace(
        tree=sumtree.update(buffer.tree, indices, values),
        max_priority=jnp.maximum(buffer.max_priority, jnp.max(values)),
    )


def trim_prioritized(buffer: PrioritizedState) -> PrioritizedState:
    """`trim`, and the tree cut to its filled leaves (the inner nodes follow from them)."""
    trimmed = trim(buffer)
    filled = trimmed.rows.shape[-2]
    half = buffer.tree.shape[-1] // 2
    return trimmed.replace(tree=buffer.tree[..., half : half + filled])


def untrim_prioritized(buffer: PrioritizedState, capacity: int) -> PrioritizedState:
    """Inverse of `trim_prioritized`: the rows back to `capacity`, the tree rebuilt from the leaves
    (bitwise the tree it was, since every update recomputes parents from children)."""
    full = untrim(buffer, capacity)
    leaves = np.asarray(buffer.tree)
    padded = np.zeros(leaves.shape[:-1] + (sumtree.num_leaves(capacity),), np.float32)
    padded[..., : leaves.shape[-1]] = leaves
    return full.replace(tree=sumtree.build(padded))


def prioritized(capacity: int, obs_dim: int, min_size: int, discount: bool = False) -> Replay:
    """The proportional prioritized buffer of `capacity` rows, a `Replay` with `set_priorities`."""
    return Replay(
        init=lambda: init_prioritized(capacity, obs_dim, discount),
        add=add_prioritized,
        sample=sample_prioritized,
        can_sample=lambda buffer: can_sample(buffer, min_size),
        trim=trim_prioritized,
        untrim=lambda buffer: untrim_prioritized(buffer, capacity),
        set_priorities=set_priorities,
    )


_RENAMED = {"ReplayBuffer": "ReplayState", "PrioritizedBuffer": "PrioritizedState"}


def __getattr__(name):
    if name in _RENAMED:
        new = _RENAMED[name]
        warnings.warn(f"jaxlander.replay.{name} is deprecated; use {new}", DeprecationWarning, stacklevel=2)
        return globals()[new]
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

"""n-step returns, folded on the device before transitions reach the replay buffer.

The agent keeps, per sub-env, its last K-1 one-step transitions (`Window`, in the agent state, so
checkpoints and compaction carry it). Each vector step appends the N new ones and emits, per
sub-env, the K-step transition that starts at the oldest of its window:

    reward   = sum_{k<=m} gamma^k r_k      m: the first step of the window whose episode ended
    next_obs = next_obs_m                   (the true last observation at an episode end)
    terminated = terminated_m               discount = gamma^(m+1)    (m = K-1 if none ended)

So a return never crosses an episode boundary, and bootstraps on truncation only, as the one-step
target does. The K-step transition of step t is stored at step t+K-1 (one scatter per add); the
first K-1 steps store nothing, and a run's last K-1 are never stored."""

from __future__ import annotations

import jax.numpy as jnp
from flax import struct

from jaxlander import replay


class Window(struct.PyTreeNode):
    """The last K-1 one-step transitions of each of an agent's N sub-envs."""

    rows: jnp.ndarray  # (K-1, N, row_width) float32, oldest first
    done: jnp.ndarray  # (K-1, N) bool: the sub-env's episode ended at that step
    pushed: jnp.ndarray  # () int32 vector steps appended so far (capped at K-1)


def init(n_step: int, num_envs: int, obs_dim: int) -> Window:
    """An empty window for K = n_step >= 2."""
    return Window(
        rows=jnp.zeros((n_step - 1, num_envs, replay.row_width(obs_dim)), jnp.float32),
        done=jnp.zeros((n_step - 1, num_envs), jnp.bool_),
        pushed=jnp.zeros((), jnp.int32),
    )


def fold(rows, done, gamma, obs_dim: int) -> replay.Transition:
    """The K-step transitions of K consecutive steps. rows (K, N, row_width) one-step rows, oldest
    first; done (K, N) bool; gamma (). Returns a Transition with leading dim N and `discount` set."""
    t = replay.from_rows(rows, obs_dim)
    k = rows.shape[0]
    ended_before = jnp.cumsum(done.astype(jnp.int32), axis=0) - done.astype(jnp.int32)
    alive = ended_before == 0  # (K, N): step k belongs to the first step's episode
    powers = jnp.power(gamma, jnp.arange(k, dtype=jnp.float32))  # (K,)
    reward = jnp.sum(jnp.where(alive, powers[:, None] * t.reward, 0.0), axis=0)
    last = jnp.sum(alive.astype(jnp.int32), axis=0) - 1  # (N,) m
    pick = lambda x: jnp.take_along_axis(x, last.reshape((1, -1) + (1,) * (x.ndim - 2)), axis=0)[0]
    return replay.Transition(
        obs=t.obs[0],
        action=t.action[0],
        reward=reward,
        next_obs=pick(t.next_obs),
        terminated=pick(t.terminated),
        discount=jnp.power(gamma, (last + 1).astype(jnp.float32)),
    )


def push(window: Window, rows, done, gamma, obs_dim: int, write=True):
    """Append one vector step (rows (N, row_width), done (N,)). Returns (window, the N K-step
    transitions starting K-1 steps ago as replay rows (N, row_width + 1), whether they are real:
    () bool, False until the window was full). With `write` False the window is left as it was."""
    all_rows = jnp.concatenate([window.rows, rows[None]], axis=0)
    all_done = jnp.concatenate([window.done, done[None]], axis=0)
    out = replay.to_rows(fold(all_rows, all_done, gamma, obs_dim))
    k = all_rows.shape[0]
    write = jnp.asarray(write, jnp.bool_)
    full = window.pushed >= k - 1
    new = Window(
        rows=jnp.where(write, all_rows[1:], window.rows),
        done=jnp.where(write, all_done[1:], window.done),
        pushed=jnp.where(write, jnp.minimum(window.pushed + 1, k - 1), window.pushed),
    )
    return new, out, write & full

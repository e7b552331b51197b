"""Per-transition TD targets and the batch TD loss.

Each target function takes one transition's arrays (rlax style) and is vmapped over the batch:
  q_learning_target:  r + discount * max_a q_next(a)
  double_q_target:    r + discount * q_next_value(argmax_a q_next_selector(a))
`td_target` picks between the report's three targets with per-agent flags, so DQN, DQN with a
target net and Double DQN are one compiled program.
"""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp
import optax


def q_learning_target(reward, discount, q_next):
    """One-step Q-learning target. reward, discount: (); q_next: (num_actions,). Returns ()."""
    chex.assert_rank([reward, discount, q_next], [0, 0, 1])
    return reward + discount * jnp.max(q_next)


def double_q_target(reward, discount, q_next_value, q_next_selector):
    """Double Q-learning target: the selector picks the action, the value net evaluates it. Returns ()."""
    chex.assert_rank([reward, discount, q_next_value, q_next_selector], [0, 0, 1, 1])
    return reward + discount * q_next_value[jnp.argmax(q_next_selector)]


def td_target(reward, discount, q_next_online, q_next_target, use_target, double):
    """The TD target of one transition for any of the three algorithms.

    use_target=False, double=False: DQN as in the report, bootstrapping from the online net.
    use_target=True,  double=False: DQN with a target network (max over the target net).
    use_target=True,  double=True:  Double DQN (online selects, target evaluates).
    The flags are () bool arrays, so agents of a vmapped population may differ. Returns ().
    """
    q_value = jnp.where(use_target, q_next_target, q_next_online)
    q_selector = jnp.where(double, q_next_online, q_value)
    return double_q_target(reward, discount, q_value, q_selector)


def td_loss(q, action, target, kind: str):
    """Mean TD loss over a batch. q: (B, A); action: (B,); target: (B,), gradient stopped here.

    Returns (loss, q_taken) with q_taken (B,) the Q-values of the actions taken.
    """
    chex.assert_rank([q, action, target], [2, 1, 1])
    chex.assert_equal_shape_prefix([q, action, target], 1)
    q_taken = jnp.take_along_axis(q, action[:, None], axis=1)[:, 0]
    error = q_taken - jax.lax.stop_gradient(target)
    if kind == "mse":
        per_example = jnp.square(error)
    elif kind == "huber":
        per_example = optax.huber_loss(error, delta=1.0)
    else:
        raise ValueError(f"unknown loss {kind!r}")
    return jnp.mean(per_example), q_taken

"""Exploration: ε schedules and ε-greedy action selection."""

from __future__ import annotations

import jax
import jax.numpy as jnp


def exponential_epsilon(count, eps_start, eps_min, eps_decay):
    """max(eps_min, eps_start * eps_decay**count): the report's multiplicative decay.

    `count` is finished episodes or gradient steps, whichever the decay is applied per.
    """
    return jnp.maximum(eps_min, eps_start * jnp.power(eps_decay, count.astype(jnp.float32)))


def linear_epsilon(env_steps, eps_start, eps_min, decay_steps):
    """eps_start moving linearly to eps_min over `decay_steps` env steps, then constant."""
    frac = jnp.minimum(env_steps.astype(jnp.float32) / decay_steps, 1.0)
    return eps_start + frac * (eps_min - eps_start)


def epsilon_greedy(key, q_values, epsilon):
    """Actions (...,) int32 for Q-values (..., num_actions): uniform with probability ε, else greedy."""
    k_explore, k_action = jax.random.split(key)
    batch_shape = q_values.shape[:-1]
    greedy = jnp.argmax(q_values, axis=-1).astype(jnp.int32)
    random = jax.random.randint(k_action, batch_shape, 0, q_values.shape[-1], dtype=jnp.int32)
    explore = jax.random.uniform(k_explore, batch_shape) < epsilon
    return jnp.where(explore, random, greedy)

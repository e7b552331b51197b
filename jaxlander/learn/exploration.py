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
    """Actions (...,) int32 for Q-values (..., num_actions): uniform with probability ε, else greedy.

    One draw of random bits gives both coins: the top 24 bits of the first word are a uniform
    float in [0, 1) for the explore test, the second word modulo num_actions the random action
    (one threefry call instead of the five of split + uniform + randint; the modulo's bias is
    num_actions / 2**32).
    """
    batch_shape = q_values.shape[:-1]
    bits = jax.random.bits(key, (2,) + batch_shape, jnp.uint32)
    greedy = jnp.argmax(q_values, axis=-1).astype(jnp.int32)
    random = (bits[1] % q_values.shape[-1]).astype(jnp.int32)
    explore = (bits[0] >> 8).astype(jnp.float32) * (1.0 / (1 << 24)) < epsilon
    return jnp.where(explore, random, greedy)

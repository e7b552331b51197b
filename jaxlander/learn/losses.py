"""TD targets, one function per algorithm in a registry, and the batch TD loss.

Every target is written for ONE transition, rlax style, with the same signature:

    target(reward, discount, q_next_online, q_next_target) -> ()

`q_next_online` are the online net's Q-values at the next observation, `q_next_target` the
bootstrap net's: the target net, or the online net again for agents without one (the report's
DQN). The agent vmaps the function over the minibatch. `TD_TARGETS` maps each `--algo` name to its
function; `register_td_target` adds one, and a population that mixes algorithms selects per agent
with `lax.switch` (see Agent.td_target), so a new algorithm is one function and one entry.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import chex
import jax
import jax.numpy as jnp
import optax

from jaxlander.config import families
from jaxlander.config.choices import register_algo


def q_learning_target(reward, discount, q_next):
    """One-step Q-learning target r + discount * max_a q_next(a). reward, discount: (); q_next: (A,)."""
    chex.assert_rank([reward, discount, q_next], [0, 0, 1])
    return reward + discount * jnp.max(q_next)


def double_q_target(reward, discount, q_next_value, q_next_selector):
    """Double Q-learning target: the selector picks the action, the value net evaluates it. Returns ()."""
    chex.assert_rank([reward, discount, q_next_value, q_next_selector], [0, 0, 1, 1])
    return reward + discount * q_next_value[jnp.argmax(q_next_selector)]


class TDTarget(NamedTuple):
    """A registered TD target: its per-transition function and whether it needs a target network."""

    fn: Callable  # (reward, discount, q_next_online, q_next_target) -> ()
    needs_target_net: bool


def _dqn(reward, discount, q_next_online, q_next_target):
    """DQN: max over the bootstrap net (the target net, or the online net without one)."""
    del q_next_online
    return q_learning_target(reward, discount, q_next_target)


def _double_dqn(reward, discount, q_next_online, q_next_target):
    """Double DQN: the online net selects, the target net evaluates."""
    return double_q_target(reward, discount, q_next_target, q_next_online)


# The DQN family's target functions by --algo name. The names, and whether each needs a target
# net, are the one registry's (config/families/dqn.py declares them); this is their functions.
TD_TARGETS: dict[str, TDTarget] = {
    name: TDTarget(fn, needs_target_net=families.needs_target_net(name))
    for name, fn in (("dqn", _dqn), ("double_dqn", _double_dqn))
}
if list(TD_TARGETS) != list(families.of("dqn").algos)[: len(TD_TARGETS)]:
    raise ValueError(f"the DQN family declares {list(families.of('dqn').algos)}, its targets are {list(TD_TARGETS)}")
BUILT_IN = tuple(TD_TARGETS)


def register_td_target(name: str, fn: Callable, needs_target_net: bool = True) -> None:
    """Make `fn(reward, discount, q_next_online, q_next_target) -> ()` trainable as `--algo name`.

    Register it before building a config that names it (and again before resuming such a run).
    A name is registered once; the one exception is a notebook cell run again, which defines the
    function anew: a function of the same module and qualified name, as needy of a target net,
    replaces the one it redefines, in the same registry position. The built-in targets are never
    replaced.
    """
    if name in TD_TARGETS:
        old = TD_TARGETS[name]
        if name in BUILT_IN or _qualified(old.fn) != _qualified(fn) or old.needs_target_net != needs_target_net:
            raise ValueError(f"a TD target named {name!r} is already registered")
        TD_TARGETS[name] = TDTarget(fn, needs_target_net)  # a dict keeps its key's position: the same id
        return
    register_algo(name, needs_target_net)  # a valid --algo from now on (config/choices.py)
    TD_TARGETS[name] = TDTarget(fn, needs_target_net)


def _qualified(fn) -> tuple:
    return getattr(fn, "__module__", None), getattr(fn, "__qualname__", None)


def td_target_id(name: str) -> int:
    """The registry position of target `name` (what an agent's hyperparameters store; checkpoints
    keep the names of the positions, runtime/checkpoint.py)."""
    return list(TD_TARGETS).index(name)


def td_loss(q, action, target, kind: str, weights=None):
    """Mean TD loss over a batch. q: (B, A); action: (B,); target: (B,), gradient stopped here.

    weights (B,): per-example importance weights (prioritized replay); None is the plain mean.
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
    if weights is not None:
        chex.assert_equal_shape([weights, per_example])
        per_example = weights * per_example
    return jnp.mean(per_example), q_taken

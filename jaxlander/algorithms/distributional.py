"""The learning side of the distributional families (C51, QR-DQN, Rainbow), for ONE agent.

A family gives a `Head`: how its network's (..., A, N) outputs read as expected Q-values and the
per-transition loss against the target net's outputs. This module holds the rest (the state, the
fused step: observe, K scanned gradient steps with the target update inside each, act; PER with
the per-sample loss as priority; ε-greedy or noisy acting), built on DQN's parts in
algorithms/dqn.py (`store`, `apply_update`, `keep_if_inactive`, `schedule_hparams`).

The params greedy evaluation and export use are `(weights, head)`: the flat weights (a noisy
net's run as its mean weights) and the agent's own head values (C51's v_min/v_max, from which the
support is built), so an export carries its support.

Noisy nets (`noisy` on) draw from the agent's key, split only then: one key per gradient step of
the scan, split three ways (the online pass at s, the target pass at s', the online pass at s'
for double selection), and one per act call. Double selection is a per-agent selector.
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import optax
from flax import struct
from jax.flatten_util import ravel_pytree

from jaxlander import replay
from jaxlander.algorithms.dqn import LearnedState, apply_update, fresh_state, keep_if_inactive, schedule_hparams, store
from jaxlander.algorithms.protocol import Algorithm, Checkpointing, Metrics
from jaxlander.config import Config, variant_configs
from jaxlander.learn import exploration, nstep, per, precision
from jaxlander.learn.heads import DistributionalQNetwork


class Head(NamedTuple):
    """A family's reading of its network's outputs (..., A, N), N = `num_outputs`."""

    num_outputs: int
    hparams: Callable  # (single-agent Config) -> the family's per-agent () arrays by name (HParams.head)
    q: Callable  # (outputs (..., A, N), head hp) -> expected Q (..., A)
    loss: Callable  # (out (A, N), action, reward, discount, next_out (A, N), next_action, head hp) -> ()
    export_meta: Callable  # (Config) -> dict an export carries (the support, the quantile levels)


class HParams(struct.PyTreeNode):
    """Per-agent hyperparameters as arrays (agents of one program may differ in each)."""

    lr: jnp.ndarray
    gamma: jnp.ndarray
    tau: jnp.ndarray  # soft: Polyak rate per gradient step; hard: 1.0 (copy when due)
    target_period: jnp.ndarray
    eps_start: jnp.ndarray
    eps_min: jnp.ndarray
    eps_decay: jnp.ndarray
    eps_decay_steps: jnp.ndarray
    eps_per_episode: jnp.ndarray  # () bool
    double: jnp.ndarray  # () bool: the online net selects the next action
    sigma0: jnp.ndarray  # noisy layers' initial σ₀ (read at init only)
    head: dict  # the family's own (Head.hparams)
    per: per.PERParams | None = None


class State(struct.PyTreeNode):
    """One agent's state: only arrays."""

    params: jnp.ndarray  # (num_params,) float32, the flat network weights
    target_params: jnp.ndarray
    opt_state: Any
    buffer: replay.ReplayState
    key: jnp.ndarray
    env_steps: jnp.ndarray
    grad_steps: jnp.ndarray
    episodes: jnp.ndarray
    hp: HParams
    nstep: nstep.Window | None = None


def hparams(config: Config, head: Head) -> HParams:
    """The per-agent hyperparameters of `config` (a single variant)."""
    return HParams(
        **schedule_hparams(config),
        eps_per_episode=jnp.asarray(config.eps_decay_unit == "episode"),
        double=jnp.asarray(bool(config.double)),
        sigma0=jnp.asarray(config.sigma0, jnp.float32),
        head=head.hparams(config),
        per=per.per_params(config) if config.prioritized else None,
    )


class Learned(NamedTuple):
    """What `_learn` reports over its scanned gradient steps."""

    loss: jnp.ndarray  # () mean
    q_mean: jnp.ndarray  # () mean expected Q(s, a) of the minibatches
    finite: jnp.ndarray  # () bool
    per_sample: jnp.ndarray | None  # (updates, batch) losses, where the buffer sets priorities


class _Parts(NamedTuple):
    """What the agent's functions close over."""

    config: Config
    obs_dim: int
    head: Head
    network: DistributionalQNetwork
    unravel: Callable
    optimizer: optax.GradientTransformation
    replay: replay.Replay
    double: tuple  # the population's double-selection options (one: compiled in)


def _parts(config: Config, obs_dim: int, num_actions: int, head: Head) -> _Parts:
    chain = [optax.clip_by_global_norm(config.max_grad_norm)] if config.max_grad_norm is not None else []
    chain.append(optax.scale_by_adam())  # the learning rate is per agent, applied in the step
    network = DistributionalQNetwork(
        num_actions=num_actions,
        num_atoms=head.num_outputs,
        hidden=tuple(config.hidden),
        dtype=precision.compute_dtype(config.precision),
        dueling=config.dueling,
        noisy=bool(config.noisy),
    )
    template = jax.eval_shape(network.init, jax.random.PRNGKey(0), jnp.zeros((1, obs_dim), jnp.float32))
    _, unravel = ravel_pytree(jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), template))
    record = replay.prioritized if config.prioritized else replay.uniform
    buffer = record(config.buffer_size, obs_dim, max(config.learning_starts, config.batch_size), config.n_step > 1)
    double = tuple(dict.fromkeys(bool(v.double) for v in variant_configs(config)))
    return _Parts(config, obs_dim, head, network, unravel, optax.chain(*chain), buffer, double)


def _outputs(p: _Parts, params, obs, key=None):
    return p.network.apply(p.unravel(params), obs, key)


def _epsilon(p: _Parts, state: State):
    hp = state.hp
    if p.config.noisy:
        return jnp.zeros((), jnp.float32)
    if p.config.eps_schedule == "linear":
        return exploration.linear_epsilon(state.env_steps, hp.eps_start, hp.eps_min, hp.eps_decay_steps)
    count = jnp.where(hp.eps_per_episode, state.episodes, state.grad_steps)
    return exploration.exponential_epsilon(count, hp.eps_start, hp.eps_min, hp.eps_decay)


def _loss(p: _Parts, params, target_params, batch: replay.Transition, hp: HParams, weights, key):
    """The minibatch's mean loss (each row's scaled by `weights` if given); returns
    (loss, (q_taken (B,), per-sample losses (B,)))."""
    k_online, k_target, k_next = jax.random.split(key, 3) if key is not None else (None, None, None)
    out = _outputs(p, params, batch.obs, k_online)  # (B, A, N)
    next_target = jax.lax.stop_gradient(_outputs(p, target_params, batch.next_obs, k_target))
    selector = next_target
    if p.double != (False,):
        next_online = jax.lax.stop_gradient(_outputs(p, params, batch.next_obs, k_next))
        selector = next_online if p.double == (True,) else jnp.where(hp.double, next_online, next_target)
    next_action = jnp.argmax(p.head.q(selector, hp.head), axis=-1)
    gamma = hp.gamma if batch.discount is None else batch.discount
    discount = gamma * (1.0 - batch.terminated.astype(jnp.float32))
    per_sample = jax.vmap(p.head.loss, in_axes=(0, 0, 0, 0, 0, 0, None))(
        out, batch.action, batch.reward, discount, next_target, next_action, hp.head
    )
    q_taken = jnp.take_along_axis(p.head.q(out, hp.head), batch.action[:, None], axis=1)[:, 0]
    scaled = per_sample if weights is None else weights * per_sample
    return jnp.mean(scaled), (q_taken, per_sample)


def _learn(p: _Parts, learner: LearnedState, batches, hp: HParams, weights, keys):
    """One gradient step per leading slice of `batches` (with its `weights` and noise `keys`), scanned."""

    def sgd_step(learner: LearnedState, xs):
        batch, w, k = xs
        (loss, (q_taken, per_sample)), grads = jax.value_and_grad(
            lambda prm: _loss(p, prm, learner.target_params, batch, hp, w, k), has_aux=True
        )(learner.params)
        new, ok = apply_update(p.optimizer, learner, grads, loss, hp)
        return new, (loss, jnp.mean(q_taken), ok, per_sample if p.replay.set_priorities else None)

    learner, (loss, q_mean, ok, per_sample) = jax.lax.scan(sgd_step, learner, (batches, weights, keys))
    return learner, Learned(jnp.mean(loss), jnp.mean(q_mean), jnp.all(ok), per_sample)


def _gradient_steps(p: _Parts, state: State, active=True):
    """`updates_per_step` gradient steps once the buffer can be sampled; returns (state, Metrics)."""
    c = p.config
    learn = jnp.asarray(active, jnp.bool_) & p.replay.can_sample(state.buffer)
    keys = jax.random.split(state.key, 3 if c.noisy else 2)
    shape = (c.updates_per_step, c.batch_size)
    samples = p.replay.sample(state.buffer, keys[1], shape)  # outside the cond: XLA copies large cond operands
    noise = jax.random.split(keys[2], c.updates_per_step) if c.noisy else None
    new = state.replace(key=keys[0])
    weights = None
    if p.replay.set_priorities:
        weights = per.importance_weights(samples.probs, state.buffer.size, per.beta(new.hp.per, state.env_steps))
    skipped = Learned(
        jnp.zeros(()), jnp.zeros(()), jnp.ones((), jnp.bool_), jnp.zeros(shape) if p.replay.set_priorities else None
    )
    learner, out = jax.lax.cond(
        learn,
        lambda *a: _learn(p, *a),
        lambda lrn, *a: (lrn, skipped),
        LearnedState.of(new),
        samples.batch,
        new.hp,
        weights,
        noise,
    )
    new = keep_if_inactive(learner.into(new), state, active)
    if p.replay.set_priorities:  # the rows learned from get their per-sample losses' priorities
        write = learn & jnp.all(jnp.isfinite(weights))
        priorities = per.priorities(new.hp.per, out.per_sample)
        new = new.replace(buffer=p.replay.set_priorities(new.buffer, samples.indices, priorities, write))
    finite = out.finite & jnp.isfinite(out.q_mean)
    return new, Metrics(out.loss, out.q_mean, _epsilon(p, new), learn, finite, new.grad_steps)


def _observe(p: _Parts, state: State, rows, done, active=True) -> State:
    """Store a vector step's transitions (through the n-step window where n_step > 1) and count."""
    return store(p.replay, p.obs_dim, state, rows, done, active)


def _act(p: _Parts, state: State, obs):
    """Exploring actions: ε-greedy on the mean net, or greedy on a fresh noisy draw."""
    key, k_act = jax.random.split(state.key)
    if p.config.noisy:
        q = p.head.q(_outputs(p, state.params, obs, k_act), state.hp.head)
        return state.replace(key=key), jnp.argmax(q, axis=-1).astype(jnp.int32)
    q = p.head.q(_outputs(p, state.params, obs), state.hp.head)
    return state.replace(key=key), exploration.epsilon_greedy(k_act, q, _epsilon(p, state))


def _act_if_active(p: _Parts, state: State, obs, active):
    new, actions = _act(p, state, obs)
    return keep_if_inactive(new, state, active), actions


def _init(p: _Parts, key, hp: HParams | None = None) -> State:
    hp = hparams(p.config, p.head) if hp is None else hp
    k_params, k_run = jax.random.split(key)
    network = p.network.clone(sigma0=hp.sigma0) if p.config.noisy else p.network
    params = ravel_pytree(network.init(k_params, jnp.zeros((1, p.obs_dim), jnp.float32)))[0]
    return fresh_state(State, params, p.optimizer, p.replay, k_run, hp, p.config, p.obs_dim)


def params_of_tree(p: _Parts, tree: dict):
    """(flat weights, head values) of a `param_tree` dict {"params": the network's layers, "head":
    the agent's own head values}; without "head" (an export's npz holds the layers only), the
    head values of the config built for (an export's own agent config)."""
    head_hp = tree.get("head") or p.head.hparams(p.config)
    return ravel_pytree({"params": tree["params"]})[0], {k: jnp.asarray(v, jnp.float32) for k, v in head_hp.items()}


def build(family: str, config: Config, obs_dim: int, num_actions: int, head: Head) -> Algorithm:
    """The Algorithm of a distributional family `family` with `head`, for `config` and an env."""
    p = _parts(config, obs_dim, num_actions, head)

    def q_values(params, obs):
        weights, head_hp = params
        return head.q(_outputs(p, weights, obs), head_hp)

    def step(state, rows, done, next_obs, active=True):
        state = _observe(p, state, rows, done, active)
        state, metrics = _gradient_steps(p, state, active)
        state, actions = _act_if_active(p, state, next_obs, active)
        return state, actions, metrics

    def observe_act(state, rows, done, next_obs, active=True):
        state, actions = _act_if_active(p, _observe(p, state, rows, done, active), next_obs, active)
        return state, actions, _epsilon(p, state)

    checkpoint = Checkpointing(
        trim=lambda state: state.replace(buffer=p.replay.trim(state.buffer)),
        untrim=lambda state: state.replace(buffer=p.replay.untrim(state.buffer)),
        learned=lambda state: (state.params, state.target_params, state.opt_state),
        meta=lambda state: {"buffer_capacity": state.buffer.capacity},
        restore=lambda state, meta: state,
    )
    return Algorithm(
        family=family,
        config=config,
        obs_dim=obs_dim,
        num_actions=num_actions,
        hparams=lambda member: hparams(member, head),
        init=lambda key, hp=None: _init(p, key, hp),
        step=step,
        observe_act=observe_act,
        learn=lambda state, active=True: _gradient_steps(p, state, active),
        act=lambda state, obs: _act(p, state, obs),
        params=lambda state: (state.params, state.hp.head),
        greedy=lambda params, obs: jnp.argmax(q_values(params, obs), axis=-1).astype(jnp.int32),
        q_values=q_values,
        param_tree=lambda params: {**p.unravel(params[0]), "head": dict(params[1])},
        params_of_tree=lambda tree: params_of_tree(p, tree),
        checkpoint=checkpoint,
        export_meta=head.export_meta,
        fill=lambda state, key: state.replace(buffer=replay.filled_at_random(state.buffer, key, obs_dim, num_actions)),
    )

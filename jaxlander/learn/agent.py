"""One agent: a state of arrays and the pure functions that advance it.

Everything here is written for ONE agent; `population.Population` vmaps and jits it over a stacked
state. The fused step (`Agent.step`) adds a vector step's transitions to the replay buffer, runs
`updates_per_step` gradient steps with `lax.scan`, updates the target net, and picks ε-greedy
actions for the next observations. The TD target comes from `losses.TD_TARGETS` by name; the
buffer is a `replay.Replay` record. Rainbow's pieces are optional parts of the same state:
`--prioritized` swaps in the prioritized record (its weights scale the loss, `set_priorities` runs
after the scan), `--n-step` folds transitions in an `nstep.Window` before they are stored, and
`--dueling` is the network's. Each off leaves the state and the program as they were.
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple

import warnings

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct
from jax.flatten_util import ravel_pytree

from jaxlander import replay
from jaxlander.config import Config, variant_configs
from jaxlander.config.choices import SELECTORS
from jaxlander.learn import exploration, losses, nstep, per, precision
from jaxlander.learn.networks import QNetwork


class HParams(struct.PyTreeNode):
    """Per-agent hyperparameters kept as arrays, so agents of one population may differ."""

    lr: jnp.ndarray
    gamma: jnp.ndarray
    tau: jnp.ndarray  # soft: Polyak rate each gradient step; hard: 1.0 (copy when due)
    target_period: jnp.ndarray  # gradient steps between target updates (1 for soft)
    eps_start: jnp.ndarray
    eps_min: jnp.ndarray
    eps_decay: jnp.ndarray
    eps_decay_steps: jnp.ndarray
    # Selectors, read only where a population mixes them (see Choices); else the config decides.
    td_target: jnp.ndarray  # () int32: the algorithm's position in losses.TD_TARGETS (saved by name)
    use_target: jnp.ndarray  # () bool: bootstrap from the target net (False: the report's DQN)
    eps_per_episode: jnp.ndarray  # () bool: exponential ε decays per episode (False: per gradient step)
    per: per.PERParams | None = None  # prioritized replay's exponents (None: uniform replay)


def hparams(config: Config) -> HParams:
    """The per-agent hyperparameters of `config` (a single variant) as scalar arrays."""
    soft = config.target_update == "soft"
    f32 = lambda x: jnp.asarray(x, jnp.float32)
    option = {f.selector: f.option(config) for f in SELECTORS}  # config/choices.py: the per-agent table
    return HParams(
        # -1: an algo of a family built on this agent (its own loss), which no TD target names
        td_target=jnp.asarray(
            losses.td_target_id(option["td_target"]) if option["td_target"] in losses.TD_TARGETS else -1, jnp.int32
        ),
        use_target=jnp.asarray(option["use_target"]),
        eps_per_episode=jnp.asarray(option["eps_per_episode"]),
        lr=f32(config.lr),
        gamma=f32(config.gamma),
        tau=f32(config.tau if soft else 1.0),
        target_period=jnp.asarray(1 if soft else config.target_period, jnp.int32),
        eps_start=f32(config.eps_start),
        eps_min=f32(config.eps_min),
        eps_decay=f32(config.eps_decay),
        eps_decay_steps=f32(config.eps_decay_steps),
        per=per.per_params(config) if config.prioritized else None,
    )


class AgentState(struct.PyTreeNode):
    """All of one agent's mutable state; only arrays, so it vmaps, donates and saves cleanly."""

    params: jnp.ndarray  # (num_params,) float32: the Q-network's weights as one vector (Agent.param_tree)
    target_params: jnp.ndarray  # (num_params,) float32
    opt_state: Any  # optax state over the flat vector (Adam: two vectors of num_params)
    buffer: replay.ReplayState
    key: jnp.ndarray  # PRNGKey (2,) uint32: exploration and minibatch sampling
    env_steps: jnp.ndarray  # () int32, transitions added
    grad_steps: jnp.ndarray  # () int32, gradient steps taken
    episodes: jnp.ndarray  # () int32, episodes finished (drives per-episode ε decay)
    hp: HParams
    nstep: nstep.Window | None = None  # the last n_step-1 steps of each sub-env (None: one-step returns)


class StepMetrics(struct.PyTreeNode):
    """What one fused step reports; cheap to return, fetched by the host only now and then."""

    loss: jnp.ndarray  # mean TD loss over this call's gradient steps (0 before learning starts)
    q_mean: jnp.ndarray  # mean Q(s, a) of the sampled minibatches
    epsilon: jnp.ndarray  # ε used for the returned actions
    learned: jnp.ndarray  # bool: gradient steps were taken in this call
    finite: jnp.ndarray  # bool: every gradient step had a finite loss (the others were discarded)


class LearnedState(NamedTuple):
    """The parts of AgentState that gradient steps change."""

    params: Any
    target_params: Any
    opt_state: Any
    grad_steps: jnp.ndarray

    @classmethod
    def of(cls, state: AgentState) -> "LearnedState":
        return cls(*(getattr(state, f) for f in cls._fields))

    def into(self, state: AgentState) -> AgentState:
        return state.replace(**self._asdict())


class LearnOut(NamedTuple):
    """What `Agent.learn` reports over its scanned gradient steps."""

    loss: jnp.ndarray  # () mean TD loss
    q_mean: jnp.ndarray  # () mean Q(s, a) of the minibatches
    finite: jnp.ndarray  # () bool: every step's loss was finite
    td_error: jnp.ndarray | None  # (updates, batch) per-sample TD errors, where the buffer sets priorities


class Choices(NamedTuple):
    """For each per-agent choice (a selector of config.choices.PER_AGENT), the options a
    population's agents use (in order of first use). A single option is compiled in; several are
    selected per agent from its HParams."""

    td_target: tuple  # algorithm names (keys of losses.TD_TARGETS)
    use_target: tuple  # bools: bootstrap from the target net
    eps_per_episode: tuple  # bools: ε decays per episode

    @classmethod
    def of(cls, config: Config) -> "Choices":
        vs = variant_configs(config)

        return cls(**{f.selector: tuple(dict.fromkeys(f.option(v) for v in vs)) for f in SELECTORS})


class Agent(NamedTuple):
    """Static parts of an agent (config, network, optimizer, replay record) and its pure functions.

    `config` holds what all agents share; per-agent values come from `AgentState.hp`.
    Params live as one flat float32 vector: Adam, the target update and the finite-step select
    are then one fused loop over all weights instead of one small kernel per weight matrix and
    per moment, and the state crosses the jit boundary as a few arrays (BENCHMARKS.md).
    `param_tree` gives the flax tree of a flat vector; `flatten` the inverse.
    """

    config: Config
    obs_dim: int
    num_actions: int
    network: QNetwork
    optimizer: optax.GradientTransformation
    choices: Choices
    unravel: Callable  # flat params (num_params,) -> the flax params tree
    replay: replay.Replay

    def param_tree(self, params: jnp.ndarray):
        """The flax params tree (`network.apply` takes it) of a flat vector."""
        return self.unravel(params)

    @staticmethod
    def flatten(tree) -> jnp.ndarray:
        """The flat float32 vector of a flax params tree (the inverse of `param_tree`)."""
        return ravel_pytree(tree)[0]

    def _choice(self, name: str, hp: HParams):
        """A bool choice: a Python bool where the population agrees, else the agent's array."""
        options = getattr(self.choices, name)
        return options[0] if len(options) == 1 else getattr(hp, name)

    def init(self, key: jax.Array, hp: HParams | None = None) -> AgentState:
        """A fresh agent: params from `key`, empty buffer, counters at zero."""
        hp = hparams(self.config) if hp is None else hp
        k_params, k_run = jax.random.split(key)
        params = self.flatten(self.network.init(k_params, jnp.zeros((1, self.obs_dim), jnp.float32)))
        zero = jnp.zeros((), jnp.int32)
        c = self.config
        window = nstep.init(c.n_step, c.num_envs, self.obs_dim) if c.n_step > 1 else None
        return AgentState(
            params=params,
            target_params=jnp.copy(params),  # distinct buffers: both are donated
            opt_state=self.optimizer.init(params),
            buffer=self.replay.init(),
            key=k_run,
            env_steps=zero,
            grad_steps=zero,
            episodes=zero,
            hp=hp,
            nstep=window,
        )

    def epsilon(self, state: AgentState) -> jnp.ndarray:
        """The current exploration rate ()."""
        hp = state.hp
        if self.config.eps_schedule == "linear":
            return exploration.linear_epsilon(state.env_steps, hp.eps_start, hp.eps_min, hp.eps_decay_steps)
        per_episode = self._choice("eps_per_episode", hp)
        if isinstance(per_episode, bool):
            count = state.episodes if per_episode else state.grad_steps
        else:
            count = jnp.where(per_episode, state.episodes, state.grad_steps)
        return exploration.exponential_epsilon(count, hp.eps_start, hp.eps_min, hp.eps_decay)

    def q_values(self, params, obs: jnp.ndarray) -> jnp.ndarray:
        """Q-values (..., num_actions) for obs (..., obs_dim); `params` is the flat vector."""
        return self.network.apply(self.unravel(params), obs)

    def act(self, state: AgentState, obs: jnp.ndarray):
        """ε-greedy actions (N,) int32 for obs (N, obs_dim); returns (state with advanced key, actions)."""
        key, k_act = jax.random.split(state.key)
        actions = exploration.epsilon_greedy(k_act, self.q_values(state.params, obs), self.epsilon(state))
        return state.replace(key=key), actions

    def greedy_action(self, params, obs: jnp.ndarray) -> jnp.ndarray:
        """argmax_a Q(obs, a) as int32, shape obs.shape[:-1]."""
        return jnp.argmax(self.q_values(params, obs), axis=-1).astype(jnp.int32)

    def td_target(self, hp: HParams, reward, discount, q_next_online, q_next_target):
        """One transition's TD target from the agent's registered algorithm (lax.switch where the
        population mixes algorithms). Returns ()."""
        fns = [losses.TD_TARGETS[name].fn for name in self.choices.td_target]
        if len(fns) == 1:
            return fns[0](reward, discount, q_next_online, q_next_target)
        local = np.zeros(len(losses.TD_TARGETS), np.int32)  # registry id -> branch
        for i, name in enumerate(self.choices.td_target):
            local[losses.td_target_id(name)] = i
        return jax.lax.switch(jnp.asarray(local)[hp.td_target], fns, reward, discount, q_next_online, q_next_target)

    def loss(self, params, target_params, batch: replay.Transition, hp: HParams, weights=None):
        """TD loss of a minibatch (B rows), each row's term scaled by `weights` (B,) if given;
        returns (loss, (q_taken (B,), td_error (B,))). An n-step batch carries its discounts."""
        use_target = self._choice("use_target", hp)
        q = self.q_values(params, batch.obs)
        q_next_online = jax.lax.stop_gradient(self.q_values(params, batch.next_obs))
        # With no target net anywhere in the population the online values stand in, computed once.
        q_next_target = q_next_online if use_target is False else self.q_values(target_params, batch.next_obs)
        if not isinstance(use_target, bool):
            q_next_target = jnp.where(use_target, q_next_target, q_next_online)
        gamma = hp.gamma if batch.discount is None else batch.discount
        discount = gamma * (1.0 - batch.terminated.astype(jnp.float32))
        target = jax.vmap(lambda *t: self.td_target(hp, *t))(batch.reward, discount, q_next_online, q_next_target)
        loss, q_taken = losses.td_loss(q, batch.action, target, self.config.loss, weights)
        return loss, (q_taken, q_taken - target)

    def sample(self, state: AgentState):
        """(state with advanced key, replay.Sample leading with (updates_per_step, batch_size))."""
        c = self.config
        key, k_sample = jax.random.split(state.key)
        return state.replace(key=key), self.replay.sample(state.buffer, k_sample, (c.updates_per_step, c.batch_size))

    def learn(self, learner: LearnedState, batches: replay.Transition, hp: HParams, weights=None):
        """One gradient step per leading slice of `batches` (and of `weights` (updates, B), the
        importance weights, if given), scanned; returns (LearnedState, LearnOut).

        The target net follows each gradient step: a copy every `target_period` steps (hard) or
        Polyak averaging with `tau` (soft), with no Python branch on traced values.
        """

        def sgd_step(learner: LearnedState, xs):
            batch, w = xs
            (loss, (q_taken, td_error)), grads = jax.value_and_grad(self.loss, has_aux=True)(
                learner.params, learner.target_params, batch, hp, w
            )
            updates, opt_state = self.optimizer.update(grads, learner.opt_state, learner.params)
            params = learner.params - hp.lr * updates
            grad_steps = learner.grad_steps + 1
            rate = jnp.where(grad_steps % hp.target_period == 0, hp.tau, 0.0)
            t = learner.target_params
            target_params = jnp.where(rate >= 1.0, params, t + rate * (params - t))
            new = LearnedState(params, target_params, opt_state, grad_steps)
            # A non-finite loss discards the step, so the state stays the last finite one: a
            # diverged agent is frozen there. The select fuses into the elementwise update; a
            # gradient norm check as well cost ~10% of the step (its reductions do not fuse), and
            # non-finite params show up in the next loss anyway (checkpoints check them too).
            ok = jnp.isfinite(loss)
            new = jax.tree.map(lambda a, b: jnp.where(ok, a, b), new, learner)
            return new, (loss, jnp.mean(q_taken), ok, td_error if self.replay.set_priorities else None)

        learner, (loss, q_mean, ok, td_error) = jax.lax.scan(sgd_step, learner, (batches, weights))
        return learner, LearnOut(jnp.mean(loss), jnp.mean(q_mean), jnp.all(ok), td_error)

    def observe(self, state: AgentState, batch, done, active=True) -> AgentState:
        """Store the N transitions just taken and count steps and finished episodes.

        batch: a Transition with leading dim N, or replay rows (N, row_width); done (N,) bool: the
        episode ended there. active () bool: False stores and counts nothing.
        """
        n = done.shape[0]
        active = jnp.asarray(active, jnp.bool_)
        window, write = state.nstep, active
        if window is not None:  # store the n-step transition that starts n_step-1 steps back
            rows = replay.to_rows(batch) if isinstance(batch, replay.Transition) else batch
            window, batch, full = nstep.push(window, rows, done, state.hp.gamma, self.obs_dim, active)
            write = active & full
        return state.replace(
            nstep=window,
            buffer=self.replay.add(state.buffer, batch, write),
            env_steps=state.env_steps + jnp.where(active, n, 0),
            episodes=state.episodes + jnp.where(active, jnp.sum(done.astype(jnp.int32)), 0),
        )

    def train_step(self, state: AgentState, active=True):
        """`gradient_steps` (deprecated name)."""
        warnings.warn("Agent.train_step is deprecated; use Agent.gradient_steps", DeprecationWarning, stacklevel=2)
        return self.gradient_steps(state, active)

    def gradient_steps(self, state: AgentState, active=True):
        """`updates_per_step` gradient steps once the buffer can be sampled (`learning_starts`).

        Returns (state, StepMetrics); inactive agents are left as they were.
        """
        c = self.config
        learn = jnp.asarray(active, jnp.bool_) & self.replay.can_sample(state.buffer)
        # Sample outside the cond so the buffer never enters it: XLA copies large cond operands.
        new, samples = self.sample(state)
        no_errors = jnp.zeros((c.updates_per_step, c.batch_size)) if self.replay.set_priorities else None
        skipped = LearnOut(jnp.zeros(()), jnp.zeros(()), jnp.ones((), jnp.bool_), no_errors)
        weights = None
        if self.replay.set_priorities:
            weights = per.importance_weights(samples.probs, state.buffer.size, per.beta(new.hp.per, state.env_steps))
        learner, out = jax.lax.cond(
            learn, self.learn, lambda lrn, b, h, w: (lrn, skipped), LearnedState.of(new), samples.batch, new.hp, weights
        )
        new = _keep_if_inactive(learner.into(new), state, active)
        if self.replay.set_priorities:  # the rows just learned from get their new TD errors' priorities
            # Non-finite weights (never seen: a sampled row has a positive priority) keep the old ones. Reading
            # the weights here also orders their reads of the tree before its update, else XLA copies it.
            write = learn & jnp.all(jnp.isfinite(weights))
            new = new.replace(
                buffer=self.replay.set_priorities(
                    new.buffer, samples.indices, per.priorities(new.hp.per, out.td_error), write
                )
            )
        finite = out.finite & jnp.isfinite(out.q_mean)
        metrics = StepMetrics(loss=out.loss, q_mean=out.q_mean, epsilon=self.epsilon(new), learned=learn, finite=finite)
        return new, metrics

    def act_if_active(self, state: AgentState, obs, active=True):
        """`act`, except that an inactive agent's key does not advance."""
        new, actions = self.act(state, obs)
        return _keep_if_inactive(new, state, active), actions

    def step(self, state: AgentState, batch, done, next_obs, active=True):
        """The fused per-vector-step call: observe, gradient_steps, then act on `next_obs`.

        next_obs (N, obs_dim): the observations to act on next (already reset where done).
        Returns (state, actions (N,) int32, StepMetrics).
        """
        state = self.observe(state, batch, done, active)
        state, metrics = self.gradient_steps(state, active)
        state, actions = self.act_if_active(state, next_obs, active)
        return state, actions, metrics


def _keep_if_inactive(new: AgentState, old: AgentState, active) -> AgentState:
    """`new`, or `old` where the agent is frozen. Only the small leaves that learning and acting
    change are selected; the buffer is not touched by either."""
    if active is True:  # static: nothing to select
        return new
    keep = lambda a, b: jnp.where(active, a, b)
    return new.replace(
        key=keep(new.key, old.key),
        **{f: jax.tree.map(keep, getattr(new, f), getattr(old, f)) for f in LearnedState._fields},
    )


def make_agent(config: Config, obs_dim: int, num_actions: int) -> Agent:
    """Build the agent for `config` and an env with `obs_dim` observations and `num_actions` actions.

    With `config.variants`, the choices the variants differ in are read per agent (see Choices)."""
    chain = []
    if config.max_grad_norm is not None:
        chain.append(optax.clip_by_global_norm(config.max_grad_norm))
    chain.append(optax.scale_by_adam())  # the learning rate is per agent, applied in `learn`
    network = QNetwork(
        num_actions=num_actions,
        hidden=tuple(config.hidden),
        dueling=config.dueling,
        dtype=precision.compute_dtype(config.precision),
    )
    template = jax.eval_shape(network.init, jax.random.PRNGKey(0), jnp.zeros((1, obs_dim), jnp.float32))
    _, unravel = ravel_pytree(jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), template))
    record = replay.prioritized if config.prioritized else replay.uniform
    buffer = record(config.buffer_size, obs_dim, max(config.learning_starts, config.batch_size), config.n_step > 1)
    return Agent(
        config=config,
        obs_dim=obs_dim,
        num_actions=num_actions,
        network=network,
        optimizer=optax.chain(*chain),
        choices=Choices.of(config),
        unravel=unravel,
        replay=buffer,
    )


_RENAMED = {"Learner": "LearnedState"}


def __getattr__(name):
    if name in _RENAMED:
        new = _RENAMED[name]
        warnings.warn(f"jaxlander.learn.agent.{name} is deprecated; use {new}", DeprecationWarning, stacklevel=2)
        return globals()[new]
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

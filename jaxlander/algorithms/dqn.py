"""The DQN family, its whole learning side for ONE agent: `--algo dqn`, `double_dqn` and every
`register_td_target` name, each with a hard, soft or no target net, over the MLP of `--hidden`
(dueling, noisy layers optional), with prioritized replay and n-step returns as options.

The TD targets are one function each, `target(reward, discount, q_next_online, q_next_target)
-> ()` for one transition (rlax style), in the registry `TD_TARGETS`; `register_td_target` adds
one, and a population that mixes algorithms selects per agent with `lax.switch`
(`Agent.td_target`). `Agent.step` is the fused step: `observe` (add the transitions, through an
n-step window), `gradient_steps` (`learn`: K scanned gradient steps, the target update inside
each; with PER the importance weights scale the loss and the new priorities are set after), and
`act` (ε-greedy). With `--noisy` ε is 0 and the agent's key is split once more (only then): a
draw per act call, and per gradient step one each for the online net at s, the target net at s'
and the online net at s'; greedy evaluation and export run the mean weights. `adopt` makes the
`algorithms.protocol.Algorithm` of an Agent, which is all the runtime calls.
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple

import warnings

import chex
import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct
from jax.flatten_util import ravel_pytree

from jaxlander import replay
from jaxlander.algorithms.protocol import Algorithm, Checkpointing, Family, Metrics
from jaxlander.config import Config, families, variant_configs
from jaxlander.config.choices import SELECTORS, register_algo
from jaxlander.errors import CheckpointError
from jaxlander.learn import exploration, nstep, per, precision
from jaxlander.learn.heads import DistributionalQNetwork
from jaxlander.learn.networks import QNetwork

__all__ = [
    "FAMILY",
    "TD_TARGETS",
    "Agent",
    "AgentState",
    "HParams",
    "LearnedState",
    "StepMetrics",
    "adopt",
    "apply_update",
    "build",
    "double_q_target",
    "hparams",
    "keep_if_inactive",
    "make_agent",
    "q_learning_target",
    "register_td_target",
    "schedule_hparams",
    "store",
    "td_loss",
    "td_target_id",
    "td_target_ids",
]


# The TD targets, one function per algorithm for one transition, and the registry of them.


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


# One agent: its hyperparameters and state (only arrays) and its pure functions.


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
    td_target: jnp.ndarray  # () int32: the algorithm's position in TD_TARGETS (saved by name)
    use_target: jnp.ndarray  # () bool: bootstrap from the target net (False: the report's DQN)
    eps_per_episode: jnp.ndarray  # () bool: exponential ε decays per episode (False: per gradient step)
    per: per.PERParams | None = None  # prioritized replay's exponents (None: uniform replay)
    sigma0: jnp.ndarray | None = None  # noisy layers' initial σ₀, read at init (None: no noisy layers)


def schedule_hparams(config: Config) -> dict:
    """The per-agent () arrays every family built on this learner shares: the learning rate, γ, the
    target update (`tau`, `target_period`) and ε's schedule, by HParams field name."""
    soft = config.target_update == "soft"
    f32 = lambda x: jnp.asarray(x, jnp.float32)
    return dict(
        lr=f32(config.lr),
        gamma=f32(config.gamma),
        tau=f32(config.tau if soft else 1.0),
        target_period=jnp.asarray(1 if soft else config.target_period, jnp.int32),
        eps_start=f32(config.eps_start),
        eps_min=f32(config.eps_min),
        eps_decay=f32(config.eps_decay),
        eps_decay_steps=f32(config.eps_decay_steps),
    )


def hparams(config: Config) -> HParams:
    """The per-agent hyperparameters of `config` (a single variant) as scalar arrays."""
    option = {f.selector: f.option(config) for f in SELECTORS}  # config/choices.py: the per-agent table
    return HParams(
        # -1: an algo of a family built on this agent (its own loss), which no TD target names
        td_target=jnp.asarray(
            td_target_id(option["td_target"]) if option["td_target"] in TD_TARGETS else -1, jnp.int32
        ),
        use_target=jnp.asarray(option["use_target"]),
        eps_per_episode=jnp.asarray(option["eps_per_episode"]),
        **schedule_hparams(config),
        per=per.per_params(config) if config.prioritized else None,
        sigma0=jnp.asarray(config.sigma0, jnp.float32) if config.noisy else None,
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


def fresh_state(cls, params, optimizer, record: replay.Replay, key, hp, config: Config, obs_dim: int):
    """A new agent's state of class `cls` (AgentState, or a family's of its fields): counters at zero."""
    zero = jnp.zeros((), jnp.int32)
    window = nstep.init(config.n_step, config.num_envs, obs_dim) if config.n_step > 1 else None
    # the target a distinct copy: both are donated
    return cls(params, jnp.copy(params), optimizer.init(params), record.init(), key, zero, zero, zero, hp, window)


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

    td_target: tuple  # algorithm names (keys of TD_TARGETS)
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
    network: QNetwork | DistributionalQNetwork  # the latter with noisy nets (plain Q-values, noisy layers)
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
        network = self.network.clone(sigma0=hp.sigma0) if self.config.noisy else self.network
        params = self.flatten(network.init(k_params, jnp.zeros((1, self.obs_dim), jnp.float32)))
        return fresh_state(AgentState, params, self.optimizer, self.replay, k_run, hp, self.config, self.obs_dim)

    def epsilon(self, state: AgentState) -> jnp.ndarray:
        """The current exploration rate () (0 with noisy nets: they explore by their noise)."""
        hp = state.hp
        if self.config.noisy:
            return jnp.zeros((), jnp.float32)
        if self.config.eps_schedule == "linear":
            return exploration.linear_epsilon(state.env_steps, hp.eps_start, hp.eps_min, hp.eps_decay_steps)
        per_episode = self._choice("eps_per_episode", hp)
        if isinstance(per_episode, bool):
            count = state.episodes if per_episode else state.grad_steps
        else:
            count = jnp.where(per_episode, state.episodes, state.grad_steps)
        return exploration.exponential_epsilon(count, hp.eps_start, hp.eps_min, hp.eps_decay)

    def q_values(self, params, obs: jnp.ndarray, key: jax.Array | None = None) -> jnp.ndarray:
        """Q-values (..., num_actions) for obs (..., obs_dim); `params` is the flat vector. `key`: a
        noisy net's draw (None: its mean weights; a plain net takes none)."""
        if key is None:
            return self.network.apply(self.unravel(params), obs)
        return self.network.apply(self.unravel(params), obs, key)

    def act(self, state: AgentState, obs: jnp.ndarray):
        """Exploring actions (N,) int32 for obs (N, obs_dim): ε-greedy, or with noisy nets greedy on
        a fresh draw of the noise; returns (state with advanced key, actions)."""
        key, k_act = jax.random.split(state.key)
        if self.config.noisy:
            return state.replace(key=key), self.greedy_action(state.params, obs, k_act)
        actions = exploration.epsilon_greedy(k_act, self.q_values(state.params, obs), self.epsilon(state))
        return state.replace(key=key), actions

    def greedy_action(self, params, obs: jnp.ndarray, key: jax.Array | None = None) -> jnp.ndarray:
        """argmax_a Q(obs, a) as int32, shape obs.shape[:-1] (`key` as in q_values)."""
        return jnp.argmax(self.q_values(params, obs, key), axis=-1).astype(jnp.int32)

    def td_target(self, hp: HParams, reward, discount, q_next_online, q_next_target):
        """One transition's TD target from the agent's registered algorithm (lax.switch where the
        population mixes algorithms). Returns ()."""
        fns = [TD_TARGETS[name].fn for name in self.choices.td_target]
        if len(fns) == 1:
            return fns[0](reward, discount, q_next_online, q_next_target)
        local = np.zeros(len(TD_TARGETS), np.int32)  # registry id -> branch
        for i, name in enumerate(self.choices.td_target):
            local[td_target_id(name)] = i
        return jax.lax.switch(jnp.asarray(local)[hp.td_target], fns, reward, discount, q_next_online, q_next_target)

    def loss(self, params, target_params, batch: replay.Transition, hp: HParams, weights=None, key=None):
        """TD loss of a minibatch (B rows), each row's term scaled by `weights` (B,) if given;
        returns (loss, (q_taken (B,), td_error (B,))). An n-step batch carries its discounts.
        `key` (noisy nets only): split three ways, one draw each for the online net at s, the target
        net at s' and the online net at s'."""
        use_target = self._choice("use_target", hp)
        k_online, k_target, k_next = (None, None, None) if key is None else jax.random.split(key, 3)
        q = self.q_values(params, batch.obs, k_online)
        q_next_online = jax.lax.stop_gradient(self.q_values(params, batch.next_obs, k_next))
        # With no target net anywhere in the population the online values stand in, computed once.
        q_next_target = q_next_online if use_target is False else self.q_values(target_params, batch.next_obs, k_target)
        if not isinstance(use_target, bool):
            q_next_target = jnp.where(use_target, q_next_target, q_next_online)
        gamma = hp.gamma if batch.discount is None else batch.discount
        discount = gamma * (1.0 - batch.terminated.astype(jnp.float32))
        target = jax.vmap(lambda *t: self.td_target(hp, *t))(batch.reward, discount, q_next_online, q_next_target)
        loss, q_taken = td_loss(q, batch.action, target, self.config.loss, weights)
        return loss, (q_taken, q_taken - target)

    def sample(self, state: AgentState):
        """(state with advanced key, replay.Sample leading with (updates_per_step, batch_size))."""
        c = self.config
        key, k_sample = jax.random.split(state.key)
        return state.replace(key=key), self.replay.sample(state.buffer, k_sample, (c.updates_per_step, c.batch_size))

    def learn(self, learner: LearnedState, batches: replay.Transition, hp: HParams, weights=None, keys=None):
        """One gradient step per leading slice of `batches` (and of `weights` (updates, B), the
        importance weights, and `keys` (updates,), a noisy net's noise, if given), scanned;
        returns (LearnedState, LearnOut).

        The target net follows each gradient step: a copy every `target_period` steps (hard) or
        Polyak averaging with `tau` (soft), with no Python branch on traced values.
        """

        def sgd_step(learner: LearnedState, xs):
            batch, w, k = xs
            noise = () if k is None else (k,)  # a loss of one's own without noise takes no key
            (loss, (q_taken, td_error)), grads = jax.value_and_grad(self.loss, has_aux=True)(
                learner.params, learner.target_params, batch, hp, w, *noise
            )
            new, ok = apply_update(self.optimizer, learner, grads, loss, hp)
            return new, (loss, jnp.mean(q_taken), ok, td_error if self.replay.set_priorities else None)

        learner, (loss, q_mean, ok, td_error) = jax.lax.scan(sgd_step, learner, (batches, weights, keys))
        return learner, LearnOut(jnp.mean(loss), jnp.mean(q_mean), jnp.all(ok), td_error)

    def observe(self, state: AgentState, batch, done, active=True) -> AgentState:
        """Store the N transitions just taken and count steps and finished episodes.

        batch: a Transition with leading dim N, or replay rows (N, row_width); done (N,) bool: the
        episode ended there. active () bool: False stores and counts nothing.
        """
        return store(self.replay, self.obs_dim, state, batch, done, active)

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
        noise = ()
        if c.noisy:  # the key split three ways only here: the third gives each gradient step its noise
            key, k_sample, k_noise = jax.random.split(state.key, 3)
            new = state.replace(key=key)
            samples = self.replay.sample(state.buffer, k_sample, (c.updates_per_step, c.batch_size))
            noise = (jax.random.split(k_noise, c.updates_per_step),)
        else:
            new, samples = self.sample(state)
        no_errors = jnp.zeros((c.updates_per_step, c.batch_size)) if self.replay.set_priorities else None
        skipped = LearnOut(jnp.zeros(()), jnp.zeros(()), jnp.ones((), jnp.bool_), no_errors)
        weights = None
        if self.replay.set_priorities:
            weights = per.importance_weights(samples.probs, state.buffer.size, per.beta(new.hp.per, state.env_steps))
        learner, out = jax.lax.cond(
            learn,
            self.learn,
            lambda lrn, *_: (lrn, skipped),
            LearnedState.of(new),
            samples.batch,
            new.hp,
            weights,
            *noise,
        )
        new = keep_if_inactive(learner.into(new), state, active)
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
        return keep_if_inactive(new, state, active), actions

    def step(self, state: AgentState, batch, done, next_obs, active=True):
        """The fused per-vector-step call: observe, gradient_steps, then act on `next_obs`.

        next_obs (N, obs_dim): the observations to act on next (already reset where done).
        Returns (state, actions (N,) int32, StepMetrics).
        """
        state = self.observe(state, batch, done, active)
        state, metrics = self.gradient_steps(state, active)
        state, actions = self.act_if_active(state, next_obs, active)
        return state, actions, metrics


def apply_update(optimizer: optax.GradientTransformation, learner: LearnedState, grads, loss, hp) -> tuple:
    """One gradient step's update of `learner` by `grads` of `loss` (the flat params' Adam step
    with the agent's `hp.lr`, then the target update: a copy every `hp.target_period` steps, or
    Polyak averaging by `hp.tau`, with no Python branch); returns (LearnedState, finite ()).

    A non-finite loss discards the step, so the state stays the last finite one: a diverged agent
    is frozen there. The select fuses into the elementwise update; a gradient norm check as well
    cost ~10% of the step (its reductions do not fuse), and non-finite params show up in the next
    loss anyway (checkpoints check them too)."""
    updates, opt_state = optimizer.update(grads, learner.opt_state, learner.params)
    params = learner.params - hp.lr * updates
    grad_steps = learner.grad_steps + 1
    rate = jnp.where(grad_steps % hp.target_period == 0, hp.tau, 0.0)
    t = learner.target_params
    target_params = jnp.where(rate >= 1.0, params, t + rate * (params - t))
    new = LearnedState(params, target_params, opt_state, grad_steps)
    ok = jnp.isfinite(loss)
    return jax.tree.map(lambda a, b: jnp.where(ok, a, b), new, learner), ok


def store(record: replay.Replay, obs_dim: int, state, batch, done, active=True):
    """`state` (with `buffer`, `nstep`, `hp.gamma` and the counters) with the N transitions of
    `batch` (a Transition or replay rows) added to its replay `record`, through its n-step window
    if it has one (the n-step transition that starts n_step-1 steps back is stored), and its env
    steps and finished episodes (`done` (N,)) counted. `active` False stores and counts nothing."""
    n = done.shape[0]
    active = jnp.asarray(active, jnp.bool_)
    window, write = state.nstep, active
    if window is not None:
        rows = replay.to_rows(batch) if isinstance(batch, replay.Transition) else batch
        window, batch, full = nstep.push(window, rows, done, state.hp.gamma, obs_dim, active)
        write = active & full
    return state.replace(
        nstep=window,
        buffer=record.add(state.buffer, batch, write),
        env_steps=state.env_steps + jnp.where(active, n, 0),
        episodes=state.episodes + jnp.where(active, jnp.sum(done.astype(jnp.int32)), 0),
    )


def keep_if_inactive(new, old, active):
    """`new`, or `old` where the agent is frozen (a state with `key` and LearnedState's fields).
    Only the small leaves that learning and acting change are selected; the buffer is not touched
    by either."""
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
    if config.noisy:  # every layer a factorised noisy one (float32): the distributional torso's, one output each
        network = DistributionalQNetwork(
            num_actions=num_actions, hidden=tuple(config.hidden), dueling=config.dueling, noisy=True
        )
    else:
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


# The family behind the algorithm protocol.


def build(config: Config, obs_dim: int, num_actions: int) -> Algorithm:
    """The DQN family's Algorithm for `config`."""
    return adopt(make_agent(config, obs_dim, num_actions))


def adopt(agent: Agent) -> Algorithm:
    """The Algorithm of an `Agent` (one from make_agent, or a subclass of it)."""

    def metrics(state, m) -> Metrics:
        return Metrics(m.loss, m.q_mean, m.epsilon, m.learned, m.finite, state.grad_steps)

    def step(state, rows, done, next_obs, active):
        state, actions, m = agent.step(state, rows, done, next_obs, active)
        return state, actions, metrics(state, m)

    def observe_act(state, rows, done, next_obs, active):
        state = agent.observe(state, rows, done, active)
        state, actions = agent.act_if_active(state, next_obs, active)
        return state, actions, agent.epsilon(state)

    def learn(state, active):
        state, m = agent.gradient_steps(state, active)
        return state, metrics(state, m)

    checkpoint = Checkpointing(
        trim=lambda state: state.replace(buffer=agent.replay.trim(state.buffer)),
        untrim=lambda state: state.replace(buffer=agent.replay.untrim(state.buffer)),
        learned=lambda state: (state.params, state.target_params, state.opt_state),
        meta=lambda state: {"td_targets": list(TD_TARGETS), "buffer_capacity": state.buffer.capacity},
        restore=_restore,
    )
    return Algorithm(
        family="dqn",
        config=agent.config,
        obs_dim=agent.obs_dim,
        num_actions=agent.num_actions,
        hparams=hparams,
        init=agent.init,
        step=step,
        observe_act=observe_act,
        learn=learn,
        act=agent.act,
        params=lambda state: state.params,
        greedy=agent.greedy_action,
        q_values=agent.q_values,
        param_tree=agent.param_tree,
        params_of_tree=agent.flatten,
        checkpoint=checkpoint,
        export_meta=lambda config: {},
        fill=lambda state, key: state.replace(
            buffer=replay.filled_at_random(state.buffer, key, agent.obs_dim, agent.num_actions)
        ),
    )


def _restore(state, meta: dict):
    if "td_targets" not in meta:  # a checkpoint from before the names holds the registry order it had
        return state
    return state.replace(hp=state.hp.replace(td_target=td_target_ids(state.hp.td_target, meta["td_targets"])))


def td_target_ids(ids, saved_names: list) -> np.ndarray:
    """Each agent's TD target id in this process's registry, from `ids` in the registry of names
    `saved_names` (ids by position) that the checkpoint was saved with. An id outside it is kept
    (a config of one algorithm never reads its id)."""
    ids = np.asarray(ids)
    if list(saved_names) == list(TD_TARGETS):
        return ids
    known = (ids >= 0) & (ids < len(saved_names))
    missing = sorted({saved_names[i] for i in np.unique(ids[known])} - set(TD_TARGETS))
    if missing:
        raise CheckpointError(
            f"its agents train TD target{'s' * (len(missing) > 1)} {', '.join(missing)}, not "
            f"registered in this process (jaxlander.register_td_target before resuming)"
        )
    now = np.array([td_target_id(n) if n in TD_TARGETS else -1 for n in saved_names], ids.dtype)
    return np.where(known, now[np.clip(ids, 0, len(saved_names) - 1)], ids)


FAMILY = Family("dqn", build, adopt)

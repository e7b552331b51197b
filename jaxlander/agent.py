"""The agent: a state of arrays and the pure functions that advance it.

Everything here is written for ONE agent. A population (several seeds) is `jax.vmap` over a stacked
state (see `Population`), and the fused step runs as one jitted, state-donating call per vector-env
step: add the transitions, run `updates_per_step` gradient steps with `lax.scan`, update the target
net, and pick ε-greedy actions for the next observations.
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct
from jax.flatten_util import ravel_pytree

from jaxlander import losses, policy, replay
from jaxlander.config import Config, variant_configs
from jaxlander.networks import QNetwork
from jaxlander.packing import Packer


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
    # Selectors, read only where a population mixes them (see Agent.modes); else the config decides.
    double: jnp.ndarray  # () bool: Double DQN target (online selects, target evaluates)
    use_target: jnp.ndarray  # () bool: bootstrap from the target net (False: the report's DQN)
    eps_per_episode: jnp.ndarray  # () bool: exponential ε decays per episode (False: per gradient step)


def hparams(config: Config) -> HParams:
    """The per-agent hyperparameters of `config` (a single variant) as scalar arrays."""
    soft = config.target_update == "soft"
    f32 = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
    return HParams(
        double=jnp.asarray(config.algo == "double_dqn"),
        use_target=jnp.asarray(config.target_update != "none"),
        eps_per_episode=jnp.asarray(config.eps_decay_unit == "episode"),
        lr=f32(config.lr),
        gamma=f32(config.gamma),
        tau=f32(config.tau if soft else 1.0),
        target_period=jnp.asarray(1 if soft else config.target_period, jnp.int32),
        eps_start=f32(config.eps_start),
        eps_min=f32(config.eps_min),
        eps_decay=f32(config.eps_decay),
        eps_decay_steps=f32(config.eps_decay_steps),
    )


class AgentState(struct.PyTreeNode):
    """All of one agent's mutable state; only arrays, so it vmaps, donates and saves cleanly."""

    params: jnp.ndarray  # (num_params,) float32: the Q-network's weights as one vector (Agent.param_tree)
    target_params: jnp.ndarray  # (num_params,) float32
    opt_state: Any  # optax state over the flat vector (Adam: two vectors of num_params)
    buffer: replay.ReplayBuffer
    key: jnp.ndarray  # PRNGKey (2,) uint32: exploration and minibatch sampling
    env_steps: jnp.ndarray  # () int32, transitions added
    grad_steps: jnp.ndarray  # () int32, gradient steps taken
    episodes: jnp.ndarray  # () int32, episodes finished (drives per-episode ε decay)
    hp: HParams


class StepMetrics(struct.PyTreeNode):
    """What one fused step reports; cheap to return, fetched by the host only now and then."""

    loss: jnp.ndarray  # mean TD loss over this call's gradient steps (0 before learning starts)
    q_mean: jnp.ndarray  # mean Q(s, a) of the sampled minibatches
    epsilon: jnp.ndarray  # ε used for the returned actions
    learned: jnp.ndarray  # bool: gradient steps were taken in this call
    finite: jnp.ndarray  # bool: every gradient step had a finite loss (the others were discarded)


class Learner(NamedTuple):
    """The parts of AgentState that gradient steps change."""

    params: Any
    target_params: Any
    opt_state: Any
    grad_steps: jnp.ndarray

    @classmethod
    def of(cls, state: AgentState) -> "Learner":
        return cls(*(getattr(state, f) for f in cls._fields))

    def into(self, state: AgentState) -> AgentState:
        return state.replace(**self._asdict())


class Modes(NamedTuple):
    """The algorithm, bootstrap net and ε unit, each fixed for the whole population (a Python
    value, compiled in) or None where its agents differ (read from HParams per agent)."""

    double: bool | None
    use_target: bool | None
    eps_per_episode: bool | None

    @classmethod
    def of(cls, config: Config) -> "Modes":
        vs = variant_configs(config)

        def common(values):
            values = set(values)
            return values.pop() if len(values) == 1 else None

        return cls(
            double=common(v.algo == "double_dqn" for v in vs),
            use_target=common(v.target_update != "none" for v in vs),
            eps_per_episode=common(v.eps_decay_unit == "episode" for v in vs),
        )


class Agent(NamedTuple):
    """Static parts of an agent (config, network, optimizer) and its pure functions.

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
    modes: Modes
    unravel: Callable  # flat params (num_params,) -> the flax params tree

    def param_tree(self, params: jnp.ndarray):
        """The flax params tree (`network.apply` takes it) of a flat vector."""
        return self.unravel(params)

    @staticmethod
    def flatten(tree) -> jnp.ndarray:
        """The flat float32 vector of a flax params tree (the inverse of `param_tree`)."""
        return ravel_pytree(tree)[0]

    def _mode(self, name: str, hp: HParams):
        fixed = getattr(self.modes, name)
        return getattr(hp, name) if fixed is None else fixed

    # ---- construction -------------------------------------------------------------------------
    def init(self, key: jax.Array, hp: HParams | None = None) -> AgentState:
        """A fresh agent: params from `key`, empty buffer, counters at zero."""
        hp = hparams(self.config) if hp is None else hp
        k_params, k_run = jax.random.split(key)
        params = self.flatten(self.network.init(k_params, jnp.zeros((1, self.obs_dim), jnp.float32)))
        return AgentState(
            params=params,
            target_params=jnp.copy(params),  # distinct buffers: both are donated
            opt_state=self.optimizer.init(params),
            buffer=replay.init(self.config.buffer_size, self.obs_dim),
            key=k_run,
            env_steps=jnp.zeros((), jnp.int32),
            grad_steps=jnp.zeros((), jnp.int32),
            episodes=jnp.zeros((), jnp.int32),
            hp=hp,
        )

    # ---- acting -------------------------------------------------------------------------------
    def epsilon(self, state: AgentState) -> jnp.ndarray:
        """The current exploration rate ()."""
        c, hp = self.config, state.hp
        if c.eps_schedule == "linear":
            return policy.linear_epsilon(state.env_steps, hp.eps_start, hp.eps_min, hp.eps_decay_steps)
        per_episode = self._mode("eps_per_episode", hp)
        if per_episode is True or per_episode is False:
            count = state.episodes if per_episode else state.grad_steps
        else:
            count = jnp.where(per_episode, state.episodes, state.grad_steps)
        return policy.exponential_epsilon(count, hp.eps_start, hp.eps_min, hp.eps_decay)

    def q_values(self, params, obs: jnp.ndarray) -> jnp.ndarray:
        """Q-values (..., num_actions) for obs (..., obs_dim); `params` is the flat vector."""
        return self.network.apply(self.unravel(params), obs)

    def act(self, state: AgentState, obs: jnp.ndarray):
        """ε-greedy actions (N,) int32 for obs (N, obs_dim); returns (state with advanced key, actions)."""
        key, k_act = jax.random.split(state.key)
        actions = policy.epsilon_greedy(k_act, self.q_values(state.params, obs), self.epsilon(state))
        return state.replace(key=key), actions

    def greedy_action(self, params, obs: jnp.ndarray) -> jnp.ndarray:
        """argmax_a Q(obs, a) as int32, shape obs.shape[:-1]."""
        return jnp.argmax(self.q_values(params, obs), axis=-1).astype(jnp.int32)

    # ---- learning -----------------------------------------------------------------------------
    def loss(self, params, target_params, batch: replay.Transition, hp: HParams):
        """TD loss of a minibatch (B rows); returns (loss, q_taken (B,))."""
        c = self.config
        use_target = self._mode("use_target", hp)
        double = self._mode("double", hp)
        q = self.q_values(params, batch.obs)
        q_next_online = jax.lax.stop_gradient(self.q_values(params, batch.next_obs))
        # With no target net anywhere in the population the online values stand in, computed once.
        q_next_target = q_next_online if use_target is False else self.q_values(target_params, batch.next_obs)
        discount = hp.gamma * (1.0 - batch.terminated.astype(jnp.float32))
        target = jax.vmap(losses.td_target, in_axes=(0, 0, 0, 0, None, None))(
            batch.reward, discount, q_next_online, q_next_target, use_target, double
        )
        return losses.td_loss(q, batch.action, target, c.loss)

    def sample(self, state: AgentState):
        """(state with advanced key, minibatches with leading (updates_per_step, batch_size))."""
        c = self.config
        key, k_sample = jax.random.split(state.key)
        batches = replay.sample(state.buffer, k_sample, (c.updates_per_step, c.batch_size))
        return state.replace(key=key), batches

    def learn(self, learner: Learner, batches: replay.Transition, hp: HParams):
        """One gradient step per leading slice of `batches`, scanned.

        The target net follows each gradient step: a copy every `target_period` steps (hard) or
        Polyak averaging with `tau` (soft), with no Python branch on traced values.
        Returns (Learner, (mean loss, mean Q, all steps finite)).
        """

        def sgd_step(learner: Learner, batch):
            (loss, q_taken), grads = jax.value_and_grad(self.loss, has_aux=True)(
                learner.params, learner.target_params, batch, hp
            )
            updates, opt_state = self.optimizer.update(grads, learner.opt_state, learner.params)
            params = learner.params - hp.lr * updates
            grad_steps = learner.grad_steps + 1
            rate = jnp.where(grad_steps % hp.target_period == 0, hp.tau, 0.0)
            t = learner.target_params
            target_params = jnp.where(rate >= 1.0, params, t + rate * (params - t))
            new = Learner(params, target_params, opt_state, grad_steps)
            # A non-finite loss discards the step, so the state stays the last finite one: a
            # diverged agent is frozen there. The select fuses into the elementwise update; a
            # gradient norm check as well cost ~10% of the step (its reductions do not fuse), and
            # non-finite params show up in the next loss anyway (checkpoints check them too).
            ok = jnp.isfinite(loss)
            new = jax.tree.map(lambda a, b: jnp.where(ok, a, b), new, learner)
            return new, (loss, jnp.mean(q_taken), ok)

        learner, (loss, q_mean, ok) = jax.lax.scan(sgd_step, learner, batches)
        return learner, (jnp.mean(loss), jnp.mean(q_mean), jnp.all(ok))

    def observe(self, state: AgentState, batch, done, active=True) -> AgentState:
        """Store the N transitions just taken and count steps and finished episodes.

        batch: a Transition with leading dim N, or replay rows (N, row_width); done (N,) bool: the
        episode ended there. active () bool: False stores and counts nothing.
        """
        n = done.shape[0]
        active = jnp.asarray(active, jnp.bool_)
        return state.replace(
            buffer=replay.add(state.buffer, batch, active),
            env_steps=state.env_steps + jnp.where(active, n, 0),
            episodes=state.episodes + jnp.where(active, jnp.sum(done.astype(jnp.int32)), 0),
        )

    def train_step(self, state: AgentState, active=True):
        """`updates_per_step` gradient steps once the buffer holds `learning_starts` transitions.

        Returns (state, StepMetrics); inactive agents are left as they were.
        """
        c = self.config
        learn = jnp.asarray(active, jnp.bool_) & (state.buffer.size >= max(c.learning_starts, c.batch_size))
        # Sample outside the cond so the buffer never enters it: XLA copies large cond operands.
        new, batches = self.sample(state)
        learner, (loss, q_mean, finite) = jax.lax.cond(
            learn,
            self.learn,
            lambda l, b, h: (l, (jnp.zeros(()), jnp.zeros(()), jnp.ones((), jnp.bool_))),
            Learner.of(new), batches, new.hp,
        )
        new = _keep_if_inactive(learner.into(new), state, active)
        finite = finite & jnp.isfinite(q_mean)
        metrics = StepMetrics(loss=loss, q_mean=q_mean, epsilon=self.epsilon(new), learned=learn, finite=finite)
        return new, metrics

    def act_if_active(self, state: AgentState, obs, active=True):
        """`act`, except that an inactive agent's key does not advance."""
        new, actions = self.act(state, obs)
        return _keep_if_inactive(new, state, active), actions

    def step(self, state: AgentState, batch, done, next_obs, active=True):
        """The fused per-vector-step call: observe, train_step, then act on `next_obs`.

        next_obs (N, obs_dim): the observations to act on next (already reset where done).
        Returns (state, actions (N,) int32, StepMetrics).
        """
        state = self.observe(state, batch, done, active)
        state, metrics = self.train_step(state, active)
        state, actions = self.act_if_active(state, next_obs, active)
        return state, actions, metrics


def _keep_if_inactive(new: AgentState, old: AgentState, active) -> AgentState:
    """`new`, or `old` where the agent is frozen. Only the small leaves that learning and acting
    change are selected; the buffer is not touched by either."""
    if active is True:  # static: nothing to select
        return new
    keep = lambda a, b: jnp.where(active, a, b)  # noqa: E731
    return new.replace(
        key=keep(new.key, old.key),
        **{f: jax.tree.map(keep, getattr(new, f), getattr(old, f)) for f in Learner._fields},
    )


def make_agent(config: Config, obs_dim: int, num_actions: int) -> Agent:
    """Build the agent for `config` and an env with `obs_dim` observations and `num_actions` actions.

    With `config.variants`, the selectors the variants differ in are read per agent (see Modes)."""
    chain = []
    if config.max_grad_norm is not None:
        chain.append(optax.clip_by_global_norm(config.max_grad_norm))
    chain.append(optax.scale_by_adam())  # the learning rate is per agent, applied in `update`
    network = QNetwork(num_actions=num_actions, hidden=tuple(config.hidden))
    template = jax.eval_shape(network.init, jax.random.PRNGKey(0), jnp.zeros((1, obs_dim), jnp.float32))
    _, unravel = ravel_pytree(jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), template))
    return Agent(
        config=config,
        obs_dim=obs_dim,
        num_actions=num_actions,
        network=network,
        optimizer=optax.chain(*chain),
        modes=Modes.of(config),
        unravel=unravel,
    )


def host_rows(batch: replay.Transition, done, next_obs) -> np.ndarray:
    """One float32 array (..., row_width + 1 + obs_dim) holding a vector step's inputs, so they
    cross to the device as one transfer: the replay rows, the done flags, the obs to act on next."""
    obs = np.asarray(batch.obs)
    d = obs.shape[-1]
    w = replay.row_width(d)
    rows = np.empty(obs.shape[:-1] + (w + 1 + d,), np.float32)  # filled by slices: no concatenate
    rows[..., :d] = obs
    rows[..., d] = batch.action
    rows[..., d + 1] = batch.reward
    rows[..., d + 2 : 2 * d + 2] = batch.next_obs
    rows[..., 2 * d + 2] = batch.terminated
    rows[..., w] = done
    rows[..., w + 1 :] = next_obs
    return rows


def split_rows(rows: jnp.ndarray, obs_dim: int):
    """Inverse of `host_rows`: (replay rows, done, next_obs)."""
    w = replay.row_width(obs_dim)
    return rows[..., :w], rows[..., w] > 0.5, rows[..., w + 1 :]


OUT_FIELDS = ("epsilon", "loss", "q_mean", "learned", "finite", "grad_steps")


class Population:
    """P agents of one `Agent`, stacked on a leading axis, with jitted vmapped functions.

    The training loop keeps the state packed (a few arrays, see `packing.Packer`) between calls,
    because dispatch cost grows with the number of argument leaves. `step` and `act` donate the
    packed state: use the returned one and drop the old. A population of one is packed without the
    agent axis and runs unbatched: XLA's CPU code for a batch of one is slower, and reshaping the
    donated buffer inside the call made XLA copy it.
    """

    def __init__(self, agent: Agent, num_agents: int):
        self.agent = agent
        self.num_agents = num_agents
        self.batched = num_agents > 1
        self._init = jax.jit(jax.vmap(agent.init))
        template = jax.eval_shape(agent.init, jax.random.PRNGKey(0))
        if self.batched:
            template = jax.tree.map(lambda x: jax.ShapeDtypeStruct((num_agents,) + x.shape, x.dtype), template)
        self.packer = Packer(template, batch_ndim=int(self.batched))
        self._act_jit = jax.jit(self._act, donate_argnums=0)
        # `active` (the last argument) is static for a population of one (always True), traced otherwise.
        self._step_jit = self._jit_with_active(self._step, 2)
        self._observe_act_jit = self._jit_with_active(self._observe_act, 2)
        self._train_jit = self._jit_with_active(self._train, 1)
        self.greedy_action = jax.jit(jax.vmap(agent.greedy_action))
        self.q_values = jax.jit(jax.vmap(agent.q_values))

    def _jit_with_active(self, fn, active_index: int):
        static = () if self.batched else (active_index,)
        return jax.jit(fn, donate_argnums=0, static_argnums=static)

    def init_from_seeds(self, seeds, hps: HParams | None = None) -> AgentState:
        """Stacked initial states, agent i from PRNGKey(seeds[i]); the same seed gives the same agent.
        `hps` (stacked) defaults to the config's own hyperparameters for every agent."""
        keys = jnp.stack([jax.random.PRNGKey(int(s)) for s in seeds])
        if hps is None:
            hps = _stack([hparams(self.agent.config)] * len(seeds))
        return self._init(keys, hps)

    def init_members(self, members) -> AgentState:
        """Stacked initial states of `config.members(...)`: each agent from its seed and its variant."""
        return self.init_from_seeds([m.seeds[0] for m in members], _stack([hparams(m) for m in members]))

    def pack(self, state: AgentState):
        """The training loop's form of a stacked state."""
        if not self.batched:
            state = jax.tree.map(lambda x: jnp.squeeze(x, 0), state)
        return self.packer.pack(state)

    def unpack(self, packed) -> AgentState:
        """The stacked AgentState of a packed one."""
        state = self.packer.unpack(packed)
        if not self.batched:
            state = jax.tree.map(lambda x: jnp.expand_dims(x, 0), state)
        return state

    def act(self, packed, obs):
        """ε-greedy actions (P, N) for obs (P, N, obs_dim); returns (packed, actions)."""
        return self._act_jit(packed, obs if self.batched else obs[0])

    def step(self, packed, rows, active):
        """The fused step of every agent. rows (P, N, 3*obs_dim+4) from `host_rows`; active (P,) bool.

        Returns (packed, out (P, N + len(OUT_FIELDS)) float32): the N next actions, then OUT_FIELDS.
        A population of one is never called inactive (its loop ends first), so it compiles
        without the frozen-agent selects.
        """
        return self._call(self._step_jit, packed, rows, active=active)

    def observe_act(self, packed, rows, active):
        """Overlapped schedule, first half: store the transitions, act on the next observations.

        Returns (packed, out (P, N + 1)): the N actions and ε.
        """
        return self._call(self._observe_act_jit, packed, rows, active=active)

    def train(self, packed, active):
        """Overlapped schedule, second half: the gradient steps, dispatched while the host steps
        the envs. Returns (packed, out (P, len(OUT_FIELDS) - 1)): OUT_FIELDS after epsilon."""
        return self._call(self._train_jit, packed, active=active)

    def _call(self, jitted, packed, *per_agent, active):
        """Call a jitted population function (its last argument is `active`). A population of one
        gets its inputs without the agent axis and a static, always-True `active`."""
        if self.batched:
            return jitted(packed, *per_agent, active)
        if not np.asarray(active).reshape(-1)[0]:
            raise ValueError("a population of one is compiled always-active: stop calling it instead of freezing it")
        return jitted(packed, *(x[0] for x in per_agent), True)

    def _vmapped(self, fn, in_axes):
        return jax.vmap(fn, in_axes=in_axes) if self.batched else fn

    def _lead(self, x):
        """Give an unbatched output its agent axis (inside jit, where it is free)."""
        return x if self.batched else x[None]

    def _act(self, packed, obs):
        fn = self._vmapped(self.agent.act, (0, 0))
        state, actions = fn(self.packer.unpack(packed), obs)
        return self.packer.pack(state), self._lead(actions)

    def _out(self, *columns):
        return self._lead(jnp.stack([jnp.asarray(c).astype(jnp.float32) for c in columns], axis=-1))

    def _learn_columns(self, state, m):
        return (m.loss, m.q_mean, m.learned, m.finite, state.grad_steps)

    def _step(self, packed, rows, active):
        batch, done, next_obs = split_rows(rows, self.agent.obs_dim)
        fn = self._vmapped(self.agent.step, (0, 0, 0, 0, 0 if self.batched else None))
        state, actions, m = fn(self.packer.unpack(packed), batch, done, next_obs, active)
        out = [self._lead(actions.astype(jnp.float32)), self._out(m.epsilon, *self._learn_columns(state, m))]
        return self.packer.pack(state), jnp.concatenate(out, axis=-1)

    def _observe_act(self, packed, rows, active):
        batch, done, next_obs = split_rows(rows, self.agent.obs_dim)
        ax = 0 if self.batched else None

        def one(state, batch, done, next_obs, active):
            state = self.agent.observe(state, batch, done, active)
            state, actions = self.agent.act_if_active(state, next_obs, active)
            return state, actions, self.agent.epsilon(state)

        state, actions, eps = self._vmapped(one, (0, 0, 0, 0, ax))(self.packer.unpack(packed), batch, done, next_obs, active)
        out = [self._lead(actions.astype(jnp.float32)), self._out(eps)]
        return self.packer.pack(state), jnp.concatenate(out, axis=-1)

    def _train(self, packed, active):
        fn = self._vmapped(self.agent.train_step, (0, 0 if self.batched else None))
        state, m = fn(self.packer.unpack(packed), active)
        return self.packer.pack(state), self._out(*self._learn_columns(state, m))


def _stack(trees):
    return jax.tree.map(lambda *xs: jnp.stack(xs), *trees)

"""A population: P agents of one `Algorithm` on a stacked state, vmapped, jitted and donated.

The loop keeps the state packed (a few arrays, `packing.Packer`) between calls, because dispatch
cost grows with the number of argument leaves. A vector step's inputs cross to the device as one
float32 array (`host_rows`) and its outputs come back as one (`Outputs`, read by name). A
population of one runs unbatched (XLA's CPU code for a batch of one is slower).

An agent's floats depend on the width of the program it runs in: batched matmuls round alike for
some widths and not others, so equal-width programs are bitwise equal and others may part in the
last bits (BENCHMARKS.md, "Scaling"). With several local devices the agent axis is sharded over
them (`NamedSharding(Mesh(devices, ("agents",)), P("agents"))`), donation included; the results
equal the unsharded run's (tests/test_sharding.py). There is no padding: the largest device count
(at most --devices) that divides the number of agents is used."""

from __future__ import annotations

import functools
import warnings

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from jaxlander import replay
from jaxlander.algorithms import registry
from jaxlander.algorithms.protocol import Algorithm
from jaxlander.population.packing import Packer

STEP_FIELDS = ("epsilon", "loss", "q_mean", "learned", "finite", "grad_steps")
LEARN_FIELDS = STEP_FIELDS[1:]  # what the overlapped schedule's `train` call reports


def host_rows(batch: replay.Transition, done, next_obs) -> np.ndarray:
    """One float32 array (..., row_width + 1 + obs_dim) holding a vector step's inputs, so they
    cross to the device as one transfer: the replay rows, the done flags, the obs to act on next."""
    d = np.shape(batch.obs)[-1]
    w = replay.row_width(d)
    rows = np.empty(np.shape(batch.obs)[:-1] + (w + 1 + d,), np.float32)
    replay.write_rows(batch, rows)
    rows[..., w] = done
    rows[..., w + 1 :] = next_obs
    return rows


def split_rows(rows: jnp.ndarray, obs_dim: int):
    """Inverse of `host_rows`: (replay rows, done, next_obs)."""
    w = replay.row_width(obs_dim)
    return rows[..., :w], rows[..., w] > 0.5, rows[..., w + 1 :]


class Outputs:
    """Per-agent outputs of a population call: the N actions of each agent (if any) and named
    scalar fields, one (P, N + fields) float32 device array fetched to the host once."""

    def __init__(self, array, fields: tuple, num_actions_cols: int):
        self.array, self.fields, self.n = array, fields, num_actions_cols
        self._host = None

    def host(self) -> np.ndarray:
        """The outputs on the host (waits for the device call)."""
        if self._host is None:
            self._host = np.asarray(self.array)
        return self._host

    @property
    def actions(self) -> np.ndarray:
        """(P, N) int64."""
        return self.host()[:, : self.n].astype(np.int64)

    def __getitem__(self, name: str) -> np.ndarray:
        """Field `name`, (P,) float32."""
        return self.host()[:, self.n + self.fields.index(name)]

    def joined(self, other: "Outputs | None") -> "Outputs":
        """These outputs with `other`'s fields after them (the overlapped schedule's two calls)."""
        if other is None:
            return self
        both = Outputs(None, self.fields + other.fields, self.n)
        both._host = np.concatenate([self.host(), other.host()], axis=1)
        return both


class Population:
    """P agents of one `Algorithm` (algorithms.protocol), stacked on a leading axis, with jitted
    vmapped functions.

    `step`, `act`, `observe_act` and `learn` donate the packed state: use the returned one and
    drop the old.
    """

    def __init__(self, algorithm: Algorithm, num_agents: int, devices: int = 0):
        """devices: the most local devices to shard the agent axis over (0: all; agent_sharding).
        `algorithm` may also be an algorithms.dqn.Agent (make_agent's), taken as the DQN family's."""
        self.algorithm = agent = registry.as_algorithm(algorithm)
        self.num_agents = num_agents
        self.batched = num_agents > 1
        self.max_devices = devices
        self.sharding = agent_sharding(num_agents, devices) if self.batched else None
        self._init = jax.jit(jax.vmap(agent.init))
        template = jax.eval_shape(agent.init, jax.random.PRNGKey(0), agent.hparams(agent.config))
        if self.batched:
            template = jax.tree.map(lambda x: jax.ShapeDtypeStruct((num_agents,) + x.shape, x.dtype), template)
        self.packer = Packer(template, batch_ndim=int(self.batched))
        self._act_jit = jax.jit(self._act, donate_argnums=0)
        # `active` (the last argument) is static for a population of one (always True), traced otherwise.
        self._step_jit = self._jit_with_active(self._step, 2)
        self._observe_act_jit = self._jit_with_active(self._observe_act, 2)
        self._learn_jit = self._jit_with_active(self._learn, 1)
        self.greedy_action = jax.jit(jax.vmap(agent.greedy))
        self.q_values = jax.jit(jax.vmap(agent.q_values))

    @property
    def agent(self) -> Algorithm:
        """The population's Algorithm (the name `algorithm` is preferred)."""
        return self.algorithm

    def _jit_with_active(self, fn, active_index: int):
        static = () if self.batched else (active_index,)
        return jax.jit(fn, donate_argnums=0, static_argnums=static)

    def init_from_seeds(self, seeds, hps=None):
        """Stacked initial states, agent i from PRNGKey(seeds[i]); the same seed gives the same agent.
        `hps` (stacked) defaults to the config's own hyperparameters for every agent."""
        keys = jnp.stack([jax.random.PRNGKey(int(s)) for s in seeds])
        if hps is None:
            hps = stack([self.algorithm.hparams(self.algorithm.config)] * len(seeds))
        return self._init(keys, hps)

    def init_members(self, members):
        """Stacked initial states of `config.members(...)`: each agent from its seed and its variant."""
        return self.init_from_seeds([m.seeds[0] for m in members], stack([self.algorithm.hparams(m) for m in members]))

    def params(self, state):
        """The params greedy evaluation uses, of a stacked (unpacked) state: (P, ...)."""
        return self.algorithm.params(state)

    def params_template(self):
        """The shapes and dtypes (jax.ShapeDtypeStruct) of one agent's `params`."""
        a = self.algorithm
        return jax.eval_shape(lambda k: a.params(a.init(k, a.hparams(a.config))), jax.random.PRNGKey(0))

    def pack(self, state):
        """The training loop's form of a stacked state."""
        if not self.batched:
            state = jax.tree.map(lambda x: jnp.squeeze(x, 0), state)
        return self._shard(self.packer.pack(state))

    def _shard(self, tree):
        """`tree`'s arrays with their agent axis over the devices (unchanged on one device)."""
        return tree if self.sharding is None else jax.device_put(tree, self.sharding)

    def devices(self) -> dict:
        """For summary.json: how many devices the population runs on, and their kind."""
        devs = list(self.sharding.mesh.devices.flat) if self.sharding is not None else jax.local_devices()[:1]
        return {"count": len(devs), "kind": devs[0].device_kind, "platform": devs[0].platform}

    def unpack(self, packed):
        """The stacked state of a packed one."""
        state = self.packer.unpack(packed)
        if not self.batched:
            state = jax.tree.map(lambda x: jnp.expand_dims(x, 0), state)
        return state

    def act(self, packed, obs):
        """ε-greedy actions (P, N) for obs (P, N, obs_dim); returns (packed, actions)."""
        return self._act_jit(packed, self._shard(obs) if self.batched else obs[0])

    def step(self, packed, rows, active):
        """The fused step of every agent. rows (P, N, 3*obs_dim+4) from `host_rows`; active (P,) bool.

        Returns (packed, Outputs with the N next actions and STEP_FIELDS). A population of one is
        never called inactive (its loop ends first), so it compiles without the frozen-agent selects.
        """
        packed, out = self._call(self._step_jit, packed, rows, active=active)
        return packed, Outputs(out, STEP_FIELDS, rows.shape[-2])

    def observe_act(self, packed, rows, active):
        """Overlapped schedule, first half: store the transitions, act on the next observations.

        Returns (packed, Outputs with the N actions and epsilon).
        """
        packed, out = self._call(self._observe_act_jit, packed, rows, active=active)
        return packed, Outputs(out, ("epsilon",), rows.shape[-2])

    def learn(self, packed, active):
        """Overlapped schedule, second half: the gradient steps, dispatched while the host steps
        the envs. Returns (packed, Outputs with LEARN_FIELDS)."""
        packed, out = self._call(self._learn_jit, packed, active=active)
        return packed, Outputs(out, LEARN_FIELDS, 0)

    def train(self, packed, active):
        """`learn` (deprecated name: it is only the gradient half of a step)."""
        warnings.warn("Population.train is deprecated; use Population.learn", DeprecationWarning, stacklevel=2)
        return self.learn(packed, active)

    def _call(self, jitted, packed, *per_agent, active):
        """Call a jitted population function (its last argument is `active`). A population of one
        gets its inputs without the agent axis and a static, always-True `active`."""
        if self.batched:
            return jitted(packed, *self._shard(per_agent), self._shard(np.asarray(active)))
        if not np.asarray(active).reshape(-1)[0]:
            raise ValueError("a population of one is compiled always-active: stop calling it instead of freezing it")
        return jitted(packed, *(x[0] for x in per_agent), True)

    def _vmapped(self, fn, in_axes):
        return jax.vmap(fn, in_axes=in_axes) if self.batched else fn

    def _lead(self, x):
        """Give an unbatched output its agent axis (inside jit, where it is free)."""
        return x if self.batched else x[None]

    def _act(self, packed, obs):
        fn = self._vmapped(self.algorithm.act, (0, 0))
        state, actions = fn(self.packer.unpack(packed), obs)
        return self.packer.pack(state), self._lead(actions)

    def _out(self, *columns):
        return self._lead(jnp.stack([jnp.asarray(c).astype(jnp.float32) for c in columns], axis=-1))

    def _learn_columns(self, m):
        return (m.loss, m.q_mean, m.learned, m.finite, m.grad_steps)  # LEARN_FIELDS

    def _step(self, packed, rows, active):
        batch, done, next_obs = split_rows(rows, self.algorithm.obs_dim)
        fn = self._vmapped(self.algorithm.step, (0, 0, 0, 0, 0 if self.batched else None))
        state, actions, m = fn(self.packer.unpack(packed), batch, done, next_obs, active)
        out = [self._lead(actions.astype(jnp.float32)), self._out(m.epsilon, *self._learn_columns(m))]
        return self.packer.pack(state), jnp.concatenate(out, axis=-1)

    def _observe_act(self, packed, rows, active):
        batch, done, next_obs = split_rows(rows, self.algorithm.obs_dim)
        fn = self._vmapped(self.algorithm.observe_act, (0, 0, 0, 0, 0 if self.batched else None))
        state, actions, eps = fn(self.packer.unpack(packed), batch, done, next_obs, active)
        out = [self._lead(actions.astype(jnp.float32)), self._out(eps)]
        return self.packer.pack(state), jnp.concatenate(out, axis=-1)

    def _learn(self, packed, active):
        fn = self._vmapped(self.algorithm.learn, (0, 0 if self.batched else None))
        state, m = fn(self.packer.unpack(packed), active)
        return self.packer.pack(state), self._out(*self._learn_columns(m))


def agent_sharding(num_agents: int, max_devices: int = 0):
    """A NamedSharding of the agent axis over the largest number of local devices (at most
    `max_devices`, 0: all) that divides `num_agents`; None where that is one device."""
    devs = jax.local_devices()
    d = min(len(devs), max_devices or len(devs), num_agents)
    while num_agents % d:
        d -= 1
    if d <= 1:
        return None
    return NamedSharding(Mesh(np.array(devs[:d]), ("agents",)), PartitionSpec("agents"))


def stack(trees):
    """Stack same-shaped trees on a new leading (agent) axis."""
    return jax.tree.map(lambda *xs: jnp.stack(xs), *trees)


def member(state, i: int):
    """Agent `i` of a stacked state."""
    return jax.tree.map(lambda x: x[i], state)


@functools.partial(jax.jit, donate_argnums=0)
def put_member(state, one, p):
    """`state` (stacked) with agent `p` replaced by `one`, in place."""
    return jax.tree.map(lambda x, y: x.at[p].set(y), state, one)

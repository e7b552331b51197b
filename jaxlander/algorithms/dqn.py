"""The DQN family: `--algo dqn`, `double_dqn` and every `register_td_target` name, each with a
hard, soft or no target net, over the MLP of `--hidden` (dueling optional), with prioritized
replay and n-step returns as options. The fused step is `learn.agent.Agent.step`: observe (add the
transitions), `gradient_steps` (K scanned gradient steps, the target update inside each), act.
The TD targets are one function each in `TD_TARGETS`, selected per agent where a population
mixes them; `register_td_target` adds one.
"""

from __future__ import annotations

import numpy as np

from jaxlander import replay
from jaxlander.algorithms.protocol import Algorithm, Checkpointing, Family, Metrics
from jaxlander.config import Config
from jaxlander.errors import CheckpointError
from jaxlander.learn import agent as agents
from jaxlander.learn.agent import Agent, make_agent  # a family of the user's may subclass the agent
from jaxlander.learn.losses import TD_TARGETS, register_td_target, td_target_id

__all__ = ["FAMILY", "TD_TARGETS", "Agent", "adopt", "build", "make_agent", "register_td_target", "td_target_ids"]


def build(config: Config, obs_dim: int, num_actions: int) -> Algorithm:
    """The DQN family's Algorithm for `config`."""
    return adopt(agents.make_agent(config, obs_dim, num_actions))


def adopt(agent: agents.Agent) -> Algorithm:
    """The Algorithm of a `learn.agent.Agent` (one from make_agent, or a subclass of it)."""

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
        hparams=agents.hparams,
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

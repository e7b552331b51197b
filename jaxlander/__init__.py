"""jaxlander: fast functional DQN and Double DQN in JAX for Gymnasium envs (LunarLander-v3 first).

Library use:
    config = jaxlander.preset("fast")            # or jaxlander.Config(...)
    result = jaxlander.train(config, out="runs/x", callbacks=[...])
    result = jaxlander.resume("runs/x")           # continue a stopped run exactly
    policy = jaxlander.load_policy("runs/x")      # policy(obs) -> greedy env action(s)
The pure pieces (one agent; vmap them for populations) are importable too:
    agent = jaxlander.make_agent(config, obs_dim, num_actions)
    state = agent.init(key); state, actions = agent.act(state, obs)
    state, actions, metrics = agent.step(state, transitions, done, next_obs)
    jaxlander.register_td_target(name, fn)        # a new --algo: fn(r, discount, q_next_online, q_next_target)
"""

from jaxlander.agent import AgentState, HParams, StepMetrics, hparams, make_agent
from jaxlander.callbacks import Callback, RunView
from jaxlander.config import Config, ConfigError, members, preset, validate, varied
from jaxlander.losses import TD_TARGETS, double_q_target, q_learning_target, register_td_target, td_loss
from jaxlander.policy import epsilon_greedy, exponential_epsilon, linear_epsilon
from jaxlander.population import Population
from jaxlander.replay import ReplayBuffer, Transition
from jaxlander.train import TrainResult, resume, train
from jaxlander.trained import Policy, load_policy
from jaxlander.tracking import Tracking

__version__ = "0.1.0"

__all__ = [
    "AgentState", "Callback", "Config", "ConfigError", "HParams", "Policy", "Population", "ReplayBuffer", "RunView",
    "StepMetrics", "TD_TARGETS", "TrainResult", "Transition", "double_q_target", "epsilon_greedy",
    "exponential_epsilon", "hparams", "linear_epsilon", "load_policy", "make_agent", "members", "preset", "q_learning_target",
    "register_td_target", "resume", "td_loss", "Tracking", "train", "validate", "varied",
]

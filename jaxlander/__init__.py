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

import importlib
import sys
import types

# Names resolve on first use (PEP 562), so `import jaxlander.cli` does not import JAX: the CLI
# claims its CPU core before the import's second or more (placement.py explains why).
_LAZY = {
    "AgentState": "jaxlander.agent",
    "HParams": "jaxlander.agent",
    "StepMetrics": "jaxlander.agent",
    "hparams": "jaxlander.agent",
    "make_agent": "jaxlander.agent",
    "Callback": "jaxlander.callbacks",
    "RunView": "jaxlander.callbacks",
    "Config": "jaxlander.config",
    "ConfigError": "jaxlander.config",
    "members": "jaxlander.config",
    "preset": "jaxlander.config",
    "validate": "jaxlander.config",
    "varied": "jaxlander.config",
    "TD_TARGETS": "jaxlander.losses",
    "double_q_target": "jaxlander.losses",
    "q_learning_target": "jaxlander.losses",
    "register_td_target": "jaxlander.losses",
    "td_loss": "jaxlander.losses",
    "epsilon_greedy": "jaxlander.policy",
    "exponential_epsilon": "jaxlander.policy",
    "linear_epsilon": "jaxlander.policy",
    "Population": "jaxlander.population",
    "ReplayBuffer": "jaxlander.replay",
    "Transition": "jaxlander.replay",
    "TrainResult": "jaxlander.train",
    "resume": "jaxlander.train",
    "train": "jaxlander.train",
    "Policy": "jaxlander.trained",
    "load_policy": "jaxlander.trained",
    "Tracking": "jaxlander.tracking",
}


class _Package(types.ModuleType):
    """Resolves the names of _LAZY on first use. Importing a submodule binds it on the package;
    where it shares a name with an export (`jaxlander.train`), the export is bound instead, as
    the eager `from jaxlander.train import train` did."""

    def __getattr__(self, name):
        if name not in _LAZY:
            raise AttributeError(f"module 'jaxlander' has no attribute {name!r}")
        value = getattr(importlib.import_module(_LAZY[name]), name)
        setattr(self, name, value)
        return value

    def __setattr__(self, name, value):
        if isinstance(value, types.ModuleType) and _LAZY.get(name) == value.__name__:
            value = getattr(value, name)
        super().__setattr__(name, value)


sys.modules[__name__].__class__ = _Package

__version__ = "0.1.0"

__all__ = [
    "AgentState", "Callback", "Config", "ConfigError", "HParams", "Policy", "Population", "ReplayBuffer", "RunView",
    "StepMetrics", "TD_TARGETS", "TrainResult", "Transition", "double_q_target", "epsilon_greedy",
    "exponential_epsilon", "hparams", "linear_epsilon", "load_policy", "make_agent", "members", "preset", "q_learning_target",
    "register_td_target", "resume", "td_loss", "Tracking", "train", "validate", "varied",
]

"""jaxlander: fast functional DQN and Double DQN in JAX for Gymnasium envs (LunarLander-v3 first).

    config = jaxlander.preset("fast")             # or jaxlander.Config(...)
    result = jaxlander.train(config, out="runs/x", callbacks=[...], exist_ok=True)
    result = jaxlander.train(config, env_fn=make_env)   # your own env, made by make_env(**kwargs)
    result = jaxlander.resume("runs/x")            # continue a stopped run exactly
    study = jaxlander.tune(config, {"lr": {"type": "float", "low": 1e-4, "high": 3e-3, "log": True}},
                           trials=16, max_live=8, out="runs/t")   # Optuna trials as one population
    policy = jaxlander.load_policy("runs/x")       # policy(obs) -> greedy env action(s)

The pure pieces of one DQN agent (vmap them for populations; every name is in docs/api/index.md):
    from jaxlander.algorithms import dqn; agent = dqn.make_agent(config, obs_dim, num_actions)
    state = agent.init(key); state, actions = agent.act(state, obs)
    jaxlander.register_td_target(name, fn)         # a new --algo: fn(r, discount, q_next_online, q_next_target)
    jaxlander.register_algorithm(declaration, family)  # a new family (docs/concepts/new-algorithm.md)"""

import importlib
import warnings

# Names resolve on first use (PEP 562), so `import jaxlander.cli` does not import JAX: the CLI
# claims its CPU core before the import's second or more (system/placement.py explains why).
_LAZY = {
    "AgentState": "jaxlander.algorithms.dqn",
    "HParams": "jaxlander.algorithms.dqn",
    "StepMetrics": "jaxlander.algorithms.dqn",
    "hparams": "jaxlander.algorithms.dqn",
    "make_agent": "jaxlander.algorithms.dqn",
    "Callback": "jaxlander.runtime.callbacks",
    "RunView": "jaxlander.runtime.callbacks",
    "Config": "jaxlander.config.experiment",
    "Execution": "jaxlander.config.execution",
    "ConfigError": "jaxlander.errors",
    "members": "jaxlander.config.experiment",
    "preset": "jaxlander.config.experiment",
    "validate": "jaxlander.config.experiment",
    "varied": "jaxlander.config.experiment",
    "TD_TARGETS": "jaxlander.algorithms.dqn",
    "double_q_target": "jaxlander.algorithms.dqn",
    "q_learning_target": "jaxlander.algorithms.dqn",
    "register_td_target": "jaxlander.algorithms.dqn",
    "td_loss": "jaxlander.algorithms.dqn",
    "epsilon_greedy": "jaxlander.learn.exploration",
    "exponential_epsilon": "jaxlander.learn.exploration",
    "linear_epsilon": "jaxlander.learn.exploration",
    "Population": "jaxlander.population.vmapped",
    "ReplayState": "jaxlander.replay.buffer",
    "Transition": "jaxlander.replay.buffer",
    "TrainResult": "jaxlander.runtime.loop",
    "resume": "jaxlander.api.training",
    "train": "jaxlander.api.training",
    "Policy": "jaxlander.api.trained",
    "load_policy": "jaxlander.api.trained",
    "Tracking": "jaxlander.runtime.tracking",
    "tune": "jaxlander.api.tune",
    "resume_tune": "jaxlander.api.tune",
    "Algorithm": "jaxlander.algorithms.protocol",
    "Family": "jaxlander.algorithms.protocol",
    "register_algorithm": "jaxlander.algorithms.registry",
    "Declaration": "jaxlander.config.families",
    "Hyper": "jaxlander.config.families",
}


# The DQN family's agent, once top-level names: they warn, naming their place in its module.
# (`register_td_target`, `q_learning_target` and `double_q_target` stay: the scalar TD-target seam.)
_DEPRECATED = ("AgentState", "HParams", "StepMetrics", "hparams", "make_agent", "TD_TARGETS", "td_loss")


def __getattr__(name):
    if name not in _LAZY:
        raise AttributeError(f"module 'jaxlander' has no attribute {name!r}")
    value = getattr(importlib.import_module(_LAZY[name]), name)
    if name in _DEPRECATED:  # not cached: every read warns
        warnings.warn(f"jaxlander.{name} is deprecated; use {_LAZY[name]}.{name}", DeprecationWarning, stacklevel=2)
    else:
        globals()[name] = value
    return value


def __dir__():
    """The lazy exports too (PEP 562), so dir(), tab completion and help(jaxlander) list them."""
    return sorted(set(globals()) | set(_LAZY))


__version__ = "0.1.0"

__all__ = [
    "Algorithm",
    "Callback",
    "Config",
    "ConfigError",
    "Declaration",
    "Execution",
    "Family",
    "Hyper",
    "Policy",
    "Population",
    "ReplayState",
    "RunView",
    "TrainResult",
    "Transition",
    "double_q_target",
    "epsilon_greedy",
    "exponential_epsilon",
    "linear_epsilon",
    "load_policy",
    "members",
    "preset",
    "q_learning_target",
    "register_algorithm",
    "register_td_target",
    "resume",
    "resume_tune",
    "Tracking",
    "train",
    "tune",
    "validate",
    "varied",
]

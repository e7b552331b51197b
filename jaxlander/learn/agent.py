"""Deprecated: the DQN family's agent moved to `jaxlander.algorithms.dqn` (HParams, AgentState,
StepMetrics, LearnedState, Agent, make_agent, ...). Reading a name here warns and gives that
module's object; this module only forwards (tests/layers.py, FORWARDS)."""

import importlib
import warnings

_NEW = "jaxlander.algorithms.dqn"
_MOVED = (
    "HParams",
    "hparams",
    "AgentState",
    "StepMetrics",
    "LearnedState",
    "LearnOut",
    "Choices",
    "Agent",
    "make_agent",
)
_RENAMED = {"Learner": "LearnedState"}


def __getattr__(name):
    if name not in _MOVED and name not in _RENAMED:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    new = _RENAMED.get(name, name)
    warnings.warn(f"jaxlander.learn.agent.{name} is deprecated; use {_NEW}.{new}", DeprecationWarning, stacklevel=2)
    return getattr(importlib.import_module("jaxlander.algorithms.dqn"), new)


def __dir__():
    return sorted(set(globals()) | set(_MOVED) | set(_RENAMED))

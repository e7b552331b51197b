"""Deprecated: the TD targets and their registry moved to `jaxlander.algorithms.dqn` (TD_TARGETS,
register_td_target, td_target_id, td_loss, q_learning_target, double_q_target). Reading a name here
warns and gives that module's object; this module only forwards (tests/layers.py, FORWARDS)."""

import importlib
import warnings

_NEW = "jaxlander.algorithms.dqn"
_MOVED = (
    "TDTarget",
    "TD_TARGETS",
    "BUILT_IN",
    "register_td_target",
    "td_target_id",
    "td_loss",
    "q_learning_target",
    "double_q_target",
)


def __getattr__(name):
    if name not in _MOVED:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    warnings.warn(f"jaxlander.learn.losses.{name} is deprecated; use {_NEW}.{name}", DeprecationWarning, stacklevel=2)
    return getattr(importlib.import_module("jaxlander.algorithms.dqn"), name)


def __dir__():
    return sorted(set(globals()) | set(_MOVED))

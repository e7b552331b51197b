"""Replay memory as a record of pure functions over device arrays (buffer.py), uniform or
prioritized by a flat sum tree (sumtree.py). The package re-exports buffer.py's names."""

import warnings

from jaxlander.replay.buffer import (
    PrioritizedState,
    Replay,
    ReplayState,
    Sample,
    Transition,
    add,
    add_prioritized,
    can_sample,
    contents,
    filled_at_random,
    from_rows,
    init,
    init_prioritized,
    prioritized,
    row_width,
    sample,
    sample_prioritized,
    set_priorities,
    to_rows,
    trim,
    trim_prioritized,
    uniform,
    untrim,
    untrim_prioritized,
    write_rows,
)

__all__ = [
    "PrioritizedState",
    "Replay",
    "ReplayState",
    "Sample",
    "Transition",
    "add",
    "add_prioritized",
    "can_sample",
    "contents",
    "filled_at_random",
    "from_rows",
    "init",
    "init_prioritized",
    "prioritized",
    "row_width",
    "sample",
    "sample_prioritized",
    "set_priorities",
    "to_rows",
    "trim",
    "trim_prioritized",
    "uniform",
    "untrim",
    "untrim_prioritized",
    "write_rows",
]


_RENAMED = {"ReplayBuffer": "ReplayState", "PrioritizedBuffer": "PrioritizedState"}


def __getattr__(name):
    if name in _RENAMED:
        new = _RENAMED[name]
        warnings.warn(f"jaxlander.replay.{name} is deprecated; use {new}", DeprecationWarning, stacklevel=2)
        return globals()[new]
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

"""Replay memory as a record of pure functions over device arrays (buffer.py), uniform or
prioritized by a flat sum tree (sumtree.py). The package re-exports buffer.py's names."""

from jaxlander.replay.buffer import (
    PrioritizedBuffer,
    Replay,
    ReplayBuffer,
    Sample,
    Transition,
    add,
    add_prioritized,
    can_sample,
    contents,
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

__all__ = ["PrioritizedBuffer", "Replay", "ReplayBuffer", "Sample", "Transition", "add", "add_prioritized", "can_sample", "contents", "from_rows", "init", "init_prioritized", "prioritized", "row_width", "sample", "sample_prioritized", "set_priorities", "to_rows", "trim", "trim_prioritized", "uniform", "untrim", "untrim_prioritized", "write_rows"]

"""replay."""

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

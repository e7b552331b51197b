"""What each way of keeping TensorBoard whole across kill -9 costs (tracking.py's choice), on
whatever core it is given:

- per row, either way: `TensorBoardSink.write` of an episodes row (5 scalars);
- (a) flushing before each checkpoint commits: a drain of every agent's writer. tensorboardX's
  `flush()` writes and fsyncs the file but leaves its queue, so a drain is `close()` and a new
  writer; for 2, 10 and 50 agents with 20 episode rows pending each (flush() alone shown too);
- (b) comparing on resume (taken): `tracked.tensorboard_steps` and `tracking.purge_step` over one
  agent's event files of 200,000 points (40,000 episode rows), per million points.

    taskset -c 0 python benchmarks/tracking_resume.py
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path
from types import SimpleNamespace

from jaxlander.runtime import tracked, tracking

AGENTS, PENDING, POINTS_ROWS = (2, 10, 50), 20, 40_000


def row(agent: int, step: int) -> dict:
    return {
        "agent": agent,
        "seed": agent,
        "episode": step,
        "env_steps": step,
        "return": 0.5 * step,
        "length": 9,
        "epsilon": 0.5,
        "wall_s": step / 7,
    }


def per_row(root: Path) -> float:
    """µs per TensorBoardSink.write of an episodes row (5 scalars)."""
    sink = tracking.TensorBoardSink(root / "rows", [SimpleNamespace(index=0, seed=0)], [])
    t = time.perf_counter()
    for step in range(5_000):
        sink.write("episodes", row(0, step))
    us = (time.perf_counter() - t) / 5_000 * 1e6
    sink.close()
    return us


def drain(root: Path, agents: int) -> tuple:
    """ms for flush() of every agent's writer, and for close() and a new writer (a full drain)."""
    from tensorboardX import SummaryWriter

    writers = [SummaryWriter(str(root / f"drain{agents}" / str(a)), flush_secs=10) for a in range(agents)]
    times = {}
    for how in ("flush", "drain"):
        for w in writers:
            for step in range(PENDING):
                for tag in ("episode", "return", "length", "epsilon", "wall_s"):
                    w.add_scalar(f"episodes/{tag}", 1.0, global_step=step)
        t = time.perf_counter()
        if how == "flush":
            for w in writers:
                w.flush()
        else:
            for i, w in enumerate(writers):
                w.close()
                writers[i] = SummaryWriter(w.logdir, flush_secs=10, filename_suffix=".1")
        times[how] = (time.perf_counter() - t) * 1e3
    for w in writers:
        w.close()
    return times["flush"], times["drain"]


def compare(root: Path) -> float:
    """s per million points to read one agent's event files and find its purge step."""
    from tensorboardX import SummaryWriter

    logdir = root / "compare"
    w = SummaryWriter(str(logdir), flush_secs=10)
    rows = [row(0, step) for step in range(POINTS_ROWS)]
    for r in rows:
        for tag, value in tracking._series(r, "episodes", []).items():
            w.add_scalar(tag, value, global_step=r["env_steps"])
    w.close()
    t = time.perf_counter()
    shown = tracked.tensorboard_steps(logdir)
    assert tracking.purge_step(shown, {"episodes": rows[:-10]}, []) == POINTS_ROWS - 10
    points = sum(len(s) for s in shown.values())
    return (time.perf_counter() - t) / points * 1e6


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        for rep in range(3):
            print(f"repeat {rep + 1}: {per_row(root):.1f} us per episodes row (5 scalars), either way")
            for n in AGENTS:
                flush_ms, drain_ms = drain(root / str(rep), n)
                print(
                    f"  (a) {n} agents: flush() {flush_ms:.2f} ms, close() + new writer {drain_ms:.2f} ms "
                    f"({drain_ms / n:.2f} ms an agent) per checkpoint"
                )
            print(
                f"  (b) {compare(root / f'compare{rep}'):.2f} s per million points read and compared, once per resume"
            )


if __name__ == "__main__":
    main()

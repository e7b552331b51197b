"""A run's heartbeat: RUN_DIR/heartbeat.json, rewritten as the run makes progress, so that a
supervisor (study/watchdog.py; a SLURM or Kubernetes probe) can tell a slow run from a stuck one.

    {"pid": 4242, "host": "node7", "seq": 118, "time": 1767225600.0, "phase": "training",
     "what": null, "env_steps": 42000}

The main thread beats at each vector step (`beat`: a clock check, a write at most once every
EVERY_S; BENCHMARKS.md, "What reliability costs"), evaluation episode, 16 MiB of a checkpoint and
phase change. Phases: "starting", "training", "evaluating", "checkpointing" and "compiling" (per
compile stage, system/compiles.py). Budgets live with the watcher, which times `seq` changes on
its own clock. The file is replaced whole, and a failed write costs one warning, never the run.
No JAX is imported here, so tests can plant faults in it before JAX starts."""

from __future__ import annotations

import contextlib
import json
import os
import socket
import time
from pathlib import Path

from jaxlander.errors import warn

FILE = "heartbeat.json"
PHASES = ("starting", "compiling", "training", "evaluating", "checkpointing")
EVERY_S = 1.0  # at most one periodic write a second: a watcher's timeouts are tens of seconds


class Heartbeat:
    """The heartbeat of the run in `run_dir` (None: beats go nowhere), written by this process."""

    def __init__(self, run_dir=None, every: float = EVERY_S, clock=time.monotonic):
        self.path = Path(run_dir) / FILE if run_dir is not None else None
        self.every, self.clock = every, clock
        # A stack of (phase, what): evaluating or checkpointing inside training, compiling inside any;
        # what: the program being compiled.
        self.phases: list = [("starting", None)]
        self.env_steps, self.seq, self.due = 0, 0, 0.0
        self.host, self.warned = socket.gethostname(), False
        self.write()

    @property
    def phase(self) -> str:
        return self.phases[-1][0]

    @property
    def what(self) -> str | None:
        return self.phases[-1][1]

    def beat(self, env_steps: int | None = None) -> None:
        """A progress point (each vector step, each evaluation step): written if EVERY_S has passed."""
        if env_steps is not None:
            self.env_steps = env_steps
        if self.clock() >= self.due:
            self.write()

    def set(self, phase: str) -> None:
        """The run's phase from now on (under any phase entered with `during`); written at once."""
        self.phases[0] = (phase, None)
        self.write()

    @contextlib.contextmanager
    def during(self, phase: str):
        """`phase` for the `with` block (an evaluation, a checkpoint save), then back; written at
        each change."""
        self.phases.append((phase, None))
        self.write()
        try:
            yield self
        finally:
            self.phases.pop()
            self.write()

    def compiling(self, what: str | None = None) -> None:
        """A stage of a compile starts (`what`: "jit(_step)" for XLA's, "tracing _step", "lowering
        jit(_step)"): one blocking call, bounded by the compile budget."""
        self.phases.append(("compiling", what))
        self.write()

    def compiled(self) -> None:
        """The stage announced last by `compiling` returned (or raised)."""
        if self.phase == "compiling":
            self.phases.pop()
            self.write()

    def write(self) -> None:
        """Replace the file now (its directory must exist: before it does, nothing is written)."""
        self.due = self.clock() + self.every
        if self.path is None:
            return
        self.seq += 1
        beat = {
            "pid": os.getpid(),
            "host": self.host,
            "seq": self.seq,
            "time": round(time.time(), 3),
            "phase": self.phase,
            "what": self.what,
            "env_steps": int(self.env_steps),
        }
        tmp = self.path.with_name(f".{FILE}.{os.getpid()}.tmp")
        try:
            tmp.write_text(json.dumps(beat) + "\n")
            os.replace(tmp, self.path)
        except OSError as exc:
            if self.warned or not self.path.parent.is_dir():  # not made yet, or removed: nothing to watch
                return
            self.warned = True  # and the next beats try again
            warn(
                f"cannot write the heartbeat {self.path} ({exc.strerror or exc}); a watchdog may take "
                f"this run for stalled"
            )


def read(run_dir) -> dict | None:
    """RUN_DIR's latest heartbeat, or None where there is none (or it cannot be read)."""
    try:
        beat = json.loads((Path(run_dir) / FILE).read_text())
    except (OSError, ValueError):
        return None
    return beat if isinstance(beat, dict) and {"pid", "seq", "phase"} <= beat.keys() else None

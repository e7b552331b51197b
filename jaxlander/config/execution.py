"""How a run executes, apart from what it is: `Execution` holds the choices that change a run's
speed and placement on a machine but never its results.

`Config` decides every number a run produces, and a resume must keep it; an `Execution` may change
from one process to the next, so a run started on a laptop can continue on a bigger machine:
`train(config, execution=...)`, `resume(run_dir, execution=...)`, `jaxlander train --resume RUN
--env-workers 8`. Tracking was the first such choice ("an operational choice, not a result").
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Union

PIN_CHOICES = (False, True, "worker", "split", "auto")


@dataclass(frozen=True)
class Execution:
    """The operational choices of one process's run; none changes a result."""

    pin_cpu: Union[bool, int, str] = False
    """Where the loop's threads and the envs run (system.placement): False (no pinning), True (this
    thread on one core), an int (that allowed core), "worker" (as True, the envs in worker processes
    on other cores), "split" (the loop on one core, JAX's threads on the others), or "auto" (what
    `jaxlander train` does: "worker" where supported, else True; False with async envs or overlap)."""
    env_worker: bool = True
    """With pin_cpu="auto": step the envs in a worker process on another core (`--no-env-worker`: no)."""
    progress: bool = False
    """A progress bar on stderr."""
    compile_cache: Union[bool, str] = True
    """JAX's persistent compilation cache: True (in system.compile_cache.default_dir()), False (off),
    or a directory."""
    track: Any = None
    """runtime.tracking.Tracking: the trackers fed the logs (None: none, or a resumed run's own)."""

    def replace(self, **changes) -> "Execution":
        return dataclasses.replace(self, **changes)

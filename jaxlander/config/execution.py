"""How a run executes, apart from what it is: `Execution` holds the choices that change a run's
speed and placement on a machine but never its results.

`Config` decides every number a run produces, and a resume must keep it; an `Execution` may change
from one process to the next: `train(config, execution=...)`, `resume(run_dir, execution=...)`,
`jaxlander train --resume RUN --env-workers 8`. Two kinds of field:
- the run's layout (RUN_FIELDS: env workers, devices, async envs, compaction, the env step
  timeout, checkpoint cadence and retention), saved in RUN_DIR/execution.json; left at None they
  are the run's own on a resume (execution.json, else its config.json) and DEFAULTS for a new run;
- this process's choices (pinning, the env worker, the progress bar, the compilation cache,
  trackers), never saved."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Optional, Union

from jaxlander.errors import ConfigError

# The run-layout fields and their values for a new run (None in an Execution: not chosen).
DEFAULTS = dict(
    env_workers=0,
    devices=0,
    async_envs=False,
    compact=True,
    env_step_timeout=60.0,
    checkpoint_every=50_000,
    keep_checkpoints=2,
)
RUN_FIELDS = tuple(DEFAULTS)


@dataclass(frozen=True)
class Execution:
    """The operational choices of a run; none changes a result."""

    env_workers: Optional[int] = None
    """Env worker processes stepping the sub-envs, each a contiguous slice of them (results are
    bitwise those of one). 0: one per free core (up to the number of sub-envs) under the default
    placement, the envs in this process otherwise. Cores already claimed by other jaxlander
    processes are not used."""
    devices: Optional[int] = None
    """Local devices (GPUs, or XLA's forced host devices) to shard the population's agent axis
    over; 0: all. The largest count not above this that divides the number of agents is used."""
    async_envs: Optional[bool] = None
    """Step the envs in subprocesses (gymnasium AsyncVectorEnv) instead of in-process."""
    compact: Optional[bool] = None
    """Drop stopped agents from the vmapped program once at most half of it still trains (at least
    2 stay), so a population's cost follows the agents still training. Results are unchanged."""
    env_step_timeout: Optional[float] = None
    """Seconds an env step may take in the env worker (the default placement on x86-64 with 2+
    cores) before training stops with an error naming the env, agent and seed (the last checkpoint
    is kept). In-process and --async-envs steps are not timed."""
    checkpoint_every: Optional[int] = None
    """Env steps (of the furthest agent; with --max-live, of each slot of the program) between
    checkpoints of the whole run state; one is always saved at the end. 0 saves only at the end."""
    keep_checkpoints: Optional[int] = None
    """How many of the newest checkpoints to keep (older ones are deleted after each save)."""
    pin_cpu: Union[bool, int, str] = False
    """Where the loop's threads and the envs run (system.placement): False (no pinning), True (this
    thread on one core), an int (that allowed core), "worker" (as True, the envs in worker processes
    on other cores), "split" (the loop on one core, JAX's threads on the others), or "auto" (what
    `jaxlander train` does: "worker" where supported, else True; False with async envs or overlap)."""
    env_worker: Optional[bool] = None
    """With pin_cpu="auto": step the envs in a worker process on another core (True, `--env-worker`)
    or in this process (False, `--no-env-worker`); None: system.placement.env_worker_rule decides
    from the env, the sub-envs per agent, the agents in the program and the cores (summary.json's
    "placement" says what was chosen and why)."""
    progress: bool = False
    """A progress bar on stderr."""
    compile_cache: Union[bool, str] = True
    """JAX's persistent compilation cache: True (in system.compile_cache.default_dir()), False (off),
    or a directory."""
    track: Any = None
    """runtime.tracking.Tracking: the trackers fed the logs (None: none, or a resumed run's own)."""

    def replace(self, **changes) -> "Execution":
        return dataclasses.replace(self, **changes)

    def given(self) -> dict:
        """The run-layout fields chosen here (not None)."""
        return {k: getattr(self, k) for k in RUN_FIELDS if getattr(self, k) is not None}

    def resolved(self, saved: dict | None = None) -> "Execution":
        """Every run-layout field chosen: here, else in `saved` (a run's execution.json), else DEFAULTS;
        checked (ConfigError naming the flag)."""
        saved = {k: v for k, v in (saved or {}).items() if k in DEFAULTS}
        return check(self.replace(**{**DEFAULTS, **saved, **self.given()}))

    def run_fields(self) -> dict:
        """What execution.json holds: the run-layout fields (resolved)."""
        return {k: getattr(self, k) for k in RUN_FIELDS}


def split_legacy(d: dict) -> tuple[dict, dict]:
    """A config dict from before Execution (its run-layout keys inside): (config keys, run-layout keys)."""
    return {k: v for k, v in d.items() if k not in DEFAULTS}, {k: v for k, v in d.items() if k in DEFAULTS}


def check(e: Execution) -> Execution:
    """Return resolved `e` if it can run; raise ConfigError naming the flag otherwise."""
    rules = (
        (e.checkpoint_every >= 0, f"--checkpoint-every must be >= 0, got {e.checkpoint_every}"),
        (e.env_workers >= 0, f"--env-workers must be >= 0 (0: from the free cores), got {e.env_workers}"),
        (e.devices >= 0, f"--devices must be >= 0 (0: all local devices), got {e.devices}"),
        (e.env_step_timeout > 0, f"--env-step-timeout must be > 0 seconds, got {e.env_step_timeout}"),
        (e.keep_checkpoints >= 1, f"--keep-checkpoints must be >= 1, got {e.keep_checkpoints}"),
    )
    for ok, msg in rules:
        if not ok:
            raise ConfigError(msg)
    return e

"""How a study's shards are launched: `Launch`, the launcher's choices (none changes a result)."""

from __future__ import annotations

from dataclasses import dataclass

from jaxlander.errors import UsageError

LAUNCHERS = ("local", "ray")
# The watchdog's budgets (study/watchdog.py); BENCHMARKS.md, "What reliability costs", gives the
# measurements behind them.
STALL_TIMEOUT_S = 120.0
COMPILE_TIMEOUT_S = 600.0


@dataclass(frozen=True)
class Launch:
    """Where a study's shards run and how often one that dies is restarted."""

    launcher: str = "local"
    """`local` (processes on the launcher's machine) or `ray` (one Ray task per shard; `jaxlander[ray]`)."""
    ray_address: str | None = None
    """The Ray cluster (None: $RAY_ADDRESS, or else a local Ray)."""
    cpus_per_shard: int | None = None
    """Cores each shard claims and runs on (None: the local machine's cores / shards; on a Ray cluster
    1 + env workers, or 2)."""
    gpus_per_shard: float | None = None
    """GPUs (or a fraction) each Ray task asks for."""
    retries: int = 3
    """Times a shard that dies or stalls is restarted from its newest checkpoint."""
    stall_timeout: float = STALL_TIMEOUT_S
    """Seconds a running shard may go without a heartbeat (outside a compile) before the watchdog
    kills and restarts it."""
    compile_timeout: float = COMPILE_TIMEOUT_S
    """Seconds one XLA compile of a shard may take before the watchdog kills and restarts it."""

    def __post_init__(self):
        if self.launcher not in LAUNCHERS:
            raise UsageError(f"--launcher must be one of {', '.join(LAUNCHERS)}, got {self.launcher!r}")
        if self.launcher != "ray" and (self.ray_address is not None or self.gpus_per_shard is not None):
            raise UsageError("--ray-address and --gpus-per-shard need --launcher ray")
        for flag, value, low in (
            ("--cpus-per-shard", self.cpus_per_shard, 1),
            ("--retries (--max-retries)", self.retries, 0),
            ("--gpus-per-shard", self.gpus_per_shard, 0),
        ):
            if value is not None and value < low:
                raise UsageError(f"{flag} must be >= {low}, got {value}")
        for flag, value in (("--stall-timeout", self.stall_timeout), ("--compile-timeout", self.compile_timeout)):
            if not value > 0:  # NaN too
                raise UsageError(f"{flag} must be > 0 seconds, got {value:g}")

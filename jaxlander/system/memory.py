"""A run's memory, estimated before anything is allocated, and refused up front if it cannot fit.

`check` compares an estimate of the training process's peak with what the machine (or GPU) has: a
run that cannot fit is a one-line ConfigError naming both figures and the flag to change (exit 2),
and one that leaves under 10% free is a warning. The terms (each measured as peak RSS;
BENCHMARKS.md, "Memory and checkpoints", has the figures):
  baseline  the interpreter with jax, gymnasium and Box2D, plus XLA compiling the fused step;
  replay    rows x (2 obs_dim + 3, +1 with --n-step > 1) float32 x agents, plus a 2L-float sum tree
            per agent with --prioritized, held twice for a population of one (packing it copies the
            buffer) and once for a population (vmapped, donated in place);
  learner   params, target params, Adam's two moments and the gradient: 5 float32 vectors;
  staging   a checkpoint's slice of the filled rows of each buffer (a copy unless the buffer is full).
A resume also holds the loaded rows on the host while they go to the device: one more replay.
The env worker is a process of its own and is not counted here."""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

from jaxlander.config import Config, families, members
from jaxlander.errors import InsufficientMemory, warn

MiB = 1 << 20
BASELINE_BYTES = 470 * MiB
FLOAT_BYTES = 4
LEARNER_COPIES = 5  # params, target params, Adam mu and nu, the gradient
WARN_FREE = 0.10


@dataclass(frozen=True)
class Estimate:
    """A run's peak memory in bytes, by term; `host` and `device` are the totals to compare."""

    agents: int
    replay: int  # one copy of every agent's buffer
    replay_copies: int
    learner: int
    staging: int
    baseline: int
    host: int  # the training process on the host (on the CPU backend, everything)
    device: int  # on an accelerator: buffers, learner and staging (0 on the CPU backend)


def param_count(config: Config, obs_dim: int, num_actions: int) -> int:
    """The float32 weights of the networks of every agent of `config`, each as its algorithm's
    family declares them (config/families: `Declaration.param_count`, a dueling head included)."""
    return sum(families.of(m.algo).param_count(m, obs_dim, num_actions) for m in members(config))


def estimate(
    config: Config, obs_dim: int, num_actions: int, resume: bool = False, accelerator: bool = False
) -> Estimate:
    """The peak memory of training `config` (see the module docstring for each term)."""
    agents = len(members(config))
    row = (2 * obs_dim + 3 + int(config.n_step > 1)) * FLOAT_BYTES  # n-step rows carry their discount
    replay = agents * config.buffer_size * row
    if config.prioritized:  # the sum tree: 2L float32, L the power of two at or above the capacity
        replay += agents * 2 * (1 << max(config.buffer_size - 1, 0).bit_length()) * FLOAT_BYTES
    copies = 1 if agents > 1 else 2
    learner = LEARNER_COPIES * param_count(config, obs_dim, num_actions) * FLOAT_BYTES
    staging = agents * min(config.buffer_size, config.total_steps) * row
    on_device = copies * replay + learner + staging
    loading = replay if resume else 0
    if not accelerator:  # the staged slice reaches numpy without another copy (measured)
        return Estimate(
            agents, replay, copies, learner, staging, BASELINE_BYTES, BASELINE_BYTES + on_device + loading, 0
        )
    host = BASELINE_BYTES + staging + loading  # the staged rows are copied to the host to be written
    return Estimate(agents, replay, copies, learner, staging, BASELINE_BYTES, host, on_device)


def host_available() -> int:
    """Bytes this process may still allocate: MemAvailable, capped by a cgroup limit if one is set."""
    text = Path("/proc/meminfo").read_text()
    free = int(re.search(r"MemAvailable:\s+(\d+) kB", text).group(1)) * 1024
    for limit, usage in (
        ("memory.max", "memory.current"),  # cgroup v2, then v1
        ("memory/memory.limit_in_bytes", "memory/memory.usage_in_bytes"),
    ):
        try:
            cap = Path("/sys/fs/cgroup", limit).read_text().strip()
            used = int(Path("/sys/fs/cgroup", usage).read_text())
        except (OSError, ValueError):
            continue
        if cap.isdigit() and int(cap) < 1 << 60:  # "max" or a huge number: no limit
            free = min(free, int(cap) - used)
    return free


def device_available() -> int | None:
    """Free bytes on the first accelerator (its memory stats), None on CPU or if it reports none."""
    import jax

    if jax.default_backend() == "cpu":
        return None
    stats = jax.devices()[0].memory_stats() or {}
    if "bytes_limit" not in stats:
        return None
    return stats["bytes_limit"] - stats.get("bytes_in_use", 0)


def _gb(n: int) -> str:
    return f"{n / 1e9:,.1f} GB" if n >= 1e8 else f"{n / MiB:,.0f} MiB"


def _verdict(where: str, need: int, have: int, est: Estimate, config: Config) -> str | None:
    """The refusal (or None) for one memory; warns when under WARN_FREE would be left."""
    twice = ", held twice for one agent" if est.replay_copies == 2 else ""
    what = (
        f"{where} memory for {est.agents} agent{'s' if est.agents > 1 else ''} with --buffer-size "
        f"{config.buffer_size:,} (replay {_gb(est.replay)}{twice})"
    )
    if need > have:
        return (
            f"the run needs about {_gb(need)} of {what} but {_gb(have)} is available; lower --buffer-size "
            f"or train fewer agents (--seeds, grid values)"
        )
    if have - need < WARN_FREE * have:
        warn(f"the run needs about {_gb(need)} of {what}, leaving under {WARN_FREE:.0%} of the {_gb(have)} available")
    return None


def check(config: Config, obs_dim: int, num_actions: int, resume: bool = False) -> Estimate:
    """Raise InsufficientMemory if `config` cannot fit; warn if it leaves under 10% free.
    Call before the population is built. Returns the estimate."""
    device = device_available()
    est = estimate(config, obs_dim, num_actions, resume=resume, accelerator=device is not None)
    problems = [_verdict("host", est.host, host_available(), est, config)]
    if device is not None:
        problems.append(_verdict("device", est.device, device, est, config))
    problems = [p for p in problems if p]
    if problems:
        raise InsufficientMemory("; ".join(problems))
    return est


def is_out_of_memory(exc: BaseException) -> bool:
    """Whether a JAX/XLA error is an allocation failure."""
    text = str(exc).lower()
    return "resource_exhausted" in text or "out of memory" in text


def oom_message(config: Config, newest_checkpoint: Path | None) -> str:
    """One line for an out-of-memory failure mid-run (another process took the memory)."""
    agents = len(members(config))
    kept = (
        f"the newest checkpoint {newest_checkpoint} is kept" if newest_checkpoint else "no checkpoint was written yet"
    )
    return (
        f"ran out of memory while training {agents} agent{'s' if agents > 1 else ''} with --buffer-size "
        f"{config.buffer_size:,} (another process may have taken the memory); {kept}; free memory or "
        f"lower --buffer-size, then resume"
    )

"""Where a run's threads and processes go on the CPU: one pinned core, the env workers' cores, or
the host loop and JAX's threads split over two; and which backend that logic applies to.

The exact loop is serial, and cross-core hand-offs cost more than XLA's parallel kernels gain, so a
pinned run beats an unpinned one and the env worker on another core beats both (BENCHMARKS.md,
"Speed and ceilings"). `pin_cpu`: False; True (this thread on one core); an int (that core);
"worker" (as True, the envs in EnvWorker processes on other cores); "split" (for --overlap).
Cores come from the affinity mask, among those no other jaxlander process has claimed (cores.py):
the loop takes the highest free core, the env workers the lowest, the loop's claimed first so
processes started together each get one; with none free a process shares (a warning). CPU only:
on a GPU the loop is not pinned, and XLA_PYTHON_CLIENT_PREALLOCATE defaults to false."""

from __future__ import annotations

import contextlib
import os
import threading
from dataclasses import dataclass

from jaxlander.config import Config, ConfigError, Execution, members
from jaxlander.envs import envworker
from jaxlander.errors import warn
from jaxlander.system import cores


def default_pin_cpu(env_worker: bool = True):
    """What `jaxlander train` passes as pin_cpu for in-process envs: "worker" where the env worker
    is supported (x86-64, 2+ cores) and wanted, else True (everything on one core)."""
    return "worker" if env_worker and envworker.supported() else True


def backend() -> str:
    """ "cpu" or "gpu"/"tpu": the backend JAX will use, found without starting it where possible
    (starting it creates the threads pinning must reach): JAX_PLATFORMS, else an installed CUDA
    or ROCm plugin with a device node present."""
    import jax
    from jax._src import xla_bridge

    if xla_bridge.backends_are_initialized():
        return jax.default_backend()
    platforms = (jax.config.jax_platforms or os.environ.get("JAX_PLATFORMS") or "").split(",")[0].strip()
    if platforms:
        return "gpu" if platforms in ("cuda", "rocm", "gpu") else platforms
    import importlib.util

    plugins = ("jax_cuda12_plugin", "jax_cuda13_plugin", "jax_rocm60_plugin", "jax_rocm7_plugin")
    if any(importlib.util.find_spec(m) for m in plugins) and any(
        os.path.exists(d) for d in ("/dev/nvidia0", "/dev/kfd")
    ):
        return "gpu"
    return "cpu"


def gpu_memory_default() -> None:
    """Several processes share a GPU: unless the user chose, allocate on demand instead of
    preallocating 75% of its memory. Must run before JAX starts the GPU backend."""
    os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")


@dataclass(frozen=True)
class Plan:
    """Where a run goes: the loop's core (None: not pinned), one entry per env worker process (its
    core, None: unpinned; empty: the envs step in this process) and the cores claimed for it."""

    learner: int | None
    env_cores: tuple
    claimed: tuple
    backend: str = "cpu"

    def describe(self) -> dict:
        """For summary.json: the cores used."""
        return {"learner": self.learner, "env_workers": list(self.env_cores)}


def claim_loop_core() -> int | None:
    """Claim the highest free allowed core for this process's loop (the CLI calls it first
    thing); None if every allowed core is taken."""
    got = cores.claim(sorted(cores.allowed(), reverse=True), 1)
    return got[0] if got else None


def confine(k: int) -> list:
    """Claim `k` free cores (the loop's core, claimed by the CLI first thing, among them) and run
    this process on them only, so plan picks from them. Call it before JAX runs."""
    allowed = cores.allowed()
    held = [c for c in cores.held() if c in allowed]
    got = cores.claim(held + [c for c in sorted(allowed, reverse=True) if c not in held], k)
    cores.release([c for c in held if c not in got])
    if got and hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, set(got))
    elif not got:
        warn("every allowed core is claimed by other jaxlander processes; this process shares them")
    return got


def plan(pin_cpu, config: Config, execution: Execution, backend_name: str | None = None) -> Plan:
    """Claim the cores of a run of `config` for `pin_cpu` and execution.env_workers (0: from the free
    cores where pin_cpu="worker"), at most one worker per sub-env. Call it before pinning."""
    agents = len(members(config))
    num_envs = config.num_envs * (min(config.max_live, agents) if config.max_live else agents)
    if pin_cpu == "worker":
        if not envworker.supported():
            raise ConfigError('the env worker (pin_cpu="worker") needs an x86-64 CPU with at least 2 usable cores')
    if execution.async_envs and (pin_cpu == "worker" or execution.env_workers):
        raise ConfigError(
            'the env worker (pin_cpu="worker", --env-workers) steps the envs in processes of its '
            "own; it cannot be combined with --async-envs"
        )
    allowed = cores.allowed()
    backend_name = backend_name or backend()
    cpu = backend_name == "cpu"
    if pin_cpu in (False, None, "split") or not cpu:
        cores.release(cores.held())  # the CLI's early claim of a loop core that will not be pinned
    learner, claimed = None, []
    if cpu and isinstance(pin_cpu, int) and not isinstance(pin_cpu, bool):
        learner = allowed[int(pin_cpu) % len(allowed)]
    elif cpu and pin_cpu in (True, "worker"):
        held = [c for c in cores.held() if c in allowed]
        learner = held[-1] if held else claim_loop_core()
        if learner is None:
            learner = max(allowed)
            warn(f"every allowed core is claimed by other jaxlander processes; sharing core {learner}")
        else:
            claimed.append(learner)
    want = execution.env_workers or (num_envs if pin_cpu == "worker" and (learner is None or learner in claimed) else 0)
    want = min(want, num_envs)
    pin_workers = pin_cpu not in (False, None, "split")  # unpinned runs get unpinned workers; on a GPU too
    free = cores.claim([c for c in allowed if c != learner], want) if want and pin_workers else []
    claimed += free
    if execution.env_workers:
        env_cores = tuple(free[i % len(free)] if free else None for i in range(want))
    else:
        env_cores = tuple(free)
    return Plan(learner, env_cores, tuple(claimed), backend_name)


@contextlib.contextmanager
def pinned_to(core):
    """This thread (and the threads JAX starts from now on) on `core`; None leaves it alone.
    The affinity mask is restored on exit."""
    if core is None or not hasattr(os, "sched_setaffinity"):
        yield
        return
    before = os.sched_getaffinity(0)
    os.sched_setaffinity(0, {core})
    try:
        yield
    finally:
        os.sched_setaffinity(0, before)


@contextlib.contextmanager
def claimed(plan: Plan):
    """Hold `plan`'s core claims until the run ends."""
    try:
        yield plan
    finally:
        cores.release(plan.claimed)


@contextlib.contextmanager
def split_threads(enabled: bool):
    """The host loop's thread on one core, every other thread (JAX's dispatch and compute) on
    another: with --overlap the envs step on the first while the learner runs on the second."""
    cores = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_setaffinity") else []
    if not enabled or len(cores) < 2:
        yield
        return
    main = threading.get_native_id()
    tids = [int(t) for t in os.listdir("/proc/self/task")]

    def set_all(main_cores, other_cores):
        for tid in tids:
            with contextlib.suppress(OSError):  # a thread may have exited
                os.sched_setaffinity(tid, main_cores if tid == main else other_cores)

    set_all({cores[0]}, set(cores[1:]))
    try:
        yield
    finally:
        set_all(set(cores), set(cores))

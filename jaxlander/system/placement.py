"""Where a run's threads and processes go on the CPU: one pinned core, the env workers' cores, or
the host loop and JAX's threads split over two; and which backend that logic applies to.

The exact loop is serial, and cross-core hand-offs cost more than XLA's parallel kernels gain, so a
pinned run beats an unpinned one and the env worker on another core beats both (BENCHMARKS.md,
"Speed and ceilings"). `pin_cpu`: False; True (this thread on one core); an int (that core);
"worker" (as True, the envs in EnvWorker processes on other cores); "split" (for --overlap).
Whether `jaxlander train` takes the env worker is `env_worker_rule`'s, from the config and cores alone.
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


@dataclass(frozen=True)
class EnvWorkerChoice:
    """Whether a run's envs step in an env worker process (`on`), who chose (`by`: "the rule", or
    the flag or argument that overrode it) and why; summary.json's placement records it."""

    on: bool
    by: str
    why: str

    def describe(self) -> dict:
        return {"on": self.on, "by": self.by, "why": self.why}


def env_worker_rule(env_id: str, envs_per_agent: int, agents: int, cores: int) -> EnvWorkerChoice:
    """The default env placement of a learner: its env, sub-envs per agent, agents in its program
    at once and allowed cores; a pure function of them, never of a timing taken at start.

    The worker steps the envs on a second core while this process runs the device step, and keeps
    the two from evicting each other's caches; it costs a hand-over through shared memory each
    vector step. End to end (BENCHMARKS.md, "The env worker's placement rule") it won at every size
    measured on the Xeon (1 agent x 1 sub-env, 1 x 8, 8 x 1), by less as a vector step holds more
    sub-envs; on the EPYC, at 1 and 4 sub-envs, its two measurements of each size disagree in sign,
    within the spread of repeats. Nowhere is it a clear loss, so a learner with a second core takes
    it; a learner of one core (a population cut into more learners than cores) keeps its envs in
    process, since a worker would share the loop's core. Only LunarLander-v3 was measured: another
    env is placed as it is, and `why` says so."""
    rows = envs_per_agent * agents
    size = f"{agents} agent{'s' * (agents != 1)} x {envs_per_agent} sub-env{'s' * (envs_per_agent != 1)}"
    if cores < 2:
        return EnvWorkerChoice(False, "the rule", f"{size} on {cores} core: a worker would share the loop's core")
    measured = "" if env_id.startswith("LunarLander") else f" ({env_id} placed as LunarLander-v3, the env measured)"
    return EnvWorkerChoice(
        True,
        "the rule",
        f"{size} ({rows} a vector step) on {cores} cores: the worker steps them on a core of its own{measured}",
    )


def env_worker_choice(execution: Execution, config: Config, cores_allowed: int) -> EnvWorkerChoice:
    """The env placement of `config` run as `execution` says, on `cores_allowed` cores: the user's
    --env-worker / --no-env-worker (Execution.env_worker) where given, else env_worker_rule; off
    where the worker's spin hand-over is unsupported (not x86-64)."""
    if execution.env_worker is not None:
        flag = "--env-worker" if execution.env_worker else "--no-env-worker"
        return EnvWorkerChoice(execution.env_worker, flag, f"{flag} given")
    agents = len(members(config))
    live = min(config.max_live, agents) if config.max_live else agents
    rule = env_worker_rule(config.env_id, config.num_envs, live, cores_allowed)
    if rule.on and not envworker.supported():
        return EnvWorkerChoice(False, "the rule", "the env worker's hand-over needs an x86-64 CPU with 2+ cores")
    return rule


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
    env_worker: EnvWorkerChoice | None = None  # what chose the env placement, for summary.json

    def describe(self) -> dict:
        """For summary.json: the cores used."""
        return {"learner": self.learner, "env_workers": list(self.env_cores)}

    def placement(self) -> dict:
        """For summary.json's "placement": the env worker's choice (whether a worker started, which
        a core claimed by another jaxlander process prevents, is summary.json's env_workers)."""
        return {"env_worker": self.env_worker.describe()} if self.env_worker is not None else {}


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


def plan(pin_cpu, config: Config, execution: Execution, backend_name: str | None = None, env_worker=None) -> Plan:
    """Claim the cores of a run of `config` for `pin_cpu` and execution.env_workers (0: from the free
    cores where pin_cpu="worker"), at most one worker per sub-env. Call it before pinning.
    env_worker: the EnvWorkerChoice behind pin_cpu, kept in the Plan for summary.json."""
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
    return Plan(learner, env_cores, tuple(claimed), backend_name, env_worker)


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

"""Where a run's threads and processes go on the CPU: one pinned core, the env worker's core, or
the host loop and JAX's threads split over two.

The exact loop is serial (envs, then device). On this 2-core machine cross-core hand-offs cost
more than XLA's parallel kernels gain, so a pinned run was 25-35% faster than an unpinned one, and
the env worker on the other core (spin-waited hand-overs) faster still (BENCHMARKS.md). Pinning
reaches JAX's threads only if JAX has not run anything yet in the process.

`pin_cpu` values: False (no pinning); True (this thread on the last allowed core); an int (that one
of the allowed cores); "worker" (as True, with the envs in an EnvWorker process on the first
allowed core); "split" (this thread on one core, JAX's threads on the others, for --overlap).
"""

from __future__ import annotations

import contextlib
import os
import threading

from jaxlander import envworker
from jaxlander.config import Config, ConfigError


def default_pin_cpu(env_worker: bool = True):
    """What `jaxlander train` passes as pin_cpu for in-process envs: "worker" where the env worker
    is supported (x86-64, 2+ cores) and wanted, else True (everything on one core)."""
    return "worker" if env_worker and envworker.supported() else True


def env_worker_core(pin_cpu, config: Config):
    """For pin_cpu="worker": the core of the envs' process (the first allowed; this one takes the
    last), else None. Call it before pinning, which hides the other cores."""
    if pin_cpu != "worker":
        return None
    if not envworker.supported():
        raise ConfigError("the env worker (pin_cpu=\"worker\") needs an x86-64 CPU with at least 2 usable cores")
    if config.async_envs:
        raise ConfigError("the env worker (pin_cpu=\"worker\") steps the envs in one process of its own; "
                          "it cannot be combined with --async-envs")
    return min(os.sched_getaffinity(0))


@contextlib.contextmanager
def pinned(enabled):
    """Pin to one core: the last one allowed for `True` (and "worker"), core `enabled` for an int.
    "split" is applied later, by split_threads, once JAX has started its threads."""
    if enabled in (False, None, "split") or not hasattr(os, "sched_setaffinity"):
        yield
        return
    before = os.sched_getaffinity(0)
    core = max(before) if enabled in (True, "worker") else sorted(before)[int(enabled) % len(before)]
    os.sched_setaffinity(0, {core})
    try:
        yield
    finally:
        os.sched_setaffinity(0, before)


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

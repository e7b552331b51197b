"""JAX's compiles as events: `announced(on_start, on_end)` calls on_start(what) as each stage of a
compile of this process starts (tracing a jitted function, lowering it to MLIR, XLA's backend
compile) and on_end() as it returns, for the `with` block.

The run's heartbeat (runtime/heartbeat.py) announces a compile this way, so a watchdog bounds it by
a compile budget of its own, and every compile is covered without the loop guessing which call
compiles. All three stages, not XLA's alone: tracing and lowering take seconds of their own
(BENCHMARKS.md, "What reliability costs"). The source is jax.monitoring's duration events
(`dispatch.log_elapsed_time`, jax 0.10.2); this is the one module that depends on their names, and
tests/test_heartbeat.py fails if a jax upgrade moves them. jax's listeners are process-wide, so
they are installed once and call whatever pair the innermost `announced` block set."""

from __future__ import annotations

import contextlib

import jax

# jax's event -> how a stage is named: "jit(_step)" for XLA's compile, "tracing _step", "lowering jit(_step)".
STAGES = {
    "/jax/core/compile/jaxpr_trace_duration": "tracing {}",
    "/jax/core/compile/jaxpr_to_mlir_module_duration": "lowering {}",
    "/jax/core/compile/backend_compile_duration": "{}",
}

_current: list = []  # the (on_start, on_end) pairs of the open `announced` blocks, innermost last
_installed = False


def _on_scalar(event: str, value, **kwargs) -> None:
    if event in STAGES and _current:
        _current[-1][0](STAGES[event].format(kwargs.get("fun_name") or "?"))


def _on_duration(event: str, duration: float, **kwargs) -> None:
    if event in STAGES and _current:
        _current[-1][1]()


def _install() -> None:
    global _installed
    if not _installed:
        jax.monitoring.register_scalar_listener(_on_scalar)
        jax.monitoring.register_event_duration_secs_listener(_on_duration)
        _installed = True


@contextlib.contextmanager
def announced(on_start, on_end):
    """For the `with` block: on_start(what) as each stage of a compile starts (`what`: STAGES'
    names), on_end() as it ends."""
    _install()
    pair = (on_start, on_end)
    _current.append(pair)
    try:
        yield
    finally:
        _current.remove(pair)

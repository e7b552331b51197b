"""XLA compiles as events: `announced(on_start, on_end)` calls on_start(name) as each backend
compile of this process starts and on_end() as it returns, for the `with` block.

The run's heartbeat (runtime/heartbeat.py) announces a compile this way, so a watchdog bounds it
by a compile budget of its own instead of taking a long compile for a hang, and every compile is
covered (the first step's, an evaluation's, those after compaction) without the loop guessing
which call compiles. The source is jax.monitoring: jax times each backend compile with
`dispatch.log_elapsed_time(event=BACKEND_COMPILE)`, which records a scalar (its start time) on
entry and the duration on exit, exceptions included (jax 0.10.2, jax/_src/dispatch.py). This is
the one module that depends on that event's name; tests/test_heartbeat.py checks that a compile
still announces itself, so a jax upgrade that moves it fails there, not in a study.

jax's listeners are process-wide and some older releases cannot remove one, so they are
installed once and call whatever pair the innermost `announced` block set (none: nothing).
"""

from __future__ import annotations

import contextlib

import jax

BACKEND_COMPILE = "/jax/core/compile/backend_compile_duration"

_current: list = []  # the (on_start, on_end) pairs of the open `announced` blocks, innermost last
_installed = False


def _on_scalar(event: str, value, **kwargs) -> None:
    if event == BACKEND_COMPILE and _current:
        _current[-1][0](str(kwargs.get("fun_name") or "") or None)


def _on_duration(event: str, duration: float, **kwargs) -> None:
    if event == BACKEND_COMPILE and _current:
        _current[-1][1]()


def _install() -> None:
    global _installed
    if not _installed:
        jax.monitoring.register_scalar_listener(_on_scalar)
        jax.monitoring.register_event_duration_secs_listener(_on_duration)
        _installed = True


@contextlib.contextmanager
def announced(on_start, on_end):
    """For the `with` block: on_start(program name or None) as each XLA compile starts, on_end()
    as it ends."""
    _install()
    pair = (on_start, on_end)
    _current.append(pair)
    try:
        yield
    finally:
        _current.remove(pair)

"""Shared test setup.

Rank promotion is made an error at import, so any implicit broadcast between arrays of different
(non-scalar) ranks inside the library fails loudly in every test.

One persistent compilation cache serves the whole test session (a program that several tests
compile is compiled once): set in the environment before jax is imported, so the in-process tests
and every CLI subprocess read the same directory. A JAX_COMPILATION_CACHE_DIR given is used as it is.

SIGHUP gets its default action back: a session started under `nohup` would otherwise pass its
ignored SIGHUP to every run it starts, and the tests of what SIGHUP does would see it ignored.
"""

import os
import signal
import tempfile

signal.signal(signal.SIGHUP, signal.SIG_DFL)

_SESSION_CACHE = None
if "JAX_COMPILATION_CACHE_DIR" not in os.environ:
    _SESSION_CACHE = os.environ["JAX_COMPILATION_CACHE_DIR"] = tempfile.mkdtemp(prefix="jaxlander-xla-cache-tests-")
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")

import jax  # noqa: E402 - after the cache's environment

jax.config.update("jax_numpy_rank_promotion", "raise")
# Subprocess tests (CLI) inherit the same setting through the environment.
os.environ["JAX_NUMPY_RANK_PROMOTION"] = "raise"
# Core claims (jaxlander/system/cores.py) of this session only: another test session on the machine must
# not take the cores a pin_cpu="worker" test expects (it would step its envs in-process instead).
if "JAXLANDER_CORES_DIR" not in os.environ:
    os.environ["JAXLANDER_CORES_DIR"] = tempfile.mkdtemp(prefix="jaxlander-cores-tests-")


def pytest_unconfigure(config):
    """Remove this session's compilation cache (not one given through the environment)."""
    if _SESSION_CACHE is not None:
        import shutil

        shutil.rmtree(_SESSION_CACHE, ignore_errors=True)

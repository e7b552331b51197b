"""Shared test setup.

Rank promotion is made an error at import, so any implicit broadcast between arrays of different
(non-scalar) ranks inside the library fails loudly in every test.
"""

import os

import jax

jax.config.update("jax_numpy_rank_promotion", "raise")
# Subprocess tests (CLI) inherit the same setting through the environment.
os.environ["JAX_NUMPY_RANK_PROMOTION"] = "raise"
# Core claims (jaxlander/cores.py) of this session only: another test session on the machine must
# not take the cores a pin_cpu="worker" test expects (it would step its envs in-process instead).
if "JAXLANDER_CORES_DIR" not in os.environ:
    import tempfile

    os.environ["JAXLANDER_CORES_DIR"] = tempfile.mkdtemp(prefix="jaxlander-cores-tests-")

"""The precision policy (`--precision float32|tf32|bfloat16`): the matmuls' input dtype and the
backend's default matmul precision.

- `float32` (the default): full float32 on every backend. JAX runs float32 matmuls on recent
  NVIDIA GPUs as TF32 by default, so there `jax_default_matmul_precision` is set to "highest";
  a CPU already computes float32 dots in float32, so nothing changes there.
- `tf32`: float32 storage, TF32 matmuls where the hardware has them; float32 on a CPU.
- `bfloat16`: bf16 matmul inputs, float32 params, accumulation, loss and optimizer (networks.py);
  on an AMX CPU a 64x128x128 dot drops from ~17 to ~5 µs (BENCHMARKS.md, "Scaling").

The matmul precision is a process-wide JAX setting read when a function is traced, so
`apply_backend_precision` runs before anything is jitted (train() calls it first)."""

from __future__ import annotations

import jax
import jax.numpy as jnp

_GPU_PRECISION = {"float32": "highest", "tf32": "tensorfloat32", "bfloat16": None}


def compute_dtype(precision: str):
    """The Q-network's matmul input dtype for `precision` (None: float32, the unchanged path)."""
    return jnp.bfloat16 if precision == "bfloat16" else None


def apply_backend_precision(precision: str, backend: str | None = None) -> str | None:
    """Set `jax_default_matmul_precision` for `precision` on a GPU/TPU backend (where float32
    would otherwise run as TF32); leave the CPU backend alone. Returns the value set, or None."""
    backend = backend or jax.default_backend()
    if backend == "cpu":
        return None
    value = _GPU_PRECISION[precision]
    if value is not None:
        jax.config.update("jax_default_matmul_precision", value)
    return value

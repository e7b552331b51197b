"""How long a checkpoint of a full 1,000,000-transition replay buffer takes to save and to load.

    python benchmarks/checkpoint_io.py [--repeats 3] [--agents 1]

The report preset's agent with its buffer filled to capacity (random rows), saved with
`jaxlander.checkpoint.save` (write, fsync, SHA-256 of every file, rename) and read back with
`load_latest` (checksums verified). Prints the medians and writes results/checkpoint_io.json beside this file.
"""

from __future__ import annotations

import argparse
import json
import platform
import shutil
import statistics
import tempfile
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxlander import Population
from jaxlander.algorithms.dqn import make_agent
from jaxlander.config import preset
from jaxlander.envs.vector import check_env
from jaxlander.runtime import checkpoint


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--agents", type=int, default=1)
    args = ap.parse_args()
    spec = check_env("LunarLander-v3")
    config = preset("report", "double_dqn").replace(seeds=tuple(range(args.agents)))
    pop = Population(make_agent(config, spec.obs_dim, spec.num_actions), args.agents)
    state = pop.init_from_seeds(config.seeds)
    rows = np.random.default_rng(0).normal(size=state.buffer.rows.shape).astype(np.float32)
    full = jnp.full(state.buffer.size.shape, config.buffer_size, jnp.int32)
    state = state.replace(buffer=state.buffer.replace(rows=jnp.asarray(rows), size=full))
    nbytes = sum(x.nbytes for x in jax.tree.leaves(state))
    saves, loads = [], []
    root = Path(tempfile.mkdtemp(prefix="jaxlander-ckpt-bench-"))
    try:
        for i in range(args.repeats + 1):  # the first is a warm-up
            t = time.perf_counter()
            checkpoint.save(root, state, config, spec, {"repeat": i}, {"x": np.zeros(1)}, step=i, keep=1)
            t_save = time.perf_counter() - t
            t = time.perf_counter()
            loaded = checkpoint.load_latest(root)
            jax.block_until_ready(loaded.state)
            t_load = time.perf_counter() - t
            if i:
                saves.append(t_save)
                loads.append(t_load)
        assert np.array_equal(np.asarray(loaded.state.buffer.rows), rows)
        size = sum(f.stat().st_size for f in checkpoint.checkpoints(root)[0].iterdir())
    finally:
        shutil.rmtree(root, ignore_errors=True)
    result = {
        "machine": {
            "cpu": platform.processor() or platform.machine(),
            "python": platform.python_version(),
            "jax": jax.__version__,
        },
        "agents": args.agents,
        "buffer_size": config.buffer_size,
        "state_bytes": nbytes,
        "checkpoint_bytes": size,
        "save_s": saves,
        "load_s": loads,
        "median": {"save_s": statistics.median(saves), "load_s": statistics.median(loads)},
    }
    print(
        f"{args.agents} agent(s), buffer {config.buffer_size:,}: checkpoint {size / 1e6:,.0f} MB; "
        f"save {statistics.median(saves):.2f} s, load {statistics.median(loads):.2f} s "
        f"(medians of {args.repeats}; runs {', '.join(f'{s:.2f}' for s in saves)} / "
        f"{', '.join(f'{s:.2f}' for s in loads)})"
    )
    out = Path(__file__).parent / "results" / "checkpoint_io.json"
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()

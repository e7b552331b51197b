"""A population sharded over 2 forced host devices trains exactly as on one device."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow  # a run on two forced devices beside one

_CHILD = """
import json, sys
import jax, numpy as np
from support import pinned_config
from jaxlander.population import agent_sharding
from jaxlander import train
from jaxlander.config import Execution
assert len(jax.local_devices()) == 2
assert agent_sharding(3, 0) is None and agent_sharding(4, 1) is None
cfg = pinned_config(buffer_size=2000, learning_starts=100, batch_size=32, hidden=(16,), seeds=(0, 1, 2, 3),
                    total_steps=700, eval_episodes=2)
one, two = train(cfg, execution=Execution(devices=1)), train(cfg, execution=Execution(devices=2))
print(json.dumps({"devices": [one.summary["devices"], two.summary["devices"]],
                  "eval": [[a["eval_mean"] for a in x.summary["agents"]] for x in (one, two)],
                  "returns": [[r.returns for r in x.agents] for x in (one, two)],
                  "params": bool(np.array_equal(np.asarray(one.state.params), np.asarray(two.state.params))),
                  "rows": bool(np.array_equal(np.asarray(one.state.buffer.rows), np.asarray(two.state.buffer.rows))),
                  "sharded": len(two.state.params.sharding.device_set)}))
"""


def test_two_devices_give_the_one_device_results():
    env = dict(
        os.environ,
        XLA_FLAGS="--xla_force_host_platform_device_count=2",
        JAX_PLATFORMS="cpu",
        PYTHONPATH=os.pathsep.join([str(Path(__file__).parent), os.environ.get("PYTHONPATH", "")]),
    )
    out = subprocess.run(
        [sys.executable, "-c", _CHILD], env=env, capture_output=True, text=True, timeout=300, cwd=Path(__file__).parent
    )
    assert out.returncode == 0, out.stderr[-3000:]
    r = json.loads(out.stdout.strip().splitlines()[-1])
    assert [d["count"] for d in r["devices"]] == [1, 2]
    assert r["returns"][0] == r["returns"][1] and len(r["returns"][0][0]) > 10
    assert r["params"] and r["rows"] and r["sharded"] == 2 and r["eval"][0] == r["eval"][1]

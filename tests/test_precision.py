"""The precision policy: bfloat16 feeds bf16 to the matmuls and keeps params, loss and Adam in
float32; float32 leaves the CPU backend alone and turns TF32 off elsewhere."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from support import pinned_config

from jaxlander.api.training import train
from jaxlander.config import ConfigError, validate
from jaxlander.learn import precision
from jaxlander.algorithms.dqn import make_agent


def test_bfloat16_matmuls_with_float32_params_and_q_values():
    agent = make_agent(pinned_config(precision="bfloat16"), 4, 2)
    state = agent.init(jax.random.PRNGKey(0))
    obs = jnp.ones((3, 4), jnp.float32)
    jaxpr = str(jax.make_jaxpr(agent.q_values)(state.params, obs))
    assert "dot_general" in jaxpr and "bf16" in jaxpr
    assert agent.q_values(state.params, obs).dtype == jnp.float32
    f32 = make_agent(pinned_config(), 4, 2)
    assert "bf16" not in str(jax.make_jaxpr(f32.q_values)(state.params, obs))


@pytest.mark.slow
def test_bfloat16_trains_and_keeps_its_state_float32():
    cfg = pinned_config(
        precision="bfloat16",
        buffer_size=2000,
        learning_starts=100,
        batch_size=32,
        hidden=(16,),
        seeds=(0, 1),
        total_steps=800,
    )
    result = train(cfg)
    ref = train(cfg.replace(precision="float32"))
    s = result.state
    for tree in (s.params, s.target_params, s.opt_state):
        assert all(x.dtype in (jnp.float32, jnp.int32) for x in jax.tree.leaves(tree))
    assert int(s.grad_steps[0]) > 500 and np.isfinite(np.asarray(s.params)).all()
    assert not np.array_equal(np.asarray(s.params), np.asarray(ref.state.params))  # it did compute in bf16
    assert result.summary["precision"] == "bfloat16"


def test_backend_precision_only_off_the_cpu():
    before = jax.config.jax_default_matmul_precision
    try:
        assert precision.apply_backend_precision("float32", "cpu") is None
        assert jax.config.jax_default_matmul_precision == before
        assert precision.apply_backend_precision("float32", "gpu") == "highest"
        assert jax.config.jax_default_matmul_precision == "highest"
        assert precision.apply_backend_precision("tf32", "gpu") == "tensorfloat32"
    finally:
        jax.config.update("jax_default_matmul_precision", before)


def test_an_unknown_precision_names_the_flag():
    with pytest.raises(ConfigError, match="^--precision must be one of float32, tf32, bfloat16"):
        validate(pinned_config(precision="float16"))

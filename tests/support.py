"""Test helpers: configs with every hyperparameter spelled out.

Tests must not depend on Config's defaults (they are the `fast` preset and get retuned), so every
config a test trains with starts from PINNED.
"""

from jaxlander.config import Config

PINNED = dict(
    env_id="CartPole-v1",
    env_imports=(),
    env_kwargs="{}",
    env_fn=None,
    algo="double_dqn",
    target_update="hard",
    target_period=100,
    tau=0.005,
    loss="huber",
    lr=1e-3,
    gamma=0.99,
    batch_size=64,
    buffer_size=10_000,
    hidden=(32, 32),
    precision="float32",
    max_grad_norm=None,
    dueling=False,
    n_step=1,
    prioritized=False,
    per_alpha=0.6,
    per_beta=0.4,
    per_beta_steps=100_000,
    per_eps=1e-6,
    eps_schedule="exp",
    eps_start=1.0,
    eps_min=0.01,
    eps_decay=0.996,
    eps_decay_unit="update",
    eps_decay_steps=50_000,
    learning_starts=1_000,
    updates_per_step=1,
    num_envs=1,
    overlap=False,
    seeds=(0,),
    max_live=0,
    total_steps=10_000,
    max_episodes=None,
    stop_when_solved=False,
    solved_threshold=200.0,
    eval_episodes=0,
    eval_every=0,
    eval_starts=0,
    eval_during_episodes=10,
    solved_by="train",
    eval_lcb_z=0.0,
    params="best",
    log_every=5_000,
    preset="fast",
    variants=(),
)


def pinned_config(**changes) -> Config:
    """A Config with every field given explicitly: PINNED overridden by `changes`."""
    unknown = set(changes) - set(PINNED)
    assert not unknown, unknown
    return Config(**dict(PINNED, **changes))


def assert_same_agent_to_float_tolerance(rec_a, state_a, rec_b, state_b):
    """Two trainings of one agent config: identical returns, counters, keys and replay rows; params
    equal to float tolerance (a population of one runs un-vmapped, whose matmuls round differently)."""
    import jax
    import numpy as np

    assert rec_a.returns == rec_b.returns
    assert rec_a.env_steps == rec_b.env_steps
    for name in ("key", "env_steps", "grad_steps", "episodes"):
        np.testing.assert_array_equal(np.asarray(getattr(state_a, name)), np.asarray(getattr(state_b, name)))
    np.testing.assert_array_equal(np.asarray(state_a.buffer.rows), np.asarray(state_b.buffer.rows))
    for tree in ("params", "target_params"):
        for x, y in zip(jax.tree.leaves(getattr(state_a, tree)), jax.tree.leaves(getattr(state_b, tree))):
            np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-4, atol=1e-5)

"""Prioritized replay: sampling frequencies against priorities (chi-square), importance weights
and beta by hand, new rows at the largest priority, the learner's priority updates, and a
checkpoint's exact restore of the tree."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from support import pinned_config
from test_replay import OBS_DIM, transitions

from jaxlander import replay
from jaxlander.api.training import train
from jaxlander.config import Execution
from jaxlander.learn import per
from jaxlander.algorithms.dqn import make_agent
from jaxlander.population.vmapped import Population
from jaxlander.replay import sumtree
from jaxlander.runtime import checkpoint

# The 0.999 quantile of the chi-square distribution with 4 degrees of freedom: a correct sampler
# fails this test for 1 key in 1000; the key is fixed, so the test is deterministic.
CHI2_4DOF_999 = 18.467


def filled_buffer(priorities):
    """A prioritized buffer of capacity 8 holding len(priorities) rows with those tree leaves."""
    n = len(priorities)
    buf = replay.add_prioritized(replay.init_prioritized(8, OBS_DIM), transitions(np.arange(n)))
    return replay.set_priorities(buf, jnp.arange(n), jnp.asarray(priorities, jnp.float32))


def test_sampling_frequencies_follow_priorities_chi_square():
    priorities = np.array([1.0, 2.0, 3.0, 4.0, 10.0])
    buf = filled_buffer(priorities)
    draws = 20_000
    s = jax.jit(replay.sample_prioritized, static_argnums=2)(buf, jax.random.PRNGKey(0), (draws,))
    counts = np.bincount(np.asarray(s.indices), minlength=8)
    assert counts[5:].sum() == 0  # the unfilled rows are never drawn
    expected = draws * priorities / priorities.sum()
    chi2 = float(np.sum((counts[:5] - expected) ** 2 / expected))
    assert chi2 < CHI2_4DOF_999, (counts, expected, chi2)
    np.testing.assert_allclose(np.asarray(s.probs), priorities[np.asarray(s.indices)] / 20.0, rtol=1e-6)
    # The sampled rows are those rows (transitions(i) has reward 10 i).
    np.testing.assert_array_equal(np.asarray(s.batch.reward), np.asarray(s.indices) * 10.0)


def test_a_uniform_sampler_fails_the_same_chi_square():
    """The test above can fail: uniform draws from the same rows are far off."""
    priorities = np.array([1.0, 2.0, 3.0, 4.0, 10.0])
    idx = np.asarray(
        replay.sample(replay.init(8, OBS_DIM).replace(size=jnp.int32(5)), jax.random.PRNGKey(0), (20_000,)).indices
    )
    expected = 20_000 * priorities / priorities.sum()
    assert float(np.sum((np.bincount(idx, minlength=5) - expected) ** 2 / expected)) > CHI2_4DOF_999


def test_importance_weights_by_hand():
    # N = 4 rows, probs 0.5, 0.25, 0.125, 0.125, beta 0.5: (N P)^-beta = 2^-0.5, 1, 2^0.5, 2^0.5,
    # divided by the largest (2^0.5): 0.5, 2^-0.5, 1, 1.
    w = per.importance_weights(jnp.array([0.5, 0.25, 0.125, 0.125]), jnp.int32(4), jnp.float32(0.5))
    np.testing.assert_allclose(np.asarray(w), [0.5, 2**-0.5, 1.0, 1.0], rtol=1e-6)
    # beta 1: 1/(N P) = 0.5, 1, 2, 2 over 2.
    w = per.importance_weights(jnp.array([[0.5, 0.25, 0.125, 0.125]]), jnp.int32(4), jnp.float32(1.0))
    np.testing.assert_allclose(np.asarray(w), [[0.25, 0.5, 1.0, 1.0]], rtol=1e-6)


def test_beta_anneals_linearly_to_one_and_priorities_by_hand():
    hp = per.per_params(pinned_config(prioritized=True, per_alpha=0.5, per_beta=0.4, per_beta_steps=1000, per_eps=0.25))
    got = [float(per.beta(hp, jnp.int32(t))) for t in (0, 250, 1000, 5000)]
    np.testing.assert_allclose(got, [0.4, 0.55, 1.0, 1.0], rtol=1e-6)
    # (|delta| + 0.25)^0.5
    np.testing.assert_allclose(np.asarray(per.priorities(hp, jnp.array([-2.0, 0.0, 0.75]))), [1.5, 0.5, 1.0])


def test_new_rows_get_the_largest_priority_so_far():
    buf = replay.add_prioritized(replay.init_prioritized(8, OBS_DIM), transitions([0, 1]))
    np.testing.assert_array_equal(np.asarray(sumtree.leaves(buf.tree))[:3], [1.0, 1.0, 0.0])  # first rows: 1
    buf = replay.set_priorities(buf, jnp.array([0, 1]), jnp.array([3.0, 0.5]))
    assert float(buf.max_priority) == 3.0
    buf = replay.add_prioritized(buf, transitions([2]))
    np.testing.assert_array_equal(np.asarray(sumtree.leaves(buf.tree))[:3], [3.0, 0.5, 3.0])
    frozen = replay.add_prioritized(buf, transitions([3]), False)  # a frozen writer changes nothing
    np.testing.assert_array_equal(np.asarray(frozen.tree), np.asarray(buf.tree))
    # Without write, or where a priority is not finite, the row keeps its value.
    kept = replay.set_priorities(buf, jnp.array([0, 1]), jnp.array([jnp.nan, 9.0]), False)
    np.testing.assert_array_equal(np.asarray(kept.tree), np.asarray(buf.tree))
    nan = replay.set_priorities(buf, jnp.array([0, 1]), jnp.array([jnp.nan, 2.0]))
    np.testing.assert_array_equal(np.asarray(sumtree.leaves(nan.tree))[:3], [3.0, 2.0, 3.0])


def test_trim_and_untrim_restore_the_tree_exactly():
    buf = filled_buffer([0.3, 1.7, 2.9])
    trimmed = replay.trim_prioritized(jax.device_get(buf))
    assert trimmed.rows.shape[0] == 3 and trimmed.tree.shape == (3,)
    back = replay.untrim_prioritized(trimmed, 8)
    for name in ("rows", "tree", "max_priority", "index", "size"):
        np.testing.assert_array_equal(np.asarray(getattr(back, name)), np.asarray(getattr(buf, name)))


@pytest.mark.slow
def test_learning_steps_set_each_sampled_rows_priority_from_its_td_error():
    cfg = pinned_config(
        prioritized=True,
        per_alpha=0.5,
        per_eps=0.01,
        buffer_size=16,
        batch_size=4,
        learning_starts=4,
        hidden=(8,),
        updates_per_step=1,
        num_envs=4,
    )
    agent = make_agent(cfg, OBS_DIM, 4)  # transitions() takes actions 0-3
    state = agent.init(jax.random.PRNGKey(0))
    rows = transitions(np.arange(4))
    state = agent.observe(state, rows, jnp.zeros(4, bool))
    _, samples = agent.sample(state)
    new, metrics = agent.gradient_steps(state)
    assert bool(metrics.learned)
    # The same minibatch's TD errors at the params before the step, as the scan computed them.
    w = per.importance_weights(samples.probs, state.buffer.size, per.beta(state.hp.per, state.env_steps))
    np.testing.assert_array_equal(np.asarray(w), np.ones((1, 4)))  # all rows at priority 1: equal weights
    _, (_, td) = agent.loss(
        state.params, state.target_params, jax.tree.map(lambda x: x[0], samples.batch), state.hp, w[0]
    )
    leaves = np.asarray(sumtree.leaves(new.buffer.tree))
    want = (np.abs(np.asarray(td)) + 0.01) ** 0.5
    for i, row in enumerate(np.asarray(samples.indices)[0]):
        np.testing.assert_allclose(leaves[row], want[i], rtol=1e-5)
    untouched = set(range(4)) - set(np.asarray(samples.indices)[0].tolist())
    assert all(leaves[i] == 1.0 for i in untouched)


@pytest.mark.slow
def test_a_checkpoint_restores_the_priorities_exactly(tmp_path):
    cfg = pinned_config(
        prioritized=True,
        buffer_size=600,
        learning_starts=100,
        batch_size=16,
        hidden=(8,),
        num_envs=2,
        updates_per_step=2,
        total_steps=400,
        seeds=(0, 1),
    )
    result = train(cfg, out=tmp_path / "run", execution=Execution(checkpoint_every=200))
    loaded = checkpoint.load_latest(tmp_path / "run")
    final = jax.device_get(result.state.buffer)
    assert np.unique(np.asarray(final.tree)[0, 1024 : 1024 + 400]).size > 100  # learned priorities, not all 1
    for name in ("tree", "max_priority", "rows", "size", "index"):
        np.testing.assert_array_equal(np.asarray(getattr(loaded.state.buffer, name)), np.asarray(getattr(final, name)))


@pytest.mark.slow
def test_the_compiled_population_calls_update_the_tree_in_place():
    # sumtree.py's rules: break one and XLA copies the whole tree twice per call (11x slower on a 1M buffer).
    cfg = pinned_config(
        prioritized=True,
        buffer_size=4096,
        learning_starts=64,
        batch_size=32,
        hidden=(8,),
        num_envs=2,
        updates_per_step=2,
        seeds=(0, 1),
    )
    pop = Population(make_agent(cfg, OBS_DIM, 4), 2)
    packed = pop.pack(pop.init_from_seeds(cfg.seeds))
    rows = np.zeros((2, cfg.num_envs, 3 * OBS_DIM + 4), np.float32)
    active = np.ones(2, bool)
    tree = "f32[2,8192]{1,0}"
    step = pop._step_jit.lower(packed, rows, active).compile().as_text()
    learn = pop._learn_jit.lower(packed, active).compile().as_text()
    assert step.count(tree) > 0 and learn.count(tree) > 0  # the tree is in both calls, under this name
    assert step.count(tree + " copy(") == 0
    assert learn.count(tree + " copy(") == 0

"""Heterogeneous populations: agents that differ in algorithm, target mode and hyperparameters
train in one vmapped program, and each gets what its own config trained alone gets."""

import jax
import numpy as np
import pytest
from support import assert_same_agent_to_float_tolerance, pinned_config

from jaxlander.api.training import train
from jaxlander.config import ConfigError, Execution, members, validate, varied

pytestmark = pytest.mark.slow  # whole populations trained side by side

BASE = pinned_config(
    env_id="CartPole-v1",
    buffer_size=5000,
    learning_starts=100,
    batch_size=32,
    hidden=(32, 32),
    total_steps=2000,
    log_every=1000,
    seeds=(3, 4),
)
# Each agent of the mixed population is compared with its config trained in a population of the
# same size (its two seeds beside six dummy partners of its own config), so both sides run the same
# batched program but for the per-agent selectors: bitwise equal, and the run can be long. A
# population of one (un-vmapped) or of two rounds its matmuls differently (measured: 9e-7 in the
# params after 400 steps for 2 agents vs 8), and training amplifies that until a near-tie argmax
# flips an action and the trajectories part (~1,400 steps for the lr 3e-3 agent).
MIXED_STEPS = 2000
DUMMY_SEEDS = (90, 91, 92, 93, 94, 95)
MIXED_VARIANTS = (
    (("algo", "dqn"), ("target_update", "none")),
    (("algo", "double_dqn"), ("target_update", "hard"), ("target_period", 50)),
    (("algo", "double_dqn"), ("target_update", "soft"), ("tau", 0.05), ("lr", 3e-3)),
    (("algo", "dqn"), ("target_update", "hard"), ("eps_decay_unit", "episode"), ("eps_decay", 0.9)),
)
MIXED = BASE.replace(variants=MIXED_VARIANTS, total_steps=MIXED_STEPS)


def test_members_are_variant_major_with_one_seed_each():
    ms = members(MIXED)
    assert [(m.algo, m.target_update, m.seeds) for m in ms[:3]] == [
        ("dqn", "none", (3,)),
        ("dqn", "none", (4,)),
        ("double_dqn", "hard", (3,)),
    ]
    assert len(ms) == 8 and all(m.variants == () for m in ms)
    assert ms[4].tau == 0.05 and ms[4].lr == 3e-3 and ms[2].target_period == 50
    assert varied(MIXED) == ["algo", "target_update", "target_period", "tau", "lr", "eps_decay", "eps_decay_unit"]


@pytest.mark.parametrize(
    "variants, fragment",
    [
        (((("algo", "double_dqn"), ("target_update", "none")),), "needs a target network"),
        (((("total_steps", 16),),), "cannot vary total_steps"),
        (((("lr", 0.1),), (("lr", 0.1),)), "listed twice"),
        (((("lr", -1.0),),), "--lr must be > 0"),
    ],
)
def test_bad_variants_are_one_line_errors(variants, fragment):
    with pytest.raises(ConfigError, match=fragment) as err:
        validate(BASE.replace(variants=variants))
    assert "\n" not in str(err.value)


@pytest.fixture(scope="module")
def mixed():
    return train(MIXED)


def variant_alone(v: int):
    """Variant v's config (both seeds, its choices compiled in) beside dummy partners, so its
    population has as many agents as MIXED: the same batched program but for the selectors."""
    one = members(MIXED)[len(MIXED.seeds) * v]
    cfg = one.replace(seeds=MIXED.seeds + DUMMY_SEEDS)
    assert cfg.variants == () and len(members(cfg)) == len(members(MIXED))
    return train(cfg)


def assert_same_agent_bitwise(state_a, state_b, label):
    for (path, x), y in zip(jax.tree_util.tree_flatten_with_path(state_a)[0], jax.tree.leaves(state_b)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y), err_msg=f"{label}: {jax.tree_util.keystr(path)}")


@pytest.mark.parametrize("v", range(len(MIXED_VARIANTS)))
def test_agent_in_mixed_population_matches_its_config_alone(mixed, v):
    """Both seeds of variant v, trained in the mixed population (algorithm, target mode and ε unit
    read from per-agent selectors) and with the variant's config alone (compiled in), in batched
    populations of the same size: every action, return, replay row, counter and parameter is
    bitwise equal over the whole run."""
    alone = variant_alone(v)
    for j, seed in enumerate(MIXED.seeds):
        i = len(MIXED.seeds) * v + j
        rec_mix, rec_one = mixed.agents[i], alone.agents[j]
        assert rec_one.config.seeds == (seed,) and rec_mix.config.seeds == (seed,)
        assert len(rec_mix.returns) > 10 and rec_mix.env_steps == MIXED_STEPS
        state_mix, state_one = (jax.tree.map(lambda x: x[k], r.state) for r, k in ((mixed, i), (alone, j)))
        assert_same_agent_to_float_tolerance(rec_mix, state_mix, rec_one, state_one)
        assert_same_agent_bitwise(state_mix, state_one, f"variant {v} seed {seed}")


def test_variants_really_differ(mixed):
    """Same seed, different variant: different training (the selectors are not ignored)."""
    by_variant = [mixed.agents[i].returns for i in (0, 2, 4, 6)]  # seed 3 of each variant
    assert len({tuple(r) for r in by_variant}) == 4
    s = mixed.state
    # No target net for variant 0; the others copy or average; the per-episode ε variant decays fast.
    eps_row = [float(np.asarray(s.hp.eps_per_episode)[i]) for i in range(8)]
    assert eps_row == [0, 0, 0, 0, 0, 0, 1, 1]
    assert mixed.summary["varied"] == varied(MIXED)
    a = mixed.summary["agents"][4]
    assert (a["algo"], a["target_update"], a["tau"], a["target_period"]) == ("double_dqn", "soft", 0.05, "")


def test_compaction_keeps_every_agents_results():
    """Stopped agents leave the vmapped program (10 -> 5 -> 2 agents here). The agents still training
    take exactly the same actions, so returns, replay rows and counters are bitwise those of the
    uncompacted run; params agree to float tolerance, because XLA's batched matmul rounds
    differently for a different number of agents."""
    cfg = BASE.replace(
        seeds=(0, 1, 2, 3, 4), total_steps=4000, max_episodes=60, variants=((("lr", 1e-3),), (("lr", 3e-3),))
    )
    a, b = train(cfg, execution=Execution(compact=True)), train(cfg, execution=Execution(compact=False))
    steps = [r.env_steps for r in a.agents]
    assert sum(s < 4000 for s in steps) >= 6  # most stopped early, so compaction happened
    for ra, rb in zip(a.agents, b.agents):
        assert ra.returns == rb.returns and ra.env_steps == rb.env_steps
    for name in ("buffer", "key", "env_steps", "grad_steps", "episodes", "hp"):
        for x, y in zip(jax.tree.leaves(getattr(a.state, name)), jax.tree.leaves(getattr(b.state, name))):
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    for x, y in zip(jax.tree.leaves(a.state.params), jax.tree.leaves(b.state.params)):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-4, atol=1e-5)
    for x, y in zip(a.summary["agents"], b.summary["agents"]):
        assert (x["episodes"], x["solved_episode"], x["final_mean100"]) == (
            y["episodes"],
            y["solved_episode"],
            y["final_mean100"],
        )


def test_max_live_starts_waiting_agents_in_freed_slots_as_they_would_train_alone(tmp_path):
    """--max-live 2 over 6 agents: only 2 train at a time, each waiting agent starts in the slot of
    one that stopped, from its own initial state and freshly seeded envs. Every agent's actions,
    returns, replay rows and counters are bitwise those of the run with all 6 at once; params agree
    to float tolerance (XLA's batched matmul rounds differently for 2 agents than for 6)."""
    cfg = BASE.replace(
        seeds=(0, 1, 2),
        total_steps=1500,
        max_episodes=40,
        variants=((("lr", 1e-3),), (("lr", 3e-3), ("target_update", "soft"))),
    )
    uncompacted = Execution(compact=False)
    capped = train(cfg.replace(max_live=2), out=tmp_path / "capped", execution=uncompacted)
    full = train(cfg, execution=uncompacted)
    for ra, rb in zip(capped.agents, full.agents):
        assert len(ra.returns) > 10 and ra.returns == rb.returns and ra.env_steps == rb.env_steps
    for name in ("buffer", "key", "env_steps", "grad_steps", "episodes", "hp"):
        for x, y in zip(jax.tree.leaves(getattr(capped.state, name)), jax.tree.leaves(getattr(full.state, name))):
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    for x, y in zip(jax.tree.leaves(capped.state.params), jax.tree.leaves(full.state.params)):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-4, atol=1e-5)
    # Never more than 2 at once, by the run's own count of the agents it trained in one step.
    assert capped.summary["peak_training_agents"] == 2 and full.summary["peak_training_agents"] == 6
    started = [a["started_wall_s"] for a in capped.summary["agents"]]
    assert started[:2] == [0.0, 0.0] and all(s > 0 for s in started[2:])


@pytest.mark.parametrize("placement", ["worker", "async"])
def test_compaction_works_with_every_env_placement(placement):
    """The kept sub-envs move to new envs, mid-episode, through their replayable snapshots, so
    compaction also runs with the env worker and with async envs, and changes no result."""
    from jaxlander.envs import envworker

    if placement == "worker" and not envworker.supported():
        pytest.skip("the env worker needs x86-64 and 2 cores")
    cfg = BASE.replace(seeds=(0, 1, 2), total_steps=2500, max_episodes=40, variants=((("lr", 1e-3),), (("lr", 3e-3),)))
    inproc = train(cfg)
    other = train(cfg, execution=Execution(async_envs=True)) if placement == "async" else train(cfg, pin_cpu="worker")
    steps = [r.env_steps for r in inproc.agents]
    assert sum(s < 2500 for s in steps) >= 4  # most stopped early: the program of 6 was compacted
    for ra, rb in zip(inproc.agents, other.agents):
        assert ra.returns == rb.returns and ra.env_steps == rb.env_steps
    np.testing.assert_array_equal(np.asarray(inproc.state.buffer.rows), np.asarray(other.state.buffer.rows))
    np.testing.assert_array_equal(np.asarray(inproc.state.params), np.asarray(other.state.params))

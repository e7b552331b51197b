"""The distributional families (algorithms/c51.py, qrdqn.py, rainbow.py over distributional.py)
through the algorithm protocol: Rainbow's priorities are its per-sample cross-entropies, noisy
nets draw per act call and per agent and greedy runs the mean weights, ε is off with noise, the
export tree carries the support, and the families' programs split by their static fields."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxlander import replay
from jaxlander.algorithms import c51, distributional, qrdqn, registry
from jaxlander.config import ConfigError, families, preset, validate
from jaxlander.config.programs import check_one_program
from jaxlander.config.space import parse_space
from jaxlander.learn import distributional as D
from jaxlander.learn import per
from jaxlander.replay import sumtree

OBS, ACTIONS = 4, 3


def small(algo: str, **changes):
    """The fast preset of `algo`, shrunk to a few rows and one small layer."""
    base = dict(num_envs=2, buffer_size=64, learning_starts=16, batch_size=8, hidden=(16,), updates_per_step=1)
    return preset("fast", algo).replace(**{**base, **changes})


def filled(algorithm, config, seed=0, rows=40):
    """An agent of `algorithm` whose buffer holds `rows` random transitions (one step each)."""
    state = algorithm.init(jax.random.PRNGKey(seed), algorithm.hparams(config))
    k = jax.random.split(jax.random.PRNGKey(100 + seed), 5)
    batch = replay.Transition(
        obs=jax.random.normal(k[0], (rows, OBS)),
        action=jax.random.randint(k[1], (rows,), 0, ACTIONS),
        reward=jax.random.normal(k[2], (rows,)),
        next_obs=jax.random.normal(k[3], (rows, OBS)),
        terminated=jax.random.bernoulli(k[4], 0.2, (rows,)),
    )
    p = distributional._parts(config, OBS, ACTIONS, _head(config))
    return state.replace(buffer=p.replay.add(state.buffer, batch)), p


def _head(config):
    return (qrdqn if config.algo == "qrdqn" else c51).head(config)


@pytest.mark.slow  # compiles Rainbow's whole gradient step (noisy, distributional, prioritized)
def test_rainbow_priorities_are_its_per_sample_cross_entropies():
    """After one gradient step, each sampled row's leaf is (CE + eps)^alpha, the CE computed here
    from the three noisy passes (online at s, target at s', online at s' selecting) by hand."""
    cfg = small("rainbow", n_step=1)
    a = registry.build(cfg, OBS, ACTIONS)
    state, p = filled(a, cfg)
    new, metrics = jax.jit(a.learn)(state)
    assert bool(metrics.learned) and int(metrics.grad_steps) == 1

    keys = jax.random.split(state.key, 3)  # the learner's own split (noisy on: a third key for noise)
    sample = p.replay.sample(state.buffer, keys[1], (1, cfg.batch_size))
    k_online, k_target, k_next = jax.random.split(jax.random.split(keys[2], 1)[0], 3)
    b = jax.tree.map(lambda x: x[0], sample.batch)
    net = lambda w, obs, k: p.network.apply(p.unravel(w), obs, k)
    out, next_target = net(state.params, b.obs, k_online), net(state.target_params, b.next_obs, k_target)
    z = D.support(cfg.v_min, cfg.v_max, cfg.atoms)
    chosen = jnp.argmax(D.expected_q(net(state.params, b.next_obs, k_next), z), axis=-1)  # double selection
    ce = []
    for i in range(cfg.batch_size):
        discount = cfg.gamma * (1.0 - float(b.terminated[i]))
        target = D.categorical_projection(
            b.reward[i], jnp.float32(discount), jax.nn.softmax(next_target[i, chosen[i]]), z
        )
        ce.append(D.cross_entropy(target, out[i, b.action[i]]))
    want = per.priorities(state.hp.per, jnp.stack(ce))
    got = sumtree.leaves(new.buffer.tree)[sample.indices[0]]
    np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=1e-5)
    untouched = np.setdiff1d(np.arange(40), np.asarray(sample.indices[0]))
    np.testing.assert_array_equal(np.asarray(sumtree.leaves(new.buffer.tree)[untouched]), 1.0)  # new rows' priority


@pytest.mark.parametrize("algo", [pytest.param("c51", marks=pytest.mark.slow), "qrdqn"])  # one in the quick tier
def test_noisy_acting_draws_per_call_and_per_agent_greedy_runs_the_means(algo):
    cfg = small(algo, noisy=True, sigma0=5.0)
    a = registry.build(cfg, OBS, ACTIONS)
    obs = jax.random.normal(jax.random.PRNGKey(7), (64, OBS))
    state = a.init(jax.random.PRNGKey(0), a.hparams(cfg))
    s1, first = a.act(state, obs)
    s2, second = a.act(s1, obs)
    assert not np.array_equal(first, second)  # a fresh draw at each act call
    greedy = a.greedy(a.params(state), obs)
    assert not np.array_equal(first, greedy)  # acting is noisy, greedy is not
    w, head_hp = a.params(state)
    parts = distributional._parts(cfg, OBS, ACTIONS, _head(cfg))
    mean_q = parts.head.q(parts.network.apply(parts.unravel(w), obs), head_hp)  # no key: the means
    np.testing.assert_array_equal(np.asarray(a.q_values(a.params(s2), obs)), np.asarray(mean_q))  # mean weights
    # per agent: two agents of the same weights and different seeds draw different noise
    two = jax.tree.map(lambda x: jnp.stack([x, x]), a.hparams(cfg))
    both = jax.vmap(a.init)(jnp.stack([jax.random.PRNGKey(0), jax.random.PRNGKey(1)]), two)
    both = both.replace(params=jnp.stack([both.params[0], both.params[0]]))
    _, acts = jax.vmap(a.act, in_axes=(0, None))(both, obs)
    assert not np.array_equal(acts[0], acts[1])


@pytest.mark.slow  # two C51 gradient steps, eager
def test_noisy_turns_epsilon_off_and_its_absence_keeps_it():
    noisy, plain = small("c51", noisy=True), small("c51")
    for cfg, zero in ((noisy, True), (plain, False)):
        a = registry.build(cfg, OBS, ACTIONS)
        state, _ = filled(a, cfg)
        _, m = a.learn(state)
        assert (float(m.epsilon) == 0.0) == zero


def test_c51_export_tree_carries_the_support_and_round_trips():
    cfg = small("c51", v_min=-5.0, v_max=7.0, atoms=11)
    a = registry.build(cfg, OBS, ACTIONS)
    params = a.params(a.init(jax.random.PRNGKey(0), a.hparams(cfg)))
    tree = a.param_tree(params)
    assert set(tree) == {"params", "head"} and float(tree["head"]["v_min"]) == -5.0
    assert a.export_meta(cfg) == {"distribution": "categorical", "atoms": 11, "v_min": -5.0, "v_max": 7.0}
    layers_only = {"params": tree["params"]}  # an export's npz: the head comes from its config
    for back in (a.params_of_tree(tree), a.params_of_tree(layers_only)):
        np.testing.assert_array_equal(np.asarray(back[0]), np.asarray(params[0]))
        assert float(back[1]["v_max"]) == 7.0


def test_per_agent_support_in_one_program():
    """Agents of one C51 program may differ in v_min/v_max: the support is built in the graph."""
    cfg = small("c51", variants=((("v_min", -10.0), ("v_max", 10.0)), (("v_min", -1.0), ("v_max", 1.0))))
    a = registry.build(validate(cfg), OBS, ACTIONS)
    hps = [a.hparams(cfg.replace(variants=(), v_min=lo, v_max=-lo)) for lo in (-10.0, -1.0)]
    states = jax.vmap(a.init)(jnp.stack([jax.random.PRNGKey(0)] * 2), jax.tree.map(lambda *x: jnp.stack(x), *hps))
    q = jax.vmap(a.q_values, in_axes=(0, None))(a.params(states), jnp.zeros((1, OBS)))
    assert np.all(np.abs(np.asarray(q[1])) <= 1.0) and not np.allclose(q[0], q[1])  # same weights, own supports


def test_programs_split_by_family_and_static_fields():
    assert registry.program_key(small("c51")) == registry.program_key(small("c51", v_min=-3.0, double=True))
    assert registry.program_key(small("c51")) != registry.program_key(small("c51", atoms=21))
    assert registry.program_key(small("c51")) != registry.program_key(small("c51", noisy=True))
    assert registry.program_key(small("c51")) != registry.program_key(small("qrdqn"))
    assert families.static_key(small("qrdqn", quantiles=8)) == ("qrdqn", ("quantiles", 8), ("noisy", False))
    mixed = validate(small("c51", variants=((("algo", "c51"),), (("algo", "dqn"),))))  # two programs, one run
    with pytest.raises(ConfigError, match="train as 2 programs .*jaxlander.study.train"):
        check_one_program(mixed)


def test_tune_spaces_search_a_familys_hyperparameters():
    """A per-agent one is searched within a program, a static one by shape groups (a program each)."""
    space = {
        "v_max": {"type": "float", "low": 50.0, "high": 200.0},
        "atoms": {"type": "categorical", "choices": [11, 21]},
        "noisy": {"type": "categorical", "choices": [True, False]},
    }
    assert [(p.name, p.shape) for p in parse_space(space, small("c51"))] == [
        ("v_max", False),
        ("atoms", True),
        ("noisy", True),
    ]
    with pytest.raises(ConfigError, match="--quantiles is a hyperparameter of qrdqn, not of --algo c51"):
        parse_space({"quantiles": {"type": "categorical", "choices": [8, 21]}}, small("c51"))
    with pytest.raises(ConfigError, match="--atoms must be at least 2"):
        parse_space({"atoms": {"type": "categorical", "choices": [1, 21]}}, small("c51"))

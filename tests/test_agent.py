"""The agent's pure step (target updates, freezing, learning gate) and the vmapped Population."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from support import assert_same_agent_to_float_tolerance, pinned_config

from jaxlander import replay
from jaxlander.api.training import train
from jaxlander.config import members
from jaxlander.algorithms import dqn as agent_lib
from jaxlander.algorithms.dqn import Agent, make_agent
from jaxlander.population.vmapped import STEP_FIELDS, Population, host_rows

OBS_DIM, N_ACTIONS = 3, 2


def tiny_config(**kw):
    base = dict(
        env_id="CartPole-v1",
        buffer_size=8,
        batch_size=2,
        learning_starts=2,
        hidden=(8,),
        algo="dqn",
        target_update="hard",
        target_period=3,
        seeds=(0,),
    )
    base.update(kw)
    return pinned_config(**base)


def random_step_inputs(key, n=2, obs_dim=OBS_DIM, done=None):
    k1, k2, k3, k4 = jax.random.split(key, 4)
    batch = replay.Transition(
        obs=jax.random.normal(k1, (n, obs_dim)),
        action=jax.random.randint(k2, (n,), 0, N_ACTIONS, dtype=jnp.int32),
        reward=jax.random.normal(k3, (n,)),
        next_obs=jax.random.normal(k4, (n, obs_dim)),
        terminated=jnp.zeros(n, bool) if done is None else jnp.asarray(done),
    )
    done = jnp.zeros(n, bool) if done is None else jnp.asarray(done)
    return batch, done, batch.next_obs


def leaves_equal(a, b):
    return all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))


def leaves_all_differ(a, b):
    """Every leaf differs (biases start at zero, so compare initial params via kernels_differ)."""
    return all(not np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))


# ---- initialisation ----------------------------------------------------------------------------


@pytest.mark.slow
def test_same_seed_same_params_different_seed_different_params():
    pop = Population(make_agent(tiny_config(), OBS_DIM, N_ACTIONS), 3)
    state = pop.init_from_seeds([0, 0, 1])
    one = lambda i: jax.tree.map(lambda x: x[i], state.params)
    assert leaves_equal(one(0), one(1))
    # Flax initialises biases to zero; every kernel differs between seeds.
    tree = pop.algorithm.param_tree
    kernels = lambda p: [
        x for path, x in jax.tree_util.tree_flatten_with_path(tree(p))[0] if "kernel" in jax.tree_util.keystr(path)
    ]
    assert len(kernels(one(0))) == 2
    assert leaves_all_differ(kernels(one(0)), kernels(one(2)))
    # The same seed gives the same agent in another population, and for the plain agent.init.
    again = Population(make_agent(tiny_config(), OBS_DIM, N_ACTIONS), 2).init_from_seeds([1, 0])
    assert leaves_equal(jax.tree.map(lambda x: x[0], again.params), one(2))
    assert leaves_equal(jax.tree.map(lambda x: x[1], again), jax.tree.map(lambda x: x[0], state))
    plain = make_agent(tiny_config(), OBS_DIM, N_ACTIONS).init(jax.random.PRNGKey(1))
    assert leaves_equal(plain.params, one(2))
    # Fresh state: target is a copy of params, counters zero, buffer empty.
    assert leaves_equal(state.params, state.target_params)
    assert np.all(np.asarray(state.env_steps) == 0) and np.all(np.asarray(state.grad_steps) == 0)
    assert np.all(np.asarray(state.buffer.size) == 0)


# ---- compile once ------------------------------------------------------------------------------


class CountingAgent(Agent):
    """An Agent that counts how often its step is traced (Python runs only while tracing)."""

    traces = 0

    def step(self, *args, **kwargs):
        type(self).traces += 1
        return Agent.step(self, *args, **kwargs)


@pytest.mark.parametrize("num_agents", [1, 3])
def test_population_step_compiles_once(num_agents):
    CountingAgent.traces = 0
    cfg = tiny_config(buffer_size=16, batch_size=4, learning_starts=4, seeds=tuple(range(num_agents)))
    agent = CountingAgent(*make_agent(cfg, OBS_DIM, N_ACTIONS))
    pop = Population(agent, num_agents)
    packed = pop.pack(pop.init_from_seeds(cfg.seeds))
    rng = np.random.default_rng(0)
    n = 2
    for i in range(12):
        batch = replay.Transition(
            obs=rng.normal(size=(num_agents, n, OBS_DIM)).astype(np.float32),
            action=rng.integers(0, N_ACTIONS, (num_agents, n)),
            reward=rng.normal(size=(num_agents, n)).astype(np.float32),
            next_obs=rng.normal(size=(num_agents, n, OBS_DIM)).astype(np.float32),
            terminated=rng.random((num_agents, n)) < 0.3,
        )
        done = batch.terminated | (rng.random((num_agents, n)) < 0.2)
        rows = host_rows(batch, done, rng.normal(size=(num_agents, n, OBS_DIM)))
        active = np.ones(num_agents, bool)
        if i >= 8 and num_agents > 1:
            active[0] = False  # freezing an agent is data, not a new program
            # (A population of one is documented as never called inactive.)
        packed, out = pop.step(packed, rows, active)
        assert out.host().shape == (num_agents, n + len(STEP_FIELDS))
    assert CountingAgent.traces == 1
    state = pop.unpack(packed)
    grad_steps = np.asarray(state.grad_steps)
    # Learning starts at the 2nd call (4 rows); agent 0 froze after 8 calls, the others ran 12.
    assert grad_steps[0] == (7 if num_agents > 1 else 11)
    assert np.all(grad_steps[1:] == 11)
    np.testing.assert_array_equal(out["grad_steps"], grad_steps)
    assert np.all(out.actions >= 0) and np.all(out.actions < N_ACTIONS)
    np.testing.assert_array_equal(np.asarray(state.env_steps), [16 if num_agents > 1 else 24] + [24] * (num_agents - 1))


# ---- target updates ----------------------------------------------------------------------------


@pytest.mark.parametrize("algo", ["dqn", "double_dqn"])
def test_hard_target_update_every_period(algo):
    agent = make_agent(tiny_config(algo=algo, target_update="hard", target_period=3), OBS_DIM, N_ACTIONS)
    step = jax.jit(agent.step)
    state = agent.init(jax.random.PRNGKey(0))
    initial = state.params
    last_copy = initial
    for k in range(1, 10):
        batch, done, next_obs = random_step_inputs(jax.random.PRNGKey(100 + k))
        prev_params = state.params
        state, actions, metrics = step(state, batch, done, next_obs)
        assert bool(metrics.learned)
        assert int(state.grad_steps) == k
        tree = agent.param_tree  # every weight matrix and bias, not just the flat vector as a whole
        assert leaves_all_differ(tree(state.params), tree(prev_params))  # a real gradient step each call
        if k % 3 == 0:
            assert leaves_equal(state.target_params, state.params), k
            last_copy = state.params
        else:
            assert leaves_equal(state.target_params, last_copy), k
            assert leaves_all_differ(tree(state.target_params), tree(state.params)), k
    assert not leaves_equal(last_copy, initial)


def test_soft_target_tau_one_copies_every_step():
    agent = make_agent(tiny_config(algo="double_dqn", target_update="soft", tau=1.0), OBS_DIM, N_ACTIONS)
    step = jax.jit(agent.step)
    state = agent.init(jax.random.PRNGKey(1))
    for k in range(1, 5):
        state, _, metrics = step(state, *random_step_inputs(jax.random.PRNGKey(k)))
        assert bool(metrics.learned)
        assert leaves_equal(state.target_params, state.params)


@pytest.mark.slow
def test_soft_target_polyak_average():
    agent = make_agent(tiny_config(algo="double_dqn", target_update="soft", tau=0.25), OBS_DIM, N_ACTIONS)
    step = jax.jit(agent.step)
    state = agent.init(jax.random.PRNGKey(2))
    for k in range(1, 4):
        old_target = state.target_params
        state, _, _ = step(state, *random_step_inputs(jax.random.PRNGKey(k)))
        want = jax.tree.map(lambda t, p: t + 0.25 * (p - t), old_target, state.params)
        for got, w in zip(jax.tree.leaves(state.target_params), jax.tree.leaves(want)):
            np.testing.assert_allclose(np.asarray(got), np.asarray(w), rtol=1e-6, atol=1e-7)


def test_no_target_net_bootstraps_from_online_params():
    """target_update none: the TD target ignores target_params (the report's DQN)."""
    agent = make_agent(tiny_config(algo="dqn", target_update="none"), OBS_DIM, N_ACTIONS)
    state = agent.init(jax.random.PRNGKey(3))
    other = make_agent(tiny_config(), OBS_DIM, N_ACTIONS).init(jax.random.PRNGKey(99)).params
    batch, _, _ = random_step_inputs(jax.random.PRNGKey(0), n=5)
    loss_self, _ = agent.loss(state.params, state.params, batch, state.hp)
    loss_other, _ = agent.loss(state.params, other, batch, state.hp)
    assert float(loss_self) == float(loss_other)
    # ...whereas with a target net the same swap changes the loss.
    with_target = make_agent(tiny_config(algo="dqn", target_update="hard"), OBS_DIM, N_ACTIONS)
    assert float(with_target.loss(state.params, other, batch, state.hp)[0]) != float(loss_self)


# ---- TD targets as values, on hand-set params -------------------------------------------------
# Hidden (2,), so Q(x) = relu(x W1 + b1) W2 + b2 is computed below in numpy. At both next_obs the
# online net prefers action 1 and the target net action 0, so dqn without a target net, dqn with
# one, Double DQN and Double DQN with its nets swapped all give different targets.
HAND = dict(hidden=(2,), gamma=0.9, loss="mse")
ONLINE = dict(W1=[[1.0, 0.0], [0.0, 1.0], [1.0, -1.0]], b1=[0.0, 0.5], W2=[[1.0, -1.0], [0.5, 2.0]], b2=[0.0, 0.25])
TARGET = dict(W1=[[0.5, 1.0], [1.0, 0.0], [0.0, 1.0]], b1=[0.25, 0.0], W2=[[2.0, 0.5], [-1.0, 1.0]], b2=[0.5, 0.0])
# Row 0 is terminated: no bootstrap. Row 1 was truncated: gymnasium's true next_obs is stored with
# terminated=False, so it bootstraps as usual (the batch has no truncated flag).
HAND_BATCH = replay.Transition(
    obs=jnp.asarray([[1.0, 0.0, 0.5], [0.0, 1.0, 1.0]], jnp.float32),
    action=jnp.asarray([1, 0], jnp.int32),
    reward=jnp.asarray([1.0, -0.5], jnp.float32),
    next_obs=jnp.asarray([[0.0, 2.0, 0.0], [1.0, 1.0, 0.0]], jnp.float32),
    terminated=jnp.asarray([True, False]),
)
# (algo, target_update) of the three algorithms; "none" is the report's DQN.
ALGORITHMS = [("dqn", "none"), ("dqn", "hard"), ("double_dqn", "hard")]
# The bugs a TD target has been known to hide behind: what each would make the targets.
PLANTED = {
    "the online and target nets swapped": dict(swap_nets=True),
    "q_next computed from obs instead of next_obs": dict(bootstrap_from="obs"),
    "a discount that ignores terminated": dict(ignore_terminated=True),
}


def np_q(net, x):
    """numpy Q-values of a hand-set net (ONLINE or TARGET) for obs x (B, obs_dim)."""
    w1, b1, w2, b2 = (np.asarray(net[k], np.float64) for k in ("W1", "b1", "W2", "b2"))
    return np.maximum(np.asarray(x, np.float64) @ w1 + b1, 0.0) @ w2 + b2


def np_td_targets(algo, target_update, swap_nets=False, bootstrap_from="next_obs", ignore_terminated=False):
    """The TD targets (B,) of HAND_BATCH, in numpy, optionally as a planted bug computes them."""
    b = HAND_BATCH
    x = np.asarray(getattr(b, bootstrap_from))
    online, bootstrap = np_q(ONLINE, x), np_q(ONLINE if target_update == "none" else TARGET, x)
    if swap_nets:
        online, bootstrap = bootstrap, online
    if algo == "dqn":
        q_next = bootstrap.max(axis=1)
    else:  # double_dqn: the online net selects, the bootstrap (target) net evaluates
        q_next = bootstrap[np.arange(len(x)), online.argmax(axis=1)]
    not_done = np.ones(len(x)) if ignore_terminated else 1.0 - np.asarray(b.terminated, np.float64)
    return np.asarray(b.reward, np.float64) + HAND["gamma"] * not_done * q_next


def hand_params(agent, net) -> jnp.ndarray:
    """The flat params vector of a hand-set net."""
    f32 = lambda k: jnp.asarray(net[k], jnp.float32)
    tree = {
        "params": {
            "Dense_0": {"kernel": f32("W1"), "bias": f32("b1")},
            "Dense_1": {"kernel": f32("W2"), "bias": f32("b2")},
        }
    }
    flat = agent.flatten(tree)
    assert flat.shape == agent.init(jax.random.PRNGKey(0)).params.shape
    return flat


def assert_td_values(got_loss, q_taken, td_error, algo, target_update, label):
    """q_taken, the targets (q_taken - td_error) and the mse loss are the numpy ones; on a wrong
    target, say which planted bug it matches."""
    q_taken, td_error = np.asarray(q_taken, np.float64), np.asarray(td_error, np.float64)
    b = HAND_BATCH
    want_q = np_q(ONLINE, b.obs)[np.arange(2), np.asarray(b.action)]
    np.testing.assert_allclose(q_taken, want_q, rtol=1e-6, err_msg=f"{label}: Q(obs, action) of the online net")
    got = q_taken - td_error
    want = np_td_targets(algo, target_update)
    if not np.allclose(got, want, rtol=1e-5, atol=1e-6):
        matches = [
            bug
            for bug, kw in PLANTED.items()
            if np.allclose(got, np_td_targets(algo, target_update, **kw), rtol=1e-5, atol=1e-6)
        ]
        pytest.fail(
            f"{label}: TD targets {got.tolist()} != {want.tolist()} (row 0 terminated, row 1 truncated); "
            f"they are what {' or '.join(matches) if matches else 'no known bug'} gives"
        )
    assert float(got[0]) == float(b.reward[0]), f"{label}: the terminated row must not bootstrap"
    assert float(got_loss) == pytest.approx(np.mean(np.square(want_q - want)), rel=1e-5), f"{label}: mse loss"


def test_hand_set_batch_tells_the_algorithms_and_every_planted_bug_apart():
    """The fixture can fail: each algorithm's targets differ from the others' and from each bug's."""
    correct = {a: np_td_targets(*a) for a in ALGORITHMS}
    assert len({tuple(np.round(t, 6)) for t in correct.values()}) == 3
    for a in ALGORITHMS:
        for bug, kw in PLANTED.items():
            if a == ("dqn", "none") and "swapped" in bug:
                continue  # without a target net there is nothing to swap
            assert not np.allclose(np_td_targets(*a, **kw), correct[a], atol=0.05), (a, bug)


@pytest.mark.parametrize("jit", [False, True], ids=["eager", "jit"])
@pytest.mark.parametrize("algo, target_update", ALGORITHMS, ids=["dqn-no-target", "dqn-target", "double_dqn"])
def test_td_targets_and_loss_equal_numpy_with_the_algorithm_compiled_in(algo, target_update, jit):
    cfg = tiny_config(algo=algo, target_update=target_update, **HAND)
    agent = make_agent(cfg, OBS_DIM, N_ACTIONS)
    assert agent.choices.td_target == (algo,)  # one option: compiled in, no lax.switch
    params, target_params = hand_params(agent, ONLINE), hand_params(agent, TARGET)
    np.testing.assert_allclose(
        np.asarray(agent.q_values(params, HAND_BATCH.next_obs)), np_q(ONLINE, HAND_BATCH.next_obs), rtol=1e-6
    )
    loss_fn = jax.jit(agent.loss) if jit else agent.loss
    loss, (q_taken, td_error) = loss_fn(params, target_params, HAND_BATCH, agent_lib.hparams(cfg))
    assert_td_values(loss, q_taken, td_error, algo, target_update, f"{algo} target_update={target_update}")


def test_td_targets_and_loss_equal_numpy_with_per_agent_selectors_in_a_mixed_population():
    """The three algorithms in one population, listed out of registry order: each agent's lax.switch
    branch and target-net select give its own numpy targets, and the compiled-in agent's values."""
    variants = tuple((("algo", a), ("target_update", t)) for a, t in [ALGORITHMS[2], ALGORITHMS[0], ALGORITHMS[1]])
    cfg = tiny_config(seeds=(0,), variants=variants, **HAND)
    agent = make_agent(cfg, OBS_DIM, N_ACTIONS)
    pop = Population(agent, 3)
    assert agent.choices.td_target == ("double_dqn", "dqn") and agent.choices.use_target == (True, False)
    ms = members(cfg)
    hps = pop.init_members(ms).hp
    params = jnp.stack([hand_params(agent, ONLINE)] * 3)
    target_params = jnp.stack([hand_params(agent, TARGET)] * 3)
    loss, (q_taken, td_error) = jax.jit(jax.vmap(agent.loss, in_axes=(0, 0, None, 0)))(
        params, target_params, HAND_BATCH, hps
    )
    for i, m in enumerate(ms):
        label = f"agent {i} ({m.algo} target_update={m.target_update}) of the mixed population"
        assert_td_values(loss[i], q_taken[i], td_error[i], m.algo, m.target_update, label)
        alone = make_agent(m, OBS_DIM, N_ACTIONS)
        want_loss, (_, want_error) = alone.loss(params[i], target_params[i], HAND_BATCH, agent_lib.hparams(m))
        np.testing.assert_allclose(np.asarray(td_error[i]), np.asarray(want_error), rtol=1e-6, err_msg=label)
        assert float(loss[i]) == pytest.approx(float(want_loss), rel=1e-6), label


# ---- freezing and gating -----------------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize("jit", [False, True], ids=["eager", "jit"])
def test_inactive_agent_is_unchanged(jit):
    agent = make_agent(tiny_config(target_update="soft", algo="double_dqn"), OBS_DIM, N_ACTIONS)
    step = jax.jit(agent.step) if jit else agent.step
    state = agent.init(jax.random.PRNGKey(4))
    for k in range(3):  # past learning_starts, with a partly filled buffer
        state, _, _ = step(state, *random_step_inputs(jax.random.PRNGKey(k)))
    before = jax.tree.map(lambda x: np.asarray(x).copy(), state)
    batch, done, next_obs = random_step_inputs(jax.random.PRNGKey(9), done=[True, False])
    after, actions, metrics = step(state, batch, done, next_obs, False)
    assert not bool(metrics.learned)
    assert actions.shape == (2,)
    assert jax.tree.structure(after) == jax.tree.structure(state)
    for path_x, y in zip(jax.tree_util.tree_flatten_with_path(before)[0], jax.tree.leaves(after)):
        path, x = path_x
        np.testing.assert_array_equal(np.asarray(y), x, err_msg=jax.tree_util.keystr(path))


@pytest.mark.slow
def test_learning_waits_for_learning_starts_and_counts_steps_and_episodes():
    agent = make_agent(tiny_config(buffer_size=16, batch_size=2, learning_starts=5), OBS_DIM, N_ACTIONS)
    step = jax.jit(agent.step)
    state = agent.init(jax.random.PRNGKey(5))
    initial = state.params
    learned = []
    for k in range(4):
        state, _, m = step(state, *random_step_inputs(jax.random.PRNGKey(k), done=[k % 2 == 0, True]))
        learned.append(bool(m.learned))
    # Buffer sizes after each call: 2, 4, 6, 8; learning needs 5 rows.
    assert learned == [False, False, True, True]
    assert int(state.grad_steps) == 2
    assert int(state.env_steps) == 8
    assert int(state.episodes) == 2 + 4
    assert int(state.buffer.size) == 8
    assert not leaves_equal(state.params, initial)


@pytest.mark.slow
def test_exponential_epsilon_per_update_in_metrics():
    cfg = tiny_config(eps_schedule="exp", eps_decay_unit="update", eps_start=1.0, eps_min=0.5, eps_decay=0.9)
    agent = make_agent(cfg, OBS_DIM, N_ACTIONS)
    step = jax.jit(agent.step)
    state = agent.init(jax.random.PRNGKey(6))
    eps = []
    for k in range(9):
        state, _, m = step(state, *random_step_inputs(jax.random.PRNGKey(k)))
        eps.append(float(m.epsilon))
    # One gradient step per call from the first call (2 rows >= learning_starts 2).
    want = [max(0.5, 0.9 ** (k + 1)) for k in range(9)]
    np.testing.assert_allclose(eps, want, rtol=1e-6)
    assert float(agent.epsilon(state)) == pytest.approx(0.5)


@pytest.mark.slow
def test_first_adam_step_moves_params_by_lr_times_sign_of_gradient():
    """With a buffer of one repeated transition every minibatch is known, so the first update is
    Adam's first step: -lr * g / (|g| + 1e-8), i.e. -lr * sign(g) wherever g is not tiny."""
    lr = 0.01
    agent = make_agent(
        tiny_config(lr=lr, buffer_size=2, batch_size=2, learning_starts=2, loss="mse"), OBS_DIM, N_ACTIONS
    )
    state = agent.init(jax.random.PRNGKey(7))
    one = replay.Transition(
        obs=jnp.array([[0.3, -1.0, 2.0]]),
        action=jnp.array([1], jnp.int32),
        reward=jnp.array([1.5]),
        next_obs=jnp.array([[0.1, 0.2, -0.3]]),
        terminated=jnp.array([False]),
    )
    two = jax.tree.map(lambda x: jnp.concatenate([x, x]), one)
    grads, _ = jax.grad(agent.loss, has_aux=True)(state.params, state.target_params, two, state.hp)
    new, _, m = jax.jit(agent.step)(state, two, jnp.zeros(2, bool), two.next_obs)
    assert bool(m.learned)
    for p0, p1, g in zip(jax.tree.leaves(state.params), jax.tree.leaves(new.params), jax.tree.leaves(grads)):
        g = np.asarray(g)
        want = np.asarray(p0) - lr * g / (np.abs(g) + 1e-8)
        np.testing.assert_allclose(np.asarray(p1), want, rtol=1e-5, atol=1e-7)


def test_hparams_of_config():
    hp = agent_lib.hparams(tiny_config(target_update="soft", tau=0.3, target_period=7, lr=0.5))
    assert float(hp.tau) == pytest.approx(0.3) and int(hp.target_period) == 1 and float(hp.lr) == 0.5
    hp = agent_lib.hparams(tiny_config(target_update="hard", tau=0.3, target_period=7))
    assert float(hp.tau) == 1.0 and int(hp.target_period) == 7


def test_updates_per_step_takes_several_gradient_steps_per_call():
    agent = make_agent(tiny_config(updates_per_step=3, target_update="hard", target_period=3), OBS_DIM, N_ACTIONS)
    step = jax.jit(agent.step)
    state = agent.init(jax.random.PRNGKey(8))
    for k in range(1, 4):
        state, _, m = step(state, *random_step_inputs(jax.random.PRNGKey(k)))
        assert int(state.grad_steps) == 3 * k
        assert leaves_equal(state.target_params, state.params)  # period 3 = one copy per call
        assert float(m.loss) > 0.0


def test_epsilon_decays_per_episode():
    cfg = tiny_config(eps_decay_unit="episode", eps_start=0.8, eps_min=0.1, eps_decay=0.5)
    agent = make_agent(cfg, OBS_DIM, N_ACTIONS)
    step = jax.jit(agent.step)
    state = agent.init(jax.random.PRNGKey(9))
    eps = []
    for done in ([False, False], [True, False], [True, True], [False, True]):
        state, _, m = step(state, *random_step_inputs(jax.random.PRNGKey(0), done=done))
        eps.append(float(m.epsilon))
    # Finished episodes after each call: 0, 1, 3, 4.
    np.testing.assert_allclose(eps, [0.8, 0.4, 0.1, 0.1], rtol=1e-6)


def test_linear_epsilon_follows_env_steps():
    cfg = tiny_config(eps_schedule="linear", eps_start=1.0, eps_min=0.2, eps_decay_steps=8)
    agent = make_agent(cfg, OBS_DIM, N_ACTIONS)
    step = jax.jit(agent.step)
    state = agent.init(jax.random.PRNGKey(10))
    eps = []
    for k in range(5):
        state, _, m = step(state, *random_step_inputs(jax.random.PRNGKey(k)))
        eps.append(float(m.epsilon))
    np.testing.assert_allclose(eps, [0.8, 0.6, 0.4, 0.2, 0.2], rtol=1e-6)  # 2 env steps a call


@pytest.mark.slow
def test_per_agent_hparams_in_one_population():
    """Agents of one vmapped population may differ in hyperparameters: lr 0 leaves params fixed."""
    cfg = tiny_config(seeds=(0, 1))
    pop = Population(make_agent(cfg, OBS_DIM, N_ACTIONS), 2)
    hp = agent_lib.hparams(cfg)
    hps = jax.tree.map(lambda x: jnp.stack([x, x]), hp).replace(lr=jnp.array([0.0, 0.01], jnp.float32))
    state0 = pop.init_from_seeds([5, 5], hps)
    packed = pop.pack(state0)
    rng = np.random.default_rng(1)
    for _ in range(4):
        batch = replay.Transition(
            obs=rng.normal(size=(2, 2, OBS_DIM)),
            action=rng.integers(0, 2, (2, 2)),
            reward=rng.normal(size=(2, 2)),
            next_obs=rng.normal(size=(2, 2, OBS_DIM)),
            terminated=np.zeros((2, 2), bool),
        )
        packed, _ = pop.step(packed, host_rows(batch, np.zeros((2, 2), bool), batch.next_obs), np.ones(2, bool))
    state = pop.unpack(packed)
    np.testing.assert_array_equal(np.asarray(state.grad_steps), [4, 4])
    frozen = jax.tree.map(lambda x: x[0], state.params)
    moved = jax.tree.map(lambda x: x[1], state.params)
    assert leaves_equal(frozen, jax.tree.map(lambda x: x[0], state0.params))
    assert not leaves_equal(moved, frozen)


@pytest.mark.slow
def test_population_greedy_action_and_q_values():
    pop = Population(make_agent(tiny_config(), OBS_DIM, N_ACTIONS), 2)
    params = pop.init_from_seeds([0, 1]).params
    obs = jax.random.normal(jax.random.PRNGKey(0), (2, 5, OBS_DIM))
    q = pop.q_values(params, obs)
    assert q.shape == (2, 5, N_ACTIONS)
    np.testing.assert_array_equal(np.asarray(pop.greedy_action(params, obs)), np.argmax(np.asarray(q), -1))


# ---- population equivalence --------------------------------------------------------------------

EQUIV = pinned_config(
    env_id="CartPole-v1",
    algo="double_dqn",
    target_update="soft",
    tau=0.005,
    loss="huber",
    buffer_size=5000,
    learning_starts=100,
    batch_size=32,
    hidden=(32, 32),
    total_steps=3000,
    eval_episodes=0,
    stop_when_solved=False,
    log_every=1000,
)


# (num_envs, updates_per_step): the report's layout and the default preset's agents x envs one.
LAYOUTS = [
    pytest.param((1, 1), id="1env-1update"),
    pytest.param((4, 4), id="4envs-4updates", marks=pytest.mark.slow),
]  # ~20 s on 2 shared cores


@pytest.fixture(scope="module", params=LAYOUTS)
def equivalence_runs(request):
    num_envs, updates_per_step = request.param
    cfg = EQUIV.replace(num_envs=num_envs, updates_per_step=updates_per_step)
    return {seeds: train(cfg.replace(seeds=seeds)) for seeds in [(0, 1, 2), (1, 5), (1,)]}


def agent_of(result, seed):
    i = result.config.seeds.index(seed)
    return result.agents[i], jax.tree.map(lambda x: x[i], result.state)


@pytest.mark.slow
def test_population_equivalence_across_batched_populations(equivalence_runs):
    """Seed 1 inside two different vmapped populations: bitwise the same agent."""
    rec_a, state_a = agent_of(equivalence_runs[(0, 1, 2)], 1)
    rec_b, state_b = agent_of(equivalence_runs[(1, 5)], 1)
    c = rec_a.config  # the layout really ran: updates_per_step gradient steps a call once learning starts
    calls, first = 3000 // c.num_envs, -(-EQUIV.learning_starts // c.num_envs)
    assert int(state_a.grad_steps) == (calls - first + 1) * c.updates_per_step
    assert rec_a.returns == rec_b.returns
    assert len(rec_a.returns) > 20 and rec_a.env_steps == rec_b.env_steps == 3000
    assert leaves_equal(state_a, state_b)


@pytest.mark.slow
def test_population_equivalence_alone_vs_in_population(equivalence_runs):
    """Seed 1 trained alone vs inside seeds (0, 1, 2).

    A population of one runs un-vmapped (see Population), so XLA compiles different matmul kernels
    (batched dot_general vs plain dot) with a different float reduction order: the parameters agree
    only to ~1e-6 after 3000 steps, not bitwise. Every action still came out the same, so the
    episode returns, replay contents, keys and counters are bitwise equal.
    """
    rec_pop, state_pop = agent_of(equivalence_runs[(0, 1, 2)], 1)
    rec_one, state_one = agent_of(equivalence_runs[(1,)], 1)
    assert rec_pop.env_steps == 3000
    assert_same_agent_to_float_tolerance(rec_pop, state_pop, rec_one, state_one)


def test_flat_params_round_trip_the_flax_tree():
    """Params are one flat vector; param_tree/flatten convert to and from flax's tree exactly,
    and q_values on the flat vector equal flax's apply on the tree."""
    agent = make_agent(tiny_config(), OBS_DIM, N_ACTIONS)
    state = agent.init(jax.random.PRNGKey(4))
    (h,) = tiny_config().hidden
    assert state.params.ndim == 1 and state.params.dtype == jnp.float32
    assert state.params.shape == ((OBS_DIM + 1) * h + (h + 1) * N_ACTIONS,)
    tree = agent.param_tree(state.params)
    assert tree["params"]["Dense_0"]["kernel"].shape == (OBS_DIM, h)
    np.testing.assert_array_equal(np.asarray(agent.flatten(tree)), np.asarray(state.params))
    obs = jax.random.normal(jax.random.PRNGKey(5), (7, OBS_DIM))
    np.testing.assert_array_equal(
        np.asarray(agent.q_values(state.params, obs)), np.asarray(agent.network.apply(tree, obs))
    )

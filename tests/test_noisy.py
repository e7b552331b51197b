"""learn/noisy.py and learn/heads.py: factorised noise, fresh draws per key, the mean mode, and
the distributional heads (dueling over atoms) by hand; and the DQN family's noisy nets
(algorithms/dqn.py with --noisy): layer shapes and σ₀, a draw per act call, per gradient step and
per agent, ε off, greedy on the means, the flags through the CLI and files."""

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxlander import cli, replay
from jaxlander.algorithms import dqn, registry
from jaxlander.cli import args as cli_args
from jaxlander.cli import parser
from jaxlander.config import Config, families, preset, validate
from jaxlander.learn import noisy
from jaxlander.learn.heads import DistributionalQNetwork, dueling_atoms
from jaxlander.learn.networks import QNetwork

f32 = lambda x: jnp.asarray(x, jnp.float32)
P, Q = 3, 2


def layer_and_params(sigma0=0.5):
    layer = noisy.NoisyDense(Q, sigma0=sigma0)
    return layer, jax.jit(layer.init)(jax.random.PRNGKey(0), jnp.zeros((1, P)))


def test_scaled_noise():
    np.testing.assert_allclose(np.asarray(noisy.scaled_noise(f32([4.0, -9.0, 0.0, 0.25]))), [2.0, -3.0, 0.0, 0.5])


def test_init_ranges():
    layer, params = layer_and_params(sigma0=0.5)
    p = params["params"]
    assert {k: v.shape for k, v in p.items()} == {
        "mu_kernel": (P, Q),
        "mu_bias": (Q,),
        "sigma_kernel": (P, Q),
        "sigma_bias": (Q,),
    }
    bound = 1 / np.sqrt(P)
    assert float(jnp.max(jnp.abs(p["mu_kernel"]))) <= bound and float(jnp.max(jnp.abs(p["mu_bias"]))) <= bound
    np.testing.assert_allclose(np.asarray(p["sigma_kernel"]), np.full((P, Q), 0.5 / np.sqrt(P)), rtol=1e-6)
    np.testing.assert_allclose(np.asarray(p["sigma_bias"]), np.full(Q, 0.5 / np.sqrt(P)), rtol=1e-6)


@pytest.mark.parametrize("jit", [False, True], ids=["eager", "jit"])
def test_noise_is_factorised(jit):
    layer, params = layer_and_params()
    p = params["params"]
    key = jax.random.PRNGKey(7)
    apply = jax.jit(layer.apply) if jit else layer.apply
    # Rows of the identity read out the effective weights; the zero row the effective bias.
    x = jnp.concatenate([jnp.eye(P), jnp.zeros((1, P))])
    y = apply(params, x, key)
    eps_in, eps_out = noisy.factorised_noise(key, P, Q)  # p + q draws
    assert eps_in.shape == (P,) and eps_out.shape == (Q,)
    w = np.asarray(y[:P]) - np.asarray(p["mu_bias"] + p["sigma_bias"] * eps_out)
    b = np.asarray(y[P])
    want_w = np.asarray(p["mu_kernel"]) + np.asarray(p["sigma_kernel"]) * np.outer(eps_in, eps_out)
    np.testing.assert_allclose(w, want_w, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(b, np.asarray(p["mu_bias"] + p["sigma_bias"] * eps_out), rtol=1e-5, atol=1e-6)
    noise = (w - np.asarray(p["mu_kernel"])) / np.asarray(p["sigma_kernel"])
    assert np.linalg.matrix_rank(noise) == 1  # an outer product, not p·q independent draws


def test_mean_mode_has_no_noise():
    layer, params = layer_and_params()
    p = params["params"]
    x = f32([[1.0, -2.0, 0.5], [0.0, 3.0, -1.0]])
    want = np.asarray(x) @ np.asarray(p["mu_kernel"]) + np.asarray(p["mu_bias"])
    np.testing.assert_allclose(np.asarray(jax.jit(layer.apply)(params, x)), want, rtol=1e-5, atol=1e-6)
    assert not np.allclose(np.asarray(jax.jit(layer.apply)(params, x, jax.random.PRNGKey(1))), want)


def test_new_draw_per_key_and_per_agent_under_vmap():
    layer, params = layer_and_params()
    x = jnp.ones((4, P))
    apply = jax.jit(layer.apply)
    k1, k2 = jax.random.split(jax.random.PRNGKey(3))
    a, a_again, b = apply(params, x, k1), apply(params, x, k1), apply(params, x, k2)
    np.testing.assert_array_equal(np.asarray(a), np.asarray(a_again))  # the key decides the draw
    assert not np.allclose(np.asarray(a), np.asarray(b))  # a new key, a new draw
    # One draw per call: every row of a batch sees the same weights.
    np.testing.assert_allclose(np.asarray(a[0]), np.asarray(a[3]), rtol=1e-6)

    # Two agents under vmap, each with its own key and σ₀ (built inside the vmapped init).
    def init(key, sigma0):
        return noisy.NoisyDense(Q, sigma0=sigma0).init(key, jnp.zeros((1, P)))

    stacked = jax.vmap(init)(jax.random.split(jax.random.PRNGKey(0), 2), f32([0.5, 0.1]))
    sigma = np.asarray(stacked["params"]["sigma_bias"])
    np.testing.assert_allclose(sigma, [[0.5 / np.sqrt(P)] * Q, [0.1 / np.sqrt(P)] * Q], rtol=1e-6)
    same_params = jax.tree.map(lambda v: jnp.stack([v, v]), params)
    keys = jax.random.split(jax.random.PRNGKey(9), 2)
    out = jax.vmap(lambda prm, k: layer.apply(prm, x, k))(same_params, keys)
    assert not np.allclose(np.asarray(out[0]), np.asarray(out[1]))


def test_dueling_atoms_by_hand():
    # One atom axis of 2: V = (1, 2); A over 2 actions = ((0, 4), (2, 0)), mean (1, 2).
    q = dueling_atoms(f32([[1.0, 2.0]]), f32([[0.0, 4.0], [2.0, 0.0]]))
    np.testing.assert_allclose(np.asarray(q), [[0.0, 4.0], [2.0, 0.0]])


def test_distributional_network_dueling_by_hand():
    net = DistributionalQNetwork(num_actions=2, num_atoms=3, hidden=(4,), dueling=True)
    obs = f32([[0.5, -1.0], [2.0, 0.25]])
    params = jax.jit(net.init)(jax.random.PRNGKey(0), obs)
    p = jax.tree.map(np.asarray, params["params"])
    assert p["value"]["kernel"].shape == (4, 3) and p["advantage"]["kernel"].shape == (4, 6)
    h = np.maximum(np.asarray(obs) @ p["hidden_0"]["kernel"] + p["hidden_0"]["bias"], 0.0)
    v = (h @ p["value"]["kernel"] + p["value"]["bias"])[:, None, :]
    a = (h @ p["advantage"]["kernel"] + p["advantage"]["bias"]).reshape(2, 2, 3)
    out = jax.jit(net.apply)(params, obs)
    assert out.shape == (2, 2, 3)
    np.testing.assert_allclose(np.asarray(out), v + a - a.mean(axis=1, keepdims=True), rtol=1e-5, atol=1e-6)


def test_noisy_network_draws_per_key_and_means_without_one():
    net = DistributionalQNetwork(num_actions=2, num_atoms=3, hidden=(4,), dueling=True, noisy=True)
    obs = jnp.ones((1, 2))
    params = jax.jit(net.init)(jax.random.PRNGKey(0), obs)
    assert set(params["params"]["hidden_0"]) == {"mu_kernel", "mu_bias", "sigma_kernel", "sigma_bias"}
    apply = jax.jit(net.apply)
    mean = apply(params, obs)
    np.testing.assert_array_equal(np.asarray(mean), np.asarray(apply(params, obs, None)))
    k1, k2 = jax.random.split(jax.random.PRNGKey(1))
    assert not np.allclose(np.asarray(apply(params, obs, k1)), np.asarray(apply(params, obs, k2)))
    assert not np.allclose(np.asarray(apply(params, obs, k1)), np.asarray(mean))
    # Plain Q-values (num_atoms None) for a noisy DQN head.
    plain = DistributionalQNetwork(num_actions=2, hidden=(4,), noisy=True)
    assert jax.eval_shape(lambda k: plain.apply(plain.init(k, obs), obs, k), k1).shape == (1, 2)
    with pytest.raises(ValueError, match="float32"):
        jax.eval_shape(DistributionalQNetwork(num_actions=2, noisy=True, dtype=jnp.bfloat16).init, k1, obs)


# The DQN family's noisy nets (algorithms/dqn.py with --noisy): every layer noisy, ε off.
OBS, ACTIONS = 4, 3


def small_dqn(algo="double_dqn", **changes):
    base = dict(num_envs=2, buffer_size=64, learning_starts=16, batch_size=8, hidden=(16,), updates_per_step=1)
    return validate(preset("fast", algo).replace(**{**base, **changes}))


def filled_dqn(config, seed=0, rows=40):
    """A noisy (or plain) DQN agent of `config` whose buffer holds `rows` random transitions."""
    agent = dqn.make_agent(config, OBS, ACTIONS)
    state = agent.init(jax.random.PRNGKey(seed))
    k = jax.random.split(jax.random.PRNGKey(100 + seed), 5)
    batch = replay.Transition(
        obs=jax.random.normal(k[0], (rows, OBS)),
        action=jax.random.randint(k[1], (rows,), 0, ACTIONS),
        reward=jax.random.normal(k[2], (rows,)),
        next_obs=jax.random.normal(k[3], (rows, OBS)),
        terminated=jax.random.bernoulli(k[4], 0.2, (rows,)),
    )
    return agent, agent.observe(state, batch, jnp.zeros(rows, bool))


def mean_q(tree, obs):
    """The mean-weights MLP by hand (numpy): relu(x mu + mu_b) ... then the linear head."""
    layers = tree["params"]
    x = np.asarray(obs, np.float64)
    names = sorted(n for n in layers if n.startswith("hidden_"))
    for name in names:
        x = np.maximum(x @ np.asarray(layers[name]["mu_kernel"]) + np.asarray(layers[name]["mu_bias"]), 0.0)
    return x @ np.asarray(layers["out"]["mu_kernel"]) + np.asarray(layers["out"]["mu_bias"])


def test_a_noisy_dqn_has_noisy_layers_of_the_right_shapes_with_its_own_sigma0():
    cfg = small_dqn(noisy=True, hidden=(16, 8))
    agent = dqn.make_agent(cfg, OBS, ACTIONS)
    hps = jax.tree.map(lambda *x: jnp.stack(x), *[dqn.hparams(cfg.replace(sigma0=s)) for s in (0.5, 0.1)])
    states = jax.vmap(agent.init)(jax.random.split(jax.random.PRNGKey(0), 2), hps)
    tree = jax.vmap(agent.param_tree)(states.params)["params"]
    shapes = {n: {k: v.shape[1:] for k, v in layer.items()} for n, layer in tree.items()}
    assert shapes == {
        "hidden_0": {"mu_kernel": (OBS, 16), "mu_bias": (16,), "sigma_kernel": (OBS, 16), "sigma_bias": (16,)},
        "hidden_1": {"mu_kernel": (16, 8), "mu_bias": (8,), "sigma_kernel": (16, 8), "sigma_bias": (8,)},
        "out": {
            "mu_kernel": (8, ACTIONS),
            "mu_bias": (ACTIONS,),
            "sigma_kernel": (8, ACTIONS),
            "sigma_bias": (ACTIONS,),
        },
    }
    sigma = np.asarray(tree["hidden_1"]["sigma_bias"])  # σ₀/√p per agent, p = 16 inputs
    np.testing.assert_allclose(sigma, [[0.5 / 4] * 8, [0.1 / 4] * 8], rtol=1e-6)
    assert states.params.shape[1] == 2 * (OBS * 16 + 16 + 16 * 8 + 8 + 8 * ACTIONS + ACTIONS)  # means and scales
    # every config without noisy keeps its state: no σ₀ in its hyperparameters
    assert dqn.hparams(small_dqn()).sigma0 is None and float(dqn.hparams(cfg).sigma0) == 0.5


def test_noisy_dqn_acts_on_a_fresh_draw_per_call_and_per_agent_and_greedy_runs_the_means():
    cfg = small_dqn(noisy=True, sigma0=5.0)
    a = registry.build(cfg, OBS, ACTIONS)
    obs = jax.random.normal(jax.random.PRNGKey(7), (64, OBS))
    state = a.init(jax.random.PRNGKey(0), a.hparams(cfg))
    s1, first = jax.jit(a.act)(state, obs)
    _, second = jax.jit(a.act)(s1, obs)
    assert not np.array_equal(first, second)  # a fresh draw at each act call
    greedy = a.greedy(a.params(state), obs)
    assert not np.array_equal(first, greedy)  # acting is noisy, greedy is not
    tree = a.param_tree(a.params(state))
    np.testing.assert_allclose(np.asarray(a.q_values(a.params(state), obs)), mean_q(tree, obs), rtol=1e-4, atol=1e-5)
    np.testing.assert_array_equal(np.asarray(greedy), np.argmax(mean_q(tree, obs), axis=-1))
    two = jax.tree.map(lambda x: jnp.stack([x, x]), a.hparams(cfg))
    both = jax.vmap(a.init)(jnp.stack([jax.random.PRNGKey(0), jax.random.PRNGKey(1)]), two)
    both = both.replace(params=jnp.stack([both.params[0], both.params[0]]))
    _, acts = jax.vmap(a.act, in_axes=(0, None))(both, obs)
    assert not np.array_equal(acts[0], acts[1])  # the same weights, each agent its own noise


@pytest.mark.parametrize("algo", ["dqn", "double_dqn"])
def test_a_noisy_gradient_step_draws_online_target_and_next_apart_from_the_agents_key(algo):
    """The loss of one gradient step, computed here from the three draws of its key (the agent's
    key split in three, the third split per gradient step, then three ways), equals the agent's."""
    cfg = small_dqn(algo, noisy=True, loss="mse", target_update="hard", target_period=1000)
    agent, state = filled_dqn(cfg)
    new, metrics = jax.jit(agent.gradient_steps)(state)
    assert bool(metrics.learned) and float(metrics.epsilon) == 0.0  # ε is off with noisy nets
    key, k_sample, k_noise = jax.random.split(state.key, 3)
    np.testing.assert_array_equal(np.asarray(new.key), np.asarray(key))
    batch = jax.tree.map(lambda x: x[0], agent.replay.sample(state.buffer, k_sample, (1, cfg.batch_size)).batch)
    k_online, k_target, k_next = jax.random.split(jax.random.split(k_noise, 1)[0], 3)
    q = lambda w, obs, k: np.asarray(agent.network.apply(agent.param_tree(w), obs, k), np.float64)
    online, target, online_next = (
        q(state.params, batch.obs, k_online),
        q(state.target_params, batch.next_obs, k_target),
        q(state.params, batch.next_obs, k_next),
    )
    assert not np.allclose(target, online_next)  # the same weights (no update yet), other noise
    chosen = np.argmax(online_next if algo == "double_dqn" else target, axis=1)
    discount = cfg.gamma * (1.0 - np.asarray(batch.terminated, np.float64))
    y = np.asarray(batch.reward) + discount * target[np.arange(cfg.batch_size), chosen]
    want = np.mean((online[np.arange(cfg.batch_size), np.asarray(batch.action)] - y) ** 2)
    np.testing.assert_allclose(float(metrics.loss), want, rtol=1e-4)


def test_noisy_dqn_draws_new_noise_at_each_gradient_step_of_the_scan():
    """Two scanned steps on the same minibatch give another loss than one step twice with one key."""
    cfg = small_dqn(noisy=True, updates_per_step=2)
    agent, state = filled_dqn(cfg)
    hp = state.hp.replace(lr=jnp.float32(0.0))  # both steps see the same weights
    learner = dqn.LearnedState.of(state)
    batch = agent.replay.sample(state.buffer, jax.random.PRNGKey(3), (1, cfg.batch_size)).batch
    twice = jax.tree.map(lambda x: jnp.concatenate([x, x]), batch)
    keys = jax.random.split(jax.random.PRNGKey(4), 2)
    _, out = jax.jit(agent.learn)(learner, twice, hp, None, keys)
    one = lambda k: float(agent.loss(state.params, state.target_params, batch_0(batch), hp, None, k)[0])
    np.testing.assert_allclose(float(out.loss), (one(keys[0]) + one(keys[1])) / 2, rtol=1e-5)
    assert one(keys[0]) != one(keys[1])


def test_a_registered_td_target_trains_noisy_beside_dqn_in_one_program(monkeypatch):
    """A population of `dqn` and a registered target, noisy: one program, each agent its target."""
    monkeypatch.setattr(dqn, "TD_TARGETS", dict(dqn.TD_TARGETS))
    monkeypatch.setattr(families, "FAMILY_OF", dict(families.FAMILY_OF))
    decl = families.DECLARED["dqn"]
    monkeypatch.setitem(families.DECLARED, "dqn", dataclasses.replace(decl, algos=dict(decl.algos)))

    def online_max(reward, discount, q_next_online, q_next_target):
        return reward + discount * jnp.max(q_next_online)

    dqn.register_td_target("online_max_noisy", online_max)
    cfg = small_dqn("dqn", noisy=True, variants=((("algo", "dqn"),), (("algo", "online_max_noisy"),)))
    a = registry.build(cfg, OBS, ACTIONS)
    members = [cfg.replace(variants=(), algo=n) for n in ("dqn", "online_max_noisy")]
    hps = jax.tree.map(lambda *x: jnp.stack(x), *[a.hparams(m) for m in members])
    states = jax.vmap(a.init)(jnp.stack([jax.random.PRNGKey(0)] * 2), hps)
    states = jax.vmap(a.fill, in_axes=(0, None))(states, jax.random.PRNGKey(1))  # the same random rows each
    _, m = jax.jit(jax.vmap(lambda s: a.learn(s, True)))(states)
    assert np.all(np.asarray(m.learned)) and np.all(np.asarray(m.finite)) and np.all(np.asarray(m.epsilon) == 0)
    assert float(m.loss[0]) != float(m.loss[1])  # the same weights and minibatch key, another target


def batch_0(batch):
    return jax.tree.map(lambda x: x[0], batch)


def test_plain_dqn_keeps_epsilon_and_takes_no_noise():
    agent, state = filled_dqn(small_dqn())
    _, metrics = agent.gradient_steps(state)
    assert float(metrics.epsilon) > 0.0 and isinstance(agent.network, QNetwork)


def resolved(*argv):
    return cli_args.config_from_args(parser.build_parser().parse_args(["train", *argv]))


def test_noisy_dqn_flags_reach_the_config_through_the_cli_and_a_file(tmp_path, capsys):
    flags = ["--algo", "double_dqn", "--noisy", "--sigma0", "0.3", "0.6"]
    config = resolved(*flags)
    assert config.noisy is True and [dict(v)["sigma0"] for v in config.variants] == [0.3, 0.6]
    assert cli.main(["train", "--print-config", *flags]) == 0
    (tmp_path / "noisy.toml").write_text(capsys.readouterr().out)
    assert resolved("--config", str(tmp_path / "noisy.toml")) == config
    assert Config.from_dict(json.loads(json.dumps(config.to_dict()))) == config  # config.json
    assert families.static_key(config.replace(variants=())) == ("dqn", ("noisy", True))
    assert registry.program_key(small_dqn()) != registry.program_key(small_dqn(noisy=True))
    assert "--noisy" in parser.build_parser()._subparsers._group_actions[0].choices["train"].format_help()


@pytest.mark.parametrize(
    "flags, words",
    [
        (["--eps-decay", "0.99"], "--eps-decay does not apply with --noisy (noisy nets explore; ε is off)"),
        (["--eps-min", "0.01"], "--eps-min does not apply with --noisy"),  # even at its default value
        (["--precision", "bfloat16"], "--precision bfloat16 does not apply with --noisy"),
        (["--sigma0", "0"], "--sigma0 must be positive, got 0.0"),
    ],
)
def test_noisy_dqn_refuses_what_does_not_apply_in_one_line(flags, words, capsys):
    assert cli.main(["train", "--algo", "dqn", "--noisy", *flags, "--print-config"]) == 2
    err = capsys.readouterr().err.strip()
    assert words in err and len(err.splitlines()) == 1, err

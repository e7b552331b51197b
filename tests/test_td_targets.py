"""A new TD target is one function and one registry entry: expected SARSA over a uniform policy,
registered here and nowhere else, checked by hand, then trained alone and beside Double DQN."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from support import pinned_config

from jaxlander.api.training import train
from jaxlander.config import Execution, members
from jaxlander.algorithms import dqn
from jaxlander.algorithms.dqn import hparams, make_agent
from jaxlander.population.vmapped import Population
from jaxlander.replay.buffer import Transition

NAME = "test_expected_sarsa_uniform"


def expected_sarsa_uniform(reward, discount, q_next_online, q_next_target):
    """r + discount * mean_a q_next_target(a): expected SARSA under the uniform policy. Returns ()."""
    del q_next_online
    return reward + discount * jnp.mean(q_next_target)


# Registering twice raises, and the registry lives for the whole test session.
if NAME not in dqn.TD_TARGETS:
    dqn.register_td_target(NAME, expected_sarsa_uniform, needs_target_net=True)

f32 = lambda x: jnp.asarray(x, jnp.float32)
TRAIN = pinned_config(
    env_id="CartPole-v1",
    algo=NAME,
    target_update="hard",
    target_period=50,
    buffer_size=2000,
    learning_starts=100,
    batch_size=32,
    hidden=(16,),
    total_steps=400,
    log_every=200,
    seeds=(0,),
)


@pytest.mark.parametrize("jit", [False, True], ids=["eager", "jit"])
def test_the_registered_target_by_hand_on_one_transition(jit):
    entry = dqn.TD_TARGETS[NAME]
    assert entry.fn is expected_sarsa_uniform and entry.needs_target_net
    fn = jax.jit(entry.fn) if jit else entry.fn
    # The online values are ignored; the target net's mean is (4 + 1 - 2) / 3 = 1.
    got = fn(f32(0.5), f32(0.9), f32([10.0, 0.0, 0.0]), f32([4.0, 1.0, -2.0]))
    assert got.shape == () and float(got) == pytest.approx(0.5 + 0.9 * 1.0)
    assert float(fn(f32(0.5), f32(0.0), f32([10.0, 0.0, 0.0]), f32([4.0, 1.0, -2.0]))) == 0.5  # terminal


def one_transition(agent):
    """(params, target_params, batch of one transition); target_params = 2 * params, so the nets differ."""
    params = agent.init(jax.random.PRNGKey(0)).params
    target_params = 2.0 * params
    batch = Transition(
        obs=f32([[0.1, -0.2, 0.3, 0.4]]),
        action=jnp.asarray([1], jnp.int32),
        reward=f32([0.5]),
        next_obs=f32([[0.2, 0.1, -0.3, 0.0]]),
        terminated=jnp.asarray([False]),
    )
    return params, target_params, batch


def test_the_agent_bootstraps_from_the_target_nets_mean():
    """Through Agent.loss (compiled in): target = r + gamma * mean_a Q_target(next_obs, a)."""
    cfg = TRAIN.replace(loss="mse")
    agent = make_agent(cfg, 4, 2)
    params, target_params, batch = one_transition(agent)
    loss, (q_taken, td_error) = agent.loss(params, target_params, batch, hparams(cfg))
    q_target_next = np.asarray(agent.q_values(target_params, batch.next_obs))[0]
    want = 0.5 + cfg.gamma * q_target_next.mean()
    np.testing.assert_allclose(np.asarray(q_taken - td_error), [want], rtol=1e-6)
    assert float(loss) == pytest.approx(float(td_error[0]) ** 2, rel=1e-6)


def test_trains_as_algo_with_train():
    result = train(TRAIN)
    rec = result.agents[0]
    assert rec.config.algo == NAME and rec.env_steps == 400 and len(rec.returns) > 5
    state = jax.tree.map(lambda x: x[0], result.state)
    assert int(state.grad_steps) == 400 - TRAIN.learning_starts + 1
    assert int(state.hp.td_target) == dqn.td_target_id(NAME)
    assert np.all(np.isfinite(np.asarray(state.params)))


@pytest.mark.slow
def test_a_mixed_population_with_double_dqn_trains_and_selects_per_agent():
    """The new target beside double_dqn: lax.switch picks each agent's target (checked on one
    transition against each algorithm compiled in), and the population trains."""
    cfg = TRAIN.replace(algo="double_dqn", seeds=(0, 1), variants=((("algo", NAME),), (("algo", "double_dqn"),)))
    agent = make_agent(cfg, 4, 2)
    assert agent.choices.td_target == (NAME, "double_dqn")  # several options: selected per agent
    ms = members(cfg)
    hps = Population(agent, len(ms)).init_members(ms).hp
    params, target_params, batch = one_transition(agent)
    stack = lambda x: jnp.stack([x] * len(ms))
    _, (_, td_error) = jax.jit(jax.vmap(agent.loss, in_axes=(0, 0, None, 0)))(
        stack(params), stack(target_params), batch, hps
    )
    for i, m in enumerate(ms):
        alone = make_agent(m, 4, 2)
        assert alone.choices.td_target == (m.algo,)
        _, (_, want) = alone.loss(params, target_params, batch, hparams(m))
        np.testing.assert_allclose(np.asarray(td_error[i]), np.asarray(want), rtol=1e-6, err_msg=m.algo)
    assert not np.allclose(np.asarray(td_error[0]), np.asarray(td_error[2]))  # the two targets differ here

    result = train(cfg)
    assert [r.config.algo for r in result.agents] == [NAME, NAME, "double_dqn", "double_dqn"]
    grad_steps = np.asarray(result.state.grad_steps)
    np.testing.assert_array_equal(grad_steps, [400 - TRAIN.learning_starts + 1] * 4)
    assert np.all(np.isfinite(np.asarray(result.state.params)))
    assert result.agents[0].returns != result.agents[2].returns  # seed 0 of each algorithm trained differently


NAME_B = "test_max_of_online"


def max_of_online(reward, discount, q_next_online, q_next_target):
    """r + discount * max_a q_next_online(a): a second registered target, unlike the first."""
    del q_next_target
    return reward + discount * jnp.max(q_next_online)


if NAME_B not in dqn.TD_TARGETS:
    dqn.register_td_target(NAME_B, max_of_online, needs_target_net=True)

SWAP = TRAIN.replace(seeds=(0,), variants=((("algo", NAME),), (("algo", NAME_B),)), total_steps=600)
SWAP_CHECKPOINTS = Execution(checkpoint_every=300, keep_checkpoints=3)


class swapped_registration:
    """The two targets registered in the other order, as another process could have done."""

    def __enter__(self):
        self.saved = dict(dqn.TD_TARGETS)
        a, b = dqn.td_target_id(NAME), dqn.td_target_id(NAME_B)
        names = list(self.saved)
        names[a], names[b] = names[b], names[a]
        dqn.TD_TARGETS.clear()
        dqn.TD_TARGETS.update({n: self.saved[n] for n in names})
        return self

    def __exit__(self, *exc):
        dqn.TD_TARGETS.clear()
        dqn.TD_TARGETS.update(self.saved)


def test_a_checkpoint_keeps_each_agents_td_target_by_name(tmp_path):
    from jaxlander.envs.vector import check_env
    from jaxlander.runtime import checkpoint

    spec = check_env(SWAP.env_id)
    ms = members(SWAP)
    state = Population(make_agent(SWAP, spec.obs_dim, spec.num_actions), len(ms)).init_members(ms)
    names = lambda st: [list(dqn.TD_TARGETS)[int(i)] for i in np.asarray(st.hp.td_target)]
    assert names(state) == [NAME, NAME_B]
    checkpoint.save(tmp_path, state, SWAP, spec, {}, {}, step=1, keep=1)
    with swapped_registration():
        loaded = checkpoint.load_latest(tmp_path)
        assert names(loaded.state) == [NAME, NAME_B]
        assert list(np.asarray(loaded.state.hp.td_target)) != list(np.asarray(state.hp.td_target))  # ids moved


def test_a_checkpoint_naming_an_unregistered_target_is_one_line(tmp_path):
    from jaxlander.errors import CheckpointError

    with pytest.raises(CheckpointError, match="TD target nobody_registered_this, not registered in this process"):
        dqn.td_target_ids(np.asarray([1, 0]), ["double_dqn", "nobody_registered_this"])


class _Stop(Exception):
    pass


class StopAtFirstCheckpoint:
    def on_checkpoint(self, run, path):
        raise _Stop


@pytest.mark.slow
def test_a_resume_under_the_other_registration_order_equals_the_uninterrupted_run(tmp_path):
    from jaxlander.api.training import resume

    full = train(SWAP, out=tmp_path / "full", execution=SWAP_CHECKPOINTS)
    with pytest.raises(_Stop):
        train(SWAP, out=tmp_path / "part", callbacks=[StopAtFirstCheckpoint()], execution=SWAP_CHECKPOINTS)
    with swapped_registration():
        resumed = resume(tmp_path / "part")
    assert [r.returns for r in resumed.agents] == [r.returns for r in full.agents]
    np.testing.assert_array_equal(np.asarray(resumed.state.params), np.asarray(full.state.params))
    assert not np.array_equal(np.asarray(full.state.params[0]), np.asarray(full.state.params[1]))  # trained apart

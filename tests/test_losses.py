"""TD targets and the TD loss, checked against hand-computed values."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxlander.config import families
from jaxlander.algorithms import dqn

JIT = [pytest.param(False, id="eager"), pytest.param(True, id="jit")]


def maybe_jit(fn, jit):
    if not jit:
        return fn
    return jax.jit(fn, static_argnames=("kind",)) if fn is dqn.td_loss else jax.jit(fn)


f32 = lambda x: jnp.asarray(x, jnp.float32)

# One transition: online and target nets disagree on which action is best, so the three targets differ.
R = f32(1.0)
GAMMA = f32(0.9)
Q_ONLINE = f32([1.0, 3.0, 2.0])  # argmax 1
Q_TARGET = f32([5.0, 0.5, 4.0])  # argmax 0, value at online's argmax: 0.5


@pytest.mark.parametrize("jit", JIT)
def test_q_learning_target(jit):
    fn = maybe_jit(dqn.q_learning_target, jit)
    assert float(fn(R, GAMMA, Q_ONLINE)) == pytest.approx(1.0 + 0.9 * 3.0)
    assert float(fn(R, GAMMA, Q_TARGET)) == pytest.approx(1.0 + 0.9 * 5.0)
    # Terminal: discount 0 leaves the reward alone.
    assert float(fn(f32(-2.5), f32(0.0), Q_TARGET)) == -2.5


@pytest.mark.parametrize("jit", JIT)
def test_double_q_target(jit):
    fn = maybe_jit(dqn.double_q_target, jit)
    # The selector (online) picks action 1; the value net (target) gives 0.5 there.
    assert float(fn(R, GAMMA, Q_TARGET, Q_ONLINE)) == pytest.approx(1.0 + 0.9 * 0.5)
    # Swapped roles: target selects action 0, online evaluates it: 1.0.
    assert float(fn(R, GAMMA, Q_ONLINE, Q_TARGET)) == pytest.approx(1.0 + 0.9 * 1.0)
    assert float(fn(f32(3.0), f32(0.0), Q_TARGET, Q_ONLINE)) == 3.0


@pytest.mark.parametrize("jit", JIT)
@pytest.mark.parametrize(
    "algo, bootstrap, expected",
    [
        pytest.param("dqn", Q_ONLINE, 1.0 + 0.9 * 3.0, id="dqn-online-bootstrap"),  # max of online (no target net)
        pytest.param("dqn", Q_TARGET, 1.0 + 0.9 * 5.0, id="dqn-target-net"),  # max of target
        pytest.param("double_dqn", Q_TARGET, 1.0 + 0.9 * 0.5, id="double-dqn"),  # target at online argmax
    ],
)
def test_registered_td_targets(jit, algo, bootstrap, expected):
    """Each registry entry takes (reward, discount, q_next_online, q_next_target): the agent passes the
    online values as q_next_target when it has no target net."""
    fn = maybe_jit(dqn.TD_TARGETS[algo].fn, jit)
    got = fn(R, GAMMA, Q_ONLINE, bootstrap)
    assert got.shape == ()
    assert float(got) == pytest.approx(expected)
    # Terminal transition: no bootstrap in any mode.
    assert float(fn(f32(0.25), f32(0.0), Q_ONLINE, bootstrap)) == 0.25


def test_registry_needs_target_net_and_refuses_a_second_entry_of_a_name():
    assert not dqn.TD_TARGETS["dqn"].needs_target_net and dqn.TD_TARGETS["double_dqn"].needs_target_net
    assert [dqn.td_target_id(n) for n in ("dqn", "double_dqn")] == [0, 1]
    with pytest.raises(ValueError, match="already registered"):
        dqn.register_td_target("dqn", dqn.TD_TARGETS["dqn"].fn)


def test_a_notebook_cell_run_again_redefines_its_target_in_place(monkeypatch):
    """The cell defines the function anew (same module and name, a new object): it replaces the
    old one at the same registry id. Another function under the name, or the same name with the
    other target-net need, is still refused."""
    monkeypatch.setattr(dqn, "TD_TARGETS", dict(dqn.TD_TARGETS))
    monkeypatch.setattr(families, "FAMILY_OF", dict(families.FAMILY_OF))
    decl = families.DECLARED["dqn"]
    monkeypatch.setitem(families.DECLARED, "dqn", dataclasses.replace(decl, algos=dict(decl.algos)))

    def cell():
        def mine(reward, discount, q_next_online, q_next_target):
            return reward + discount * jnp.max(q_next_target)

        return mine

    first, second = cell(), cell()
    assert first is not second
    dqn.register_td_target("mine", first)
    position = dqn.td_target_id("mine")
    dqn.register_td_target("mine", second)  # the cell run again
    assert dqn.TD_TARGETS["mine"].fn is second and dqn.td_target_id("mine") == position
    with pytest.raises(ValueError, match="already registered"):
        dqn.register_td_target("mine", second, needs_target_net=False)

    def other(reward, discount, q_next_online, q_next_target):
        return reward

    with pytest.raises(ValueError, match="already registered"):
        dqn.register_td_target("mine", other)


@pytest.mark.parametrize("jit", JIT)
def test_td_targets_vmapped_over_batch_with_terminal(jit):
    """Per-transition discounts, vmapped over the minibatch as the agent does."""
    reward = f32([1.0, 2.0])
    discount = f32([0.5, 0.0])  # the second transition is terminal
    q_online = f32([[1.0, 4.0], [7.0, 8.0]])
    q_target = f32([[3.0, 2.0], [9.0, 1.0]])

    def batched(name):
        fn = jax.vmap(dqn.TD_TARGETS[name].fn)
        return jax.jit(fn) if jit else fn

    np.testing.assert_allclose(batched("dqn")(reward, discount, q_online, q_online), [1.0 + 0.5 * 4.0, 2.0])
    np.testing.assert_allclose(batched("dqn")(reward, discount, q_online, q_target), [1.0 + 0.5 * 3.0, 2.0])
    np.testing.assert_allclose(batched("double_dqn")(reward, discount, q_online, q_target), [1.0 + 0.5 * 2.0, 2.0])


Q = f32([[1.0, 2.0], [0.0, -1.0], [3.0, 3.0]])
ACTION = jnp.asarray([1, 0, 0], jnp.int32)
TARGET = f32([2.5, 2.0, 3.5])
# q_taken = [2, 0, 3]; errors = q_taken - target = [-0.5, -2, -0.5]


@pytest.mark.parametrize("jit", JIT)
def test_td_loss_mse(jit):
    fn = maybe_jit(dqn.td_loss, jit)
    loss, q_taken = fn(Q, ACTION, TARGET, kind="mse")
    np.testing.assert_array_equal(q_taken, [2.0, 0.0, 3.0])
    assert float(loss) == pytest.approx((0.25 + 4.0 + 0.25) / 3)


@pytest.mark.parametrize("jit", JIT)
def test_td_loss_huber(jit):
    fn = maybe_jit(dqn.td_loss, jit)
    loss, _ = fn(Q, ACTION, TARGET, kind="huber")
    # |e| <= 1: 0.5 e^2 = 0.125 (twice); |e| = 2 > 1: |e| - 0.5 = 1.5.
    assert float(loss) == pytest.approx((0.125 + 1.5 + 0.125) / 3)


def test_td_loss_huber_boundary_and_unknown_kind():
    q = f32([[1.0], [0.0]])
    a = jnp.zeros(2, jnp.int32)
    loss, _ = dqn.td_loss(q, a, f32([0.0, 0.0]), "huber")  # errors 1 and 0: 0.5 * 1 and 0
    assert float(loss) == pytest.approx(0.25)
    with pytest.raises(ValueError, match="unknown loss"):
        dqn.td_loss(q, a, f32([0.0, 0.0]), "l1")


@pytest.mark.parametrize("kind", ["mse", "huber"])
@pytest.mark.parametrize("jit", JIT)
def test_no_gradient_through_target(kind, jit):
    def loss_of(q, target):
        return dqn.td_loss(q, ACTION, target, kind)[0]

    grad = jax.grad(loss_of, argnums=(0, 1))
    grad = jax.jit(grad) if jit else grad
    g_q, g_target = grad(Q, TARGET)
    np.testing.assert_array_equal(g_target, np.zeros(3))
    # The gradient wrt q is only on the taken actions: mse 2 e / B, huber clip(e, -1, 1) / B.
    e = np.array([-0.5, -2.0, -0.5])
    per = 2 * e if kind == "mse" else np.clip(e, -1, 1)
    want = np.zeros((3, 2))
    want[np.arange(3), np.asarray(ACTION)] = per / 3
    np.testing.assert_allclose(g_q, want, rtol=1e-6)


def test_rank_assertions():
    """chex rank checks reject wrong ranks (they raise AssertionError), eagerly and at trace time."""
    with pytest.raises(AssertionError):
        dqn.q_learning_target(f32([1.0]), GAMMA, Q_ONLINE)  # reward must be rank 0
    with pytest.raises(AssertionError):
        dqn.q_learning_target(R, GAMMA, f32([[1.0, 2.0]]))  # q_next must be rank 1
    with pytest.raises(AssertionError):
        dqn.double_q_target(R, f32([0.9]), Q_TARGET, Q_ONLINE)
    with pytest.raises(AssertionError):
        dqn.double_q_target(R, GAMMA, Q_TARGET, f32(1.0))
    with pytest.raises(AssertionError):
        dqn.TD_TARGETS["double_dqn"].fn(R, GAMMA, f32([[1.0, 2.0]]), f32([[1.0, 2.0]]))
    with pytest.raises(AssertionError):
        dqn.td_loss(f32([1.0, 2.0]), ACTION, TARGET, "mse")  # q must be rank 2
    with pytest.raises(AssertionError):
        dqn.td_loss(Q, ACTION[:, None], TARGET, "mse")  # action must be rank 1
    with pytest.raises(AssertionError):
        dqn.td_loss(Q, ACTION, TARGET[:2], "mse")  # batch sizes must agree
    # Under jit the same checks fire at trace time.
    with pytest.raises(AssertionError):
        jax.jit(dqn.q_learning_target)(f32([1.0]), GAMMA, Q_ONLINE)


def test_rank_promotion_is_an_error_in_this_suite():
    """conftest.py makes implicit rank promotion raise, so the library is tested under it."""
    assert jax.config.jax_numpy_rank_promotion == "raise"
    with pytest.raises(ValueError, match="jax_numpy_rank_promotion"):
        jnp.ones((2, 3)) + jnp.ones(3)


def test_td_loss_importance_weights():
    """weights scale each example's loss before the mean (prioritized replay's correction)."""
    loss, _ = dqn.td_loss(Q, ACTION, TARGET, "mse", weights=f32([1.0, 0.5, 0.0]))
    assert float(loss) == pytest.approx((0.25 + 0.5 * 4.0 + 0.0) / 3)

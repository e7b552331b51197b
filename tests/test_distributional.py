"""learn/distributional.py: C51's support and projection and QR-DQN's quantile Huber loss, by hand."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxlander.learn import distributional as D

JIT = pytest.mark.parametrize("jit", [False, True], ids=["eager", "jit"])
f32 = lambda x: jnp.asarray(x, jnp.float32)
ATOMS = f32([0.0, 1.0, 2.0, 3.0, 4.0])  # v_min 0, v_max 4, 5 atoms, spacing 1


def project(jit):
    return jax.jit(D.categorical_projection) if jit else D.categorical_projection


@JIT
def test_support_from_per_agent_bounds(jit):
    fn = jax.jit(D.support, static_argnums=2) if jit else D.support
    np.testing.assert_allclose(np.asarray(fn(f32(-2.0), f32(2.0), 5)), [-2.0, -1.0, 0.0, 1.0, 2.0])
    # Traced per-agent bounds under vmap: each agent its own support, one program.
    both = jax.vmap(lambda lo, hi: D.support(lo, hi, 3))(f32([0.0, -10.0]), f32([1.0, 10.0]))
    np.testing.assert_allclose(np.asarray(both), [[0.0, 0.5, 1.0], [-10.0, 0.0, 10.0]])
    with pytest.raises(ValueError, match="at least 2 atoms"):
        D.support(0.0, 1.0, 1)


@JIT
def test_projection_splits_mass_between_two_atoms(jit):
    # All mass on z = 1; r = 0.5, γ = 1: 1.5 lies halfway between atoms 1 and 2.
    m = project(jit)(f32(0.5), f32(1.0), f32([0, 1, 0, 0, 0]), ATOMS)
    np.testing.assert_allclose(np.asarray(m), [0, 0.5, 0.5, 0, 0], atol=1e-6)
    # γ = 0.5, r = 0.25: z = 3 -> 1.75 (0.25 on atom 1, 0.75 on atom 2); z = 1 -> 0.75 (0.25 on 0, 0.75 on 1).
    m = project(jit)(f32(0.25), f32(0.5), f32([0, 0.5, 0, 0.5, 0]), ATOMS)
    np.testing.assert_allclose(np.asarray(m), [0.125, 0.375 + 0.125, 0.375, 0, 0], atol=1e-6)


@JIT
def test_projection_integer_shift_keeps_every_atoms_mass(jit):
    # r = 1, γ = 1: each atom lands exactly on the next one (b an integer, l == u), the top one on v_max.
    m = project(jit)(f32(1.0), f32(1.0), f32([0.1, 0.2, 0.3, 0.15, 0.25]), ATOMS)
    np.testing.assert_allclose(np.asarray(m), [0.0, 0.1, 0.2, 0.3, 0.4], atol=1e-6)


@JIT
def test_projection_clips_at_v_min_and_v_max(jit):
    uniform = f32([0.2] * 5)
    np.testing.assert_allclose(
        np.asarray(project(jit)(f32(10.0), f32(1.0), uniform, ATOMS)), [0, 0, 0, 0, 1], atol=1e-6
    )
    np.testing.assert_allclose(
        np.asarray(project(jit)(f32(-7.0), f32(0.9), uniform, ATOMS)), [1, 0, 0, 0, 0], atol=1e-6
    )
    # r = 2.5, γ = 1: atoms 0 and 1 land at 2.5 and 3.5, atoms 2..4 beyond v_max onto atom 4.
    m = project(jit)(f32(2.5), f32(1.0), uniform, ATOMS)
    np.testing.assert_allclose(np.asarray(m), [0, 0, 0.1, 0.2, 0.7], atol=1e-6)


@JIT
def test_terminal_transition_collapses_onto_one_atom(jit):
    # discount 0: every atom goes to r, whatever the next distribution was.
    m = project(jit)(f32(2.0), f32(0.0), f32([0.1, 0.2, 0.3, 0.15, 0.25]), ATOMS)
    np.testing.assert_allclose(np.asarray(m), [0, 0, 1, 0, 0], atol=1e-6)
    # Off the grid, r = 2.25 splits 0.75 / 0.25 between atoms 2 and 3.
    m = project(jit)(f32(2.25), f32(0.0), f32([0.5, 0.0, 0.0, 0.0, 0.5]), ATOMS)
    np.testing.assert_allclose(np.asarray(m), [0, 0, 0.75, 0.25, 0], atol=1e-6)


def test_projection_conserves_mass():
    rng = np.random.default_rng(0)
    atoms = D.support(-10.0, 10.0, 51)
    probs = f32(rng.dirichlet(np.ones(51), size=64))
    rewards = f32(8.0 * rng.standard_normal(64))  # some land far outside the support
    discounts = f32(np.where(np.arange(64) % 4 == 0, 0.0, rng.uniform(size=64)))
    m = jax.jit(jax.vmap(D.categorical_projection, in_axes=(0, 0, 0, None)))(rewards, discounts, probs, atoms)
    assert bool(jnp.all(m >= 0.0))
    np.testing.assert_allclose(np.asarray(jnp.sum(m, axis=-1)), np.ones(64), rtol=1e-5)


@JIT
def test_cross_entropy_and_expected_q(jit):
    ce = jax.jit(D.cross_entropy) if jit else D.cross_entropy
    # target (0.5, 0.5, 0) against p = (0.25, 0.25, 0.5): -(0.5 log 0.25 + 0.5 log 0.25) = log 4.
    logits = jnp.log(f32([0.25, 0.25, 0.5]))
    assert float(ce(f32([0.5, 0.5, 0.0]), logits)) == pytest.approx(np.log(4.0), rel=1e-6)
    eq = jax.jit(D.expected_q) if jit else D.expected_q
    # Two actions over atoms (-1, 0, 1): 0.25·-1 + 0.5·1 = 0.25; and (almost) all mass on -1.
    q = eq(jnp.log(f32([[[0.25, 0.25, 0.5], [1.0, 1e-30, 1e-30]]])), f32([-1.0, 0.0, 1.0]))
    assert q.shape == (1, 2)
    np.testing.assert_allclose(np.asarray(q), [[0.25, -1.0]], atol=1e-6)


def test_quantile_midpoints():
    np.testing.assert_allclose(D.quantile_midpoints(4), [1 / 8, 3 / 8, 5 / 8, 7 / 8])
    assert D.quantile_midpoints(1).tolist() == [0.5]


@JIT
def test_quantile_huber_loss_by_hand(jit):
    fn = jax.jit(D.quantile_huber_loss) if jit else D.quantile_huber_loss
    tau = f32(D.quantile_midpoints(2))  # (0.25, 0.75)
    theta, target = f32([0.0, 2.0]), f32([1.0, 3.0])
    # u = target_j - theta_i: row 0 (1, 3), row 1 (-1, 1).
    # κ = 1: L = (0.5, 2.5), (0.5, 0.5). Row 0 (τ 0.25, u ≥ 0): 0.25·(0.5, 2.5), mean 0.375.
    # Row 1 (τ 0.75): u = -1 weighs |0.75 - 1| = 0.25, u = 1 weighs 0.75: (0.125, 0.375), mean 0.25.
    assert float(fn(theta, target, tau, f32(1.0))) == pytest.approx(0.625, rel=1e-6)
    assert float(fn(theta, target, tau)) == pytest.approx(0.625, rel=1e-6)  # κ = 1 by default
    # κ = 2: L/κ = (0.25, 2.0), (0.25, 0.25): row 0 mean(0.0625, 0.5), row 1 mean(0.0625, 0.1875).
    assert float(fn(theta, target, tau, f32(2.0))) == pytest.approx(0.28125 + 0.125, rel=1e-6)
    # Targets (0, 2) at quantiles (0, 2): u = (0, 2), (-2, 0); L(±2) = 1.5 weighs 0.25 in both rows: 2 · 0.1875.
    assert float(fn(theta, theta, tau, f32(1.0))) == pytest.approx(0.375, rel=1e-6)
    # A point target on the quantiles costs nothing; more target samples than quantiles is allowed.
    assert float(fn(f32([1.0, 1.0]), f32([1.0, 1.0, 1.0]), tau, f32(1.0))) == 0.0
    assert fn(theta, f32([1.0, 2.0, 3.0]), tau, f32(1.0)).shape == ()


def test_quantile_huber_loss_gradient_moves_quantiles_toward_their_levels():
    # One quantile at level 0.25 below every target sample: its gradient is -τ̂·(clipped u)/κ · 1/M per sample.
    g = jax.jit(jax.grad(D.quantile_huber_loss))(f32([0.0]), f32([5.0, 0.5]), f32([0.25]), f32(1.0))
    # d/dθ of mean_j 0.25·L(u_j) with u = (5, 0.5): L' = (1, 0.5) · -1, mean -> -0.25 · 0.75.
    np.testing.assert_allclose(np.asarray(g), [-0.25 * 0.75], rtol=1e-6)
    # Per-agent κ under vmap, one program.
    vm = jax.jit(jax.vmap(D.quantile_huber_loss, in_axes=(None, None, None, 0)))
    out = vm(f32([0.0, 2.0]), f32([1.0, 3.0]), f32([0.25, 0.75]), f32([1.0, 2.0]))
    np.testing.assert_allclose(np.asarray(out), [0.625, 0.40625], rtol=1e-6)

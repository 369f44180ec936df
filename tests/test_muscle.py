"""Hill-type muscle curves against their closed forms and limits (eqs. 2.8-2.10, 2.16)."""

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from btslip_jax.mechanics.controllers import HAM_PHI_REF, NMF
from btslip_jax.mechanics.muscle import Muscle, static_clips

M = Muscle(phi_ref=3.291, G=0.624 / 2000.0)


def test_force_length_optimum_and_width():
    assert float(M.force_length(M.l_opt)) == 1.0
    for l in (M.l_opt * (1 + M.w), M.l_opt * (1 - M.w)):
        np.testing.assert_allclose(float(M.force_length(l)), 0.05, rtol=1e-12)
    assert float(M.force_length(M.l_opt * 1.5)) < 0.05


def test_force_velocity_limits():
    assert float(M.force_velocity(0.0)) == 1.0
    eps = 1e-9
    np.testing.assert_allclose(float(M.force_velocity(-eps)), 1.0, atol=1e-7)
    np.testing.assert_allclose(float(M.force_velocity(eps)), 1.0, atol=1e-7)
    np.testing.assert_allclose(float(M.force_velocity(M.v_max)), 0.0, atol=1e-15)
    # fast lengthening: eq. 2.9 tends to N + (N - 1) / (7.56 kappa), within 1 % of N
    lim = M.N + (M.N - 1) / (7.56 * M.kappa)
    np.testing.assert_allclose(float(M.force_velocity(1e9)), lim, rtol=1e-6)
    assert abs(lim - M.N) / M.N < 0.01
    # shortening faster than v_max produces no force (the curve is clipped at 0)
    assert float(M.force_velocity(2 * M.v_max)) == 0.0


def test_force_velocity_slopes_continuous_closed_form():
    # closed-form derivatives of both branches at v = 0 (Geyer's curve has a kink there)
    vm, k, N = M.v_max, M.kappa, M.N
    d_short = float(jax.grad(M.force_velocity)(-1e-12))
    d_long = float(jax.grad(M.force_velocity)(1e-12))
    np.testing.assert_allclose(d_short, -(1 + k) / vm, rtol=1e-6)
    np.testing.assert_allclose(d_long, -(N - 1) * (1 + 7.56 * k) / vm, rtol=1e-6)


def test_lengths_from_hip_angle():
    ham = Muscle(phi_ref=HAM_PHI_REF, G=0.936 / 2000.0, sign=-1)
    phi_h = 3.1
    np.testing.assert_allclose(float(M.length(phi_h)), 0.11 + 0.5 * 0.1 * (phi_h - 3.291))
    np.testing.assert_allclose(float(ham.length(phi_h)), 0.11 + 0.5 * 0.1 * (HAM_PHI_REF - phi_h))
    np.testing.assert_allclose(float(ham.velocity(2.0)), -0.5 * 0.1 * 2.0)
    assert math.isclose(HAM_PHI_REF, 2 * math.pi - 3.246)


def test_stimulation_saturates():
    assert float(M.stimulation(0.0)) == 0.01
    assert float(M.stimulation(1e9)) == 1.0
    np.testing.assert_allclose(float(M.stimulation(800.0)), 0.01 + 0.624 / 2000 * 800)


@pytest.mark.parametrize("lags", [1, 3])
def test_activation_dynamics_rest_is_fixed_point(lags):
    c = NMF(lags=lags)
    from btslip_jax.mechanics.legs import Leg

    lg = Leg(*(jnp.asarray(v) for v in (0.0, 0.95, 0.95, 2000.0, np.pi / 2, np.pi, 0.0)))
    z = c.neural_rest(lg.F_s)
    assert len(z.F_d) == lags
    for leaf in jax.tree.leaves(c.neural_rhs(lg, z, 1.0)):
        np.testing.assert_allclose(np.asarray(leaf), 0.0, atol=1e-9)


@pytest.mark.parametrize("lags", [1, 3])
def test_neural_rates_and_forcing_are_the_lag_equations(lags):
    """g - lam z is the delay of eq. 2.16 as a chain of lags and T dA/dt = Sat(STIM0 + G F_d)
    - A, written out; and the forcing g of each component depends on the components before
    it only (the engine's exponential stages solve for a stage down that chain): its
    Jacobian in z is strictly lower triangular in leaf order."""
    from btslip_jax.mechanics.legs import Leg

    c = NMF(lags=lags, T=0.002, dP=0.003)
    lg = Leg(*(jnp.asarray(v) for v in (0.0, 0.95, 0.95, 1500.0, np.pi / 2, np.pi, 0.0)))
    rng = np.random.default_rng(lags)
    leaves = [jnp.asarray(v) for v in (*rng.uniform(100, 1000, lags), *rng.uniform(0, 1, 2))]
    z = c.state_from_leaves(leaves)
    rate = lags / 0.003
    want = [rate * (u - f) for u, f in zip((1500.0, *leaves[:lags - 1]), leaves[:lags],
                                           strict=True)]
    want += [(c.RF.stimulation(leaves[lags - 1]) - leaves[lags]) / 0.002,
             (c.HAM.stimulation(leaves[lags - 1]) - leaves[lags + 1]) / 0.002]
    for got, w in zip(jax.tree.leaves(c.neural_rhs(lg, z, 1.0)), want, strict=True):
        np.testing.assert_allclose(np.asarray(got), np.asarray(w), rtol=1e-13)
    np.testing.assert_allclose(jax.tree.leaves(c.neural_rates()),
                               [rate] * lags + [500.0, 500.0], rtol=1e-15)

    def g(v):
        return jnp.stack(jax.tree.leaves(c.neural_forcing(lg, c.state_from_leaves(list(v)),
                                                          1.0)))

    J = np.asarray(jax.jacfwd(g)(jnp.stack(leaves)))
    assert np.all(np.triu(J) == 0.0) and np.any(J != 0.0), J


@pytest.mark.parametrize("lags", [1, 3])
def test_coupling_is_the_forcings_slope_in_its_source(lags):
    """`neural_coupling` J of each activation is d g_A / d F_d of its source
    (`neural_sources`: the delay's last stage; the stages have none) by central differences
    of the forcing, in Sat's range, below and above it (the clip, and rounded corners)."""
    from btslip_jax.mechanics.legs import Leg

    lg = Leg(*(jnp.asarray(v) for v in (0.0, 0.95, 0.95, 1500.0, np.pi / 2, np.pi, 0.0)))
    for smooth in (0, 0.05):
        c = NMF(lags=lags, T=0.002, dP=0.003)
        c = eqx.tree_at(lambda c: (c.RF.stim_smooth, c.HAM.stim_smooth), c, (smooth, smooth))
        last = lags - 1
        assert jax.tree.leaves(c.neural_sources()) == [-1] * lags + [last, last]
        for F in (-100.0, 300.0, 1500.0, 2500.0, 4000.0):  # HAM's Sat: 1 above 2115 N
            z = c.state_from_leaves([jnp.asarray(v) for v in (*[F] * lags, 0.3, 0.4)])
            J = jax.tree.leaves(c.neural_coupling(lg, z, 1.0))
            d = 1e-3

            def g(v, z=z, c=c):
                return jax.tree.leaves(c.neural_forcing(
                    lg, z._replace(F_d=z.F_d[:-1] + (jnp.asarray(v),)), 1.0))

            fd = [(a - b) / (2 * d) for a, b in zip(g(F + d), g(F - d), strict=True)]
            np.testing.assert_allclose(J[lags:], fd[lags:], rtol=1e-6, atol=1e-9)
            assert all(float(j) == 0.0 for j in J[:lags])


def test_stimulation_slope_at_the_corners():
    """At Sat's corners the clip's slope is the one on the side of rising stimulation: G at
    stim_min (where a touchdown starts, F_d = 0), 0 at 1."""
    top = (1.0 - M.STIM0) / M.G
    assert float(M.stimulation_slope(0.0)) == M.G
    assert float(M.stimulation_slope(top)) == 0.0
    assert float(M.stimulation_slope(-1.0)) == 0.0
    for F in (0.0, top):
        up = (float(M.stimulation(F + 1e-3)) - float(M.stimulation(F))) / 1e-3
        np.testing.assert_allclose(float(M.stimulation_slope(F)), up, rtol=1e-6)


@eqx.filter_jit
def _force_grad_fv(m, A, phi_h, phid_h):
    """F, dF/d(phi_h, phid_h) and f_v at one point (compiled once per muscle: 300 examples)."""
    F, g = jax.value_and_grad(lambda p, v: m.force(A, p, v), argnums=(0, 1))(phi_h, phid_h)
    return F, g, m.force_velocity(m.velocity(phid_h))


@settings(max_examples=300, deadline=None)
@given(st.floats(-1e3, 1e3, allow_nan=False), st.floats(-1e3, 1e3, allow_nan=False),
       st.floats(0.0, 1.0))
def test_no_nan_over_whole_range(phi_h, phid_h, A):
    for m in (M, Muscle(phi_ref=HAM_PHI_REF, G=0.936 / 2000.0, sign=-1)):
        F, g, fv = _force_grad_fv(m, *map(jnp.asarray, (A, phi_h, phid_h)))
        assert np.isfinite(float(F)) and float(F) >= 0
        assert all(np.isfinite(float(x)) for x in g)
        assert 0.0 <= float(fv) <= m.N + (m.N - 1) / (7.56 * m.kappa) + 1e-12


def test_stimulation_rounded_corners():
    """stim_smooth = sigma rounds Sat's corners: within sigma ln 2 of the clip, smooth, and
    the clip again far from the corners."""
    sig = 1e-3
    Ms = eqx.tree_at(lambda m: m.stim_smooth, M, sig)
    F = np.linspace(-200.0, 4000.0, 4001)
    clip = np.asarray(jax.vmap(M.stimulation)(F))
    soft = np.asarray(jax.vmap(Ms.stimulation)(F))
    assert np.max(np.abs(soft - clip)) <= sig * math.log(2) + 1e-15
    np.testing.assert_allclose(float(Ms.stimulation(-1e4)), 0.01, atol=1e-15)
    np.testing.assert_allclose(float(Ms.stimulation(1e6)), 1.0, atol=1e-15)
    # the slope goes continuously from 0 to G across the lower corner (u = 0.01 at F = 0)
    slope = jax.vmap(jax.grad(Ms.stimulation))(jnp.asarray([-50.0, 0.0, 50.0]))
    np.testing.assert_allclose(np.asarray(slope), [0.0, M.G / 2, M.G], atol=1e-6 * M.G)


def test_clip_known_at_trace_time_equals_traced_zero():
    """A stim_smooth of a Python 0 (what `static_clips` makes of a concrete 0, for the engine
    and `exported_jit`) traces the clip alone; a traced 0 traces both forms and selects the
    clip: the same values and slopes, corners included. The engine's as_arrays keeps that 0
    and makes every other number an array."""
    from btslip_jax import nmf
    from btslip_jax.simulation.engine import as_arrays

    F = jnp.asarray([-300.0, -16.0, 0.0, 10.0, 500.0, 1586.0, 1600.0, 5000.0])
    traced_zero = eqx.tree_at(lambda m: m.stim_smooth, M, jnp.asarray(0.0))
    for fn in (jax.vmap, lambda f: jax.vmap(jax.grad(f))):
        np.testing.assert_array_equal(fn(M.stimulation)(F), fn(traced_zero.stimulation)(F))
    for model in (as_arrays(nmf()), as_arrays(nmf(stim_smooth=0.0))):  # a float, an array
        for m in (model.controller.RF, model.controller.HAM):
            assert type(m.stim_smooth) is int and m.stim_smooth == 0
            assert isinstance(m.G, jax.Array)
    rounded = as_arrays(nmf(stim_smooth=1e-3)).controller.HAM.stim_smooth
    assert isinstance(rounded, jax.Array) and float(rounded) == 1e-3
    seen = []  # a traced 0 stays traced (and differentiable)
    jax.jit(lambda s: seen.append(static_clips(eqx.tree_at(lambda m: m.stim_smooth, M, s))
                                  .stim_smooth) or s)(0.0)
    assert isinstance(seen[0], jax.core.Tracer)

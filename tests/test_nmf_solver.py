"""The engine's exponential lags (rk.TSIT5_LAGS): phi functions against quadrature, the step's
order and error estimate on stiff lags against exact and tight reference solutions (the engine
with it against `walk` at rtol 1e-10: tests/test_engine_nmf.py)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.flatten_util import ravel_pytree
from scipy.integrate import quad, solve_ivp

import btslip_jax as bj
from btslip_jax.simulation import lane, rk
from btslip_jax.simulation.dynamics import Phase, start_of_step, swing_foot_x, vector_field
from btslip_jax.simulation.phases import SINGLE_A, SINGLE_B, contact

S_SEED = np.array([1.0237, 1.0901, 0.0010, 1.5716, 0.0303])  # near the nmF gait


def test_phis_equal_quadrature():
    """phi_k(z) = int_0^1 e^(z (1 - s)) s^(k-1) / (k-1)! ds on both sides of PHI_SERIES."""
    from math import factorial

    z = np.array([0.0, -1e-3, -0.5, -1.999, -2.0, -3.0, -10.0, -200.0])
    got = np.asarray(rk.phis(jnp.asarray(z), 6))
    np.testing.assert_allclose(got[0], np.exp(z), rtol=1e-12)
    for k in range(1, 7):
        want = [quad(lambda s, zz=zz, k=k: np.exp(zz * (1 - s)) * s ** (k - 1)
                     / factorial(k - 1), 0, 1, epsabs=0, epsrel=1e-13, limit=200)[0]
                for zz in z]
        np.testing.assert_allclose(got[k], want, rtol=1e-11)


def test_phi_pairs_equal_quadrature():
    """phi_k[u, v] = int_0^1 phi_k'(v + s (u - v)) ds, phi_k'(z) = int_0^1 (1 - s) e^(z (1 -
    s)) s^(k-1) / (k-1)! ds, for equal, near and distinct nodes on both sides of PHI_SERIES."""
    from math import factorial

    def dphi(z, k):
        if k == 0:
            return np.exp(z)
        return quad(lambda s: (1 - s) * np.exp(z * (1 - s)) * s ** (k - 1) / factorial(k - 1),
                    0, 1, epsabs=0, epsrel=1e-13, limit=200)[0]

    pairs = [(0.0, 0.0), (-0.3, -0.3), (-0.5, -0.2), (-0.99, -1.01), (-1.0, -1.0), (-2.0, -2.0),
             (-3.0, -0.5), (-0.1, -5.0), (-20.0, -20.0), (-20.0, -19.9), (-200.0, -3.0),
             (-1e-3, -2e-3), (-1.001, 0.0)]
    for u, v in pairs:
        uu, vv = jnp.asarray(u), jnp.asarray(v)
        got = rk.phi_pairs(uu, vv, rk.phis(uu, 5), rk.phis(vv, 5))
        for k in range(6):
            want = quad(lambda s, k=k, u=u, v=v: dphi(v + s * (u - v), k), 0, 1, epsabs=0,
                        epsrel=1e-12, limit=200)[0]
            np.testing.assert_allclose(float(got[k]), want, rtol=1e-11, err_msg=(u, v, k))


def _coupled_problem(a, b, J, coupled=True):
    """q' = -q, z1' = a (q - z1), z2' = J z1 - b z2 (linear: y(t) = expm(M t) y0, an exact
    reference), with z2 coupled to its source z1 (`rk.Coupling`) or its forcing J z1
    interpolated."""
    from scipy.linalg import expm

    M = np.array([[-1.0, 0, 0], [a, -a, 0], [0, J, -b]])

    def f(t, y):
        return (-y[0], None)

    def forcing(t, q, z):
        return (a * q, J * z[0]), (-a * q, J * a * (q - z[0]))

    cp = rk.Coupling((-1, 0), lambda t, q, z: (jnp.zeros(()), jnp.asarray(J)))
    neural = rk.Neural(rates=(a, b), forcing=forcing, depth=2,
                       coupling=cp if coupled else None)

    def exact(t, y0):
        return expm(M * t) @ np.asarray(y0)

    return f, neural, exact


@pytest.mark.parametrize("b", [1000.0, 300.0])
def test_coupled_lag_follows_its_sources_transient(b):
    """A touchdown in small: z1 starts at rest behind a unit input (a 1 ms lag, transient
    e^(-t / 1 ms)) and z2 lags z1 (rate b: equal to z1's, and distinct). Coupled, one step of
    h = 5..40 ms puts z2 within 1e-8 of the exact solution (1.2e-9 at most: the transient
    integrated exactly; what is left is the cubic Hermite forcing of z1's lag) and is
    accepted; interpolated, the cubic cannot follow the transient, z2 is off by more than
    1e-3 (4e-2 at least) and the step is rejected."""
    a, J = 1000.0, 800.0
    y0 = (jnp.asarray(1.0), (jnp.asarray(0.0), jnp.asarray(0.0)))
    for coupled in (True, False):
        f, neural, exact = _coupled_problem(a, b, J, coupled)
        for h in (0.005, 0.01, 0.04):
            att = rk.attempt(rk.TSIT5_LAGS, f, neural, 0.0, y0, f(0.0, y0), h, 1e-6, 1e-8)
            want = exact(h, [1.0, 0.0, 0.0])
            err = abs(float(att.y1[1][1]) - want[2]) / abs(want[2])
            assert (float(att.err) < 1.0) == coupled, (h, float(att.err))
            if coupled:
                assert err < 1e-8, (h, err)
                mid = rk.dense(rk.TSIT5_LAGS, y0, att.k, h, 0.5, neural)
                np.testing.assert_allclose(float(mid[1][1]), exact(h / 2, [1.0, 0, 0])[2],
                                           rtol=1e-8)
            else:
                assert err > 1e-3, (h, err)


def _lag_problem(eps):
    """q' = -q, eps z' = q - z: z = (e^-t - e^(-t/eps)) / (1 - eps) from q = 1, z = 0; its
    `rk.Neural`: rate 1 / eps, forcing q / eps and its rate -q / eps."""
    def f(t, y):
        return (-y[0], (y[0] - y[1]) / eps)

    neural = rk.Neural(rates=jnp.ones(1) / eps, forcing=lambda t, q, z: (q / eps, -q / eps))

    def exact(t):
        return (jnp.exp(-t) * jnp.ones(1),
                (jnp.exp(-t) - jnp.exp(-t / eps)) / (1 - eps) * jnp.ones(1))

    return f, neural, exact


@pytest.mark.parametrize("eps, min_order", [(1e-3, 2.0), (0.5, 4.5)])
def test_lag_local_error_order(eps, min_order):
    """One step from the exact state at t = 0.1 s, h = 5 .. 40 ms: non-stiff (eps = 0.5 s),
    the error of z falls like h^5 or faster (cubic Hermite forcing of an exact lag); stiff
    (eps = 1 ms, h / eps = 5 .. 40), where the error is that of the quasi-steady limit, at
    most 1e-9 (z ~ 1) and still falling (exponential methods' order drops in the stiff
    regime, their error constant with it); the error estimate is within a factor 30 of the
    true error."""
    f, neural, exact = _lag_problem(eps)
    t0 = 0.1
    y0 = exact(t0)
    errs, ests = [], []
    for h in (0.04, 0.02, 0.01, 0.005):
        a = rk.attempt(rk.TSIT5_LAGS, f, neural, t0, y0, f(t0, y0), h, 1e-12, 1e-12)
        e = abs(float(a.y1[1][0] - exact(t0 + h)[1][0]))
        errs.append(e)
        ests.append(float(a.err) * (1e-12 + 1e-12 * abs(float(a.y1[1][0]))) * np.sqrt(2))
    orders = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert np.all(orders > min_order) and max(errs) < 1e-9, (errs, orders)
    ratio = np.array(ests) / np.array(errs)
    assert np.all((ratio > 1 / 30) & (ratio < 30)), ratio


def test_dense_output_ends_and_middle():
    f, neural, exact = _lag_problem(1e-3)
    y0 = exact(0.1)
    h = 0.01
    a = rk.attempt(rk.TSIT5_LAGS, f, neural, 0.1, y0, f(0.1, y0), h, 1e-6, 1e-8)
    for theta, want in ((0.0, y0), (1.0, a.y1)):
        got = rk.dense(rk.TSIT5_LAGS, y0, a.k, h, theta, neural)
        for g, w in zip(jax.tree.leaves(got), jax.tree.leaves(want), strict=True):
            np.testing.assert_allclose(g, w, rtol=1e-13, atol=1e-15)
    mid = rk.dense(rk.TSIT5_LAGS, y0, a.k, h, 0.5, neural)
    np.testing.assert_allclose(mid[1], exact(0.1 + h / 2)[1], rtol=1e-9)


@pytest.fixture(scope="module")
def nmf_stance():
    """(f, neural, y0, t0, reference) of nmF at 50 ms into single support from the gait
    seed; reference(t0, y0, t1): the state at t1 (`_reference`)."""
    model = bj.nmf()
    S = jnp.asarray(S_SEED)
    q, z = start_of_step(model.body, model.controller, S)
    zero = jnp.zeros(())
    ph = Phase(model.controller, (zero, swing_foot_x(model.body, q)), contact(SINGLE_A),
               (zero, zero))
    f, neural = lane._field(model, rk.TSIT5_LAGS, ph)  # dq alone: the step reads no dz
    reference = _reference(lambda t, y: vector_field(model.body, y, t, ph)[0], (q, z))
    return f, neural, reference(0.0, (q, z), 0.05), 0.05, reference


def _reference(f, like):
    """(t0, y0, t1) -> y(t1): scipy's DOP853 at rtol = atol = 1e-13 on f (y a pytree like
    `like`), an independent reference."""
    unravel = ravel_pytree(like)[1]
    rhs = jax.jit(lambda t, v: ravel_pytree(f(t, unravel(v)))[0])

    def solve(t0, y0, t1):
        sol = solve_ivp(lambda t, v: np.asarray(rhs(t, v)), (t0, t1),
                        np.asarray(ravel_pytree(y0)[0]), method="DOP853", rtol=1e-13,
                        atol=1e-13)
        assert sol.success, sol.message
        return unravel(jnp.asarray(sol.y[:, -1]))

    return solve


def test_nmf_step_against_tight_reference(nmf_stance):
    """nmF's 1 ms lags in stance: at h = 2 and 8 ms the step's error (max over components, in
    units of atol + rtol |y|, rtol 1e-6, atol 1e-8) is below 1e-2 and 1, where KenCarp5's is
    above 1 and 100 (docs/engine.md), and the error estimate is within a factor 30 of it."""
    f, neural, y0, t0, reference = nmf_stance
    f0 = f(t0, y0)
    for h, bound in ((0.002, 1e-2), (0.008, 1.0)):
        # op by op: compiled with the model as constants, XLA takes 40 s over it
        a = rk.attempt(rk.TSIT5_LAGS, f, neural, t0, y0, f0, h, 1e-6, 1e-8)
        ref = ravel_pytree(reference(t0, y0, t0 + h))[0]
        got = ravel_pytree(a.y1)[0]
        scale = 1e-8 + 1e-6 * np.maximum(np.abs(ref), np.abs(ravel_pytree(y0)[0]))
        err = np.max(np.abs(got - ref) / scale)
        assert err < bound, (h, err)
        assert err / 30 < float(a.err) < 30 * err, (h, err, float(a.err))


def test_lags_error_estimate_per_component(nmf_stance, monkeypatch):
    """nmF in stance, h = 4, 8 and 13 ms: the error estimate of the stance leg's delayed force
    and of each activation is within a factor 1.5 of its true error against the tight
    reference. An activation's estimate carries its source's defect through Sat (its own
    forcing's defect alone was 3-11 times below its true error here, docs/engine.md)."""
    f, neural, y0, t0, reference = nmf_stance
    seen = {}
    norm = rk.error_norm

    def capture(err, a, b, rtol, atol):
        seen["err"] = err
        return norm(err, a, b, rtol, atol)

    monkeypatch.setattr(rk, "error_norm", capture)
    for h in (0.004, 0.008, 0.013):
        a = rk.attempt(rk.TSIT5_LAGS, f, neural, t0, y0, f(t0, y0), h, 1e-6, 1e-8)
        ref = reference(t0, y0, t0 + h)[1][0]
        got, est = a.y1[1][0], seen["err"][1][0]
        for name in ("F_d", "A_RF", "A_HAM"):
            true = abs(float(np.ravel(getattr(got, name))[0])
                       - float(np.ravel(getattr(ref, name))[0]))
            ratio = abs(float(np.ravel(getattr(est, name))[0])) / true
            assert 1 / 1.5 < ratio < 1.5, (h, name, true, ratio)


def test_carried_errors_only_where_a_forcing_reads_them(nmf_stance, monkeypatch):
    """The carried corrections are computed only for the rates that a forcing reads
    (`rk._reads`): with one lag an activation reads the delayed force and nothing reads an
    activation; with 4 lags each delay stage reads the one before. The terms left out are
    exactly zero: the step and its error are those of every pair computed."""
    def reads(model):
        q, z = start_of_step(model.body, model.controller, jnp.asarray(S_SEED))
        zero = jnp.zeros(())
        ph = Phase(model.controller, (zero, swing_foot_x(model.body, q)), contact(SINGLE_A),
                   (zero, zero))
        neural = lane._field(model, rk.TSIT5_LAGS, ph)[1]
        fl = rk._flat(neural, z)
        return rk._reads(fl, lambda Z: neural.forcing(0.0, q, fl.tree.unflatten(Z))[0],
                         fl.tree.flatten_up_to(z))

    assert reads(bj.nmf()) == [[False, False], [True, False]]  # rates (lags / dP, 1 / T)
    assert reads(bj.nmf(lags=4, dP=0.02, T=0.01)) == [[True, False], [True, False]]
    f, neural, y0, t0, _ = nmf_stance
    steps = []
    for every in (False, True):
        if every:
            monkeypatch.setattr(rk, "_reads", lambda fl, fn, zs: [[True] * 2] * 2)
        a = rk.attempt(rk.TSIT5_LAGS, f, neural, t0, y0, f(t0, y0), 0.008, 1e-6, 1e-8)
        steps.append((np.asarray(ravel_pytree(a.y1)[0]), float(a.err)))
    np.testing.assert_array_equal(steps[0][0], steps[1][0])
    assert steps[0][1] == steps[1][1]


def test_tabled_step_equals_the_computed_one(nmf_stance):
    """A tabled method (`rk.tabled`: the lags' weights once per engine call at every step
    size of `rk.H_GRID`) takes the step that computes its weights, at grid sizes of 0.2 to
    13 ms (both sides of the phi series' switch, lam h = 1); off the grid its error is NaN
    (no weights), so a lane would fail loudly, not step with wrong weights."""
    f, neural, y0, t0, _ = nmf_stance
    tabled = rk.tabled(rk.TSIT5_LAGS, neural, t0, y0)
    assert tabled.lags.table.rows.shape[0] == len(rk.H_GRID)
    for h_wanted in (2e-4, 1e-3, 4e-3, 1.3e-2):
        h = rk.step_size(tabled, jnp.asarray(h_wanted), jnp.asarray(1.0))
        steps = [rk.attempt(m, f, neural, t0, y0, f(t0, y0), h, 1e-6, 1e-8)
                 for m in (rk.TSIT5_LAGS, tabled)]
        # the table is computed vectorized over the grid, the step's own weights in a
        # buffer: the same arithmetic, fused apart (last bits)
        np.testing.assert_allclose(ravel_pytree(steps[1].y1)[0], ravel_pytree(steps[0].y1)[0],
                                   rtol=1e-13, atol=1e-13)
        # the error norm (in units of the tolerance) is a defect, a difference of terms of
        # order |y| / (rtol |y|) = 1e6: its rounding is about 1e-10 whatever its size
        np.testing.assert_allclose(float(steps[1].err), float(steps[0].err), rtol=1e-9,
                                   atol=1e-8)
    off = rk.attempt(tabled, f, neural, t0, y0, f(t0, y0), jnp.asarray(4.1e-3), 1e-6, 1e-8)
    assert np.isnan(float(off.err))


def test_step_size_on_the_grid():
    """`rk.step_size`: without a table min(h, h_max); with one, the grid's size nearest to h
    in log (within half a grid step, 2.2 %), at most h_max when h_max is on the grid's
    range, the grid's ends outside it."""
    class Table:
        lags = rk.Lags((), table=object())

    rng = np.random.default_rng(3)
    h = 10.0 ** rng.uniform(-9, 0, 2000)
    h_max = 10.0 ** rng.uniform(-9, 0.5, 2000)
    plain = np.asarray(rk.step_size(rk.TSIT5_LAGS, jnp.asarray(h), jnp.asarray(h_max)))
    np.testing.assert_array_equal(plain, np.minimum(h, h_max))
    got = np.asarray(rk.step_size(Table, jnp.asarray(h), jnp.asarray(h_max)))
    assert np.all(np.isin(got, rk.H_GRID))
    assert np.all(got <= h_max)
    free = h < h_max / 1.05  # h_max far enough not to bind
    ratio = np.log2(got[free] / h[free]) * rk.H_PER_OCTAVE
    assert np.max(np.abs(ratio)) <= 0.5 + 1e-9
    capped = ~free & (h > h_max)
    assert np.all(got[capped] > h_max[capped] / 2 ** (1 / rk.H_PER_OCTAVE))
    ends = np.asarray(rk.step_size(Table, jnp.asarray([1e-15, 1.0, 100.0]),
                                   jnp.asarray([1.0, 1e-15, 100.0])))
    np.testing.assert_array_equal(ends, [rk.H_GRID[0], rk.H_GRID[0], rk.H_GRID[-1]])


def test_neural_depth_substitutions_suffice():
    """A stage's lags are solved by `neural_depth` substitutions (lags + 1 for nmF, 3 lags
    here): two more change no digit of the step, one fewer does. Sat is rounded (stim_smooth
    0.3), so that the activations' forcing less its coupling to the last delay stage
    (`rk.Coupling`) depends on that stage; in the clip's linear range it does not, and lags
    substitutions would do."""
    model = bj.nmf(lags=3, dP=0.006, stim_smooth=0.3)
    q, z = start_of_step(model.body, model.controller, jnp.asarray(S_SEED))
    zero = jnp.zeros(())
    ph = Phase(model.controller, (zero, swing_foot_x(model.body, q)), contact(SINGLE_A),
               (zero, zero))
    f, neural = lane._field(model, rk.TSIT5_LAGS, ph)
    assert neural.depth == 4
    za = z[0]  # the stance leg's delay stages behind a rising force, not at rest
    y0 = (q, (za._replace(F_d=tuple(s * F for s, F in zip((0.7, 0.8, 0.9), za.F_d,
                                                            strict=True))), z[1]))

    def z1(depth):
        a = rk.attempt(rk.TSIT5_LAGS, f, neural._replace(depth=depth), 0.0, y0, f(0.0, y0),
                       0.004, 1e-6, 1e-8)
        return ravel_pytree(a.y1[1])[0]

    exact = z1(4)
    np.testing.assert_array_equal(z1(6), exact)
    # relative per component: the activations (about 0.25) are 300 times smaller than F_d
    assert np.max(np.abs(z1(3) - exact) / np.maximum(np.abs(exact), 1e-3)) > 1e-9


def test_swing_leg_lags_do_not_limit_the_step():
    """The lags of a leg that has taken off drive no torque and the next section resets them,
    so their error does not count (`rk.Neural.live`): after take-off (phase 2, leg a in
    swing) with leg a decaying from 2500 N of delayed force, the step's error equals that of
    the same step with leg a at rest, where its lags are exact; counted, the transient's
    error would reject the step (HAM's stimulation falls through Sat's upper corner, a kink
    in its forcing; a transient within Sat's range its coupling integrates exactly,
    `rk.Coupling`). The step itself is unchanged. Before touchdown (phase 0)
    the swing leg b's lags are what its stance starts from: their error counts."""
    model = bj.nmf()
    ctrl = model.controller
    q, (stance, swing) = start_of_step(model.body, ctrl, jnp.asarray(S_SEED))
    zero = jnp.zeros(())
    F = jnp.asarray(2500.0)
    decaying = swing._replace(F_d=(F,), A_RF=ctrl.RF.stimulation(F),
                              A_HAM=ctrl.HAM.stimulation(F))

    def step(phase, y, live=True):
        foot = (zero, swing_foot_x(model.body, q))
        ph = Phase(ctrl, foot[::-1] if phase == SINGLE_B else foot, contact(phase),
                   (zero, zero))
        f, neural = lane._field(model, rk.TSIT5_LAGS, ph)
        return rk.attempt(rk.TSIT5_LAGS, f, neural if live else neural._replace(live=None),
                          0.0, y, f(0.0, y), 0.001, 1e-6, 1e-8)

    after = (q, (decaying, stance))
    live, counted = step(SINGLE_B, after), step(SINGLE_B, after, live=False)
    rest = step(SINGLE_B, (q, (swing, stance)), live=False)
    np.testing.assert_allclose(float(live.err), float(rest.err), rtol=1e-12)
    assert float(live.err) < 1.0 < float(counted.err), (float(live.err), float(counted.err))
    np.testing.assert_array_equal(ravel_pytree(live.y1)[0], ravel_pytree(counted.y1)[0])
    before = (q, (stance, decaying))
    assert float(step(SINGLE_A, before).err) == float(step(SINGLE_A, before, live=False).err)
    assert float(step(SINGLE_A, before).err) > 1.0

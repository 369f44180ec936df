"""Tests for docs/tuning.md: objective gradients against central differences, short
tune runs.

Gradient checks: forward-mode gradients (jax.jacfwd, fixed point by the implicit function
theorem) against central differences with step H = 1e-4 in theta (the unconstrained
parameters: log gains, i.e. 0.01 % of each gain), each difference evaluated with its own
fixed point (Newton to 5e-12, or to its noise floor below 1e-9) on a tight model (rtol 1e-10,
atol 1e-11). Integration noise ~1e-10 / H = 1e-6; truncation ~H^2: for the robustness
surrogate the relative error is 3e-4 at h = 1e-3, 2e-5 at 3e-4, 2e-7 at 1e-4, 1e-5 at 3e-5
(noise). Required agreement: 1e-4 relative (norm of the gradient difference).
All on quasi-static nmF (nmf(dynamics=False), ~10x cheaper than with activation dynamics).
The cold jit compile of each objective takes 1-5 min on a small CPU machine, so every gradient
test is marked slow (`pytest -m slow`); the default suite keeps the parametrisation and CLI
tests, and the implicit derivative of the fixed point is tested in test_fixed_point.py.
Sat's corners are rounded (stim_smooth 1e-3) so that second derivatives (the multipliers'
gradient) are accurate: see docs/tuning.md.
"""

import math

import jax

jax.config.update("jax_enable_x64", True)

import equinox as eqx  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import optax  # noqa: E402
import pytest  # noqa: E402

import btslip_jax as bj  # noqa: E402
from btslip_jax.analysis import tuning as T  # noqa: E402
from btslip_jax.simulation.walk import walk  # noqa: E402

DEG = math.pi / 180.0
H = 1e-4
GRAD_RTOL = 1e-4
# Pushes (phi deg, phid deg/s) of the coarse basin grid that end near d0 after 2 steps, so that
# every term of the robustness surrogate has a sizeable gradient.
PUSHES = np.array([[84.0, -10.9], [88.0, -45.3], [96.0, -79.7], [104.0, 6.3]]) * DEG
# The quasi-static nmF gait (Table 3 gains), a Newton start.
S_QS = np.array([1.0631409459, 1.0887928456, 0.0004209873, 1.5714075106, 0.0406724172])


def tight():
    return bj.nmf(dynamics=False, rtol=1e-10, atol=1e-11, stim_smooth=1e-3)


def central(obj, theta, S, h=H, key=None):
    """Central differences of the objective (or of aux[key]) by the same compiled function."""
    g = np.zeros(len(theta))
    for i in range(len(theta)):
        e = np.zeros(len(theta))
        e[i] = h
        vals = []
        for sgn in (1.0, -1.0):
            v, _, aux = T.value_and_grad(obj, np.asarray(theta) + sgn * e, S)
            T.check_aux(obj, aux)
            vals.append(v if key is None else float(aux[key]))
        g[i] = (vals[0] - vals[1]) / (2 * h)
    return g


def relerr(g, ref):
    return float(np.linalg.norm(np.asarray(g) - ref) / np.linalg.norm(ref))


# ---- cheap: parametrization, validation, CLI parser ------------------------------------------


def test_params_roundtrip():
    m = bj.nmf(dynamics=False)
    names = ("G_HAM", "G_RF", "STIM0", "phi_ref_HAM", "phi_ref_RF", "w")
    v = T.natural_values(m, names)
    np.testing.assert_allclose(v[:2], [0.936, 0.624], rtol=1e-12)
    th = T.to_theta(names, v)
    np.testing.assert_allclose(T.from_theta(names, th), v, rtol=1e-12)
    th2 = th.at[0].add(math.log(1.5)).at[3].add(0.01)
    m2 = T.apply_params(m, names, th2)
    np.testing.assert_allclose(m2.controller.gains()[0], 1.5 * 0.936, rtol=1e-12)
    np.testing.assert_allclose(m2.controller.HAM.phi_ref, m.controller.HAM.phi_ref + 0.01)
    np.testing.assert_allclose(T.natural_values(m2, names), T.from_theta(names, th2))


def test_gain_scale_param():
    m = bj.nmf(dynamics=False)
    th = T.to_theta(("G_scale",), T.natural_values(m, ("G_scale",)))
    np.testing.assert_allclose(th, [0.0], atol=1e-15)
    m2 = T.apply_params(m, ("G_scale",), th + math.log(1.5))
    np.testing.assert_allclose(m2.controller.gains(), 1.5 * np.array([0.936, 0.624]), rtol=1e-12)
    with pytest.raises(ValueError, match="same gains"):
        T.make_objective(m, "robustness", params=("G_scale", "G_HAM"))
    with pytest.raises(ValueError, match="repeat"):
        T.make_objective(m, "robustness", params=("STIM0", "STIM0"))


def test_validation():
    with pytest.raises(ValueError, match="nmF"):
        T.make_objective(bj.fmch(), "stability")
    with pytest.raises(ValueError, match="objective"):
        T.make_objective(bj.nmf(), "speed")
    with pytest.raises(ValueError, match="unknown parameters"):
        T.make_objective(bj.nmf(), "stability", params=("G_XYZ",))
    obj, _ = T.make_objective(bj.replace(bj.nmf(stim_smooth=1e-3), adjoint="reverse"),
                              "stability")
    assert obj.model.adjoint == "forward"


def test_push_sample_fixed():
    a, b = T.push_sample(32, 0), T.push_sample(32, 0)
    np.testing.assert_array_equal(a, b)
    assert a.shape == (32, 2) and len(np.unique(a, axis=0)) == 32


def test_cli_parses_tune():
    from btslip_jax.app.cli import build_parser

    args = build_parser().parse_args(
        ["tune", "--model", "nmf", "--objective", "energy", "--steps", "3", "--lr", "0.02",
         "--json", "--quasi-static"])
    assert (args.objective, args.steps, args.lr, args.json, args.quasi_static) == (
        "energy", 3, 0.02, True, True)
    assert args._command.name == "tune"


# ---- robustness (one compile, about 3 min, shared by both tests) ------------------------------


@pytest.fixture(scope="module")
def robust():
    obj, theta = T.make_objective(tight(), "robustness", pushes=PUSHES, n_steps=2)
    v, g, aux = T.value_and_grad(obj, theta, S_QS)
    T.check_aux(obj, aux)
    return obj, theta, v, g, aux


@pytest.mark.slow
def test_robustness_gradient_matches_central_differences(robust):
    obj, theta, v, g, aux = robust
    assert 0.05 < v < 0.95  # mid-range surrogate: sizeable gradients
    g_fd = central(obj, theta, aux["S_star"])
    assert np.linalg.norm(g) > 1e-2
    assert relerr(g, g_fd) < GRAD_RTOL, (g, g_fd)


@pytest.mark.slow
def test_tune_improves_robustness(robust):
    obj, _, v0, _, _ = robust
    _, h = T.tune(tight(), "robustness", steps=2, optimizer=optax.adam(2e-2), progress=False,
                  S0=S_QS, pushes=PUSHES, n_steps=2)
    assert h["stopped"] is None and len(h["objective"]) == 3
    assert h["objective"][0] == pytest.approx(v0, rel=1e-9)
    assert h["objective"][-1] > h["objective"][0]  # maximized


# ---- stability and energy (nested forward mode; slow compiles) --------------------------------


@pytest.mark.slow
def test_stability_gradient_matches_central_differences():
    """The multipliers' gradient needs second derivatives of P (nested jax.jacfwd); with Sat's
    corners rounded (stim_smooth, see docs/tuning.md) they match central differences."""
    obj, theta = T.make_objective(tight(), "stability")
    v, g, aux = T.value_and_grad(obj, theta, S_QS)
    T.check_aux(obj, aux)
    assert v == pytest.approx(1.022, abs=2e-3)  # the speed multiplier leads
    assert v == pytest.approx(aux["multipliers"][0])
    g_fd = central(obj, theta, aux["S_star"])
    assert relerr(g, g_fd) < GRAD_RTOL, (g, g_fd)
    _, h = T.tune(tight(), "stability", steps=2, progress=False, S0=aux["S_star"])
    assert h["objective"][-1] < h["objective"][0]


def test_stability_warns_with_clipped_sat():
    with pytest.warns(UserWarning, match="stim_smooth"):
        T.make_objective(bj.nmf(dynamics=False), "stability")


@pytest.mark.slow
def test_energy_gradient_matches_central_differences():
    """Hip energy per stride: first derivatives only (the stability penalty is inactive at
    rho_max = inf), so the 1e-4 bound holds."""
    obj, theta = T.make_objective(tight(), "energy")
    v, g, aux = T.value_and_grad(obj, theta, S_QS)
    T.check_aux(obj, aux)
    assert v == pytest.approx(float(aux["energy"]))
    g_fd = central(obj, theta, aux["S_star"])
    assert relerr(g, g_fd) < GRAD_RTOL, (g, g_fd)
    np.testing.assert_allclose(aux["grad_energy"], g, rtol=1e-12)
    _, h = T.tune(tight(), "energy", steps=2, progress=False, S0=aux["S_star"])
    assert h["objective"][-1] < h["objective"][0]
    assert max(h["rho"]) <= h["rho"][0] + 1e-6  # the stability constraint holds


@pytest.mark.slow
def test_fixed_point_derivative_matches_central_differences():
    obj, theta = T.make_objective(tight(), lambda model, S: S[0] + 10 * S[3],
                                  params=("G_HAM", "G_RF", "STIM0", "phi_ref_RF"))
    v, g, aux = T.value_and_grad(obj, theta, S_QS)
    g_fd = central(obj, theta, aux["S_star"])
    assert relerr(g, g_fd) < GRAD_RTOL, (g, g_fd)


@pytest.mark.slow
def test_reverse_mode_grad_through_walk():
    """jax.grad through a 2-step walk (events included) with adjoint="reverse" agrees with
    jax.jacfwd with the default forward adjoint."""
    m = bj.nmf(dynamics=False)
    U0 = m.controller.gains()

    def scalar(model, U):
        model = eqx.tree_at(lambda mo: mo.controller, model, model.controller.with_gains(U))
        w = walk(model, jnp.asarray(S_QS), 2, rule="survive")
        return w.S[-1, 0] + w.S[-1, 4] + jnp.sum(w.info.hip_energy)

    g_rev = jax.jit(jax.grad(lambda U: scalar(bj.replace(m, adjoint="reverse"), U)))(U0)
    g_fwd = jax.jit(jax.jacfwd(lambda U: scalar(m, U)))(U0)
    assert np.all(np.isfinite(g_rev))
    np.testing.assert_allclose(g_rev, g_fwd, rtol=1e-6)

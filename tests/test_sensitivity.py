"""multiplier_sensitivity: d|lambda_i|/dp of a gait's Floquet multipliers against central
differences of re-found gaits, the neutral multiplier of FMCH, a parameter that breaks FMCH's
speed family, the names of `parameters` through `replace`, and the bad inputs.

Each model kind compiles the second-order forward-mode Jacobian once (module-scoped fixtures;
later calls for other parameter values of the kind reuse it). That costs 1-2 minutes of the
suite's 2 cores per kind, so the tests that compute a sensitivity are slow (-m slow) for FMCH
and nmF alike; the default suite keeps the refusals made before any solve, and the first-order
implicit derivative and the Jacobians against finite differences (tests/test_fixed_point.py,
tests/test_linearize.py).
"""

import json

import numpy as np
import pytest
from conftest import NMF_S0

import btslip_jax as bj

# The reference: central differences of the moduli of gaits re-found at p +- h and p +- h/2,
# Richardson-extrapolated, (4 D(h/2) - D(h)) / 3, with h = 1e-3 |p|. Both sides rest on
# forward-mode tangents of the integration, which the step-size control does not watch: at rtol
# 1e-10 the derivatives themselves move by ~6e-6 relative between rtol 1e-10 and 1e-12 (FMCH, G),
# too close to the 1e-5 compared. At rtol 1e-12 (atol 1e-13; Newton's target 1e-11, the noise
# floor of the residual there is ~2e-12) the two sides agree to < 3e-7 relative for k_N, mu and
# G; a plain central difference would not do: its truncation error at h = 3e-4 |p| is 7e-6 (mu).
RTOL, TOL, REL_H = 1e-12, 1e-11, 1e-3
FMCH_S0 = np.array([1.0, 1.0905786, 0.0, np.pi / 2, 0.0183976])  # near the 1 m/s gait
FMCH_NAMES = ("k_N", "mu", "G")


@pytest.fixture(scope="module")
def fmch_case():
    model = bj.fmch(rtol=RTOL, atol=RTOL / 10)
    gait = bj.find_gait(model, 1.0, S0=FMCH_S0, tol=TOL)
    return model, gait, bj.multiplier_sensitivity(model, gait, names=FMCH_NAMES)


def central_difference(model, gait, name, speed):
    """d|lambda|/dp from gaits re-found from gait.S at p +- h, p +- h/2 (h = REL_H |p|),
    Richardson-extrapolated; the moduli by decreasing size."""
    p = bj.parameters(model)[name]

    def D(h):
        mods = [np.sort(np.abs(bj.find_gait(bj.replace(model, **{name: p + sign * h}), speed,
                                            S0=gait.S, tol=TOL).multipliers))[::-1]
                for sign in (1, -1)]
        return (mods[0] - mods[1]) / (2 * h)

    h = REL_H * abs(p)
    return (4 * D(h / 2) - D(h)) / 3


@pytest.mark.slow
def test_fmch_matches_central_differences(fmch_case):
    model, gait, sens = fmch_case
    assert sens.names == FMCH_NAMES and sens.neutral is not None and not sens.family_breaking
    np.testing.assert_allclose(np.abs(sens.multipliers), np.sort(np.abs(gait.multipliers))[::-1],
                               rtol=1e-8)
    live = [i for i in range(5) if i != sens.neutral]
    for k, name in enumerate(sens.names):
        fd = central_difference(model, gait, name, gait.S[0])
        d = sens.d_modulus[k]
        assert np.min(np.abs(d[live])) > 1e-3  # a derivative worth comparing in every column
        np.testing.assert_allclose(d[live], fd[live], rtol=1e-5, err_msg=name)
        # the neutral multiplier of the speed family stays 1: its derivative is integration
        # noise (at rtol 1e-12: < 3e-8 of the largest; at the default rtol 1e-8: ~1e-5)
        scale = np.max(np.abs(d[live]))
        assert abs(d[sens.neutral]) < 1e-6 * scale and abs(fd[sens.neutral]) < 1e-6 * scale
        np.testing.assert_allclose(sens.elasticity[k], sens.values[k] * d /
                                   np.abs(sens.multipliers))
    # a complex pair shares its modulus; its multipliers' derivatives are conjugate
    np.testing.assert_allclose(sens.d_multiplier[:, live[0]],
                               np.conj(sens.d_multiplier[:, live[1]]), rtol=1e-8)


@pytest.mark.slow
def test_fmch_phi_h0_breaks_the_speed_family(fmch_case):
    """Off phi_h0 = pi FMCH leans its trunk and selects its speed: no gait at 1 m/s persists,
    so the derivatives in phi_h0 are NaN (the default names: every parameter)."""
    model, gait, _ = fmch_case
    sens = bj.multiplier_sensitivity(model, gait)
    assert sens.names == tuple(bj.parameters(model))
    assert sens.family_breaking == ("phi_h0",)
    k = sens.names.index("phi_h0")
    assert np.all(np.isnan(sens.d_modulus[k])) and np.all(np.isnan(sens.d_multiplier[k]))
    rest = np.delete(sens.d_modulus, k, axis=0)
    live = np.delete(rest, sens.neutral, axis=1)
    assert np.all(np.isfinite(rest))
    assert np.all(np.abs(rest[:, sens.neutral]) < 1e-6 * np.max(np.abs(live), axis=1))
    with pytest.raises(RuntimeError):  # find_gait agrees: no gait at this speed
        bj.find_gait(bj.replace(model, phi_h0=np.pi + 1e-3), 1.0, S0=gait.S)
    table = sens.table(rows=4)
    assert len(table.splitlines()) == 5 + 1 + 1 + 4 and "phi_h0" in table  # listed, NaN
    d = json.loads(json.dumps(sens.to_dict(), allow_nan=False))
    assert d["names"] == list(sens.names) and d["d_modulus"][k] == [None] * 5
    assert d["multipliers"][sens.neutral][0] == pytest.approx(1.0, abs=1e-6)


def test_bad_names_refused_before_any_solve():
    """(No gait is needed: the names are checked first.)"""
    model = bj.fmch()
    with pytest.raises(ValueError, match=r"unknown parameters \['HAM_G'\].*valid names.*k_N"):
        bj.multiplier_sensitivity(model, None, names=("k_N", "HAM_G"))
    with pytest.raises(ValueError, match="repeated"):
        bj.multiplier_sensitivity(model, None, names=("k_N", "k_N"))


@pytest.mark.slow
def test_another_models_gait_refused(fmch_case):
    """The gait of another model (k_N 1 % higher): its residual is named."""
    model, gait, _ = fmch_case
    with pytest.raises(ValueError, match=r"not a fixed point of this model: residual .* > "):
        bj.multiplier_sensitivity(bj.replace(model, k_N=40.4), gait, names=FMCH_NAMES)


@pytest.mark.parametrize("factory", [bj.fmch, bj.nmf, bj.vpp_walker])
def test_parameter_names_round_trip_through_replace(factory):
    model = factory()
    params = bj.parameters(model)
    assert params and all(isinstance(v, float) for v in params.values())
    for k, (name, value) in enumerate(params.items()):
        new = value + 0.5 + 0.01 * k if value <= 0 else value * (1.01 + 1e-4 * k)
        if name.endswith(("stim_min", "STIM0", "rho")):
            new = 0.9 * value if value > 0 else 0.1  # inside [0, 1)
        if name.endswith(("v_max_rel", "c")):
            new = value * 1.01  # negative stays negative
        changed = bj.parameters(bj.replace(model, **{name: new}))
        assert changed[name] == pytest.approx(new, rel=1e-15), name
        assert {n: v for n, v in changed.items() if n != name} == \
            {n: v for n, v in params.items() if n != name}, name


# ---- nmF (its own compilation) ----------------------------------------------------------------

NMF_NAMES = ("HAM_G", "mu", "dP")


@pytest.fixture(scope="module")
def nmf_case():
    """nmF at rtol 1e-12 as FMCH above (there the Richardson differences agree with the
    derivatives to < 4e-7 relative; the clip of Sat, crossed in double support, does not show
    at this level). dP = 1 ms: h = 1 us, where the noise of the re-found multipliers is the
    larger error (3e-7; 9e-6 at h = 0.3 us)."""
    model = bj.nmf(rtol=RTOL, atol=RTOL / 10)
    gait = bj.find_gait(model, S0=NMF_S0, tol=TOL)
    return model, gait, bj.multiplier_sensitivity(model, gait, names=NMF_NAMES)


@pytest.mark.slow
def test_nmf_matches_central_differences(nmf_case):
    model, gait, sens = nmf_case
    assert sens.neutral is None and sens.leading == 0 and not sens.family_breaking
    for k, name in enumerate(sens.names):
        fd = central_difference(model, gait, name, gait.S[0])
        np.testing.assert_allclose(sens.d_modulus[k], fd, rtol=1e-5, err_msg=name)

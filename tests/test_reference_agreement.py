"""The JAX step map against the independent scipy reference (tests/reference.py).

Both implement docs/conventions.md from scratch and share no code; with tight tolerances on
both sides (JAX Tsit5 rtol 1e-11, reference DOP853 at its defaults rtol 1e-11 / atol 1e-12)
their section states must agree far below 1e-6. The walks here use `rule="survive"` only to
read the states; stability is tested elsewhere.
"""

import math

import jax.numpy as jnp
import numpy as np
import pytest
from conftest import traced
from reference import walk_ref

import btslip_jax as bj
from btslip_jax.simulation.walk import walk_jit

TOL = 1e-6  # absolute, every section-state component, step time and step length
N_STEPS = 10
COMPONENTS = ("xd", "y", "yd", "phi", "phid")

FMCH_STARTS = {
    # near the FMCH gait at 1 m/s (mid-stance CoM height 1.0905 m, trunk upright)
    "upright": (1.0, 1.0905, 0.0, math.pi / 2, 0.015),
    # trunk pitched 5 deg forward and rotating backward: exercises the hip torque
    "trunk_tilted": (1.0, 1.0905, 0.0, math.radians(85.0), 0.2),
    # 10 % faster: other step timing and angle of attack
    "faster": (1.1, 1.0905, 0.0, math.pi / 2, 0.015),
}
NMF_START = (1.0237, 1.0901, 0.001, 1.5716, 0.0303)
NMF_REF_PARAMS = {"phi_ref_HAM": 2 * math.pi - 3.246}  # the package's default HAM reading


@pytest.fixture(scope="module")
def fmch_model():
    return traced(bj.fmch(rtol=1e-11, atol=1e-12))


@pytest.fixture(scope="module")
def fmch_ref():
    """Reference walks of N_STEPS steps from each FMCH start (a few ms each)."""
    return {name: walk_ref(S0, N_STEPS, "fmch") for name, S0 in FMCH_STARTS.items()}


def _assert_states_close(S, S_ref, what):
    S, S_ref = np.atleast_2d(S), np.atleast_2d(S_ref)
    assert S.shape == S_ref.shape, what
    for j, name in enumerate(COMPONENTS):
        err = np.max(np.abs(S[:, j] - S_ref[:, j]))
        assert err < TOL, f"{what}: {name} differs by {err:.3g} from the reference"


def _assert_ref_walked(ref, steps=N_STEPS):
    # the comparison is only meaningful where the reference itself walked every step
    assert ref["cause"] == "none" and len(ref["step_time"]) == steps, ref["cause"]


@pytest.mark.parametrize("start", list(FMCH_STARTS))
def test_fmch_one_step(start, fmch_model, step_jit, fmch_ref):
    ref = fmch_ref[start]
    _assert_ref_walked(ref)
    S1, info = step_jit(fmch_model, jnp.asarray(FMCH_STARTS[start]))
    assert int(info.cause) == 0
    _assert_states_close(np.asarray(S1), ref["S"][1], f"FMCH {start}, one step")
    assert abs(float(info.step_time) - ref["step_time"][0]) < TOL
    assert abs(float(info.step_length) - ref["step_length"][0]) < TOL


@pytest.mark.parametrize("start", list(FMCH_STARTS))
def test_fmch_ten_steps(start, fmch_model, fmch_ref):
    ref = fmch_ref[start]
    _assert_ref_walked(ref)
    w = walk_jit(fmch_model, jnp.asarray(FMCH_STARTS[start]), N_STEPS, rule="survive")
    assert int(w.n_steps) == N_STEPS and int(w.cause) == 0
    _assert_states_close(np.asarray(w.S), ref["S"], f"FMCH {start}, {N_STEPS} steps")
    np.testing.assert_allclose(np.asarray(w.info.step_time), ref["step_time"], rtol=0, atol=TOL)
    np.testing.assert_allclose(np.asarray(w.info.step_length), ref["step_length"], rtol=0,
                               atol=TOL)
    # section times are the running sum of the reference's step times
    np.testing.assert_allclose(np.asarray(w.t_section)[1:], np.cumsum(ref["step_time"]), rtol=0,
                               atol=TOL)


def test_nmf_ten_steps():
    # reference ~0.3 s/step for nmF, JAX compile ~15 s: well under a minute in total
    ref = walk_ref(NMF_START, N_STEPS, "nmf", params=NMF_REF_PARAMS)
    _assert_ref_walked(ref)
    model = bj.nmf(rtol=1e-11, atol=1e-12)
    w = walk_jit(model, jnp.asarray(NMF_START), N_STEPS, rule="survive")
    assert int(w.n_steps) == N_STEPS and int(w.cause) == 0
    _assert_states_close(np.asarray(w.S), ref["S"], f"nmF, {N_STEPS} steps")
    np.testing.assert_allclose(np.asarray(w.info.step_time), ref["step_time"], rtol=0, atol=TOL)
    np.testing.assert_allclose(np.asarray(w.info.step_length), ref["step_length"], rtol=0,
                               atol=TOL)


# Perturbations of the FMCH gait whose new stance leg unloads a few ms before the hip reaches
# it: by the conventions a flight, and the reference (and the package at rtol 1e-11) say so. At the
# default rtol 1e-8 the flight and the section fall in one solver step, where diffrax reports
# the first condition of its event tuple (the section), not the earliest; the step must still
# be a flight, not a 'successful' step that ends with its stance leg longer than L0.
FLIGHT_STARTS = [
    (1.092789, 1.107583, -0.097711, 1.486247, 0.350554),
    (1.020922, 1.101180, 0.075839, 1.585178, -0.724382),
    (0.997756, 1.102668, -0.038986, 1.541397, 0.473510),
    (0.977161, 1.106394, -0.057429, 1.475680, 0.758839),
    (0.970335, 1.102199, -0.014920, 1.543818, 0.080298),
    (1.105959, 1.103484, 0.012489, 1.552386, 0.212749),
    (0.986858, 1.111464, 0.069304, 1.490895, 0.716528),
]

# Starts from which the walker walks one step (reference: 'none'; package at rtol 1e-11: no
# failure), touching down early in the first solver step (0.1 ms and 6.5 ms after the section).
WALKING_STARTS = [
    (1.3962, 1.0647, -0.0947, 1.4768, -0.4097),
    (1.3836, 1.0652, -0.0771, 1.6745, -0.1767),
]


def _first_step_causes(starts):
    """Cause of the first step from each start with the default model. walk_jit with the same
    arguments as test_gait's 50-step walk shares its compilation; only step 1 is read."""
    model = bj.fmch()
    out = []
    for S0 in starts:
        w = walk_jit(model, jnp.asarray(S0), 50, rule="settled")
        out.append(bj.CAUSES[int(w.info.cause[0])])
    return out


def test_flight_detected_at_default_tolerance():
    for S0 in FLIGHT_STARTS:
        assert walk_ref(S0, 1, "fmch")["cause"] == "flight"
    causes = _first_step_causes(FLIGHT_STARTS)
    assert causes == ["flight"] * len(FLIGHT_STARTS), causes


def test_no_spurious_solver_failure_at_default_tolerance():
    """Touchdown early in the first solver step: Newton from the end of the step did not
    converge ('solver'); the bracketed Illinois root finder (btslip_jax.simulation.roots) does."""
    for S0 in WALKING_STARTS:
        assert walk_ref(S0, 1, "fmch")["cause"] == "none"
    causes = _first_step_causes(WALKING_STARTS)
    assert causes == ["none"] * len(WALKING_STARTS), causes

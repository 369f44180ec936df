"""Bad input gives a clear ValueError (or TypeError for unknown names) naming the argument.

No test here simulates: a rejected input must be rejected before the first solve, and the
walk/step_map tests patch the simulation entry points so that reaching them fails at once
instead of compiling a walk.
"""

import math

import diffrax
import jax
import numpy as np
import pytest

import btslip_jax as bj
from btslip_jax.analysis.gait import find_gait
from btslip_jax.simulation.walk import is_stable, walk

NAN, INF = float("nan"), float("inf")


# ----------------------------------------------------------------------------- fmch()
@pytest.mark.parametrize(
    "kw, name",
    [
        ({"k_N": -1.0}, "k_N"),
        ({"k_N": 0.0}, "k_N"),
        ({"k_N": NAN}, "k_N"),
        ({"k_N": INF}, "k_N"),
        ({"m": 0.0}, "m"),
        ({"m": NAN}, "m"),
        ({"J": -4.6}, "J"),
        ({"L0": 0.0}, "L0"),
        ({"g": -9.81}, "g"),
        ({"r_h": -0.1}, "r_h"),
        ({"r_h": 0.5}, "r_h"),
        ({"r_h": NAN}, "r_h"),
        ({"mu": -0.1}, "mu"),
        ({"mu": 1.5}, "mu"),
        ({"mu": NAN}, "mu"),
        ({"G": -0.26}, "G"),
        ({"G": NAN}, "G"),
        ({"phi_h0": INF}, "phi_h0"),
        ({"rtol": 0.0}, "rtol"),
        ({"atol": -1e-9}, "atol"),
        ({"rtol": NAN}, "rtol"),
        ({"max_phase_time": 0.0}, "max_phase_time"),
        ({"max_steps": 0}, "max_steps"),
        ({"speed": -1.0}, "speed"),
        ({"adjoint": "backward"}, "adjoint"),
    ],
)
def test_fmch_rejects(kw, name):
    with pytest.raises(ValueError, match=rf"\b{name}\b"):
        bj.fmch(**kw)


def test_fmch_unknown_parameter():
    with pytest.raises(TypeError, match="k_n"):
        bj.fmch(k_n=40.0)


def test_fmch_accepts_boundary_values():
    # the open/closed ends of the documented ranges: G = 0 (free trunk), r_h = 0, mu in [0, 1]
    bj.fmch(G=0.0, r_h=0.0, mu=0.0)
    bj.fmch(mu=1.0)


# ----------------------------------------------------------------------------- nmf()
@pytest.mark.parametrize(
    "kw, name",
    [
        ({"k_N": -1.0}, "k_N"),
        ({"k_N": NAN}, "k_N"),
        ({"mu": 2.0}, "mu"),
        ({"T": 0.0}, "T"),
        ({"dP": -0.001}, "dP"),
        ({"T": NAN}, "T"),
        ({"HAM_w": 0.0}, "HAM_w"),
        ({"RF_w": -0.2}, "RF_w"),
        ({"w": -0.2}, "(RF|HAM)_w"),
        ({"RF_G": -1e-4}, "RF_G"),
        ({"HAM_G": NAN}, "HAM_G"),
        ({"HAM_phi_ref": NAN}, "HAM_phi_ref"),
        ({"RF_F_max": 0.0}, "RF_F_max"),
        ({"HAM_l_opt": -0.111}, "HAM_l_opt"),
        ({"RF_r0": 0.0}, "RF_r0"),
        ({"kappa": 0.0}, "(RF|HAM)_kappa"),
        ({"HAM_rho": -0.5}, "HAM_rho"),
        ({"rtol": -1.0}, "rtol"),
    ],
)
def test_nmf_rejects(kw, name):
    with pytest.raises(ValueError, match=rf"\b{name}\b"):
        bj.nmf(**kw)


@pytest.mark.parametrize("key", ["XYZ_w", "HAM_sign", "RF_bogus", "gain"])
def test_nmf_unknown_parameter(key):
    with pytest.raises(TypeError, match=key):
        bj.nmf(**{key: 1.0})


# ----------------------------------------------------------------------------- find_gait, rules
@pytest.mark.parametrize("speed", [0.0, -1.0, NAN, INF])
def test_find_gait_rejects_speed(speed):
    with pytest.raises(ValueError, match=r"\bspeed\b"):
        find_gait(bj.fmch(), speed=speed)


def test_walk_rejects_rule():
    with pytest.raises(ValueError, match=r"\brule\b"):
        walk(bj.fmch(), (1.0, 1.0905, 0.0, math.pi / 2, 0.015), 5, rule="bogus")


def test_is_stable_rejects_rule():
    with pytest.raises(ValueError, match=r"\brule\b"):
        is_stable(np.ones(6), 5, 5, rule="always")


# ----------------------------------------------------------------------------- section states
class SimulationStarted(Exception):
    """Raised by the patched solver entry points: the input got past validation."""


@pytest.fixture
def no_simulation(monkeypatch):
    def boom(*args, **kwargs):
        raise SimulationStarted

    monkeypatch.setattr(jax.lax, "scan", boom)
    monkeypatch.setattr(diffrax, "diffeqsolve", boom)


def _S0(**changes):
    S = {"xd": 1.0, "y": 1.0905, "yd": 0.0, "phi": math.pi / 2, "phid": 0.015}
    S.update(changes)
    return np.array(list(S.values()))


def test_valid_start_reaches_simulation(no_simulation):
    # control for the tests below: a good S0 passes validation and reaches the solver
    with pytest.raises(SimulationStarted):
        walk(bj.fmch(), _S0(), 5)
    with pytest.raises(SimulationStarted):
        bj.step_map(bj.fmch(), _S0())


BAD_PHI = [-0.1, 0.0, math.pi, math.pi + 0.1, 3 * math.pi / 2]


@pytest.mark.parametrize("phi", BAD_PHI)
def test_walk_rejects_trunk_angle(phi, no_simulation):
    with pytest.raises(ValueError, match="phi"):
        walk(bj.fmch(), _S0(phi=phi))


@pytest.mark.parametrize("phi", BAD_PHI)
def test_step_map_rejects_trunk_angle(phi, no_simulation):
    with pytest.raises(ValueError, match="phi"):
        bj.step_map(bj.fmch(), _S0(phi=phi))


def test_walk_rejects_nan_phi(no_simulation):
    with pytest.raises(ValueError, match="phi"):
        walk(bj.fmch(), _S0(phi=NAN))


@pytest.mark.parametrize("field", ["xd", "y", "yd", "phid"])
def test_walk_rejects_nan_state(field, no_simulation):
    with pytest.raises(ValueError, match=rf"S0|\b{field}\b"):
        walk(bj.fmch(), _S0(**{field: NAN}))

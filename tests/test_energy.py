"""Energy conservation without hip torque.

With G = 0 the hip exerts no torque, the legs are ideal massless springs that touch down and
take off at rest length (take-off at GRF_y = 0 means F_s = 0 when tau = 0), so the total
mechanical energy 0.5 m v^2 + 0.5 J phid^2 + m g y + springs is a constant of the motion. The
energy is computed here from the states alone (not with the package's Body.energy).

With the real trunk inertia J = 4.6 kg m^2 a free trunk topples within ten steps from every start
tried (phi 89..91 deg, phid -0.015..0.03 rad/s; the reference agrees for the start used here),
so the ten-step check uses J = 1e6, a trunk too heavy to topple in ten steps, and the real J is
checked over the steps that it does walk.
"""

import math

import jax.numpy as jnp
import numpy as np
import pytest
from conftest import traced
from reference import walk_ref

import btslip_jax as bj
from btslip_jax.simulation.walk import walk_jit

S0 = (1.0, 1.0905, 0.0, math.pi / 2, 0.015)
N_STEPS = 10
TOL_SECTION = 1e-8  # relative, at the sections
TOL_DENSE = 1e-7  # relative, along the dense trajectory


def body_params(model):
    b = model.body
    m, J, r_h, L0, g = (float(v) for v in (b.m, b.J, b.r_h, b.L0, b.g))
    k = float(b.k_N) * m * g / L0
    return m, J, r_h, L0, g, k


def section_energy(S, model):
    """Total mechanical energy (J) at mid-stance section states S[..., 5]; the stance leg is
    vertical there, so its length is the hip height y_h = y - r_h sin(phi)."""
    m, J, r_h, L0, g, k = body_params(model)
    xd, y, yd, phi, phid = np.moveaxis(np.asarray(S), -1, 0)
    l = y - r_h * np.sin(phi)
    return 0.5 * m * (xd**2 + yd**2) + 0.5 * J * phid**2 + m * g * y + 0.5 * k * (L0 - l) ** 2


def trajectory_energy(tr, model):
    """Total mechanical energy (J) at each dense sample: body state q plus the springs of the
    legs in contact, each of length |hip - (foot, 0)|."""
    m, J, r_h, L0, g, k = body_params(model)
    q, foot, contact = np.asarray(tr.q), np.asarray(tr.foot), np.asarray(tr.contact)
    x, y, phi, xd, yd, phid = q.T
    x_h, y_h = x - r_h * np.cos(phi), y - r_h * np.sin(phi)
    l = np.hypot(x_h[:, None] - foot, y_h[:, None])
    springs = 0.5 * k * np.sum(contact * (L0 - l) ** 2, axis=1)
    return 0.5 * m * (xd**2 + yd**2) + 0.5 * J * phid**2 + m * g * y + springs, springs


def rel_drift(E):
    return np.max(np.abs(E - E[0])) / abs(E[0])


@pytest.fixture(scope="module")
def heavy_trunk():
    return traced(bj.fmch(G=0.0, J=1e6, rtol=1e-11, atol=1e-12))


def test_section_energy_conserved_ten_steps(heavy_trunk):
    w = walk_jit(heavy_trunk, jnp.asarray(S0), N_STEPS, rule="survive")
    assert int(w.n_steps) == N_STEPS and int(w.cause) == 0
    E = section_energy(w.S, heavy_trunk)
    assert rel_drift(E) < TOL_SECTION, np.abs(E - E[0])


def test_section_energy_real_inertia():
    model = traced(bj.fmch(G=0.0, J=4.6, rtol=1e-11, atol=1e-12))
    w = walk_jit(model, jnp.asarray(S0), N_STEPS, rule="survive")
    n = int(w.n_steps)
    # the free trunk with the real inertia topples before ten steps; the reference agrees
    ref = walk_ref(S0, N_STEPS, "zero")
    assert n < N_STEPS and ref["cause"] == "trunk" and len(ref["step_time"]) == n
    assert n >= 3  # enough steps to make the check below mean something
    E = section_energy(np.asarray(w.S)[: n + 1], model)
    assert rel_drift(E) < TOL_SECTION, np.abs(E - E[0])


def test_energy_measure_sees_hip_work():
    """The same measure is not conserved once the hip torque works (FMCH, G = 0.26): the check
    above would catch a non-conservative force. Same compilation as the tests above."""
    model = traced(bj.fmch(rtol=1e-11, atol=1e-12))
    w = walk_jit(model, jnp.asarray(S0), N_STEPS, rule="survive")
    assert int(w.n_steps) == N_STEPS
    assert rel_drift(section_energy(w.S, model)) > 1e3 * TOL_SECTION


def test_dense_energy_conserved(heavy_trunk):
    n_per_phase = 30
    w = walk_jit(heavy_trunk, jnp.asarray(S0), 3, dense=n_per_phase, rule="survive")
    assert int(w.n_steps) == 3 and int(w.cause) == 0
    tr = w.trajectory
    assert np.asarray(tr.q).shape[0] == 3 * 3 * n_per_phase
    contact = np.asarray(tr.contact)
    # both single support (one leg loaded) and double support (two) are sampled
    assert set(np.unique(contact.sum(axis=1))) == {1.0, 2.0}
    assert np.all(np.asarray(tr.tau) == 0.0)
    E, springs = trajectory_energy(tr, heavy_trunk)
    # the energy really moves between its forms along the trajectory (the check has teeth)
    assert np.ptp(springs) > 1.0  # J
    assert rel_drift(E) < TOL_DENSE, np.max(np.abs(E - E[0]))
    # and the samples at the sections agree with the section formula
    np.testing.assert_allclose(E[0], section_energy(np.asarray(w.S)[0], heavy_trunk), rtol=1e-12)

"""The controller interface: a controller written against it alone (VirtualPivot) walks through
every part of the package, and the clock methods of Preflex.

Measured (vpp_walker(), pivot 0.35 m above the CoM, 1 m/s): multipliers 1.000, 0.962 (pair),
0.681 (pair); 50 steps stable from the gait; after a -30 deg/s push the trunk's swing per
stride decays from 4.7 to 1.9 deg over 16 strides (0.962 per step), without a fall.
"""

import jax.numpy as jnp
import numpy as np
import pytest

import btslip_jax as bj
from btslip_jax.mechanics.controllers import NO_STATE
from btslip_jax.mechanics.legs import Leg, grf


def a_leg(theta, phi, l=0.95, F_s=800.0):
    """A stance leg of length l (m) at leg angle theta under a trunk at angle phi (rad)."""
    return Leg(dx=jnp.asarray(l * np.cos(theta)), dy=jnp.asarray(l * np.sin(theta)),
               l=jnp.asarray(l), F_s=jnp.asarray(F_s), theta=jnp.asarray(theta),
               phi_h=jnp.asarray(phi - theta + np.pi), phid_h=jnp.asarray(0.0))


@pytest.mark.parametrize("theta, phi", [(1.3, 1.5), (1.9, 1.4), (1.57, 1.75), (1.2, 1.2)])
def test_grf_points_at_the_pivot(theta, phi):
    c = bj.VirtualPivot(r=0.45)
    lg = a_leg(theta, phi)
    fx, fy = grf(lg, c.torque(lg, NO_STATE, 0.0))
    V = np.array([lg.dx + c.r * np.cos(phi), lg.dy + c.r * np.sin(phi)])  # foot at the origin
    cross = float(V[0] * fy - V[1] * fx) / (np.hypot(fx, fy) * np.linalg.norm(V))
    assert abs(cross) < 1e-12  # the GRF line from the foot passes through V


def test_small_trunk_angles_are_fmch():
    """tau -> G F_s (pi - phi_h) with G = r l / (l + r) as the trunk lines up with the leg."""
    r, l = 0.45, 0.95
    c = bj.VirtualPivot(r=r)
    fmch = bj.FMCH(G=r * l / (l + r), phi_h0=np.pi)
    for delta in (1e-2, 1e-3):
        lg = a_leg(1.4, 1.4 + delta, l=l)
        tv, tf = float(c.torque(lg, NO_STATE, 0.0)), float(fmch.torque(lg, NO_STATE, 0.0))
        assert abs(tv / tf - 1) < 0.5 * delta  # the difference is O(delta)


@pytest.fixture(scope="module")
def vpp_gait():
    return bj.find_gait(bj.vpp_walker(), 1.0)


def test_vpp_walker_gait_linearize_walk(vpp_gait):
    model, g = bj.vpp_walker(), vpp_gait
    mods = np.abs(g.multipliers)
    assert g.residual < 1e-8 and abs(g.speed - 1) < 0.05
    assert abs(mods[0] - 1) < 1e-4 and np.all(mods[1:] < 0.99)  # neutral speed, like FMCH
    lin = bj.linearize(model, g)
    np.testing.assert_allclose(np.abs(lin.multipliers), mods, atol=1e-6)
    assert lin.B.shape == (5, 1)  # the one gain, the pivot distance r
    w = bj.walk_jit(model, jnp.asarray(g.S), 50)
    assert bool(w.stable) and int(w.n_steps) == 50


def test_vpp_walker_push(vpp_gait):
    p = bj.push(bj.vpp_walker(), vpp_gait, phid=-30 * bj.DEG, strides=20)
    # the trunk mode is weakly damped (0.962 per step): the swing decays, with no fall
    assert not p.fell and p.phi_range[3] > 3 and p.phi_range[-2] < 0.5 * p.phi_range[3]


@pytest.mark.slow
def test_vpp_walker_basin(vpp_gait):
    """(Slow: the engine compiles for this model kind, about 30 s; the default suite has
    FMCH's basins and nmF's engine walks.)"""
    b = bj.basin(bj.vpp_walker(), *bj.GRIDS["coarse"](), steps=20, gait=vpp_gait,
                 progress=False)
    stable = np.asarray(b.stable)
    assert 0 < stable.mean() < 1  # a basin with a border inside the coarse grid


def test_preflex_clocks():
    nmf = bj.nmf().controller
    table = jnp.linspace(0.0, 0.6, 5)
    acts = jnp.zeros((5, 2))
    timed = bj.Preflex(nmf=nmf, t_table=table, A_table=acts, t_mid=0.2, step_time=0.5)
    synced = bj.Preflex(nmf=nmf, t_table=table, A_table=acts, t_mid=0.2, step_time=0.5,
                        replay="touchdown")
    assert timed.section_clock() == synced.section_clock() == 0.2
    # on schedule a step later: the other leg's clock is this step's less the gait's step time
    assert timed.next_clock(0.2, 0.55, 0.21) == pytest.approx(0.25)
    assert synced.next_clock(0.2, 0.55, 0.21) == pytest.approx(0.21)
    assert timed.touchdown_clock(0.31, 0.2) == pytest.approx(0.3)
    # feed-forward: the replayed pattern ignores when the legs really land
    assert timed.next_clock(0.2, 0.55, 0.40) == timed.next_clock(0.2, 0.55, 0.21)
    assert timed.touchdown_clock(0.50, 0.2) == timed.touchdown_clock(0.31, 0.2)
    assert synced.touchdown_clock(0.31, 0.2) == pytest.approx(0.31)
    with pytest.raises(ValueError, match="replay"):
        bj.Preflex(nmf=nmf, t_table=table, A_table=acts, t_mid=0.2, step_time=0.5, replay="x")


def test_leading_leg_is_the_later_touchdown_of_a_double_support():
    from btslip_jax.mechanics.body import BodyState
    from btslip_jax.simulation.dynamics import Phase, forces

    body = bj.Body()
    q = BodyState(x=jnp.asarray(0.0), y=jnp.asarray(1.05), phi=jnp.asarray(np.pi / 2),
                  xd=jnp.asarray(1.0), yd=jnp.asarray(0.0), phid=jnp.asarray(0.0))
    ctrl = bj.FMCH()

    def leading(contact, td):
        ph = Phase(controller=ctrl, foot=(-0.2, 0.2), contact=contact, td=td)
        return [float(lg.leading) for lg in forces(body, q, (NO_STATE, NO_STATE), 0.5, ph)[0]]

    assert leading((1.0, 1.0), (0.1, 0.3)) == [0.0, 1.0]  # b touched down last: it leads
    assert leading((1.0, 1.0), (0.3, 0.1)) == [1.0, 0.0]
    assert leading((1.0, 0.0), (0.1, 0.3)) == [0.0, 0.0]  # single support: no front leg


def test_front_leg_readings():
    """'same' ignores which leg leads; 'arctan' shifts the leading leg's hip angle by pi (the
    literal tan^-1 of eq. 2.11), which puts its muscles off their force-length curve;
    'mirrored' gives the leading leg the negated torque of its mirror image."""
    from btslip_jax.mechanics.controllers.nmf import FRONT_READINGS, NMF

    lg = a_leg(1.9, 1.55)._replace(phid_h=jnp.asarray(0.3))
    front = lg._replace(leading=jnp.asarray(1.0))
    mirror = a_leg(np.pi - 1.9, np.pi - 1.55)._replace(phid_h=jnp.asarray(-0.3))
    A = (jnp.asarray(0.3), jnp.asarray(0.4))
    tau = {r: NMF(front=r).muscle_torque(front, *A) for r in FRONT_READINGS}
    rear = NMF().muscle_torque(lg, *A)
    assert float(tau["same"]) == float(rear) != 0.0
    for r in FRONT_READINGS:  # a leg that does not lead is read the same way by all
        assert float(NMF(front=r).muscle_torque(lg, *A)) == float(rear)
    assert float(NMF(front="mirrored").hip_angle(front)[0]) == pytest.approx(
        float(mirror.phi_h), abs=1e-12)
    assert float(tau["mirrored"]) == pytest.approx(-float(NMF().muscle_torque(mirror, *A)),
                                                   rel=1e-12)
    assert abs(float(tau["arctan"])) < 1e-3 * abs(float(rear))
    with pytest.raises(ValueError, match="front must be one of"):
        bj.nmf(front="back")

"""The virtual pivot point (btslip_jax.analysis.pivot): the least-squares line intersection,
the trunk frame and the centre of pressure on synthetic data, and the VPP of the FMCH gait.

FMCH at 1 m/s (G = 0.26 m/rad, the VPP geometry of a pivot r = 0.35 m above the hip, i.e.
0.25 m above the CoM) measured with vpp(fmch(), gait, 60): point (0.0000, 0.2532) m in the trunk
frame, spread (RMS distance of the total-GRF lines) 0.022 mm, max 0.042 mm; the per-leg fit
0.2541 m, spread 0.049 mm. The bounds below leave margins of about 5x on the spread.
"""

from types import SimpleNamespace

import numpy as np
import pytest

import btslip_jax as bj
from btslip_jax.analysis.pivot import force_lines, intersect, to_trunk_frame, vpp

# find_gait(fmch(), 1.0) (Newton residual < 1e-12); hard-coded so that this file does not spend
# its time budget on the gait search (test_gait.py tests find_gait itself).
FMCH_S = [1.0, 1.0905786432479139, -3.2434845495710765e-10, 1.5707963267944582,
          0.01839758218328642]


def lines_through(c, n, rng):
    """n random lines through the point c: origins Float[n 2], directions Float[n 2]."""
    ang = rng.uniform(0, np.pi, n)
    u = np.stack([np.cos(ang), np.sin(ang)], 1) * rng.uniform(0.5, 3, (n, 1))
    p = np.asarray(c) + rng.uniform(-2, 2, (n, 1)) * u
    return p, u


def test_intersection_exact():
    rng = np.random.default_rng(0)
    c0 = np.array([0.123, -0.456])
    p, u = lines_through(c0, 50, rng)
    for w in (None, rng.uniform(0.1, 5, 50)):
        c, spread, max_dist, d = intersect(p, u, w)
        np.testing.assert_allclose(c, c0, rtol=0, atol=1e-12)
        assert spread < 1e-12 and max_dist < 1e-12 and np.all(np.abs(d) < 1e-12)


def test_intersection_noise():
    rng = np.random.default_rng(1)
    c0 = np.array([0.0, 0.25])
    p, u = lines_through(c0, 400, rng)
    sigma = 0.01
    normal = np.stack([-u[:, 1], u[:, 0]], 1) / np.linalg.norm(u, axis=1, keepdims=True)
    noisy = p + sigma * rng.standard_normal((400, 1)) * normal  # shift each line sideways
    c, spread, max_dist, d = intersect(noisy, u)
    assert 0.5 * sigma < spread < 1.5 * sigma and max_dist >= spread
    assert np.linalg.norm(c - c0) < 0.005
    # the fit is the minimum: moving the point raises the RMS distance
    for step in ([1e-3, 0], [0, 1e-3], [-1e-3, 1e-3]):
        shifted = np.einsum("ij,ij->i", c + step - noisy, normal)
        assert np.sqrt(np.mean(shifted**2)) > spread


def test_parallel_lines_rejected():
    p = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]])
    u = np.array([[0.0, 1.0]] * 3)
    with pytest.raises(ValueError, match="parallel"):
        intersect(p, u)


def test_trunk_frame():
    phi = np.array([np.pi / 2, 1.3, 1.9])
    axis = np.stack([np.cos(phi), np.sin(phi)], 1)
    np.testing.assert_allclose(to_trunk_frame(axis, phi), [[0, 1]] * 3, atol=1e-15)
    fwd = np.stack([np.sin(phi), -np.cos(phi)], 1)  # the trunk's front (axis rotated -90 deg)
    np.testing.assert_allclose(to_trunk_frame(fwd, phi), [[1, 0]] * 3, atol=1e-15)


def test_cop_lines_meet_at_the_pivot():
    """Legs whose forces all aim at a trunk-fixed point: the total-force lines through the foot
    (single support) or the CoP (double support) meet there exactly, and so do the legs'."""
    rng = np.random.default_rng(2)
    n = 40
    pivot = np.array([0.03, 0.3])  # trunk frame, m
    x = np.linspace(0, 0.5, n)
    y = 1.08 + 0.01 * rng.standard_normal(n)
    phi = np.pi / 2 + 0.05 * rng.standard_normal(n)
    a = phi - np.pi / 2  # trunk frame -> world
    W = np.stack([x + np.cos(a) * pivot[0] - np.sin(a) * pivot[1],
                  y + np.sin(a) * pivot[0] + np.cos(a) * pivot[1]], 1)
    foot = np.stack([x - 0.15 + 0.05 * rng.standard_normal(n), x + 0.15], 1)
    contact = np.ones((n, 2))
    contact[: n // 3, 1] = 0  # single support on leg 0, then double support
    contact[-n // 4:, 0] = 0  # single support on leg 1
    scale = rng.uniform(500, 1200, (n, 2))
    grf = np.stack([W[:, None, 0] - foot, np.broadcast_to(W[:, None, 1], (n, 2))], 2)
    grf = grf * (scale * contact)[:, :, None]
    q = np.zeros((n, 6))
    q[:, 0], q[:, 1], q[:, 2] = x, y, phi
    tr = SimpleNamespace(t=np.linspace(0, 0.5, n), q=q, grf=grf, contact=contact,
                         foot=np.where(contact > 0, foot, -9.0))
    model = SimpleNamespace(body=bj.Body())
    lines = force_lines(model, tr)
    assert lines["double"].sum() > 0 and (~lines["double"]).sum() > 0
    c, spread, _, _ = intersect(lines["origins"], lines["directions"], lines["dt"])
    np.testing.assert_allclose(c, pivot, rtol=0, atol=1e-12)
    assert spread < 1e-12
    c_leg, _, _, _ = intersect(lines["leg_origins"], lines["leg_grf"])
    np.testing.assert_allclose(c_leg, pivot, rtol=0, atol=1e-12)


def test_fmch_vpp():
    v = vpp(bj.fmch(), np.asarray(FMCH_S), samples=30)
    assert v.height > 0  # above the CoM
    assert abs(v.height - 0.25) < 0.01  # G = 0.26: pivot 0.35 m above the hip
    assert abs(v.point[0]) < 1e-3  # on the trunk axis (symmetric, upright gait)
    assert v.spread < 1e-4 and v.max_dist < 2e-4  # measured 2.2e-5 m and 4.2e-5 m
    assert np.linalg.norm(v.leg_point - v.point) < 3e-3  # each leg aims at it too
    assert v.double.any() and (~v.double).any()
    assert np.isclose(v.weights.sum(), 1.0) and len(v.t) == len(v.origins) == len(v.grf)

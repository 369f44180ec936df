"""Stance-leg kinematics, hip angle and ground reaction force (eqs. 2.2, 2.5, 2.6, 2.11)."""

from typing import NamedTuple

import jax.numpy as jnp

from btslip_jax.mechanics import trig
from btslip_jax.mechanics.body import Body, BodyState


class Leg(NamedTuple):
    """Kinematics of one leg with its foot at (x_f, 0); each field a scalar (or batch).

    d = (dx, dy) is the foot->hip vector (m), l its length (m), F_s the axial spring force
    (N, positive in compression) and dF_s its rate (N/s, -k dl/dt), theta the leg angle
    (rad), phi_h the hip angle (phi - theta + pi, rad; docs/conventions.md) and phid_h its
    rate (rad/s). leading: 1 for the front leg of a double support (the later touchdown; set
    by `dynamics.forces`), else 0.
    """

    dx: jnp.ndarray
    dy: jnp.ndarray
    l: jnp.ndarray
    F_s: jnp.ndarray
    theta: jnp.ndarray
    phi_h: jnp.ndarray
    phid_h: jnp.ndarray
    leading: jnp.ndarray | float = 0.0
    dF_s: jnp.ndarray | float = 0.0


def leg(body: Body, q: BodyState, x_f) -> Leg:
    """Kinematics of a leg with its foot at x_f (m) for the body state q."""
    x_h, y_h = body.hip(q)
    xd_h, yd_h = body.hip_velocity(q)
    dx, dy = x_h - x_f, y_h
    l2 = dx * dx + dy * dy
    l = jnp.sqrt(l2)
    theta = trig.atan2(dy, dx)
    thetad = (dx * yd_h - dy * xd_h) / l2
    ld = (dx * xd_h + dy * yd_h) / l
    return Leg(
        dx=dx,
        dy=dy,
        l=l,
        F_s=body.k * (body.L0 - l),
        theta=theta,
        phi_h=q.phi - theta + jnp.pi,
        phid_h=q.phid - thetad,
        dF_s=-body.k * ld,
    )


def grf(lg: Leg, tau):
    """Ground reaction force of a stance leg (eq. 2.2 for a foot at x_f): (GRF_x, GRF_y), N."""
    inv_l = 1.0 / lg.l
    return (
        (lg.F_s * lg.dx + tau * lg.dy * inv_l) * inv_l,
        (lg.F_s * lg.dy - tau * lg.dx * inv_l) * inv_l,
    )

"""Stance-leg kinematics, hip angle and ground reaction force (eqs. 2.2, 2.5, 2.6, 2.11)."""

from typing import NamedTuple

import jax.numpy as jnp


class Leg(NamedTuple):
    """Kinematics of one leg with its foot at (x_f, 0); each field a scalar (or batch).

    d = (dx, dy) is the foot->hip vector (m), l its length (m), F_s the axial spring force
    (N, positive in compression), theta the leg angle (rad), phi_h the hip angle of MODEL.md
    (phi - theta + pi, rad) and phid_h its rate (rad/s).
    """

    dx: jnp.ndarray
    dy: jnp.ndarray
    l: jnp.ndarray
    F_s: jnp.ndarray
    theta: jnp.ndarray
    phi_h: jnp.ndarray
    phid_h: jnp.ndarray


def leg(body, q, x_f) -> Leg:
    """Kinematics of a leg with foot at x_f for the body state q = (x, y, phi, xd, yd, phid)."""
    x_h, y_h = body.hip(q)
    xd_h, yd_h = body.hip_velocity(q)
    dx, dy = x_h - x_f, y_h
    l = jnp.sqrt(dx**2 + dy**2)
    theta = jnp.arctan2(dy, dx)
    thetad = (dx * yd_h - dy * xd_h) / l**2
    return Leg(
        dx=dx,
        dy=dy,
        l=l,
        F_s=body.k * (body.L0 - l),
        theta=theta,
        phi_h=q[2] - theta + jnp.pi,
        phid_h=q[5] - thetad,
    )


def grf(lg: Leg, tau):
    """Ground reaction force of a stance leg (eq. 2.2 for a foot at x_f): (GRF_x, GRF_y), N."""
    return (
        lg.F_s * lg.dx / lg.l + tau * lg.dy / lg.l**2,
        lg.F_s * lg.dy / lg.l - tau * lg.dx / lg.l**2,
    )

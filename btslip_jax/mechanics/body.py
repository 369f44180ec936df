"""The BTSLIP body: a rigid trunk on two massless spring legs (paper §2.1.1, Table 2)."""

from typing import NamedTuple

import equinox as eqx
import jax.numpy as jnp

from btslip_jax.mechanics import trig
from btslip_jax.mechanics.checks import check_choice, check_field

VBLA_READINGS = {"raw": (False, False), "hip": (True, False), "unit": (False, True),
                 "unit_hip": (True, True)}
"""Body.vbla, the readings of eq. 2.14 by name: (the hip's velocity instead of the CoM's,
unit vectors instead of raw ones); docs/conventions.md."""


class BodyState(NamedTuple):
    """Mechanical state q = (x, y, phi, xd, yd, phid) of the trunk (paper §2.1.1).

    CoM position x, y (m), trunk angle phi counter-clockwise from +x (rad, upright pi/2) and
    their rates (m/s, rad/s). Each field is a scalar (or a batch of them): the simulator keeps
    one array per component, which XLA vectorizes far better than a stacked vector.
    """

    x: jnp.ndarray
    y: jnp.ndarray
    phi: jnp.ndarray
    xd: jnp.ndarray
    yd: jnp.ndarray
    phid: jnp.ndarray

    def stack(self):
        """Float[... 6] array of (x, y, phi, xd, yd, phid)."""
        return jnp.stack(self, axis=-1)


class Body(eqx.Module):
    """Mechanical parameters of the BTSLIP walker (paper Table 2); SI units.

    Every field is a differentiable leaf. Checked at construction (`checks`; a ValueError
    names the field): all finite, m, J, L0, g, k_N > 0, r_h in [0, 0.5) m, mu in [0, 1],
    vbla one of `VBLA_READINGS`. Traced values (inside jit, vmap, grad) are not checked.
    """

    m: float = 80.0  # trunk mass, kg, > 0
    J: float = 4.6  # trunk moment of inertia about the CoM, kg m^2, > 0
    r_h: float = 0.1  # hip to CoM distance, m, in [0, 0.5)
    L0: float = 1.0  # leg rest length, m, > 0
    g: float = 9.81  # gravitational acceleration, m/s^2, > 0
    mu: float = 0.34  # VBLA weighting (eq. 2.14), dimensionless, in [0, 1]
    k_N: float = 40.0  # normalized leg stiffness k L0 / (m g), dimensionless, > 0
    vbla: str = eqx.field(static=True, default="raw")  # reading of eq. 2.14, VBLA_READINGS

    def __check_init__(self):
        for name, unit in (("m", "kg"), ("J", "kg m^2"), ("L0", "m"), ("g", "m/s^2"),
                           ("k_N", "")):
            check_field("Body", name, getattr(self, name), 0.0, lo_open=True, unit=unit)
        check_field("Body", "r_h", self.r_h, 0.0, 0.5, hi_open=True, unit="m")
        check_field("Body", "mu", self.mu, 0.0, 1.0)
        check_choice("Body", "vbla", self.vbla, tuple(VBLA_READINGS))

    @property
    def k(self):
        """Leg stiffness k = k_N m g / L0, N/m."""
        return self.k_N * self.m * self.g / self.L0

    def hip(self, q: BodyState):
        """Hip position (eq. 2.1): (x_h, y_h), m."""
        s, c = trig.sincos(q.phi)
        return q.x - self.r_h * c, q.y - self.r_h * s

    def hip_velocity(self, q: BodyState):
        """Hip velocity (time derivative of eq. 2.1), m/s."""
        s, c = trig.sincos(q.phi)
        return q.xd + self.r_h * s * q.phid, q.yd - self.r_h * c * q.phid

    def attack_direction(self, q: BodyState):
        """(cos alpha, sin alpha) of the VBLA angle of attack (eq. 2.14) in the reading `vbla`.

        O = (1 - mu) V + mu G is the hip->foot direction of the swing leg and
        alpha = atan2(-O_y, O_x) (docs/conventions.md), with V the CoM velocity (m/s; "hip",
        "unit_hip": the hip's) and G = (0, -g) (m/s^2), both raw ("raw", "hip") or unit
        vectors ("unit", "unit_hip"); computed without trigonometry.
        """
        at_hip, unit = VBLA_READINGS[self.vbla]
        vx, vy = self.hip_velocity(q) if at_hip else (q.xd, q.yd)
        v = jnp.sqrt(vx * vx + vy * vy) if unit else 1.0
        gy = -1.0 if unit else -self.g
        ox = (1.0 - self.mu) * vx / v
        oy = (1.0 - self.mu) * vy / v + self.mu * gy
        norm = jnp.sqrt(ox * ox + oy * oy)
        return ox / norm, -oy / norm

    def attack_angle(self, q: BodyState):
        """VBLA angle of attack alpha (eq. 2.14), rad: about 79 deg at 1 m/s ("raw")."""
        c, s = self.attack_direction(q)
        return trig.atan2(s, c)

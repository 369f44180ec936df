"""VirtualPivot (VPP control): the hip torque that points the ground reaction force at a
virtual pivot point.

Maus H-M, Lipfert S W, Gross M, Rummel J, Seyfarth A (2010), "Upright human gait did not
provide a major mechanical challenge for walking", J. Theor. Biol. 264: 1029-1036. The pivot V
lies on the trunk axis, `r` above the hip (r = r_h + r_VPP for a pivot r_VPP above the CoM).

This controller is written against the controller interface only (`base`): it is the
template for a controller of your own. A stance leg's GRF (eq. 2.2) is
GRF = F_s u + (tau / l) n, with u = d / l along the leg (d = hip - foot) and n = (d_y, -d_x) / l
normal to it. It passes through V when it is parallel to e = V - foot = d + r (cos phi, sin phi),
i.e. when tau = F_s l (e . n) / (e . u). The trunk angle phi is phi_h + theta - pi (the hip
angle's definition). For small trunk angles this is FMCH with G = r l / (l + r).
"""

import equinox as eqx
import jax.numpy as jnp

from btslip_jax.mechanics import trig
from btslip_jax.mechanics.checks import check_field
from btslip_jax.mechanics.controllers.base import AbstractReflexFree, AbstractUnclocked
from btslip_jax.mechanics.legs import Leg


class VirtualPivot(AbstractReflexFree, AbstractUnclocked):
    """Virtual pivot point control: r, the pivot's distance above the hip along the trunk, m
    (default 0.45: 0.35 m above the CoM of Table 2's body, r_h = 0.1 m).

    r >= 0 (checked at construction, `checks`; traced values excepted): a pivot at or above
    the hip, as FMCH's G >= 0 (for small trunk angles G = r l / (l + r); r = 0 is the free
    trunk).
    """

    r: float = 0.45

    neutral_speed = True

    def __check_init__(self):
        check_field("VirtualPivot", "r", self.r, 0.0, unit="m")

    def torque(self, lg: Leg, z, t_stance):
        phi = lg.phi_h + lg.theta - jnp.pi
        s, c = trig.sincos(phi)
        ex = lg.dx + self.r * c
        ey = lg.dy + self.r * s
        along = ex * lg.dx + ey * lg.dy  # (e . u) l
        normal = ex * lg.dy - ey * lg.dx  # (e . n) l
        return lg.F_s * lg.l * normal / along

    def gains(self):
        """The per-step control input U = (r,)."""
        return jnp.stack([jnp.asarray(self.r, float)])

    def with_gains(self, U):
        return eqx.tree_at(lambda c: c.r, self, U[0])

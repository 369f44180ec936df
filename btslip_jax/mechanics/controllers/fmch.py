"""FMCH: the force modulated compliant hip (paper §2.2.2, eq. 2.15)."""

import math

import equinox as eqx
import jax.numpy as jnp

from btslip_jax.mechanics.checks import check_field
from btslip_jax.mechanics.controllers.base import AbstractReflexFree, AbstractUnclocked
from btslip_jax.mechanics.legs import Leg


class FMCH(AbstractReflexFree, AbstractUnclocked):
    """tau = G F_s (phi_h0 - phi_h) (eq. 2.15).

    G: normalized hip stiffness, m/rad, >= 0 (G = 0 is the free trunk; G < 0 would push the
    trunk away from phi_h0). phi_h0: hip rest angle, rad, finite. Checked at construction
    (`checks`), traced values excepted. The gaits form a family by speed (a Floquet
    multiplier of 1).
    """

    G: float = 0.26
    phi_h0: float = math.pi

    neutral_speed = True

    def __check_init__(self):
        check_field("FMCH", "G", self.G, 0.0, unit="m/rad")
        check_field("FMCH", "phi_h0", self.phi_h0, unit="rad")

    def torque(self, lg: Leg, z, t_stance):
        return self.G * lg.F_s * (self.phi_h0 - lg.phi_h)

    def gains(self):
        """The per-step control input U = (G,)."""
        return jnp.stack([jnp.asarray(self.G, float)])

    def with_gains(self, U):
        return eqx.tree_at(lambda c: c.G, self, U[0])

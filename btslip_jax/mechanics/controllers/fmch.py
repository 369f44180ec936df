"""FMCH: the force modulated compliant hip (paper §2.2.2, eq. 2.15)."""

import math

import equinox as eqx
import jax.numpy as jnp

from btslip_jax.mechanics.controllers.base import AbstractReflexFree, AbstractUnclocked
from btslip_jax.mechanics.legs import Leg


class FMCH(AbstractReflexFree, AbstractUnclocked):
    """tau = G F_s (phi_h0 - phi_h) (eq. 2.15).

    G: normalized hip stiffness, m/rad. phi_h0: hip rest angle, rad. G = 0 is the free trunk.
    The gaits form a family by speed (a Floquet multiplier of 1).
    """

    G: float = 0.26
    phi_h0: float = math.pi

    neutral_speed = True

    def torque(self, lg: Leg, z, t_stance):
        return self.G * lg.F_s * (self.phi_h0 - lg.phi_h)

    def gains(self):
        """The per-step control input U = (G,)."""
        return jnp.stack([jnp.asarray(self.G, float)])

    def with_gains(self, U):
        return eqx.tree_at(lambda c: c.G, self, U[0])

"""Hip controllers: FMCH (eq. 2.15), nmF (eqs. 2.7-2.13, 2.16) and preflex (§2.2.2).

A controller maps the kinematics of one stance leg, that leg's neural state and the time since
its touchdown to the hip torque tau (N m) that the leg exerts on the trunk (positive raises
phi). Neural states, where a controller has them, are per leg: a pytree of scalars; a
controller without them uses `NO_STATE`, an empty array (diffrax rejects empty pytrees).
"""

import math
from typing import NamedTuple

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from btslip_jax.mechanics.legs import Leg
from btslip_jax.mechanics.muscle import Muscle

NO_STATE = np.zeros((0,))
"""The neural state of a controller that has none."""


class FMCH(eqx.Module):
    """Force modulated compliant hip: tau = G F_s (phi_h0 - phi_h) (eq. 2.15).

    G: normalized hip stiffness, m/rad. phi_h0: hip rest angle, rad. G = 0 is the free trunk.
    """

    G: float = 0.26
    phi_h0: float = float(jnp.pi)

    def torque(self, lg: Leg, z, t_stance):
        return self.G * lg.F_s * (self.phi_h0 - lg.phi_h)

    def neural_rhs(self, lg: Leg, z, contact):
        return z

    def neural_rest(self, F_s):
        return NO_STATE

    def neural_implicit(self, lg: Leg, z_star, contact, dt):
        return z_star

    def gains(self):
        """The per-step control input U = (G,)."""
        return jnp.stack([jnp.asarray(self.G, float)])

    def with_gains(self, U):
        return eqx.tree_at(lambda c: c.G, self, U[0])


HAM_PHI_REF_TABLE3 = 3.246  # rad, Table 3 as printed
HAM_PHI_REF = 2 * math.pi - HAM_PHI_REF_TABLE3  # rad, the same angle read on the hip's other side


def _ham():
    return Muscle(phi_ref=HAM_PHI_REF, G=0.936 / 2000.0, sign=-1)


def _rf():
    return Muscle(phi_ref=3.291, G=0.624 / 2000.0, sign=1)


class NMFState(NamedTuple):
    """Neural state of one nmF leg: the delayed leg force F_d (N) and the activations."""

    F_d: jnp.ndarray
    A_RF: jnp.ndarray
    A_HAM: jnp.ndarray


class NMF(eqx.Module):
    """Neuromuscular FMCH: RF and HAM driven by positive leg-force feedback (eq. 2.16).

    Defaults are Table 3, except the HAM reference angle, read on the other side of the hip
    (2 pi - 3.246 rad; docs/model.md gives the reason and the evidence).
    Neural state per leg `NMFState(F_d, A_RF, A_HAM)`: the delayed leg force (N; the delay dP
    as a first-order lag) and the two activations (T dA/dt = Sat(STIM) - A).
    With `dynamics=False` the activation is quasi-static, A = Sat(STIM0 + G F_s), no states.
    T and dP in s.
    """

    RF: Muscle = eqx.field(default_factory=_rf)
    HAM: Muscle = eqx.field(default_factory=_ham)
    T: float = 0.001
    dP: float = 0.001
    dynamics: bool = eqx.field(static=True, default=True)

    def activations(self, lg: Leg, z):
        """(A_RF, A_HAM) of a stance leg."""
        if self.dynamics:
            return z.A_RF, z.A_HAM
        return self.RF.stimulation(lg.F_s), self.HAM.stimulation(lg.F_s)

    def muscle_torque(self, lg: Leg, A_RF, A_HAM):
        """tau = r0 (F_HAM - F_RF) (eqs. 2.12-2.13), N m."""
        F_rf = self.RF.force(A_RF, lg.phi_h, lg.phid_h)
        F_ham = self.HAM.force(A_HAM, lg.phi_h, lg.phid_h)
        return self.HAM.r0 * F_ham - self.RF.r0 * F_rf

    def torque(self, lg: Leg, z, t_stance):
        return self.muscle_torque(lg, *self.activations(lg, z))

    def neural_rhs(self, lg: Leg, z, contact):
        """dz/dt: dP dF_d/dt = F_s - F_d (swing leg: F_s = 0), T dA/dt = Sat(STIM) - A."""
        if not self.dynamics:
            return z
        return NMFState(
            F_d=(contact * lg.F_s - z.F_d) / self.dP,
            A_RF=(self.RF.stimulation(z.F_d) - z.A_RF) / self.T,
            A_HAM=(self.HAM.stimulation(z.F_d) - z.A_HAM) / self.T,
        )

    def neural_rest(self, F_s):
        """Quasi-steady neural state for a leg force F_s (0 for a swing leg)."""
        if not self.dynamics:
            return NO_STATE
        return NMFState(F_d=F_s, A_RF=self.RF.stimulation(F_s), A_HAM=self.HAM.stimulation(F_s))

    def neural_implicit(self, lg: Leg, z_star, contact, dt):
        """z with z = z_star + dt neural_rhs(lg, z, contact): an implicit-Euler step of the
        lags, solved in closed form (F_d first, then the activations it drives). The batched
        engine integrates the stiff 1 ms lags with it."""
        if not self.dynamics:
            return z_star
        F_d = (z_star.F_d + dt / self.dP * contact * lg.F_s) / (1.0 + dt / self.dP)
        a = dt / self.T
        return NMFState(F_d=F_d,
                        A_RF=(z_star.A_RF + a * self.RF.stimulation(F_d)) / (1.0 + a),
                        A_HAM=(z_star.A_HAM + a * self.HAM.stimulation(F_d)) / (1.0 + a))

    def gains(self):
        """The per-step control input U = (g_HAM, g_RF) = (G_HAM, G_RF) F_max, the gains of
        Table 3 in units of F_max (0.936, 0.624; dimensionless, as in the paper's Fig. 5c)."""
        return jnp.stack([jnp.asarray(self.HAM.G * self.HAM.F_max, float),
                          jnp.asarray(self.RF.G * self.RF.F_max, float)])

    def with_gains(self, U):
        return eqx.tree_at(lambda c: (c.HAM.G, c.RF.G), self,
                           (U[0] / self.HAM.F_max, U[1] / self.RF.F_max))


class Preflex(eqx.Module):
    """Feed-forward control: nmF activations of the steady gait replayed open-loop.

    t_table: Float[n] time since touchdown, s; A_table: Float[n 2] (A_RF, A_HAM) at those
    times, held at its last value after the recorded stance. No leg-force feedback.
    t_mid: time since touchdown of the stance leg at the gait's mid-stance section, s.
    """

    nmf: NMF
    t_table: jnp.ndarray
    A_table: jnp.ndarray
    t_mid: float

    def torque(self, lg: Leg, z, t_stance):
        A_rf = jnp.interp(t_stance, self.t_table, self.A_table[:, 0])
        A_ham = jnp.interp(t_stance, self.t_table, self.A_table[:, 1])
        return self.nmf.muscle_torque(lg, A_rf, A_ham)

    def neural_rhs(self, lg: Leg, z, contact):
        return z

    def neural_rest(self, F_s):
        return NO_STATE

    def neural_implicit(self, lg: Leg, z_star, contact, dt):
        return z_star

    def gains(self):
        return jnp.zeros((0,))

    def with_gains(self, U):
        return self

"""Hip controllers: FMCH (eq. 2.15), nmF (eqs. 2.7-2.13, 2.16) and preflex (§2.2.2).

A controller maps the kinematics of one stance leg, that leg's neural state and the time since
its touchdown to the hip torque tau (N m) that the leg exerts on the trunk (positive raises
phi). Neural states, where a controller has them, are per leg: Float[n_neural].
"""

import math

import equinox as eqx
import jax.numpy as jnp

from btslip_jax.legs import Leg
from btslip_jax.muscle import Muscle


class FMCH(eqx.Module):
    """Force modulated compliant hip: tau = G F_s (phi_h0 - phi_h) (eq. 2.15).

    G: normalized hip stiffness, m/rad. phi_h0: hip rest angle, rad. G = 0 is the free trunk.
    """

    G: float = 0.26
    phi_h0: float = float(jnp.pi)

    n_neural = 0

    def torque(self, lg: Leg, z, t_stance):
        return self.G * lg.F_s * (self.phi_h0 - lg.phi_h)

    def neural_rhs(self, lg: Leg, z, contact):
        return z

    def neural_rest(self, F_s):
        return jnp.zeros((0,))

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


class NMF(eqx.Module):
    """Neuromuscular FMCH: RF and HAM driven by positive leg-force feedback (eq. 2.16).

    Defaults are Table 3, except the HAM reference angle, read on the other side of the hip
    (2 pi - 3.246 rad; docs/model.md gives the reason and the evidence).
    Neural state per leg z = (F_d, A_RF, A_HAM): the delayed leg force (N; the delay dP as a
    first-order lag, MODEL.md) and the two activations (T dA/dt = Sat(STIM) - A).
    With `dynamics=False` the activation is quasi-static, A = Sat(STIM0 + G F_s), no states.
    T and dP in s.
    """

    RF: Muscle = eqx.field(default_factory=_rf)
    HAM: Muscle = eqx.field(default_factory=_ham)
    T: float = 0.001
    dP: float = 0.001
    dynamics: bool = eqx.field(static=True, default=True)

    @property
    def n_neural(self):
        return 3 if self.dynamics else 0

    def activations(self, lg: Leg, z):
        """(A_RF, A_HAM) of a stance leg."""
        if self.dynamics:
            return z[1], z[2]
        return self.RF.stimulation(lg.F_s), self.HAM.stimulation(lg.F_s)

    def muscle_torque(self, lg: Leg, A_RF, A_HAM):
        """tau = r0 (F_HAM - F_RF) (eqs. 2.12-2.13), N m."""
        F_rf = self.RF.force(A_RF, lg.phi_h, lg.phid_h)
        F_ham = self.HAM.force(A_HAM, lg.phi_h, lg.phid_h)
        return self.HAM.r0 * F_ham - self.RF.r0 * F_rf

    def torque(self, lg: Leg, z, t_stance):
        return self.muscle_torque(lg, *self.activations(lg, z))

    def neural_rhs(self, lg: Leg, z, contact):
        if not self.dynamics:
            return z
        F_d, A_rf, A_ham = z[0], z[1], z[2]
        return jnp.stack(
            [
                (contact * lg.F_s - F_d) / self.dP,
                (self.RF.stimulation(F_d) - A_rf) / self.T,
                (self.HAM.stimulation(F_d) - A_ham) / self.T,
            ]
        )

    def neural_rest(self, F_s):
        """Quasi-steady neural state for a leg force F_s (0 for a swing leg)."""
        if not self.dynamics:
            return jnp.zeros((0,))
        return jnp.stack([F_s, self.RF.stimulation(F_s), self.HAM.stimulation(F_s)])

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

    n_neural = 0

    def torque(self, lg: Leg, z, t_stance):
        A_rf = jnp.interp(t_stance, self.t_table, self.A_table[:, 0])
        A_ham = jnp.interp(t_stance, self.t_table, self.A_table[:, 1])
        return self.nmf.muscle_torque(lg, A_rf, A_ham)

    def neural_rhs(self, lg: Leg, z, contact):
        return z

    def neural_rest(self, F_s):
        return jnp.zeros((0,))

    def gains(self):
        return jnp.zeros((0,))

    def with_gains(self, U):
        return self

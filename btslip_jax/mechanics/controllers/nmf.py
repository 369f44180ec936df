"""nmF: the neuromuscular FMCH (paper §2.1.2, §2.2.2; eqs. 2.7-2.13, 2.16)."""

import math
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp

from btslip_jax.mechanics.checks import FieldError, check_choice, check_field
from btslip_jax.mechanics.controllers.base import NO_STATE, AbstractUnclocked
from btslip_jax.mechanics.legs import Leg
from btslip_jax.mechanics.muscle import F_MAX, Muscle

HAM_PHI_REF_TABLE3 = 3.246  # rad, Table 3 as printed
HAM_PHI_REF = 2 * math.pi - HAM_PHI_REF_TABLE3  # rad, the same angle read on the hip's other side
# The front leg of a double support (§2.1.2, "similar formulation can be found for the front
# leg"): "same", eqs. 2.10-2.11 with its own foot and the quadrant from the foot's position
# (the package's reading); "arctan", eq. 2.11's tan^-1(y_h / x_h) taken literally, which for
# a foot ahead of the hip is pi away; "mirrored", the mirror image of a rear leg about the
# trunk axis (hip angle 2 pi - phi_h, its rate and the torque negated).
FRONT_READINGS = ("same", "arctan", "mirrored")


def _ham():
    return Muscle(phi_ref=HAM_PHI_REF, G=0.936 / F_MAX, F_max=F_MAX, sign=-1)


def _rf():
    return Muscle(phi_ref=3.291, G=0.624 / F_MAX, F_max=F_MAX, sign=1)


class NMFState(NamedTuple):
    """Neural state of one nmF leg: the delayed leg force F_d (N), a tuple of the `lags`
    stages of the delay (the last one drives the reflex), and the two activations."""

    F_d: tuple
    A_RF: jnp.ndarray
    A_HAM: jnp.ndarray


class NMF(AbstractUnclocked):
    """Neuromuscular FMCH: RF and HAM driven by positive leg-force feedback (eq. 2.16).

    Defaults are Table 3, except the HAM reference angle, read on the other side of the hip
    (2 pi - 3.246 rad; docs/model.md gives the reason and the evidence).
    Neural state per leg `NMFState(F_d, A_RF, A_HAM)`: the delayed leg force (N) and the two
    activations (T dA/dt = Sat(STIM) - A). The delay dP is a chain of `lags` first-order lags
    of dP / lags each (1: the package's reading; lags -> infinity: the exact delay).
    With `dynamics=False` the activation is quasi-static, A = Sat(STIM0 + G F_s), no states.
    T and dP in s.

    Checked at construction (`checks`; a ValueError names the field; traced values are not
    checked): T, dP finite and > 0 s; lags an integer >= 1; dynamics True or False; front one
    of `FRONT_READINGS`; RF and HAM Muscles of sign +1 and -1 (each checks its own fields).
    """

    RF: Muscle = eqx.field(default_factory=_rf)
    HAM: Muscle = eqx.field(default_factory=_ham)
    T: float = 0.001
    dP: float = 0.001
    dynamics: bool = eqx.field(static=True, default=True)
    lags: int = eqx.field(static=True, default=1)
    front: str = eqx.field(static=True, default="same")

    def __check_init__(self):
        check_field("NMF", "T", self.T, 0.0, lo_open=True, unit="s")
        check_field("NMF", "dP", self.dP, 0.0, lo_open=True, unit="s")
        check_field("NMF", "lags", self.lags, 1, integer=True)
        check_choice("NMF", "dynamics", self.dynamics, (True, False))
        check_choice("NMF", "front", self.front, FRONT_READINGS)
        for name, sign in (("RF", 1), ("HAM", -1)):
            muscle = getattr(self, name)
            if isinstance(muscle, Muscle) and muscle.sign != sign:
                raise FieldError("NMF", f"{name}.sign", f"{sign:+d} (eq. 2.10)", muscle.sign)

    def hip_angle(self, lg: Leg):
        """(phi_h rad, phid_h rad/s, torque sign) that the leg's muscles see: §2.1.2 gives
        eqs. 2.10-2.11 for the single-support or rear leg and says a "similar formulation"
        holds for the front leg; `front` picks its reading (FRONT_READINGS)."""
        if self.front == "same":
            return lg.phi_h, lg.phid_h, 1.0
        lead = lg.leading
        if self.front == "arctan":
            return lg.phi_h + jnp.pi * lead, lg.phid_h, 1.0
        mirror = 1.0 - 2.0 * lead  # "mirrored"
        return (jnp.where(lead > 0, 2 * jnp.pi - lg.phi_h, lg.phi_h), mirror * lg.phid_h,
                mirror)

    def activations(self, lg: Leg, z):
        """(A_RF, A_HAM) of a stance leg."""
        if self.dynamics:
            return z.A_RF, z.A_HAM
        return self.RF.stimulation(lg.F_s), self.HAM.stimulation(lg.F_s)

    def muscle_torque(self, lg: Leg, A_RF, A_HAM):
        """tau = r0 (F_HAM - F_RF) (eqs. 2.12-2.13) at the hip angle `hip_angle`, N m."""
        phi_h, phid_h, sign = self.hip_angle(lg)
        F_rf = self.RF.force(A_RF, phi_h, phid_h)
        F_ham = self.HAM.force(A_HAM, phi_h, phid_h)
        return sign * (self.HAM.r0 * F_ham - self.RF.r0 * F_rf)

    def torque(self, lg: Leg, z, t_stance):
        return self.muscle_torque(lg, *self.activations(lg, z))

    def neural_rates(self):
        """lam (1/s): lags / dP for each stage of the delay, 1 / T for the activations."""
        if not self.dynamics:
            return NO_STATE
        rate, inv_T = self.lags / self.dP, 1.0 / self.T  # one object per distinct rate
        return NMFState(F_d=(rate,) * self.lags, A_RF=inv_T, A_HAM=inv_T)

    def neural_depth(self):
        """lags + 1: the delay's stages in a chain from the leg force, then the activations
        (each from the last stage)."""
        return self.lags + 1

    def neural_forcing(self, lg: Leg, z, contact):
        """g of dz/dt = g - lam z: (dP / lags) dF_1/dt = F_s - F_1 (swing leg: F_s = 0), each
        stage lags the one before, and T dA/dt = Sat(STIM0 + G F_lags) - A."""
        if not self.dynamics:
            return z
        rate = self.lags / self.dP
        inputs = (contact * lg.F_s,) + z.F_d[:-1]
        return NMFState(F_d=tuple(rate * u for u in inputs),
                        A_RF=self.RF.stimulation(z.F_d[-1]) / self.T,
                        A_HAM=self.HAM.stimulation(z.F_d[-1]) / self.T)

    def neural_sources(self):
        """Each activation's forcing Sat(STIM0 + G F_d) / T is linear in the delay's last
        stage where Sat is (eq. 2.16): that stage is its source. The delay's stages have
        none (each one's forcing, rate F_(k-1), stays interpolated)."""
        if not self.dynamics:
            return NO_STATE
        last = self.lags - 1
        return NMFState(F_d=(-1,) * self.lags, A_RF=last, A_HAM=last)

    def neural_coupling(self, lg: Leg, z, contact):
        """J = G Sat'(STIM0 + G F_d) / T of each activation (1/(N s)), Sat' taken on the
        side of rising stimulation (`Muscle.stimulation_slope`)."""
        if not self.dynamics:
            return z
        F = z.F_d[-1]
        return NMFState(F_d=tuple(jnp.zeros_like(F) for _ in z.F_d),
                        A_RF=self.RF.stimulation_slope(F) / self.T,
                        A_HAM=self.HAM.stimulation_slope(F) / self.T)

    def neural_rest(self, F_s):
        """Quasi-steady neural state for a leg force F_s (0 for a swing leg)."""
        if not self.dynamics:
            return NO_STATE
        return NMFState(F_d=(F_s,) * self.lags, A_RF=self.RF.stimulation(F_s),
                        A_HAM=self.HAM.stimulation(F_s))

    def state_from_leaves(self, leaves):
        """The neural state from its leaves in order (e.g. a row of `Trajectory.z`)."""
        return jax.tree.unflatten(jax.tree.structure(self.neural_rest(0.0)), list(leaves))

    def gains(self):
        """The per-step control input U = (g_HAM, g_RF) = (G_HAM, G_RF) F_max, the gains of
        Table 3 in units of F_max (0.936, 0.624; dimensionless, as in the paper's Fig. 5c)."""
        return jnp.stack([jnp.asarray(self.HAM.G * self.HAM.F_max, float),
                          jnp.asarray(self.RF.G * self.RF.F_max, float)])

    def with_gains(self, U):
        return eqx.tree_at(lambda c: (c.HAM.G, c.RF.G), self,
                           (U[0] / self.HAM.F_max, U[1] / self.RF.F_max))

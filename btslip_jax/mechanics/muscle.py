"""Hill-type contractile element of the hip muscles (paper §2.1.2, eqs. 2.7-2.13, Table 3).

Only the CE of each muscle-tendon unit is modelled (no tendon): the CE length is the MTU length.
"""

import math

import equinox as eqx
import jax
import jax.numpy as jnp

from btslip_jax.mechanics import trig
from btslip_jax.mechanics.checks import check_choice, check_field, concrete

F_MAX = 2000.0
"""N: Table 3's maximum isometric force of RF and HAM (the unit of the reflex gains U)."""


class Muscle(eqx.Module):
    """One hip muscle (RF or HAM) with its reflex (eq. 2.16); SI units, angles in rad.

    `sign` is +1 for a muscle that lengthens with hip extension (RF) and -1 for one that
    shortens (HAM), as in eq. 2.10. It is static (not differentiated).

    Checked at construction (`checks`; a ValueError names the field and its range), every
    field finite and: L_mtu0, r0, F_max, l_opt, w, kappa > 0; v_max_rel < 0 and c < 0 (f_v's
    shortening branch and f_l's bell need them); G >= 0 (the reflex is excitatory, eq. 2.16);
    N >= 1 (eccentric enhancement, no depression); rho in (0, 1]; STIM0 in [0, 1];
    stim_smooth >= 0; stim_min in [0, 1); phi_ref any finite angle; sign +1 or -1. Traced
    values (inside jit, vmap, grad) are not checked.
    """

    phi_ref: float  # reference hip angle of eq. 2.10, rad, finite
    G: float  # reflex gain on the leg force, 1/N, >= 0
    L_mtu0: float = 0.11  # MTU reference length, m, > 0
    r0: float = 0.1  # constant moment arm, m, > 0
    F_max: float = F_MAX  # maximum isometric force, N, > 0
    l_opt: float = 0.111  # optimum CE length, m, > 0
    v_max_rel: float = -12.0  # maximum shortening velocity, l_opt/s, < 0 (shortening)
    STIM0: float = 0.01  # stimulation bias, dimensionless, in [0, 1]
    w: float = 0.2  # width of the force-length bell, dimensionless, > 0
    c: float = math.log(0.05)  # force-length constant, dimensionless, < 0
    N: float = 1.5  # eccentric force enhancement, dimensionless, >= 1
    kappa: float = 5.0  # curvature constant, dimensionless, > 0
    rho: float = 0.5  # pennation factor, dimensionless, in (0, 1]
    stim_smooth: float = 0.0  # width of Sat's smoothing (eq. 2.16), >= 0 (0: a clip)
    stim_min: float = 0.01  # lower bound of Sat (eq. 2.16; the paper gives none), in [0, 1)
    sign: int = eqx.field(static=True, default=1)

    def __check_init__(self):
        check_field("Muscle", "phi_ref", self.phi_ref, unit="rad")
        check_field("Muscle", "G", self.G, 0.0, unit="1/N")
        for name, unit in (("L_mtu0", "m"), ("r0", "m"), ("F_max", "N"), ("l_opt", "m"),
                           ("w", ""), ("kappa", "")):
            check_field("Muscle", name, getattr(self, name), 0.0, lo_open=True, unit=unit)
        check_field("Muscle", "v_max_rel", self.v_max_rel, hi=0.0, hi_open=True, unit="l_opt/s")
        check_field("Muscle", "c", self.c, hi=0.0, hi_open=True)
        check_field("Muscle", "N", self.N, 1.0)
        check_field("Muscle", "rho", self.rho, 0.0, 1.0, lo_open=True)
        check_field("Muscle", "STIM0", self.STIM0, 0.0, 1.0)
        check_field("Muscle", "stim_smooth", self.stim_smooth, 0.0)
        check_field("Muscle", "stim_min", self.stim_min, 0.0, 1.0, hi_open=True)
        check_choice("Muscle", "sign", self.sign, (1, -1))

    @property
    def v_max(self):
        """Maximum shortening velocity, m/s (negative)."""
        return self.v_max_rel * self.l_opt

    def length(self, phi_h):
        """CE length from the hip angle (eq. 2.10), m."""
        return self.L_mtu0 + self.sign * self.rho * self.r0 * (phi_h - self.phi_ref)

    def velocity(self, phid_h):
        """CE velocity from the hip angular velocity, m/s (negative: shortening)."""
        return self.sign * self.rho * self.r0 * phid_h

    def force_length(self, l):
        """f_l (eq. 2.8): 1 at l_opt, exp(c) = 0.05 at |l - l_opt| = w l_opt; dimensionless."""
        return jnp.exp(self.c * jnp.abs((l - self.l_opt) / (self.l_opt * self.w)) ** 3)

    def force_velocity(self, v):
        """f_v (eq. 2.9), both branches, continuous at v = 0; dimensionless, >= 0.

        Each branch is evaluated on its own half-line only, so neither its value nor its
        gradient can be NaN where the other branch applies.
        """
        vs = jnp.minimum(v, 0.0)  # shortening half-line
        vl = jnp.maximum(v, 0.0)  # lengthening half-line
        short = (self.v_max - vs) / (self.v_max + self.kappa * vs)
        long = self.N + (self.N - 1.0) * (self.v_max + vl) / (7.56 * self.kappa * vl - self.v_max)
        return jnp.where(v < 0.0, jnp.maximum(short, 0.0), long)

    def force(self, A, phi_h, phid_h):
        """CE force F = A F_max f_l f_v (eq. 2.7), N."""
        l = self.length(phi_h)
        return A * self.F_max * self.force_length(l) * self.force_velocity(self.velocity(phid_h))

    def stimulation(self, F_leg):
        """Saturated stimulation Sat(STIM0 + G F_leg) (eq. 2.16), in [stim_min, 1].

        Sat is a clip, whose corner is crossed in double support when the trailing leg's spring
        goes into tension (F_leg < 0) before take-off; the solver's forward-mode Jacobians then
        jump by about 1e-5 relative between nearby states (its step-size control sees the state,
        not the tangent). With `stim_smooth` = sigma > 0 (an extension, not in the paper) the
        corners are rounded, lo + sigma softplus((u - lo) / sigma) - sigma softplus((u - hi) /
        sigma), which differs from the clip by at most sigma ln 2 (docs/model.md).
        """
        lo, hi = self.stim_min, 1.0
        u = self.STIM0 + self.G * F_leg
        return self._rounded(jnp.clip(u, lo, hi), lambda sg: lo + sg * (
            trig.softplus((u - lo) / sg) - trig.softplus((u - hi) / sg)))

    def stimulation_slope(self, F_leg):
        """d Sat(STIM0 + G F_leg) / d F_leg (1/N): G inside the clip's range, its corners
        taken on the side of rising stimulation (G at stim_min, 0 at 1), 0 outside; with
        `stim_smooth` > 0 the rounded form's derivative."""
        lo, hi = self.stim_min, 1.0
        u = self.STIM0 + self.G * F_leg
        return self._rounded(jnp.where((u >= lo) & (u < hi), self.G, 0.0), lambda sg: self.G * (
            jax.nn.sigmoid((u - lo) / sg) - jax.nn.sigmoid((u - hi) / sg)))

    def _rounded(self, clip, soft):
        """Sat's clip form, or with `stim_smooth` sigma > 0 its rounded form soft(sigma):
        the clip alone where sigma is a concrete 0 (`static_clips`), else both and a select
        on sigma (traced)."""
        if isinstance(self.stim_smooth, float | int) and self.stim_smooth == 0:
            return clip
        sigma = jnp.asarray(self.stim_smooth, float)
        return jnp.where(sigma > 0, soft(jnp.where(sigma > 0, sigma, 1.0)), clip)


def static_clips(tree):
    """tree with the `stim_smooth` of each Muscle in it that is a concrete 0 (a number or a
    0-d array) made the Python int 0, which the package's compiled entry points keep static
    (`exported_jit` bakes ints in; the engine's `as_arrays` keeps them): Sat is then traced as
    the clip alone (`Muscle.stimulation`), not as both forms and a select (docs/engine.md,
    "Sat's form at trace time"). A smoothing > 0, or a traced one, stays as it is."""
    def fix(x):
        sigma = concrete(x.stim_smooth) if isinstance(x, Muscle) else None
        if sigma is not None and sigma.ndim == 0 and sigma == 0:
            return eqx.tree_at(lambda m: m.stim_smooth, x, 0)
        return x

    return jax.tree.map(fix, tree, is_leaf=lambda x: isinstance(x, Muscle))

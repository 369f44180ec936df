"""The hybrid walking system of one step: vector field, event conditions, resets.

Both integrators use these functions and nothing else of the physics: `step` (diffrax, one
step at a time, differentiable) and `engine` (many walks at once, for sweeps). A step goes from
one mid-stance section to the next (docs/conventions.md) through three phases:

====== ============= ========================= ================ ===========
phase  support       ends at                   `primary` is     stance leg
====== ============= ========================= ================ ===========
0      single, leg a touchdown of leg b (VBLA) touchdown_gap    a
1      double        take-off of leg a         takeoff_load     (none)
2      single, leg b section of leg b          -section_gap     b
====== ============= ========================= ================ ===========

Every phase ends where its `primary` condition crosses zero downward, and fails where its
`failure_margin` does. Both take the phase index p as a traced integer, so that one solve
(traced once) runs every phase. Leg a is the stance leg at the section that starts the step;
legs are relabelled at the next section. The continuous state is y = (q, z): q a `BodyState`,
z = (z_a, z_b) the neural states of the two legs (pytrees of scalars, `()` for controllers
without neural states).
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp

from btslip_jax.constants import CAUSES  # noqa: F401 (re-exported: the causes' codes)
from btslip_jax.mechanics.body import BodyState
from btslip_jax.mechanics.legs import grf, leg

TRUNK_MARGIN = 0.1  # rad: the trunk angle must stay in (0.1, pi - 0.1)


def contact(p):
    """Contact flags (leg a, leg b) of phase p (traced int): (1, 0), (1, 1), (0, 1)."""
    return jnp.where(p < 2, 1.0, 0.0), jnp.where(p > 0, 1.0, 0.0)


class Phase(NamedTuple):
    """Arguments of the vector field in one phase: the controller with this step's gains, feet
    x (m), contact flags (0/1) and touchdown times (s, on the step's clock) of legs a, b."""

    controller: object
    foot: tuple
    contact: tuple
    td: tuple


def forces(body, q, z, t, ph: Phase):
    """Both legs' kinematics, hip torques tau (N m) and GRFs ((Fx, Fy) per leg, N); swing
    legs exert nothing."""
    both = ph.contact[0] * ph.contact[1]
    legs = tuple(leg(body, q, ph.foot[i])._replace(leading=both * (ph.td[i] > ph.td[1 - i]))
                 for i in (0, 1))
    tau = tuple(ph.contact[i] * ph.controller.torque(legs[i], z[i], t - ph.td[i])
                for i in (0, 1))
    f = tuple(grf(legs[i]._replace(F_s=ph.contact[i] * legs[i].F_s), tau[i]) for i in (0, 1))
    return legs, tau, f


def vector_field(body, y, t, ph: Phase):
    """dy/dt = (dq, dz) (eqs. 2.3-2.5 summed over the stance legs; the controller's neural
    dynamics), and the hip power sum |phid_h tau| (W, the integrand of eq. 3.1)."""
    q, z = y
    legs, tau, f = forces(body, q, z, t, ph)
    Fx, Fy, T = f[0][0] + f[1][0], f[0][1] + f[1][1], tau[0] + tau[1]
    s, c = jnp.sin(q.phi), jnp.cos(q.phi)
    dq = BodyState(
        x=q.xd,
        y=q.yd,
        phi=q.phid,
        xd=Fx / body.m,
        yd=Fy / body.m - body.g,
        phid=(T + body.r_h * (Fx * s - Fy * c)) / body.J,
    )
    dz = tuple(ph.controller.neural_rhs(legs[i], z[i], ph.contact[i]) for i in (0, 1))
    power = jnp.abs(legs[0].phid_h * tau[0]) + jnp.abs(legs[1].phid_h * tau[1])
    return (dq, dz), power


# Event conditions, each scaled to order one (a Newton or bracketing root finder stops on the
# change of the condition in its own units).


def touchdown_gap(body, q):
    """Height of the swing foot above ground, y_h - L0 sin(alpha), in L0 (ends phase 0)."""
    return (body.hip(q)[1] - body.L0 * body.attack_direction(q)[1]) / body.L0


def takeoff_load(body, y, t, ph: Phase):
    """GRF_y of the trailing leg a, in m g (ends phase 1)."""
    q, z = y
    return forces(body, q, z, t, ph)[2][0][1] / (body.m * body.g)


def section_gap(body, q, ph: Phase):
    """x_h - x_f of the new stance leg b, in L0 (ends phase 2)."""
    return (body.hip(q)[0] - ph.foot[1]) / body.L0


def primary(p, body, y, t, ph: Phase):
    """The condition that ends phase p (traced int) where it crosses zero downward: the
    touchdown gap, the take-off load, minus the section gap (the hip passes the foot)."""
    return jax.lax.switch(p, (lambda: touchdown_gap(body, y[0]),
                              lambda: takeoff_load(body, y, t, ph),
                              lambda: -section_gap(body, y[0], ph)))


def margins(body, q, stance_leg):
    """Failure margins, each crossing zero downward at a failure, in order of their cause
    codes 1, 2, 2, 3: CoM height over L0/2 (in L0), the trunk angle's distance to its limits
    (rad), and the stance leg's compression (in L0)."""
    return jnp.stack([q.y / body.L0 - 0.5, q.phi - TRUNK_MARGIN, jnp.pi - TRUNK_MARGIN - q.phi,
                      (body.L0 - stance_leg.l) / body.L0])


MARGIN_CAUSE = (1, 2, 2, 3)


def failure_margin(body, q, ph: Phase, p):
    """The smallest failure margin of phase p (traced int), one condition for every failure;
    the stance leg's compression counts in single support only (leg a in phase 0, leg b in
    phase 2). Returns (margin, cause code of the smallest)."""
    m = margins(body, q, leg(body, q, jnp.where(p == 0, ph.foot[0], ph.foot[1])))
    m = m.at[3].set(jnp.where(p == 1, jnp.inf, m[3]))
    return jnp.min(m), jnp.asarray(MARGIN_CAUSE)[jnp.argmin(m)]


def no_midstance(body, q, ph: Phase):
    """At take-off: the hip has reached or passed the new stance foot, so the step has no
    single-support mid-stance (cause 6)."""
    return section_gap(body, q, ph) >= 0


# Resets at the section and at touchdown.


def section_to_state(body, S):
    """Body state q at a section S = (xd, y, yd, phi, phid), stance foot at x = 0 (x_h = 0)."""
    xd, y, yd, phi, phid = (S[i] for i in range(5))
    return BodyState(body.r_h * jnp.cos(phi), y, phi, xd, yd, phid)


def state_to_section(q):
    """S: Float[5] = (xd, y, yd, phi, phid) of a body state."""
    return jnp.stack([q.xd, q.y, q.yd, q.phi, q.phid])


def start_of_step(body, ctrl, S):
    """y = (q, z) at the section S: neural states at their quasi-steady values (stance leg a
    at its spring force, swing leg b unloaded; docs/model.md)."""
    q = section_to_state(body, S)
    z = (ctrl.neural_rest(leg(body, q, 0.0).F_s), ctrl.neural_rest(jnp.zeros_like(q.y)))
    return q, z


def foot_placement(body, q):
    """x of the swing foot at touchdown, x_h + L0 cos(alpha) (eq. 2.14), m."""
    return body.hip(q)[0] + body.L0 * body.attack_direction(q)[0]


def swing_foot_x(body, q):
    """A placeholder x for the swing foot (any finite point: a swing leg exerts nothing)."""
    return body.hip(q)[0] - 0.5 * body.L0

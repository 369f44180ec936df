"""The phase machine of one walking step, written once for both integrators.

`step` (diffrax, differentiable) and the batched engine (`lane`) call these tables and
functions and nothing else to decide which phase comes next, when a phase ends, what is
reset there and why a walk fails. A step goes from one mid-stance section to the next
(docs/conventions.md) through three phases, indexed by p, a traced integer:

====== ============= ========================= ================ =========== ==============
p      support       ends at                   `primary` is     stance leg  reset at its end
====== ============= ========================= ================ =========== ==============
0      single, leg a touchdown of leg b (VBLA) touchdown_gap    a           `touchdown`
1      double        take-off of leg a         takeoff_load     (none)      (none)
2      single, leg b section of leg b          -section_gap     b           a new step
====== ============= ========================= ================ =========== ==============

Every phase ends where its `primary` condition crosses zero downward (`crossed`; diffrax's
event direction `DOWNWARD`) and fails where its `failure_margin` does, with the cause of the
smallest margin (`MARGIN_CAUSE`). Entering a phase can end the walk too (`entry_cause`): a
step that starts beyond a margin, a take-off with the hip already past the new stance foot.
A step whose swing foot starts at or below ground touches down at once
(`touches_down_at_once`). Leg a is the stance leg at the section that starts the step; legs
are relabelled at the next section.
"""

import jax
import jax.numpy as jnp

from btslip_jax.constants import Cause
from btslip_jax.mechanics.legs import leg
from btslip_jax.simulation.dynamics import (
    Phase,
    foot_placement,
    section_gap,
    takeoff_load,
    touchdown_gap,
)

SINGLE_A, DOUBLE, SINGLE_B = 0, 1, 2
"""The phase indices."""
PHASES = (SINGLE_A, DOUBLE, SINGLE_B)
"""The phases of a step, in order."""

DOWNWARD = False
"""diffrax's `Event` direction of every condition here (False: a downward crossing)."""

TRUNK_MARGIN = 0.1  # rad: the trunk angle must stay in (0.1, pi - 0.1)

MARGIN_CAUSE = (Cause.low_com, Cause.trunk, Cause.trunk, Cause.flight)
"""The cause of each failure margin of `margins`, in order."""


def crossed(before, after):
    """A condition that was positive at the start of a solver step and is not at its end
    (the downward crossing that ends a phase or fails it)."""
    return (before > 0) & (after <= 0)


def contact(p):
    """Contact flags (leg a, leg b) of phase p: (1, 0), (1, 1), (0, 1)."""
    return jnp.where(p <= DOUBLE, 1.0, 0.0), jnp.where(p > SINGLE_A, 1.0, 0.0)


LOAD_PHASES = (DOUBLE,)
"""The phases whose `primary` condition reads the forces, and so the neural states: the
take-off load. The engine locates their events in slots of their own (`device_loop`)."""


def primary(p, body, y, t, ph: Phase, among=PHASES):
    """The condition that ends phase p where it crosses zero downward: the touchdown gap,
    the take-off load, minus the section gap (the hip passes the foot). among: the phases
    whose condition is computed (static; NaN for the others, for a caller that knows p is
    not one of them: under vmap every branch is computed for every lane)."""
    conditions = (lambda: touchdown_gap(body, y[0]), lambda: takeoff_load(body, y, t, ph),
                  lambda: -section_gap(body, y[0], ph))
    return jax.lax.switch(p, tuple(c if i in among else lambda: jnp.full_like(t, jnp.nan)
                                   for i, c in zip(PHASES, conditions, strict=True)))


def margins(body, q, stance_leg):
    """Failure margins, each crossing zero downward at a failure (causes `MARGIN_CAUSE`):
    CoM height over L0/2 (in L0), the trunk angle's distance to its limits (rad), and the
    stance leg's compression (in L0)."""
    return jnp.stack([q.y / body.L0 - 0.5, q.phi - TRUNK_MARGIN, jnp.pi - TRUNK_MARGIN - q.phi,
                      (body.L0 - stance_leg.l) / body.L0])


def failure_margin(body, q, ph: Phase, p):
    """The smallest failure margin of phase p, one condition for every failure; the stance
    leg's compression counts in single support only (leg a in phase 0, leg b in phase 2).
    Returns (margin, `Cause` code of the smallest)."""
    m = margins(body, q, leg(body, q, jnp.where(p == SINGLE_A, ph.foot[0], ph.foot[1])))
    m = m.at[3].set(jnp.where(p == DOUBLE, jnp.inf, m[3]))
    return jnp.min(m), jnp.asarray(MARGIN_CAUSE)[jnp.argmin(m)]


def event_cause(failed, body, q, ph: Phase, p):
    """The cause at the end of phase p at q: `failed` (its failure margin crossed) or a
    margin already below zero at its primary event (the earliest event wins) give the
    smallest margin's cause; otherwise none."""
    m, c = failure_margin(body, q, ph, p)
    return jnp.where(failed | (m < 0), c, Cause.none)


def entry_cause(p, body, q, ph: Phase):
    """The cause that ends the walk on entering phase p at q, before any integration: a new
    step (p = 0) that starts beyond a failure margin (a margin is watched for its downward
    crossing, so it must start positive); a take-off (p = 2) with the hip already at or past
    the new stance foot (no single-support mid-stance, `Cause.no_midstance`); else none."""
    m, c = failure_margin(body, q, ph, p)
    past = section_gap(body, q, ph) >= 0
    return jnp.where((p == SINGLE_A) & (m <= 0), c,
                     jnp.where((p == SINGLE_B) & past, Cause.no_midstance, Cause.none))


def touches_down_at_once(body, q):
    """At a section: the swing foot is at or below ground, so phase 0 has zero length."""
    return touchdown_gap(body, q) <= 0


def touchdown(body, controller, q, t, foot, td, clock):
    """The reset at the end of phase 0: leg b's foot placed (eq. 2.14) and its touchdown
    time on the controller's clock. foot, td: (leg a, leg b) feet x (m) and touchdown times
    (s); clock: the stance leg's clock at the section (s). Returns the new (foot, td)."""
    return ((foot[0], foot_placement(body, q)),
            (td[0], controller.touchdown_clock(t, clock)))

"""The hybrid walking system of one step: vector field, event conditions, resets.

Both integrators use these functions and nothing else of the physics: `step` (diffrax, one
step at a time, differentiable) and `engine` (many walks at once, for sweeps). Which phase a
step is in, which condition ends it and what fails it is the phase machine's (`phases`): a
step goes from one mid-stance section to the next through single support on leg a, double
support, and single support on leg b. The continuous state is y = (q, z): q a `BodyState`,
z = (z_a, z_b) the neural states of the two legs (pytrees of scalars, `()` for controllers
without neural states).
"""

from typing import NamedTuple

import jax.numpy as jnp

from btslip_jax.mechanics import trig
from btslip_jax.mechanics.body import BodyState
from btslip_jax.mechanics.legs import grf, leg
from btslip_jax.simulation.trees import buffered


class Phase(NamedTuple):
    """Arguments of the vector field in one phase: the controller with this step's gains, feet
    x (m), contact flags (0/1) and touchdown times (s, on the step's clock) of legs a, b."""

    controller: object
    foot: tuple
    contact: tuple
    td: tuple


_torque = buffered(lambda ctrl, lg, z, t_stance: ctrl.torque(lg, z, t_stance))
"""The controller's hip torque, computed once into a buffer (`trees.buffered`: nmF's
muscles, eqs. 2.7-2.13, would otherwise cost several kernels per consumer)."""


def forces(body, q, z, t, ph: Phase):
    """Both legs' kinematics, hip torques tau (N m) and GRFs ((Fx, Fy) per leg, N); swing
    legs exert nothing."""
    both = ph.contact[0] * ph.contact[1]
    legs = tuple(leg(body, q, ph.foot[i])._replace(leading=both * (ph.td[i] > ph.td[1 - i]))
                 for i in (0, 1))
    tau = tuple(ph.contact[i] * _torque(body.m, ph.controller, legs[i], z[i], t - ph.td[i])
                for i in (0, 1))
    f = tuple(grf(legs[i]._replace(F_s=ph.contact[i] * legs[i].F_s), tau[i]) for i in (0, 1))
    return legs, tau, f


def vector_field(body, y, t, ph: Phase):
    """dy/dt = (dq, dz) (eqs. 2.3-2.5 summed over the stance legs; the controller's neural
    dynamics), and the hip power sum |phid_h tau| (W, the integrand of eq. 3.1)."""
    q, z = y
    legs, tau, f = forces(body, q, z, t, ph)
    Fx, Fy, T = f[0][0] + f[1][0], f[0][1] + f[1][1], tau[0] + tau[1]
    s, c = trig.sincos(q.phi)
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


# Event conditions (`phases` says which ends which phase), each scaled to order one (a
# Newton or bracketing root finder stops on the change of the condition in its own units).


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


# Resets at the section and at touchdown.


def section_to_state(body, S):
    """Body state q at a section S = (xd, y, yd, phi, phid), stance foot at x = 0 (x_h = 0)."""
    xd, y, yd, phi, phid = (S[i] for i in range(5))
    return BodyState(body.r_h * trig.cos(phi), y, phi, xd, yd, phid)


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

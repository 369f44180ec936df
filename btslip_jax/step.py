"""One walking step as a chain of three event-terminated diffrax solves.

A step goes from one mid-stance section to the next (MODEL.md): single support on leg a until
the swing leg b touches down (VBLA), double support until a takes off (its GRF_y = 0), single
support on b until b is vertical. Legs are relabelled after each step so that index 0 is always
the stance leg at the section. Every phase is a solve with real-valued event conditions and an
optimistix Newton root finder, so event times (and everything after them) are differentiable.
Failures end a phase through their own event; a failed lane runs every later phase with zero
length, so it costs nothing under vmap.
"""

from typing import NamedTuple

import diffrax as dfx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from btslip_jax.controllers import Preflex
from btslip_jax.legs import grf, leg

CAUSES = ("none", "low_com", "trunk", "flight", "timeout", "solver", "no_midstance")
"""Failure causes by code: 0 none; 1 CoM below L0/2; 2 trunk angle outside (0.1, pi - 0.1);
3 the only stance leg unloads in single support; 4 a phase did not reach its event in time;
5 the solver failed; 6 the trailing leg takes off only after the hip has passed the leading
foot, so the step has no single-support mid-stance (the section of MODEL.md does not exist)."""

TRUNK_MARGIN = 0.1  # rad, MODEL.md's trunk limits (0.1, pi - 0.1)


class Phase(NamedTuple):
    """Per-phase arguments of the vector field: feet x (m), contact flags (0/1) and
    touchdown times (s) of the two legs, and the controller with this step's gains."""

    controller: object
    foot: jnp.ndarray  # Float[2]
    contact: jnp.ndarray  # Float[2]
    td: jnp.ndarray  # Float[2]


def _legs(body, q, foot):
    return jax.vmap(lambda xf: leg(body, q, xf))(foot)


def forces(body, y, t, ph: Phase):
    """Leg kinematics, hip torques tau (N m) and GRFs (N) of both legs, zero for swing legs."""
    q, z, _ = y
    legs = _legs(body, q, ph.foot)
    tau = ph.contact * jax.vmap(ph.controller.torque)(legs, z, t - ph.td)
    Fx, Fy = grf(legs._replace(F_s=ph.contact * legs.F_s), tau)
    return legs, tau, Fx, Fy


def vector_field(t, y, args):
    """d/dt of y = (q: Float[6], z: Float[2 n_neural], e: hip energy, J) (eqs. 2.3-2.5, 3.1)."""
    body, ph = args
    q, z, _ = y
    legs, tau, Fx, Fy = forces(body, y, t, ph)
    s, c = jnp.sin(q[2]), jnp.cos(q[2])
    acc = jnp.stack(
        [
            jnp.sum(Fx) / body.m,
            jnp.sum(Fy) / body.m - body.g,
            (jnp.sum(tau) + body.r_h * (jnp.sum(Fx) * s - jnp.sum(Fy) * c)) / body.J,
        ]
    )
    dz = jax.vmap(ph.controller.neural_rhs)(legs, z, ph.contact)
    return jnp.concatenate([q[3:], acc]), dz, jnp.sum(jnp.abs(legs.phid_h * tau))


# Event conditions, each scaled to order one (MODEL.md / DIFFRAX-NOTES: Newton stops on the
# change of the condition in its own units). Called by diffrax with keyword arguments.


def touchdown_gap(body, q):
    """Height of the swing foot above ground, y_h - L0 sin(alpha), in L0."""
    return (body.hip(q)[1] - body.L0 * jnp.sin(body.attack_angle(q))) / body.L0


def _c_touchdown(t, y, args, **kw):
    return touchdown_gap(args[0], y[0])


def _c_takeoff(t, y, args, **kw):  # GRF_y of the trailing leg (index 0), in m g
    body, ph = args
    return forces(body, y, t, ph)[3][0] / (body.m * body.g)


def _c_section(t, y, args, **kw):  # x_h - x_f of the new stance leg (index 1), in L0
    body, ph = args
    return (body.hip(y[0])[0] - ph.foot[1]) / body.L0


def margins(body, q, stance_leg):
    """Failure margins, each crossing zero downward at a failure (MODEL.md), in order of
    their cause codes 1, 2, 2, 3: CoM height over L0/2 (in L0), the trunk angle's distance to
    its limits (rad), and, for a single-support phase, the stance leg's compression (in L0)."""
    m = [q[1] / body.L0 - 0.5, q[2] - TRUNK_MARGIN, jnp.pi - TRUNK_MARGIN - q[2]]
    if stance_leg is not None:
        m.append((body.L0 - stance_leg.l) / body.L0)
    return jnp.stack(m)


_MARGIN_CAUSE = jnp.array([1, 2, 2, 3])


def _c_fail(stance):
    """One condition for every failure: the smallest margin (so one event, not four)."""

    def cond(t, y, args, **kw):
        body, ph = args
        lg = None if stance is None else leg(body, y[0], ph.foot[stance])
        return jnp.min(margins(body, y[0], lg))

    return cond


class PhaseResult(NamedTuple):
    t: jnp.ndarray
    y: tuple
    cause: jnp.ndarray
    sol: dfx.Solution
    ph: Phase


def solve_phase(model, y0, t0, ph: Phase, primary, primary_up, stance, skip, dense=False):
    """Integrate one phase from (t0, y0) until its primary event, a failure, or the time limit.

    primary: the condition that ends the phase normally; primary_up its crossing direction.
    stance: index of the only stance leg in single support (its unloading is a failure), or
    None in double support. skip: if true the phase has zero length (event at t0).
    Returns the end time and state, the cause code, and the diffrax solution.
    """
    body = model.body
    event = dfx.Event(
        (primary, _c_fail(stance)),
        root_finder=optx.Newton(rtol=1e-12, atol=1e-12),
        direction=(primary_up, False),
    )
    t1 = jnp.where(skip, t0, t0 + model.max_phase_time)
    adjoint = dfx.ForwardMode() if model.adjoint == "forward" else dfx.RecursiveCheckpointAdjoint()
    sol = dfx.diffeqsolve(
        dfx.ODETerm(vector_field),
        dfx.Tsit5(),
        t0,
        t1,
        None,
        y0,
        args=(body, ph),
        stepsize_controller=dfx.PIDController(rtol=model.rtol, atol=model.atol),
        event=event,
        saveat=dfx.SaveAt(t1=True, dense=dense),
        max_steps=model.max_steps,
        throw=False,
        adjoint=adjoint,
    )
    y_end = jax.tree.map(lambda a: a[-1], sol.ys)
    lg = None if stance is None else leg(body, y_end[0], ph.foot[stance])
    marg = margins(body, y_end[0], lg)
    worst = _MARGIN_CAUSE[jnp.argmin(marg)]
    by_event = jnp.where(sol.event_mask[0], 0, worst)
    fired = sol.event_mask[0] | sol.event_mask[1]
    ok = sol.result == dfx.RESULTS.successful
    ev = sol.result == dfx.RESULTS.event_occurred
    t_end = sol.ts[-1]
    cause = jnp.where(
        skip,
        0,
        jnp.where(ev & fired, by_event, jnp.where(ok, 4, 5)),
    )
    # Earliest wins: a failure already visible at the primary event's state counts.
    cause = jnp.where((cause == 0) & ~skip & (jnp.min(marg) < 0), worst, cause)
    bad = cause != 0
    y_end = jax.tree.map(lambda a, b: jnp.where(bad, a, b), y0, y_end)
    return PhaseResult(jnp.where(bad, t0, t_end), y_end, cause, sol, ph)


class StepInfo(NamedTuple):
    """What one step reports; times in s from the section that starts the step."""

    cause: jnp.ndarray  # int code, see CAUSES
    step_time: jnp.ndarray  # section to section, s
    step_length: jnp.ndarray  # stance foot to next stance foot, m
    t_touchdown: jnp.ndarray  # s
    t_takeoff: jnp.ndarray  # s
    hip_energy: jnp.ndarray  # eq. 3.1 over the step, J
    clock: jnp.ndarray  # time since the new stance leg's touchdown at the new section, s


def section_to_state(model, S):
    """Body state q at a section with the stance foot at x = 0 (x_h = 0)."""
    xd, y, yd, phi, phid = S
    return jnp.stack([model.body.r_h * jnp.cos(phi), y, phi, xd, yd, phid])


def default_clock(model):
    """Time since the stance leg's touchdown at the section that a step starts from, s
    (only Preflex reads it: the nominal value of the gait it replays)."""
    ctrl = model.controller
    return ctrl.t_mid if isinstance(ctrl, Preflex) else jnp.asarray(0.0)


def step(model, S, U=None, clock=None, push=None, alive=True, dense=False):
    """One step of the map P(S, U) with its phase solutions.

    S: Float[5] section state (xd m/s, y m, yd m/s, phi rad, phid rad/s). U: this step's
    controller gains (None: the model's). clock: time since the stance leg's touchdown, s.
    push: None or the trunk rate phid (rad/s) set at this step's touchdown (NaN: no push).
    alive: false runs
    a zero-length step (for lanes that have already failed).
    Returns (S_next, StepInfo, phases) where phases holds the three PhaseResults.
    """
    body = model.body
    ctrl = model.controller if U is None else model.controller.with_gains(U)
    clock = default_clock(model) if clock is None else clock
    S = jnp.asarray(S, float)
    q0 = section_to_state(model, S)
    leg_a = leg(body, q0, 0.0)
    z0 = jnp.stack([ctrl.neural_rest(leg_a.F_s), ctrl.neural_rest(jnp.zeros(()))])
    y0 = (q0, z0, jnp.zeros(()))
    dead = jnp.logical_not(alive)
    x_swing = body.hip(q0)[0] - 0.5 * body.L0  # any finite point: the swing foot exerts nothing

    ph1 = Phase(ctrl, jnp.stack([0.0, x_swing]), jnp.array([1.0, 0.0]), jnp.stack([-clock, 0.0]))
    skip1 = dead | (touchdown_gap(body, q0) <= 0)
    r1 = solve_phase(model, y0, 0.0, ph1, _c_touchdown, False, 0, skip1, dense)
    q1 = r1.y[0]
    x_b = body.hip(q1)[0] + body.L0 * jnp.cos(body.attack_angle(q1))
    if push is not None:
        q1 = q1.at[5].set(jnp.where(jnp.isnan(push), q1[5], push))
    y1 = (q1, r1.y[1], r1.y[2])

    dead2 = dead | (r1.cause != 0)
    ph2 = Phase(ctrl, jnp.stack([0.0, x_b]), jnp.ones(2), jnp.stack([-clock, r1.t]))
    r2 = solve_phase(model, y1, r1.t, ph2, _c_takeoff, False, None, dead2, dense)

    dead3 = dead2 | (r2.cause != 0)
    ph3 = ph2._replace(contact=jnp.array([0.0, 1.0]))
    past = _c_section(r2.t, r2.y, (body, ph3)) > 0  # hip already past the new foot
    r3 = solve_phase(model, r2.y, r2.t, ph3, _c_section, True, 1, dead3 | past, dense)
    cause = jnp.where(dead, 0, jnp.where(r1.cause != 0, r1.cause, jnp.where(
        r2.cause != 0, r2.cause, jnp.where(past & ~dead3, 6, r3.cause))))

    q3 = r3.y[0]
    S_next = jnp.stack([q3[3], q3[1], q3[4], q3[2], q3[5]])
    info = StepInfo(
        cause=cause,
        step_time=r3.t,
        step_length=x_b,
        t_touchdown=r1.t,
        t_takeoff=r2.t,
        hip_energy=r3.y[2],
        clock=r3.t - r1.t,
    )
    failed = cause != 0
    S_next = jnp.where(failed | dead, S, S_next)
    return S_next, info, (r1, r2, r3)


SECTION_FIELDS = ("xd", "y", "yd", "phi", "phid")


def check_section_state(S, name="S"):
    """Raise ValueError naming the component if a concrete S (Float[... 5]) is not finite or
    its trunk angle phi is outside (0, pi) rad. Traced values (inside jit/vmap) pass."""
    if any(isinstance(x, jax.core.Tracer) for x in jax.tree.leaves(S)):
        return
    a = np.asarray(S, dtype=float)
    if a.shape[-1:] != (5,):
        raise ValueError(f"{name} must have 5 components {SECTION_FIELDS}, got shape {a.shape}")
    for i, field in enumerate(SECTION_FIELDS):
        if not np.all(np.isfinite(a[..., i])):
            raise ValueError(f"{name}: {field} must be finite, got {a[..., i]}")
    phi = a[..., 3]
    if np.any((phi <= 0) | (phi >= np.pi)):
        raise ValueError(f"{name}: phi (trunk angle) must be in (0, pi) rad, i.e. (0, 180) "
                         f"deg, got {phi}")


def step_map(model, S, U=None):
    """The step-to-step map P(S, U): next mid-stance section state and a StepInfo.

    S: Float[5] = (xd m/s, y m, yd m/s, phi rad, phid rad/s). U: Float[m] controller gains
    ((G_HAM, G_RF) for nmF, (G,) for FMCH), None for the model's own. Jit-, vmap- and
    jacfwd-compatible. A failed step returns S unchanged with info.cause != 0. A concrete S
    that is not finite or has phi outside (0, pi) raises ValueError.
    """
    check_section_state(S)
    S_next, info, _ = step(model, S, U)
    return S_next, info

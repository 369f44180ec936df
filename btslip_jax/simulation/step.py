"""One walking step as a chain of three event-terminated diffrax solves (differentiable).

The phases, their events and resets are those of `btslip_jax.simulation.dynamics`. Every phase is a
solve with real-valued event conditions and a bracketed root finder
(`btslip_jax.simulation.roots.Illinois`, differentiable through optimistix's implicit adjoint),
so event times and everything after them are differentiable by `jax.jacfwd` (and by
`jax.grad` with `adjoint="reverse"`). Failures end a phase through their own event; a failed
lane runs every later phase with zero length, so it costs nothing under vmap.
"""

from typing import NamedTuple

import diffrax as dfx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from btslip_jax.simulation.dynamics import (
    CAUSES,
    CONTACT,
    PRIMARY_UP,
    STANCE,
    Phase,
    failure_margin,
    foot_placement,
    primary,
    section_gap,
    start_of_step,
    state_to_section,
    swing_foot_x,
    touchdown_gap,
    vector_field,
)
from btslip_jax.simulation.roots import Illinois

__all__ = ["CAUSES", "StepInfo", "step", "step_map", "check_section_state", "default_clock"]


def _term(t, y, args):
    body, ph = args
    (dq, dz), power = vector_field(body, y[:2], t, ph)
    return dq, dz, power


def _state_norm(y):
    """RMS over the mechanical and neural states: the hip energy (third leaf) is an output,
    kept out of step-size control (its |.| kink would otherwise cost rejected steps)."""
    return optx.rms_norm(y[:2])


def _conditions(p):
    def cond_primary(t, y, args, **kw):
        body, ph = args
        return primary(p, body, y[:2], t, ph)

    def cond_fail(t, y, args, **kw):
        body, ph = args
        return failure_margin(body, y[0], ph, STANCE[p])[0]

    return cond_primary, cond_fail


class PhaseResult(NamedTuple):
    t: jnp.ndarray
    y: tuple
    cause: jnp.ndarray
    sol: dfx.Solution
    ph: Phase


def solve_phase(model, p, y0, t0, ph: Phase, skip, dense=False):
    """Integrate phase p (0, 1, 2 of `dynamics`) from (t0, y0 = (q, z, e)) until its event,
    a failure, or the time limit. skip: if true the phase has zero length (event at t0).
    Returns the end time and state, the cause code, and the diffrax solution."""
    body = model.body
    event = dfx.Event(_conditions(p), root_finder=Illinois(rtol=1e-12, atol=1e-12),
                      direction=(PRIMARY_UP[p], False))
    t1 = jnp.where(skip, t0, t0 + model.max_phase_time)
    adjoint = dfx.ForwardMode() if model.adjoint == "forward" else dfx.RecursiveCheckpointAdjoint()
    sol = dfx.diffeqsolve(
        dfx.ODETerm(_term),
        dfx.Tsit5(),
        t0,
        t1,
        None,
        y0,
        args=(body, ph),
        stepsize_controller=dfx.PIDController(rtol=model.rtol, atol=model.atol,
                                              norm=_state_norm),
        event=event,
        saveat=dfx.SaveAt(t1=True, dense=dense),
        max_steps=model.max_steps,
        throw=False,
        adjoint=adjoint,
    )
    y_end = jax.tree.map(lambda a: a[-1], sol.ys)
    marg, worst = failure_margin(body, y_end[0], ph, STANCE[p])
    by_event = jnp.where(sol.event_mask[0], 0, worst)
    fired = sol.event_mask[0] | sol.event_mask[1]
    ok = sol.result == dfx.RESULTS.successful
    ev = sol.result == dfx.RESULTS.event_occurred
    cause = jnp.where(skip, 0, jnp.where(ev & fired, by_event, jnp.where(ok, 4, 5)))
    # Earliest wins: a failure already visible at the primary event's state counts.
    cause = jnp.where((cause == 0) & ~skip & (marg < 0), worst, cause)
    bad = cause != 0
    y_end = jax.tree.map(lambda a, b: jnp.where(bad, a, b), y0, y_end)
    return PhaseResult(jnp.where(bad, t0, sol.ts[-1]), y_end, cause, sol, ph)


class StepInfo(NamedTuple):
    """What one step reports; times in s from the section that starts the step."""

    cause: jnp.ndarray  # int code, see CAUSES
    step_time: jnp.ndarray  # section to section, s
    step_length: jnp.ndarray  # stance foot to next stance foot, m
    t_touchdown: jnp.ndarray  # s
    t_takeoff: jnp.ndarray  # s
    hip_energy: jnp.ndarray  # eq. 3.1 over the step, J
    clock: jnp.ndarray  # the new stance leg's clock at the new section (controller.next_clock), s


def default_clock(model):
    """The stance leg's clock at the first section of a walk, s (`section_clock`)."""
    return jnp.asarray(model.controller.section_clock(), float)


def step(model, S, U=None, clock=None, push=None, alive=True, dense=False):
    """One step of the map P(S, U) with its phase solutions.

    S: Float[5] section state (xd m/s, y m, yd m/s, phi rad, phid rad/s). U: this step's
    controller gains (None: the model's). clock: the stance leg's clock (s since its touchdown,
    as the controller counts it; see `AbstractController`).
    push: None or the trunk rate phid (rad/s) set at this step's touchdown (NaN: no push).
    alive: false runs a zero-length step (for lanes that have already failed).
    Returns (S_next, StepInfo, phases) where phases holds the three PhaseResults.
    """
    body = model.body
    ctrl = model.controller if U is None else model.controller.with_gains(U)
    clock = default_clock(model) if clock is None else clock
    S = jnp.asarray(S, float)
    q0, z0 = start_of_step(body, ctrl, S)
    y0 = (q0, z0, jnp.zeros(()))
    dead = jnp.logical_not(alive)

    ph1 = Phase(ctrl, (0.0, swing_foot_x(body, q0)), CONTACT[0], (-clock, 0.0))
    skip1 = dead | (touchdown_gap(body, q0) <= 0)
    r1 = solve_phase(model, 0, y0, 0.0, ph1, skip1, dense)
    q1 = r1.y[0]
    x_b = foot_placement(body, q1)
    if push is not None:
        q1 = q1._replace(phid=jnp.where(jnp.isnan(push), q1.phid, push))
    y1 = (q1, r1.y[1], r1.y[2])

    dead2 = dead | (r1.cause != 0)
    ph2 = Phase(ctrl, (0.0, x_b), CONTACT[1], (-clock, ctrl.touchdown_clock(r1.t, clock)))
    r2 = solve_phase(model, 1, y1, r1.t, ph2, dead2, dense)

    dead3 = dead2 | (r2.cause != 0)
    ph3 = ph2._replace(contact=CONTACT[2])
    past = section_gap(body, r2.y[0], ph3) > 0  # hip already past the new foot
    r3 = solve_phase(model, 2, r2.y, r2.t, ph3, dead3 | past, dense)
    cause = jnp.where(dead, 0, jnp.where(r1.cause != 0, r1.cause, jnp.where(
        r2.cause != 0, r2.cause, jnp.where(past & ~dead3, 6, r3.cause))))

    S_next = state_to_section(r3.y[0])
    info = StepInfo(
        cause=cause,
        step_time=r3.t,
        step_length=x_b,
        t_touchdown=r1.t,
        t_takeoff=r2.t,
        hip_energy=r3.y[2],
        clock=ctrl.next_clock(clock, r3.t, r3.t - ph2.td[1]),
    )
    S_next = jnp.where((cause != 0) | dead, S, S_next)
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

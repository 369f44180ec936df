"""One walking step as three event-terminated diffrax solves of one traced phase solve
(differentiable).

The phases, their events, resets and failure causes are those of the phase machine,
`btslip_jax.simulation.phases`. A step is a
`lax.scan` over the phase index p = 0, 1, 2 of one solve (`solve_phase`, traced and compiled
once for the three phases: the phase-specific parts, contact flags, ending condition and
failure margins, take p as a traced value), followed by the phase's reset. Every solve has
real-valued event conditions and a bracketed root finder (`btslip_jax.simulation.roots.Illinois`,
differentiable through optimistix's implicit adjoint), so event times and everything after
them are differentiable by `jax.jacfwd` (and by `jax.grad` with `adjoint="reverse"`). Failures
end a phase through their own event; a failed lane runs every later phase with zero length, so
it costs nothing under vmap.
"""

from typing import NamedTuple

import diffrax as dfx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from btslip_jax.constants import CAUSES, Cause
from btslip_jax.simulation import trees
from btslip_jax.simulation.dynamics import (
    Phase,
    start_of_step,
    state_to_section,
    swing_foot_x,
    vector_field,
)
from btslip_jax.simulation.phases import (
    DOWNWARD,
    SINGLE_A,
    contact,
    entry_cause,
    event_cause,
    failure_margin,
    primary,
    touchdown,
    touches_down_at_once,
)
from btslip_jax.simulation.roots import Illinois
from btslip_jax.simulation.trajectory import sample_phase

__all__ = ["CAUSES", "StepInfo", "step", "step_map", "check_section_state", "default_clock"]


def _term(t, y, args):
    body, ph, _ = args
    (dq, dz), power = vector_field(body, y[:2], t, ph)
    return dq, dz, power


def _state_norm(y):
    """RMS over the mechanical and neural states: the hip energy (third leaf) is an output,
    kept out of step-size control (its |.| kink would otherwise cost rejected steps)."""
    return optx.rms_norm(y[:2])


def _cond_primary(t, y, args, **kw):
    body, ph, p = args
    return primary(p, body, y[:2], t, ph)


def _cond_fail(t, y, args, **kw):
    body, ph, p = args
    return failure_margin(body, y[0], ph, p)[0]


EVENT = dfx.Event((_cond_primary, _cond_fail), root_finder=Illinois(rtol=1e-12, atol=1e-12),
                  direction=(DOWNWARD, DOWNWARD))
"""The end of a phase: its primary condition or its failure margin crossing zero downward."""


class PhaseResult(NamedTuple):
    """End time (s), end state y = (q, z, e) and cause code of one phase; its samples (None
    unless asked for)."""

    t: jnp.ndarray
    y: tuple
    cause: jnp.ndarray
    samples: tuple | None


def solve_phase(model, p, y0, t0, ph: Phase, skip, samples=0):
    """Integrate phase p (traced int: 0, 1, 2 of `phases`) from (t0, y0 = (q, z, e)) until
    its event, a failure, or the time limit. skip: if true the phase has zero length (event at
    t0). samples: if > 0, that many dense samples of the phase (`trajectory.sample_phase`).
    Returns a PhaseResult; a failed phase returns its start (t0, y0) with the cause."""
    body = model.body
    t1 = jnp.where(skip, t0, t0 + model.max_phase_time)
    adjoint = dfx.ForwardMode() if model.adjoint == "forward" else dfx.RecursiveCheckpointAdjoint()
    sol = dfx.diffeqsolve(
        dfx.ODETerm(_term),
        dfx.Tsit5(),
        t0,
        t1,
        None,
        y0,
        args=(body, ph, p),
        stepsize_controller=dfx.PIDController(rtol=model.rtol, atol=model.atol,
                                              norm=_state_norm),
        event=EVENT,
        saveat=dfx.SaveAt(t1=True, dense=samples > 0),
        max_steps=model.max_steps,
        throw=False,
        adjoint=adjoint,
    )
    y_end = jax.tree.map(lambda a: a[-1], sol.ys)
    fired = sol.event_mask[0] | sol.event_mask[1]
    ok = sol.result == dfx.RESULTS.successful
    ev = sol.result == dfx.RESULTS.event_occurred
    at_event = event_cause(~sol.event_mask[0], body, y_end[0], ph, p)
    cause = jnp.where(skip, Cause.none, jnp.where(ev & fired, at_event,
                                                  jnp.where(ok, Cause.timeout, Cause.solver)))
    bad = cause != Cause.none
    t_end = jnp.where(bad, t0, sol.ts[-1])
    y_end = trees.where(bad, y0, y_end)
    parts = sample_phase(body, sol, t0, t_end, y_end, ph, samples) if samples else None
    return PhaseResult(t_end, y_end, cause, parts)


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


class _Between(NamedTuple):
    """What passes from one phase to the next: y = (q, z, e) at time t (s), feet x (m) and
    touchdown times (s) of legs a, b, and the cause so far."""

    y: tuple
    t: jnp.ndarray
    foot: tuple
    td: tuple
    cause: jnp.ndarray


def step(model, S, U=None, clock=None, push=None, alive=True, samples=0):
    """One step of the map P(S, U), and its dense samples.

    S: Float[5] section state (xd m/s, y m, yd m/s, phi rad, phid rad/s). U: this step's
    controller gains (None: the model's). clock: the stance leg's clock (s since its touchdown,
    as the controller counts it; see `AbstractController`).
    push: None or the trunk rate phid (rad/s) set at this step's touchdown (NaN: no push).
    alive: false runs a zero-length step (for lanes that have already failed).
    samples: dense samples per phase (0: none).
    Returns (S_next, StepInfo, samples of the three phases stacked: `sample_phase`'s arrays
    with a leading axis of 3, or None).
    """
    body = model.body
    ctrl = model.controller if U is None else model.controller.with_gains(U)
    clock = default_clock(model) if clock is None else clock
    S = jnp.asarray(S, float)
    q0, z0 = start_of_step(body, ctrl, S)
    zero = jnp.zeros_like(q0.y)
    dead = jnp.logical_not(alive)
    push = jnp.nan if push is None else push

    def phase(c: _Between, p):
        ph = Phase(ctrl, c.foot, contact(p), c.td)
        q = c.y[0]
        fresh = ~dead & (c.cause == Cause.none)
        entry = entry_cause(p, body, q, ph)
        at_once = (p == SINGLE_A) & touches_down_at_once(body, q)  # foot already down
        r = solve_phase(model, p, c.y, c.t, ph, ~fresh | at_once | (entry != Cause.none),
                        samples)
        cause = jnp.where(fresh, jnp.where(entry != Cause.none, entry, r.cause), c.cause)
        # the reset at touchdown (the end of phase 0): the new foot, the push
        q1 = r.y[0]
        down = p == SINGLE_A
        foot, td = trees.where(down, touchdown(body, ctrl, q1, r.t, c.foot, c.td, clock),
                               (c.foot, c.td))
        q1 = q1._replace(phid=jnp.where(down & ~jnp.isnan(push), push, q1.phid))
        nxt = _Between((q1,) + tuple(r.y[1:]), r.t, foot, td, cause)
        return nxt, (r.t, r.samples)

    first = _Between((q0, z0, zero), zero, (zero, swing_foot_x(body, q0)), (-clock, zero),
                     jnp.zeros((), int))
    first = trees.tied(first, (S, ctrl, body, clock, push))  # one pass of jvp, vmap
    last, (t_end, parts) = jax.lax.scan(phase, first, jnp.arange(3))
    t3 = last.t
    info = StepInfo(
        cause=last.cause,
        step_time=t3,
        step_length=last.foot[1],
        t_touchdown=t_end[0],
        t_takeoff=t_end[1],
        hip_energy=last.y[2],
        clock=ctrl.next_clock(clock, t3, t3 - last.td[1]),
    )
    S_next = jnp.where((last.cause != Cause.none) | dead, S, state_to_section(last.y[0]))
    return S_next, info, parts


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

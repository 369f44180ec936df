"""One lane of the batched engine (`engine`): a walk advanced one adaptive solver step at a
time through its phases (single support, double support, single support to the section), with
its events located on the step's dense output (`roots`) and its stability tracked at each
section. Every function is elementwise in the lane (the engine vmaps it)."""

from typing import NamedTuple

import jax
import jax.numpy as jnp

from btslip_jax.constants import Cause
from btslip_jax.mechanics.legs import leg
from btslip_jax.simulation import rk, trees, verdict
from btslip_jax.simulation.dynamics import (
    Phase,
    start_of_step,
    state_to_section,
    swing_foot_x,
    vector_field,
)
from btslip_jax.simulation.phases import (
    DOUBLE,
    LOAD_PHASES,
    PHASES,
    SINGLE_A,
    SINGLE_B,
    contact,
    crossed,
    entry_cause,
    event_cause,
    failure_margin,
    primary,
    touchdown,
    touches_down_at_once,
)
from btslip_jax.simulation.roots import chebyshev_points, interpolant_root

NODES = chebyshev_points(9)
"""Where an event condition is sampled in the step that crossed it (`roots`)."""


class Config(NamedTuple):
    """Static settings of one engine compilation: lanes: walks side by side per device;
    event_slots, refill_slots: lanes per iteration that may locate an event or start a new
    walk; load_slots: of the event slots, those that may locate an event on a condition
    that reads the forces (`needs_load`: a take-off, whose samples cost nmF a muscle torque
    and the neural states' dense output each; read for models with neural states only);
    tail_lanes: the width of the loop that the last walks finish in, once the queue is empty
    (None: `device_loop.tail_width`'s, by the model; a sweep of at most lanes / 8 cells per
    device compiles a loop of that width alone). (The steps per walk are traced: one
    compilation serves every step count.)"""

    lanes: int = 256
    event_slots: int = 32
    refill_slots: int = 16
    load_slots: int = 12
    tail_lanes: int | None = None


class Solver(NamedTuple):
    """The model's solver settings as traced scalars (one compilation serves every value):
    rtol, atol of the adaptive step; max_phase_time: the time limit of one phase (s);
    max_steps: the solver steps one phase may take."""

    rtol: jnp.ndarray
    atol: jnp.ndarray
    max_phase_time: jnp.ndarray
    max_steps: jnp.ndarray

    @classmethod
    def of(cls, model) -> "Solver":
        """The solver settings of `model` (`Model`'s static fields), as arrays."""
        return cls(*(jnp.asarray(getattr(model, k), float) for k in cls._fields[:3]),
                   jnp.asarray(model.max_steps))


class Lane(NamedTuple):
    """The state of one lane (all fields scalars or small tuples of scalars).

    y = (q, z) at time t (s since the section that began this step); f: f_E(t, y) (kept for
    FSAL methods; dq alone, (dq, None), with `rk.Lags`); h: next step size (s); h0: per
    phase, the step size that the controller proposed after the first accepted step of that
    phase the last time the lane was in it (s; 0: not yet), where the phase starts next
    time (`start_size`); phase 0/1/2 and its start time t_phase; foot, td: feet x (m) and
    touchdown times (s) of legs a, b; U: gains of this step; g, m: the phase's ending
    condition and the failure margin at (t, y); n: steps walked; tries: solver steps in this
    phase; cause: `Cause` code; cell: the start state's index (-1: idle); S: last section
    state; clock: the stance leg's clock at S (s; `AbstractController`); tr: the stability
    rule's trackers (`verdict`); trials, accepted, waits: where the work went."""

    y: tuple
    f: tuple
    t: jnp.ndarray
    h: jnp.ndarray
    h0: tuple
    phase: jnp.ndarray
    t_phase: jnp.ndarray
    foot: tuple
    td: tuple
    U: jnp.ndarray
    g: jnp.ndarray
    m: jnp.ndarray
    n: jnp.ndarray
    tries: jnp.ndarray
    cause: jnp.ndarray
    cell: jnp.ndarray
    S: jnp.ndarray
    clock: jnp.ndarray
    tr: verdict.Trackers
    trials: jnp.ndarray
    accepted: jnp.ndarray
    waits: jnp.ndarray


def _phase_args(model, ln: Lane) -> Phase:
    return Phase(model.controller.with_gains(ln.U), ln.foot, contact(ln.phase), ln.td)


def _field(model, method, ph: Phase):
    """(f, neural) of `rk.attempt`: the vector field (dq alone, (dq, None), for a method with
    `rk.Lags`: its stages take the lags' derivatives from their forcing, and no stage reads
    dz), and the neural dynamics of the legs at a stage's body state (`rk.Neural`)."""
    ctrl = ph.controller

    def f(t, y):
        dq, dz = vector_field(model.body, y, t, ph)[0]
        return (dq, None) if method.lags is not None else (dq, dz)

    def forcing(t, q, z):
        """(g, dg/dt) of both legs: dg/dt along F_s's rate and dz/dt."""
        out = []
        for i in (0, 1):
            lg, c = leg(model.body, q, ph.foot[i]), ph.contact[i]
            out.append(jax.jvp(lambda F_s, zi, lg=lg, c=c: ctrl.neural_forcing(
                lg._replace(F_s=F_s), zi, c), (lg.F_s, z[i]),
                (lg.dF_s, ctrl.neural_rhs(lg, z[i], c))))
        return tuple(o[0] for o in out), tuple(o[1] for o in out)

    rates = ctrl.neural_rates()
    # leg a's lags after its take-off drive nothing (no torque) and the next section resets
    # them; leg b's, in swing before its touchdown, are what its stance starts from
    live = (jax.tree.map(lambda _: ph.contact[0], rates), jax.tree.map(lambda _: 1.0, rates))
    return f, rk.Neural((rates, rates), forcing, ctrl.neural_depth(), live,
                        _coupling(model, ph))


def _coupling(model, ph: Phase):
    """The `rk.Coupling` of both legs' neural states (`neural_sources`, `neural_coupling`
    of the controller), or None where no component has a source."""
    ctrl = ph.controller
    per_leg = jax.tree.leaves(ctrl.neural_sources())
    if all(s < 0 for s in per_leg):
        return None
    n = len(per_leg)

    def slopes(t, q, z):
        return tuple(ctrl.neural_coupling(leg(model.body, q, ph.foot[i]), z[i], ph.contact[i])
                     for i in (0, 1))

    return rk.Coupling(tuple(per_leg) + tuple(s + n if s >= 0 else -1 for s in per_leg),
                       slopes)


def tabled(model, method, ln: Lane):
    """method with the weights of its lags tabled for the model's rates (`rk.tabled`), from
    a lane's neural dynamics (any lane: only the rates and the structure are read); method
    itself without lags."""
    if method.lags is None:
        return method
    return rk.tabled(method, _field(model, method, _phase_args(model, ln))[1], ln.t, ln.y)


def _conditions(model, method, ln: Lane) -> Lane:
    """f (FSAL methods), g and m of a lane at its (t, y, phase)."""
    ph = _phase_args(model, ln)
    f = _field(model, method, ph)[0](ln.t, ln.y) if method.fsal else ln.f
    m, _ = failure_margin(model.body, ln.y[0], ph, ln.phase)
    return ln._replace(f=f, g=primary(ln.phase, model.body, ln.y, ln.t, ph), m=m)


def step_gains(model, S):
    return model.controller.gains() if model.policy is None else model.policy(S)


def _begin_step(model, ln: Lane, S, clock) -> Lane:
    """The lane at the section S: body and neural states rebuilt from S (`dynamics`), the
    new stance leg as leg a, touchdown at once if the swing foot is at or below ground; its
    cause is the new step's `entry_cause`."""
    body = model.body
    U = step_gains(model, S)
    ctrl = model.controller.with_gains(U)
    q, z = start_of_step(body, ctrl, S)
    zero = jnp.zeros_like(q.y)
    td = (-clock, zero)
    foot = (zero, swing_foot_x(body, q))
    cause = entry_cause(SINGLE_A, body, q, Phase(ctrl, foot, contact(SINGLE_A), td))
    now = touches_down_at_once(body, q)
    foot, td = trees.where(now, touchdown(body, ctrl, q, zero, foot, td, clock), (foot, td))
    return ln._replace(y=(q, z), t=zero, t_phase=zero, phase=jnp.where(now, DOUBLE, SINGLE_A),
                       foot=foot, td=td, U=U, tries=jnp.zeros_like(ln.tries), S=S, clock=clock,
                       cause=cause)


def start_walk(model, method, proto: Lane, S0, clock0, cell, target, tol):
    """A lane that starts walking from the section state S0 (cell index `cell`)."""
    ln = _begin_step(model, proto._replace(cell=cell), S0, clock0)
    return _conditions(model, method, ln._replace(tr=verdict.start(S0[0], target, tol)))


class Trial(NamedTuple):
    """One trial step: the attempt, its size h (s), acceptance and step-size factor, the
    ending condition g1 and failure margin m1 at its end, and which of them it crossed."""

    att: rk.Attempt
    h: jnp.ndarray
    accepted: jnp.ndarray
    factor: jnp.ndarray
    g1: jnp.ndarray
    m1: jnp.ndarray
    fired: jnp.ndarray
    failed: jnp.ndarray


AIM_PAST = 0.05
"""How far past the secant estimate of its event a rejected trial step that crossed it aims
the next one, as a fraction of the estimate (`aim_past_event`)."""


def aim_past_event(factor, g0, g1):
    """The step-size factor after a rejected trial step, given the phase's ending condition
    at its start (g0) and at its rejected end (g1): if the step crossed it, at least the
    factor that ends the next step just past the crossing's secant estimate, where that is
    below `rk.SAFETY` (so that a rejected step still shrinks). The dynamics beyond an event
    are the old phase's, continued, and may have a kink there that the step's error sees
    but the walk never reaches (nmF's Sat corner, eq. 2.16, in the trailing leg's stance
    continued past its take-off): without this, such steps are rejected until one ends
    before the kink (docs/engine.md, "Aimed at the event")."""
    over = crossed(g0, g1)
    aim = g0 / jnp.where(over, g0 - g1, 1.0) * (1.0 + AIM_PAST)
    return jnp.where(over & (aim <= rk.SAFETY), jnp.maximum(factor, aim), factor)


def trial(model, method, solver: Solver, ln: Lane) -> Trial:
    """One trial step of the lane, its acceptance and what it crossed."""
    ph = _phase_args(model, ln)
    f, neural = _field(model, method, ph)
    h = rk.step_size(method, ln.h, ln.t_phase + solver.max_phase_time - ln.t)
    f0 = ln.f if method.fsal else f(ln.t, ln.y)
    att = rk.attempt(method, f, neural, ln.t, ln.y, f0, h, solver.rtol, solver.atol)
    accepted = att.err < 1.0
    g1 = primary(ln.phase, model.body, att.y1, ln.t + h, ph)
    factor = rk.step_factor(att.err, accepted)
    factor = jnp.where(accepted, factor, aim_past_event(factor, ln.g, g1))
    m1 = failure_margin(model.body, att.y1[0], ph, ln.phase)[0]
    fired = accepted & crossed(ln.g, g1)
    failed = accepted & crossed(ln.m, m1)
    return Trial(att, h, accepted, factor, g1, m1, fired, failed)


def first_sizes(ln: Lane, tr: Trial, accepted):
    """`Lane.h0` after a trial step: the size the controller proposes after it (h times
    its factor) for the lane's phase if it is the phase's first accepted step."""
    first = accepted & (ln.t == ln.t_phase)
    return tuple(jnp.where(first & (ln.phase == p), tr.h * tr.factor, h)
                 for p, h in zip(PHASES, ln.h0, strict=True))


def start_size(ln: Lane):
    """The step size that a lane entering its phase starts with: the phase's `Lane.h0`,
    once known, else h. A reset (a touchdown's new leg force, the section's new neural
    states) starts a transient that the step before it did not see; its first step is about
    the size it needed in the last walking step, which the controller would otherwise reach
    after rejections (nmF: 3-4 at touchdown and at the section, docs/engine.md)."""
    h0 = jnp.stack(ln.h0)[ln.phase]
    return jnp.where(h0 > 0, h0, ln.h)


def stability(steps, ln: Lane, rule, window, target, tol):
    """The verdict of rule (an index into RULES) for a lane that has finished, of a walk of
    `steps` steps (`verdict.verdict`, the rule of every path)."""
    return verdict.verdict(rule, ln.tr, ln.n >= steps, window, steps, target, tol)


def needs_load(ln: Lane, tr: Trial):
    """Whether the event of a lane's trial step is located on a condition that reads the
    forces (`LOAD_PHASES`): its primary condition crossed in such a phase."""
    return tr.fired & jnp.isin(ln.phase, jnp.asarray(LOAD_PHASES))


def event_values(model, method, ln: Lane, tr: Trial, among=PHASES):
    """Float[len(NODES)]: the condition that the event of a lane's trial step is located on
    (the phase's primary condition, or the failure margin where only that crossed) at the
    step's NODES, the ends as the trial step saw them (so that the samples change sign).
    among: as `primary` (a lane in another phase must have crossed its failure margin only,
    `needs_load`)."""
    body = model.body
    ph = _phase_args(model, ln)
    neural = _field(model, method, ph)[1]
    by_fail = ~tr.fired  # only the failure margin crossed: locate that

    def cond(theta):
        y = rk.dense(method, ln.y, tr.att.k, tr.h, theta, neural)
        g = primary(ln.phase, body, y, ln.t + theta * tr.h, ph, among)
        return jnp.where(by_fail, failure_margin(body, y[0], ph, ln.phase)[0], g)

    values = jax.vmap(cond)(jnp.asarray(NODES[0]))
    values = values.at[0].set(jnp.where(by_fail, ln.m, ln.g))
    return values.at[-1].set(jnp.where(by_fail, tr.m1, tr.g1))


def at_event(model, method, steps, ln: Lane, tr: Trial, values, target, tol) -> Lane:
    """Locate the event of an event lane in its step, from its `event_values`, and apply the
    phase's reset there (a walk of `steps` steps)."""
    body = model.body
    ph = _phase_args(model, ln)
    att, h, p = tr.att, tr.h, ln.phase
    by_fail = ~tr.fired
    neural = _field(model, method, ph)[1]
    x, w = NODES
    theta = interpolant_root(values, jnp.asarray(x), jnp.asarray(w))
    y = rk.dense(method, ln.y, att.k, h, theta, neural)
    t = ln.t + theta * h
    q = y[0]
    at = ln._replace(y=y, t=t, t_phase=t, tries=jnp.zeros_like(ln.tries))

    foot, td = touchdown(body, ph.controller, q, t, ln.foot, ln.td, ln.clock)
    down = at._replace(phase=jnp.full_like(p, DOUBLE), foot=foot, td=td)
    takeoff = at._replace(phase=jnp.full_like(p, SINGLE_B),
                          cause=entry_cause(SINGLE_B, body, q, ph))
    S = state_to_section(q)
    clock = ph.controller.next_clock(ln.clock, t, t - ln.td[1])
    walked = at._replace(n=ln.n + 1, S=S, clock=clock, tr=verdict.track(ln.tr, S[0], target, tol))
    section = _begin_step(model, walked, S, clock)
    section = section._replace(cause=jnp.where(walked.n < steps, section.cause, Cause.none))

    new = trees.where(p == SINGLE_A, down, trees.where(p == DOUBLE, takeoff, section))
    new = _conditions(model, method, new._replace(h=start_size(new)))
    # a phase that failed keeps its last section (S, n) and reports the cause; a failure on
    # entering the next phase is reported from there
    failed = event_cause(by_fail, body, q, ph, p)
    new = trees.where(failed != Cause.none, ln, new)
    cause = jnp.where(failed != Cause.none, failed, new.cause)
    return new._replace(cause=cause, waits=ln.waits - 1)  # this event found its slot

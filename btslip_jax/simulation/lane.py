"""One lane of the batched engine (`engine`): a walk advanced one adaptive solver step at a
time through its phases (single support, double support, single support to the section), with
its events located on the step's dense output (`roots`) and its stability tracked at each
section. Every function is elementwise in the lane (the engine vmaps it)."""

from typing import NamedTuple

import jax
import jax.numpy as jnp

from btslip_jax.mechanics.legs import leg
from btslip_jax.simulation import rk
from btslip_jax.simulation.dynamics import (
    Phase,
    contact,
    failure_margin,
    foot_placement,
    no_midstance,
    primary,
    start_of_step,
    state_to_section,
    swing_foot_x,
    touchdown_gap,
    vector_field,
)
from btslip_jax.simulation.roots import chebyshev_points, interpolant_root

NODES = chebyshev_points(9)
"""Where an event condition is sampled in the step that crossed it (`roots`)."""


class Config(NamedTuple):
    """Static settings of one engine compilation.

    steps: steps per walk; lanes: walks side by side per device; event_slots, refill_slots:
    lanes per iteration that may locate an event or start a new walk."""

    steps: int
    lanes: int = 256
    event_slots: int = 32
    refill_slots: int = 16


class Lane(NamedTuple):
    """The state of one lane (all fields scalars or small tuples of scalars).

    y = (q, z) at time t (s since the section that began this step); f: f_E(t, y) (kept for
    FSAL methods); h: next step size (s); phase 0/1/2 and its start time t_phase; foot, td:
    feet x (m) and touchdown times (s) of legs a, b; U: gains of this step; g, m: the phase's
    ending condition and the failure margin at (t, y); n: steps walked; tries: solver steps
    in this phase; cause: failure code; cell: the start state's index (-1: idle); S: last
    section state; clock: the stance leg's clock at S (s; `AbstractController`); v_prev, run,
    inband:
    stability trackers (last section speed, consecutive small speed changes, all speeds in
    band)."""

    y: tuple
    f: tuple
    t: jnp.ndarray
    h: jnp.ndarray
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
    v_prev: jnp.ndarray
    run: jnp.ndarray
    inband: jnp.ndarray
    trials: jnp.ndarray
    accepted: jnp.ndarray
    waits: jnp.ndarray


def _phase_args(model, ln: Lane) -> Phase:
    return Phase(model.controller.with_gains(ln.U), ln.foot, contact(ln.phase), ln.td)


def _field(model, ph: Phase):
    """(f, solve) of `rk.attempt`: the vector field, and the implicit neural stage of the legs
    at a stage's body state."""

    def f(t, y):
        return vector_field(model.body, y, t, ph)[0]

    def solve(t, q, z_star, dt):
        return tuple(ph.controller.neural_implicit(leg(model.body, q, ph.foot[i]), z_star[i],
                                                   ph.contact[i], dt) for i in (0, 1))

    return f, solve


def _conditions(model, method, ln: Lane) -> Lane:
    """f (FSAL methods), g and m of a lane at its (t, y, phase)."""
    ph = _phase_args(model, ln)
    f = _field(model, ph)[0](ln.t, ln.y) if method.fsal else ln.f
    m, _ = failure_margin(model.body, ln.y[0], ph, ln.phase)
    return ln._replace(f=f, g=primary(ln.phase, model.body, ln.y, ln.t, ph), m=m)


def step_gains(model, S):
    return model.controller.gains() if model.policy is None else model.policy(S)


def _begin_step(model, ln: Lane, S, clock) -> Lane:
    """The lane at the section S: body and neural states rebuilt from S (`dynamics`), the
    new stance leg as leg a, touchdown at once if the swing foot is at or below ground."""
    body = model.body
    U = step_gains(model, S)
    q, z = start_of_step(body, model.controller.with_gains(U), S)
    now = touchdown_gap(body, q) <= 0
    zero = jnp.zeros_like(q.y)
    foot = (zero, jnp.where(now, foot_placement(body, q), swing_foot_x(body, q)))
    return ln._replace(y=(q, z), t=zero, t_phase=zero, phase=jnp.where(now, 1, 0), foot=foot,
                       td=(-clock, zero), U=U, tries=jnp.zeros_like(ln.tries), S=S, clock=clock)


def start_walk(model, method, proto: Lane, S0, clock0, cell, target, tol):
    """A lane that starts walking from the section state S0 (cell index `cell`)."""
    ln = _begin_step(model, proto._replace(cell=cell), S0, clock0)
    ln = ln._replace(v_prev=S0[0], run=jnp.zeros_like(proto.run),
                     inband=jnp.abs(S0[0] - target) <= tol)
    ln = _conditions(model, method, ln)
    _, c0 = failure_margin(model.body, ln.y[0], _phase_args(model, ln), ln.phase)
    return ln._replace(cause=jnp.where(ln.m <= 0, c0, 0))


class Trial(NamedTuple):
    att: rk.Attempt
    h: jnp.ndarray
    accepted: jnp.ndarray
    factor: jnp.ndarray
    g1: jnp.ndarray
    m1: jnp.ndarray
    cause1: jnp.ndarray
    fired: jnp.ndarray
    failed: jnp.ndarray


def trial(model, method, ln: Lane) -> Trial:
    """One trial step of the lane, its acceptance and what it crossed."""
    ph = _phase_args(model, ln)
    f, solve = _field(model, ph)
    h = jnp.minimum(ln.h, ln.t_phase + model.max_phase_time - ln.t)
    f0 = ln.f if method.fsal else f(ln.t, ln.y)
    att = rk.attempt(method, f, solve, ln.t, ln.y, f0, h, model.rtol, model.atol)
    accepted = att.err < 1.0
    factor = rk.step_factor(att.err, accepted)
    g1 = primary(ln.phase, model.body, att.y1, ln.t + h, ph)
    m1, cause1 = failure_margin(model.body, att.y1[0], ph, ln.phase)
    fired = accepted & (ln.g > 0) & (g1 <= 0)
    failed = accepted & (ln.m > 0) & (m1 <= 0)
    return Trial(att, h, accepted, factor, g1, m1, cause1, fired, failed)


def stability(cfg: Config, ln: Lane, rule, window, target, tol):
    """The verdict of rule (an index into RULES) for a lane that has finished (see
    `walk.is_stable`)."""
    survived = ln.n >= cfg.steps
    verdicts = jnp.stack([ln.run >= jnp.minimum(window, cfg.steps),  # settled
                          jnp.abs(ln.S[0] - target) <= tol,  # final
                          ln.inband,  # every
                          jnp.asarray(True)])  # survive
    return survived & verdicts[rule]


def at_event(model, method, ln: Lane, tr: Trial, target, tol) -> Lane:
    """Locate the event of an event lane in its step and apply the phase's reset there."""
    body = model.body
    ph = _phase_args(model, ln)
    att, h, p = tr.att, tr.h, ln.phase
    by_fail = ~tr.fired  # only the failure margin crossed: locate that

    def cond(theta):
        y = rk.dense(method, ln.y, att.k, h, theta)
        g = primary(p, body, y, ln.t + theta * h, ph)
        return jnp.where(by_fail, failure_margin(body, y[0], ph, p)[0], g)

    x, w = NODES
    values = jax.vmap(cond)(jnp.asarray(x))
    # the ends as the trial step saw them, so that the samples change sign
    values = values.at[0].set(jnp.where(by_fail, ln.m, ln.g))
    values = values.at[-1].set(jnp.where(by_fail, tr.m1, tr.g1))
    theta = interpolant_root(values, jnp.asarray(x), jnp.asarray(w))
    y = rk.dense(method, ln.y, att.k, h, theta)
    t = ln.t + theta * h
    q = y[0]
    m_ev, c_ev = failure_margin(body, q, ph, p)
    fail = by_fail | (m_ev < 0)
    at = ln._replace(y=y, t=t, t_phase=t, tries=jnp.zeros_like(ln.tries))

    touchdown = at._replace(phase=jnp.ones_like(p), foot=(ln.foot[0], foot_placement(body, q)),
                            td=(ln.td[0], ph.controller.touchdown_clock(t, ln.clock)))
    takeoff = at._replace(phase=jnp.full_like(p, 2))
    past = no_midstance(body, q, ph)

    S = state_to_section(q)
    v = S[0]
    n = ln.n + 1
    small = jnp.abs(v - ln.v_prev) <= tol
    clock = ph.controller.next_clock(ln.clock, t, t - ln.td[1])
    walked = at._replace(n=n, S=S, clock=clock, v_prev=v,
                         run=jnp.where(small, ln.run + 1, 0),
                         inband=ln.inband & (jnp.abs(v - target) <= tol))
    section = _begin_step(model, walked, S, clock)

    new = jax.tree.map(lambda a, b, c: jnp.where(p == 0, a, jnp.where(p == 1, b, c)),
                       touchdown, takeoff, section)
    new = _conditions(model, method, new)
    cause = jnp.where(fail, c_ev, jnp.where((p == 1) & past, 6, 0))
    # a failed lane keeps its last section (S, n) and reports the cause
    new = jax.tree.map(lambda a, b: jnp.where(cause != 0, a, b), ln, new)
    return new._replace(cause=cause, waits=ln.waits - 1)  # this event found its slot

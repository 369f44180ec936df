"""Many walks at once: the batched lane engine behind basins and other sweeps.

`walk_cells(model, S0, clock, ...)` walks every start state of a batch (a chunk of a sweep)
and returns per cell the steps walked, the failure cause, the last section state and the
stability verdict, the same quantities as `walk` (which stays the differentiable, one-walk
path). The design, and why:

* **Lanes that never wait.** Each device runs ``lanes`` walks side by side in one compiled
  ``while_loop``; every iteration each lane takes one adaptive solver step in its own phase
  (single support, double support, single support to the section: `dynamics`). A lane whose
  walk ends (it fell, or walked all its steps) takes the next start state from the device's
  queue, so no lane idles while others finish, and a fallen walk costs nothing further.
* **Rare work on a few lanes.** Locating an event (a bracketed Illinois root find on the
  step's dense output, `roots`) and resetting at it, and starting a new walk, are needed by
  a few lanes per iteration; they are gathered into small fixed-size slot batches
  (``event_slots``, ``refill_slots``) instead of being computed, masked, on every lane. A lane
  whose event finds no free slot repeats the same trial step in the next iteration, so its
  walk is the same whatever its neighbours do.
* **One array per scalar.** The state is a pytree of scalars per lane (`BodyState`, the
  controllers' neural states); XLA keeps one contiguous array per component.
* **Every core.** The cells are split over all local devices (`jax.shard_map`); each device
  runs its own loop, with no collective inside it. On CPU, `devices.use_all_cores` (called by
  the CLI and the benchmarks) makes one device per core.
* **The stiff neural lags implicitly.** nmF's 1 ms lags are integrated by an IMEX method
  (`rk`), so the mechanics set the step size.

Every lane's result depends on its own start state only (not on the batch, the lane count or
the device count): identical verdicts, steps and causes on any number of devices.
"""

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree
from jax.sharding import Mesh, PartitionSpec

from btslip_jax.mechanics.legs import leg
from btslip_jax.simulation import rk
from btslip_jax.simulation.dynamics import (
    Phase,
    foot_placement,
    margins,
    section_gap,
    start_of_step,
    state_to_section,
    swing_foot_x,
    takeoff_load,
    touchdown_gap,
    vector_field,
)
from btslip_jax.simulation.roots import chebyshev_points, interpolant_root
from btslip_jax.simulation.step import default_clock

TAIL_SHRINK = 8
"""Once the queue is empty and at most lanes / TAIL_SHRINK walks are left, they are moved to a
loop that many times narrower (the last walks would otherwise pay for every idle lane)."""
NODES = chebyshev_points(9)
"""Where an event condition is sampled in the step that crossed it (`roots`)."""
RULES = ("settled", "final", "every", "survive")
_MARGIN_CAUSE = np.array([1, 2, 2, 3])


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


class Cells(NamedTuple):
    """Per-cell results: steps walked, failure cause (`CAUSES`), last section state
    Float[N 5], preflex clock (s) and the stability verdict; and where the work went: solver
    steps tried (trials) and accepted (not counting the steps that ended at an event), waits
    for an event slot, and the loop iteration of its device at which the walk finished."""

    steps: jnp.ndarray
    cause: jnp.ndarray
    S: jnp.ndarray
    clock: jnp.ndarray
    stable: jnp.ndarray
    trials: jnp.ndarray
    accepted: jnp.ndarray
    waits: jnp.ndarray
    finished: jnp.ndarray


# --------------------------------------------------------------------------- one lane


def _phase_args(model, ln: Lane) -> Phase:
    p = ln.phase
    contact = (jnp.where(p < 2, 1.0, 0.0), jnp.where(p > 0, 1.0, 0.0))
    return Phase(model.controller.with_gains(ln.U), ln.foot, contact, ln.td)


def _field(model, ph: Phase):
    """(f, solve) of `rk.attempt`: the vector field, and the implicit neural stage of the legs
    at a stage's body state."""

    def f(t, y):
        return vector_field(model.body, y, t, ph)[0]

    def solve(t, q, z_star, dt):
        return tuple(ph.controller.neural_implicit(leg(model.body, q, ph.foot[i]), z_star[i],
                                                   ph.contact[i], dt) for i in (0, 1))

    return f, solve


def _primary(body, y, t, ph: Phase, p):
    """The ending condition of the lane's phase p (`dynamics.primary`, p traced)."""
    return jnp.where(p == 0, touchdown_gap(body, y[0]),
                     jnp.where(p == 1, takeoff_load(body, y, t, ph), section_gap(body, y[0], ph)))


def _failure(body, q, ph: Phase, p):
    """(smallest failure margin, its cause code) in phase p (`dynamics.failure_margin`)."""
    lg = leg(body, q, jnp.where(p == 0, ph.foot[0], ph.foot[1]))
    m = margins(body, q, lg)
    m = m.at[3].set(jnp.where(p == 1, jnp.inf, m[3]))
    return jnp.min(m), jnp.asarray(_MARGIN_CAUSE)[jnp.argmin(m)]


def _conditions(model, method, ln: Lane) -> Lane:
    """f (FSAL methods), g and m of a lane at its (t, y, phase)."""
    ph = _phase_args(model, ln)
    f = _field(model, ph)[0](ln.t, ln.y) if method.fsal else ln.f
    m, _ = _failure(model.body, ln.y[0], ph, ln.phase)
    return ln._replace(f=f, g=_primary(model.body, ln.y, ln.t, ph, ln.phase), m=m)


def _gains(model, S):
    return model.controller.gains() if model.policy is None else model.policy(S)


def _begin_step(model, ln: Lane, S, clock) -> Lane:
    """The lane at the section S: body and neural states rebuilt from S (`dynamics`), the
    new stance leg as leg a, touchdown at once if the swing foot is at or below ground."""
    body = model.body
    U = _gains(model, S)
    q, z = start_of_step(body, model.controller.with_gains(U), S)
    now = touchdown_gap(body, q) <= 0
    zero = jnp.zeros_like(q.y)
    foot = (zero, jnp.where(now, foot_placement(body, q), swing_foot_x(body, q)))
    return ln._replace(y=(q, z), t=zero, t_phase=zero, phase=jnp.where(now, 1, 0), foot=foot,
                       td=(-clock, zero), U=U, tries=jnp.zeros_like(ln.tries), S=S, clock=clock)


def _fresh(model, method, proto: Lane, S0, clock0, cell, target, tol):
    """A lane that starts walking from the section state S0 (cell index `cell`)."""
    ln = _begin_step(model, proto._replace(cell=cell), S0, clock0)
    ln = ln._replace(v_prev=S0[0], run=jnp.zeros_like(proto.run),
                     inband=jnp.abs(S0[0] - target) <= tol)
    ln = _conditions(model, method, ln)
    _, c0 = _failure(model.body, ln.y[0], _phase_args(model, ln), ln.phase)
    return ln._replace(cause=jnp.where(ln.m <= 0, c0, 0))


class _Trial(NamedTuple):
    att: rk.Attempt
    h: jnp.ndarray
    accepted: jnp.ndarray
    factor: jnp.ndarray
    g1: jnp.ndarray
    m1: jnp.ndarray
    cause1: jnp.ndarray
    fired: jnp.ndarray
    failed: jnp.ndarray


def _trial(model, method, ln: Lane) -> _Trial:
    """One trial step of the lane, its acceptance and what it crossed."""
    ph = _phase_args(model, ln)
    f, solve = _field(model, ph)
    h = jnp.minimum(ln.h, ln.t_phase + model.max_phase_time - ln.t)
    f0 = ln.f if method.fsal else f(ln.t, ln.y)
    att = rk.attempt(method, f, solve, ln.t, ln.y, f0, h, model.rtol, model.atol)
    accepted = att.err < 1.0
    factor = rk.step_factor(att.err, accepted)
    g1 = _primary(model.body, att.y1, ln.t + h, ph, ln.phase)
    m1, cause1 = _failure(model.body, att.y1[0], ph, ln.phase)
    up = (ln.g <= 0) & (g1 > 0)
    down = (ln.g > 0) & (g1 <= 0)
    fired = accepted & jnp.where(ln.phase == 2, up, down)
    failed = accepted & (ln.m > 0) & (m1 <= 0)
    return _Trial(att, h, accepted, factor, g1, m1, cause1, fired, failed)


def _stability(cfg: Config, ln: Lane, rule, window, target, tol):
    """The verdict of rule (an index into RULES) for a lane that has finished (see
    `walk.is_stable`)."""
    survived = ln.n >= cfg.steps
    verdicts = jnp.stack([ln.run >= jnp.minimum(window, cfg.steps),  # settled
                          jnp.abs(ln.S[0] - target) <= tol,  # final
                          ln.inband,  # every
                          jnp.asarray(True)])  # survive
    return survived & verdicts[rule]


def _at_event(model, method, ln: Lane, tr: _Trial, target, tol) -> Lane:
    """Locate the event of an event lane in its step and apply the phase's reset there."""
    body = model.body
    ph = _phase_args(model, ln)
    att, h, p = tr.att, tr.h, ln.phase
    by_fail = ~tr.fired  # only the failure margin crossed: locate that

    def cond(theta):
        y = rk.dense(method, ln.y, att.k, h, theta)
        g = _primary(body, y, ln.t + theta * h, ph, p)
        return jnp.where(by_fail, _failure(body, y[0], ph, p)[0], g)

    x, w = NODES
    values = jax.vmap(cond)(jnp.asarray(x))
    # the ends as the trial step saw them, so that the samples change sign
    values = values.at[0].set(jnp.where(by_fail, ln.m, ln.g))
    values = values.at[-1].set(jnp.where(by_fail, tr.m1, tr.g1))
    theta = interpolant_root(values, jnp.asarray(x), jnp.asarray(w))
    y = rk.dense(method, ln.y, att.k, h, theta)
    t = ln.t + theta * h
    q = y[0]
    m_ev, c_ev = _failure(body, q, ph, p)
    fail = by_fail | (m_ev < 0)
    at = ln._replace(y=y, t=t, t_phase=t, tries=jnp.zeros_like(ln.tries))

    touchdown = at._replace(phase=jnp.ones_like(p), foot=(ln.foot[0], foot_placement(body, q)),
                            td=(ln.td[0], ph.controller.touchdown_clock(t, ln.clock)))
    takeoff = at._replace(phase=jnp.full_like(p, 2))
    past = section_gap(body, q, ph) > 0  # take-off after the hip passed the new foot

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


# --------------------------------------------------------------------------- one device


def _slots(mask, k):
    """Indices of the first k lanes where mask holds (padded with len(mask): dropped)."""
    n = mask.shape[0]
    rank = jnp.cumsum(mask) - 1
    take = mask & (rank < k)
    idx = jnp.full(k, n).at[jnp.where(take, rank, k)].set(jnp.arange(n), mode="drop")
    return idx, take


def _packer(example):
    """(pack, unpack) between a pytree of scalars and one float vector: a batch of lanes is
    one Float[W L] array, so gathering or scattering lanes is one operation, not one per
    field. Integer and boolean fields round-trip exactly through float64."""
    _, unravel = ravel_pytree(example)
    return (lambda tree: ravel_pytree(tree)[0]), unravel


def _lanewise(f, *args, out_axes=1):
    """f over the lanes of packed Float[W L] arrays (vmap over axis 1)."""
    return jax.vmap(f, in_axes=1, out_axes=out_axes)(*args)


def _device_run(model, cfg: Config, S0, clock0, rule, window, target, band):
    """Walk the cells S0: Float[n 5] of one device (rows that are not finite are skipped);
    returns the Cells of its cells."""
    S_safe = jnp.where(jnp.isfinite(S0), S0, S0[0])  # padding rows: never walked
    method = rk.method_for(_proto_state(model, S_safe[0])[1])
    n_cells = S0.shape[0]
    L, K, R = cfg.lanes, min(cfg.event_slots, cfg.lanes), min(cfg.refill_slots, cfg.lanes)
    R = min(R, max(L // TAIL_SHRINK, 1))
    tol = band * target
    proto = _proto(model, S_safe[0])
    pack, unpack = _packer(proto)

    def result(ln, it):
        return _result(cfg, ln, rule, window, target, tol, it)

    pack_out, unpack_out = _packer(result(proto, jnp.zeros((), int)))
    pack_trial, unpack_trial = _packer(_trial(model, method, proto))
    cell_row = _row_of(proto, "cell")

    def fresh(cell):
        i = jnp.minimum(cell, n_cells - 1)
        real = (cell < n_cells) & jnp.all(jnp.isfinite(S0[i]))
        return pack(_fresh(model, method, proto, S_safe[i], clock0[i],
                           jnp.where(real, cell, -1), target, tol))

    def finish(lanes, out, it):
        """Write the results of finished lanes (cause set, or all steps walked); idle them."""
        def one(v):
            ln = unpack(v)
            done = (ln.cell >= 0) & ((ln.cause != 0) | (ln.n >= cfg.steps))
            return pack_out(result(ln, it)), done, ln.cell

        res, done, cell = _lanewise(one, lanes, out_axes=(1, 0, 0))
        out = out.at[:, jnp.where(done, cell, n_cells)].set(res, mode="drop")
        return out, lanes.at[cell_row].set(jnp.where(done, -1.0, lanes[cell_row]))

    def advance(v):
        """One trial step of a lane: accepted, rejected, or an event to locate."""
        ln = unpack(v)
        tr = _trial(model, method, ln)
        active = ln.cell >= 0
        bad = ~jnp.isfinite(tr.att.err) | (ln.tries >= model.max_steps)
        event = active & (tr.fired | tr.failed) & ~bad
        acc = tr.accepted & ~event & active
        t1 = ln.t + tr.h
        timeout = acc & (t1 >= (ln.t_phase + model.max_phase_time) * (1 - 1e-12))
        new = ln._replace(
            y=_where(acc, tr.att.y1, ln.y),
            f=_where(acc, tr.att.f1, ln.f) if method.fsal else ln.f,
            t=jnp.where(acc, t1, ln.t), g=jnp.where(acc, tr.g1, ln.g),
            m=jnp.where(acc, tr.m1, ln.m), h=jnp.where(event, ln.h, tr.h * tr.factor),
            tries=ln.tries + 1,
            cause=jnp.where(active & bad, 5, jnp.where(timeout, 4, ln.cause)),
            trials=ln.trials + active, accepted=ln.accepted + acc, waits=ln.waits + event)
        return pack(new), event, pack_trial(tr)

    def locate(v, w):
        """The event of a slotted lane, in the trial step that crossed it."""
        return pack(_at_event(model, method, unpack(v), unpack_trial(w), target, tol))

    def body(carry, L, K):
        lanes, nxt, out, it = carry
        stepped, event, trials = _lanewise(advance, lanes, out_axes=(1, 0, 1))
        idx, _ = _slots(event, K)
        take = jnp.minimum(idx, L - 1)
        located = _lanewise(locate, stepped[:, take], trials[:, take])
        lanes = stepped.at[:, idx].set(located, mode="drop")
        out, lanes = finish(lanes, out, it)

        idle = lanes[cell_row] < 0
        left = n_cells - nxt

        def refill(args):
            lanes, nxt, out = args
            ridx, take = _slots(idle, R)
            valid = (jnp.arange(R) < jnp.sum(take)) & (nxt + jnp.arange(R) < n_cells)
            lanes = lanes.at[:, jnp.where(valid, ridx, L)].set(
                jax.vmap(fresh, out_axes=1)(nxt + jnp.arange(R)), mode="drop")
            out, lanes = finish(lanes, out, it)  # a walk may start failed (beyond a margin)
            return lanes, nxt + jnp.sum(valid), out

        do_refill = (left > 0) & (jnp.sum(idle) >= jnp.minimum(R, left))
        lanes, nxt, out = jax.lax.cond(do_refill, refill, lambda a: a, (lanes, nxt, out))
        return lanes, nxt, out, it + 1

    def walking(carry, shrink):
        """Some lane still walks, or the queue has cells; with shrink: stop once the queue is
        empty and at most `shrink` lanes walk (they finish in a narrower loop)."""
        lanes, nxt, _, _ = carry
        n_active = jnp.sum(lanes[cell_row] >= 0)
        go = (n_active > 0) | (nxt < n_cells)
        return go if shrink is None else go & ((nxt < n_cells) | (n_active > shrink))

    lanes = jax.vmap(fresh, out_axes=1)(jnp.arange(L))
    it = jnp.zeros((), int)
    out = jnp.zeros((pack_out(result(proto, it)).shape[0], n_cells))
    out, lanes = finish(lanes, out, it)
    carry = (lanes, jnp.asarray(min(L, n_cells)), out, it)
    L_tail = max(L // TAIL_SHRINK, 1)
    if L_tail < L:  # the last walks in a loop of fewer lanes, whose iterations cost less
        carry = jax.lax.while_loop(lambda c: walking(c, L_tail), lambda c: body(c, L, K), carry)
        lanes, nxt, out, it = carry
        idx, _ = _slots(lanes[cell_row] >= 0, L_tail)
        tail = lanes[:, jnp.minimum(idx, L - 1)]
        tail = tail.at[cell_row].set(jnp.where(idx < L, tail[cell_row], -1.0))
        carry = (tail, nxt, out, it)
        L, K = L_tail, max(K // TAIL_SHRINK, 1)
    out = jax.lax.while_loop(lambda c: walking(c, None), lambda c: body(c, L, K), carry)[2]
    return _lanewise(unpack_out, out, out_axes=0)


def _row_of(proto: Lane, field):
    """Row of a scalar Lane field in the packed vector (leaves are packed in order)."""
    before = proto[: Lane._fields.index(field)]
    return sum(int(np.prod(np.shape(a))) for a in jax.tree.leaves(before))


def _result(cfg, ln: Lane, rule, window, target, tol, it) -> Cells:
    """The Cells entry of a finished lane (at loop iteration it)."""
    return Cells(steps=ln.n, cause=ln.cause, S=ln.S, clock=ln.clock,
                 stable=_stability(cfg, ln, rule, window, target, tol), trials=ln.trials,
                 accepted=ln.accepted, waits=ln.waits, finished=it)


def _where(mask, a, b):
    return jax.tree.map(lambda x, y: jnp.where(mask, x, y), a, b)


def _proto_state(model, S):
    return start_of_step(model.body, model.controller.with_gains(_gains(model, S)), S)


def _proto(model, S):
    """A lane with every field of the right type (values overwritten by `_fresh`)."""
    U = _gains(model, S)
    q, z = start_of_step(model.body, model.controller.with_gains(U), S)
    zero = jnp.zeros_like(q.y)
    i0 = jnp.zeros((), int)
    f = jax.tree.map(jnp.zeros_like, (q, z))
    return Lane(y=(q, z), f=f, t=zero, h=jnp.full_like(zero, 1e-3), phase=i0, t_phase=zero,
                foot=(zero, zero), td=(zero, zero), U=U, g=zero, m=zero, n=i0, tries=i0,
                cause=i0, cell=i0, S=S, clock=zero, v_prev=zero, run=i0,
                inband=jnp.asarray(True), trials=i0, accepted=i0, waits=i0)


class Params(eqx.Module):
    """What a batch of walks shares: the model (every parameter a traced array), the stability
    reading (rule: index into RULES; window: steps; target speed and band, m/s), and the
    static Config. Only the Config and the model's kind decide the compilation."""

    model: eqx.Module
    rule: jnp.ndarray
    window: jnp.ndarray
    target: jnp.ndarray
    band: jnp.ndarray
    cfg: Config = eqx.field(static=True)


LANES = 256
"""Default walks side by side per device. Wider batches cost less per walk and iteration
until the lanes outnumber the device's walks; see benchmarks/basin.py."""


def make_params(model, *, steps=50, rule="settled", target_speed=None, band=0.05, window=10,
                lanes=LANES, event_slots=None, refill_slots=None) -> Params:
    """Params of `batch_fn` (see `walk_cells` for the arguments), validated. event_slots,
    refill_slots default to lanes / 8 and lanes / 16 (an event every ~9 solver steps)."""
    event_slots = max(8, lanes // 8) if event_slots is None else event_slots
    refill_slots = max(4, lanes // 16) if refill_slots is None else refill_slots
    if rule not in RULES:
        raise ValueError(f"rule must be one of {RULES}, got {rule!r}")
    for name, v in (("steps", steps), ("window", window), ("lanes", lanes),
                    ("event_slots", event_slots), ("refill_slots", refill_slots)):
        if int(v) != v or v < 1:
            raise ValueError(f"{name} must be a positive integer, got {v!r}")
    target = model.speed if target_speed is None else float(target_speed)
    cfg = Config(steps=int(steps), lanes=int(lanes), event_slots=int(event_slots),
                 refill_slots=int(refill_slots))
    return Params(as_arrays(model), jnp.asarray(RULES.index(rule)), jnp.asarray(int(window)),
                  jnp.asarray(target, float), jnp.asarray(band, float), cfg)


def batch_fn(params: Params, batch):
    """Cells of the walks from batch = (S0: Float[B 5], clock: Float[B]), B a
    multiple of the device count, sharded over the devices (`sweep` passes it so). Each
    device walks every d-th cell (round-robin: a similar mix on every device)."""
    S0, clock0 = batch
    devices = jax.devices()
    d = len(devices)
    B = S0.shape[0]
    deal = np.concatenate([np.arange(i, B, d) for i in range(d)])  # device i: i, i + d, ...
    back = np.argsort(deal)
    shared = (params.rule, params.window, params.target, params.band)
    if d == 1:
        return _device_run(params.model, params.cfg, S0, clock0, *shared)
    mesh = Mesh(np.asarray(devices), ("cells",))
    spec = PartitionSpec("cells")
    dyn, static = eqx.partition(params.model, eqx.is_array)

    def local(dyn, S0, clock0, *shared):
        return _device_run(eqx.combine(dyn, static), params.cfg, S0, clock0, *shared)

    cells = jax.shard_map(local, mesh=mesh, in_specs=(PartitionSpec(), spec, spec) +
                          (PartitionSpec(),) * len(shared), out_specs=spec,
                          check_vma=False)(dyn, S0[deal], clock0[deal], *shared)
    return jax.tree.map(lambda a: a[back], cells)


def as_arrays(model):
    """The model with every Python number leaf a float64 array: parameter values are then
    traced arguments of the compiled engine, not constants (one compilation for all values)."""
    def conv(x):
        if isinstance(x, int | float) and not isinstance(x, bool):
            return jnp.asarray(x, float)
        return x

    return jax.tree.map(conv, model)


def check_states(S0, name="S0"):
    """S0 as a float array Float[N 5]; ValueError unless finite, of that shape, N > 0."""
    S0 = np.asarray(S0, float)
    if S0.ndim != 2 or S0.shape[1] != 5 or len(S0) == 0 or not np.all(np.isfinite(S0)):
        raise ValueError(f"{name} must be a finite array of shape (N, 5), N > 0, got "
                         f"shape {S0.shape}")
    return S0


CHUNK = 4096
"""Cells per engine call of a long sweep (its checkpoint granularity). One call walks its cells
from one queue per device: a bigger chunk loses less at its end, where the last long walks
finish while lanes idle."""


def chunk_for(n):
    """Cells per call for a sweep of n cells: a power of two from 256 up to CHUNK, so that a
    few compiled shapes serve every sweep (the rows beyond n are padding, never walked)."""
    return min(CHUNK, 1 << max(8, int(n - 1).bit_length()))


def walk_cells(model, S0, clock=None, *, chunk_size=None, checkpoint=None, progress=False,
               meta=None, **options):
    """Walk from every row of S0: Float[N 5] (section states, SI units, rad).

    clock: Float[N] preflex clocks (s; default the model's). options: steps (50), rule
    ("settled"), target_speed (m/s, default the model's), band (0.05), window (10): the
    stability reading (`walk.is_stable`); lanes (LANES), event_slots (lanes / 8),
    refill_slots (lanes / 16): the engine's widths per device (module docstring).
    chunk_size (default `chunk_for(N)`), checkpoint, progress, meta: as `simulation.sweep` (a
    checkpointed sweep stopped and started again resumes; meta describes the model for the
    checkpoint, and the engine's settings are added to it).
    Returns (Cells of numpy arrays [N], the sweep's info dict). Compiled once per model kind,
    engine Config and chunk size.
    """
    from btslip_jax.simulation.sweep import sweep

    S0 = check_states(S0)
    n = len(S0)
    clock = np.full(n, float(default_clock(model))) if clock is None else \
        np.asarray(clock, float)
    params = make_params(model, **options)
    chunk = chunk_for(n) if chunk_size is None else int(chunk_size)
    meta = {**(meta or {}), "engine": params.cfg._asdict(),
            "reading": {k: v for k, v in options.items() if k in ("rule", "band", "window")},
            "target_speed": float(params.target), "cells": n}
    out, info = sweep(batch_fn, (S0, clock), params=params, pad_value=np.nan, chunk_size=chunk,
                      checkpoint=checkpoint, meta=meta, progress=progress,
                      label=f"{model.name}, {n} walks of {params.cfg.steps} steps")
    return Cells(*out), info

"""One device's loop of the batched engine (`engine`): `lanes` walks side by side in one
`while_loop`, each lane one adaptive solver step per iteration (`lane`), events and new walks
on a few slot lanes, finished lanes refilled from the device's queue, the tail moved to a
narrower loop."""

from collections.abc import Callable
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

from btslip_jax.constants import Cause
from btslip_jax.simulation import rk, trees, verdict
from btslip_jax.simulation.dynamics import start_of_step
from btslip_jax.simulation.lane import (
    Config,
    Lane,
    Solver,
    at_event,
    event_values,
    first_sizes,
    needs_load,
    stability,
    start_walk,
    step_gains,
    tabled,
    trial,
)
from btslip_jax.simulation.phases import LOAD_PHASES, PHASES

TAIL_SHRINK = 8
"""Once the queue is empty and at most lanes / TAIL_SHRINK walks are left, they are moved to a
loop that many times narrower (the last walks would otherwise pay for every idle lane); a
device given at most that many cells compiles that narrow loop alone."""

TAIL_SHRINK_LAGS = 4
"""TAIL_SHRINK for models with neural states (nmF): their long walks (1,500 trial steps and
more) keep more lanes busy once the queue is empty, so a wider tail starts sooner
(docs/engine.md, "A wider tail for nmF")."""


def tail_width(cfg: Config, method: rk.Method) -> int:
    """Lanes of the loop that a device's last walks finish in: cfg.tail_lanes, or lanes /
    TAIL_SHRINK (TAIL_SHRINK_LAGS for a method with `rk.Lags`), at most lanes."""
    if cfg.tail_lanes is not None:
        return min(cfg.tail_lanes, cfg.lanes)
    return max(cfg.lanes // (TAIL_SHRINK if method.lags is None else TAIL_SHRINK_LAGS), 1)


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


def _slots(mask, k):
    """Indices of the first k lanes where mask holds (padded with len(mask): dropped)."""
    n = mask.shape[0]
    rank = jnp.cumsum(mask) - 1
    take = mask & (rank < k)
    idx = jnp.full(k, n).at[jnp.where(take, rank, k)].set(jnp.arange(n), mode="drop")
    return idx, take


class Packing(NamedTuple):
    """Between a pytree of scalars and one float vector: a batch of lanes is one Float[W L]
    array (a lane per column, a field per row), so gathering or scattering lanes is one
    operation, not one per field. Integer and boolean fields round-trip exactly through
    float64. cell: the row of a Lane's `cell` (the only field the loop reads without
    unpacking)."""

    pack: Callable
    unpack: Callable
    cell: int | None = None


def _packing(example, cell=None) -> Packing:
    flat, unravel = ravel_pytree(example)
    return Packing(lambda tree: _rows([jnp.asarray(x, flat.dtype) for x in jax.tree.leaves(tree)]),
                   unravel, cell)


@jax.custom_batching.custom_vmap
def _rows(leaves):
    """Float[W]: the leaves raveled into one vector, in order (`ravel_pytree`'s)."""
    return jnp.concatenate([jnp.ravel(x) for x in leaves])


@_rows.def_vmap
def _rows_vmap(n, batched, leaves):
    """Vmapped, each leaf becomes rows of a Float[W n] array, every lane's value of a field
    side by side, and that array is the packed batch (its transpose, for vmap's axis 0). A
    vmap of `_rows` itself would concatenate Float[n 1] columns into Float[n W]; XLA then
    laid the loop's packed lanes out lane-major to make the transpose free, so that every
    read of a field strided across the lanes (docs/engine.md, "The packed lanes' layout":
    a third of FMCH's trial step, a quarter of nmF's)."""
    lanes = [x if b else jnp.broadcast_to(x, (n, *jnp.shape(x)))
             for x, b in zip(leaves, batched[0], strict=True)]
    rows = [x.reshape(n, int(np.prod(x.shape[1:]))).T for x in lanes]
    return jnp.concatenate(rows).T, True


def _lanewise(f, *args, out_axes=1):
    """f over the lanes of packed Float[W L] arrays (vmap over axis 1)."""
    return jax.vmap(f, in_axes=1, out_axes=out_axes)(*args)


class Device(NamedTuple):
    """What one device's loop shares across its iterations (closed over, not carried): the
    model, Config, solver settings (`Solver`, traced), method (`rk`), its cells S0:
    Float[n 5] and clocks Float[n], the steps per walk, the stability reading (rule index,
    window, target speed m/s, tol m/s), a prototype Lane (the fields that a new walk does
    not set) and the packings of a Lane, a Trial and a Cells entry."""

    model: object
    cfg: Config
    solver: Solver
    method: rk.Method
    S0: jnp.ndarray
    clock0: jnp.ndarray
    steps: jnp.ndarray
    reading: tuple
    proto: Lane
    lane: Packing
    trial: Packing
    out: Packing


class LoopState(eqx.Module):
    """The carry of a device's loop: lanes: Float[W L] packed Lanes (`Packing`); nxt: the
    next cell of the queue; out: Float[R n] packed Cells of the finished cells; it: loop
    iterations so far."""

    lanes: jnp.ndarray
    nxt: jnp.ndarray
    out: jnp.ndarray
    it: jnp.ndarray


def _cells(dev: Device, lanes):
    """Int[L]: each lane's cell (-1: idle)."""
    return lanes[dev.lane.cell]


def _idle(dev: Device, lanes, mask):
    """The lanes with those where mask holds made idle."""
    return lanes.at[dev.lane.cell].set(jnp.where(mask, -1.0, lanes[dev.lane.cell]))


def _result(dev: Device, ln: Lane, it) -> Cells:
    """The Cells entry of a finished lane (at loop iteration it)."""
    return Cells(steps=ln.n, cause=ln.cause, S=ln.S, clock=ln.clock,
                 stable=stability(dev.steps, ln, *dev.reading), trials=ln.trials,
                 accepted=ln.accepted, waits=ln.waits, finished=it)


def _fresh(dev: Device, cell):
    """The packed lane that starts walking from `cell` (idle past the queue's end or on a
    padding row)."""
    n_cells = dev.S0.shape[0]
    i = jnp.minimum(cell, n_cells - 1)
    real = (cell < n_cells) & jnp.all(jnp.isfinite(dev.S0[i]))
    S = jnp.where(jnp.isfinite(dev.S0[i]), dev.S0[i], dev.S0[0])
    _, _, target, tol = dev.reading
    return dev.lane.pack(start_walk(dev.model, dev.method, dev.proto, S, dev.clock0[i],
                                    jnp.where(real, cell, -1), target, tol))


def _finish(dev: Device, lanes, out, it):
    """Write the results of finished lanes (cause set, or all steps walked); idle them."""
    def one(v):
        ln = dev.lane.unpack(v)
        done = (ln.cell >= 0) & ((ln.cause != Cause.none) | (ln.n >= dev.steps))
        return dev.out.pack(_result(dev, ln, it)), done, ln.cell

    res, done, cell = _lanewise(one, lanes, out_axes=(1, 0, 0))
    out = out.at[:, jnp.where(done, cell, out.shape[1])].set(res, mode="drop")
    return out, _idle(dev, lanes, done)


def _advance(dev: Device, v):
    """One trial step of a packed lane: accepted, rejected, or an event to locate. Returns
    the lane, whether it has an event, whether that event `needs_load`, and its packed
    Trial."""
    model, method, solver = dev.model, dev.method, dev.solver
    ln = dev.lane.unpack(v)
    tr = trial(model, method, solver, ln)
    active = ln.cell >= 0
    bad = ~jnp.isfinite(tr.att.err) | (ln.tries >= solver.max_steps)
    event = active & (tr.fired | tr.failed) & ~bad
    acc = tr.accepted & ~event & active
    t1 = ln.t + tr.h
    timeout = acc & (t1 >= (ln.t_phase + solver.max_phase_time) * (1 - 1e-12))
    new = ln._replace(
        y=trees.where(acc, tr.att.y1, ln.y),
        f=trees.where(acc, tr.att.f1, ln.f) if method.fsal else ln.f,
        t=jnp.where(acc, t1, ln.t), g=jnp.where(acc, tr.g1, ln.g),
        m=jnp.where(acc, tr.m1, ln.m), h=jnp.where(event, ln.h, tr.h * tr.factor),
        h0=first_sizes(ln, tr, acc),
        tries=ln.tries + ~event,  # a lane waiting for an event slot repeats its step
        cause=jnp.where(active & bad, Cause.solver,
                        jnp.where(timeout, Cause.timeout, ln.cause)),
        trials=ln.trials + active, accepted=ln.accepted + acc, waits=ln.waits + event)
    return dev.lane.pack(new), event, event & needs_load(ln, tr), dev.trial.pack(tr)


def _values(dev: Device, v, w, among):
    """The `event_values` of a slotted lane (conditions of the phases `among` only)."""
    return event_values(dev.model, dev.method, dev.lane.unpack(v), dev.trial.unpack(w), among)


def _locate(dev: Device, v, w, values):
    """The event of a slotted lane, in the trial step that crossed it."""
    _, _, target, tol = dev.reading
    return dev.lane.pack(at_event(dev.model, dev.method, dev.steps, dev.lane.unpack(v),
                                  dev.trial.unpack(w), values, target, tol))


NO_LOAD = tuple(p for p in PHASES if p not in LOAD_PHASES)
"""The phases whose events are located without the forces (`needs_load`)."""


def _events(dev: Device, stepped, trials, event, load, K, J):
    """The lanes with up to K of their events located and reset, at most J < K of them on a
    condition that reads the forces (`needs_load`; the others sample theirs without them;
    J >= K: every slot samples every phase's). A lane with an event beyond those waits: it
    repeats its trial step."""
    L = stepped.shape[1]
    split = J < K
    if split:
        event = event & (~load | (jnp.cumsum(load) <= J))
    idx, _ = _slots(event, K)
    take = jnp.minimum(idx, L - 1)
    v, w = stepped[:, take], trials[:, take]
    values = _lanewise(lambda v, w: _values(dev, v, w, NO_LOAD if split else PHASES), v, w)
    if split:
        values = _loaded(dev, values, v, w, load[take] & (idx < L), J)
    located = _lanewise(lambda v, w, x: _locate(dev, v, w, x), v, w, values)
    return stepped.at[:, idx].set(located, mode="drop")


def _loaded(dev: Device, values, v, w, load, J):
    """values: Float[N K] of K slotted lanes (packed v, w), those of the (at most J) lanes
    where load holds sampled again with the forces."""
    K = v.shape[1]
    jdx, _ = _slots(load, J)
    jtake = jnp.minimum(jdx, K - 1)
    loaded = _lanewise(lambda v, w: _values(dev, v, w, LOAD_PHASES), v[:, jtake], w[:, jtake])
    return values.at[:, jdx].set(loaded, mode="drop")


def _refill(dev: Device, s: LoopState, R) -> LoopState:
    """Start the next cells of the queue on up to R idle lanes."""
    L = s.lanes.shape[1]
    n_cells = dev.S0.shape[0]
    ridx, take = _slots(_cells(dev, s.lanes) < 0, R)
    valid = (jnp.arange(R) < jnp.sum(take)) & (s.nxt + jnp.arange(R) < n_cells)
    lanes = s.lanes.at[:, jnp.where(valid, ridx, L)].set(
        jax.vmap(lambda c: _fresh(dev, c), out_axes=1)(s.nxt + jnp.arange(R)), mode="drop")
    out, lanes = _finish(dev, lanes, s.out, s.it)  # a walk may start failed (at entry)
    return LoopState(lanes, s.nxt + jnp.sum(valid), out, s.it)


def body(dev: Device, s: LoopState, K, R, J) -> LoopState:
    """One iteration: every lane one trial step, up to K events located and reset (J of
    them on a condition that reads the forces, `_events`), the finished lanes' results
    written, up to R new walks started (R = 0: the queue is empty, and no refill is
    compiled)."""
    stepped, event, load, trials = _lanewise(lambda v: _advance(dev, v), s.lanes,
                                             out_axes=(1, 0, 0, 1))
    lanes = _events(dev, stepped, trials, event, load, K, J)
    out, lanes = _finish(dev, lanes, s.out, s.it)
    s = LoopState(lanes, s.nxt, out, s.it)
    if R:
        left = dev.S0.shape[0] - s.nxt
        idle = jnp.sum(_cells(dev, lanes) < 0)
        s = jax.lax.cond((left > 0) & (idle >= jnp.minimum(R, left)),
                         lambda s: _refill(dev, s, R), lambda s: s, s)
    return LoopState(s.lanes, s.nxt, s.out, s.it + 1)


def cond(dev: Device, s: LoopState, shrink):
    """Some lane still walks, or the queue has cells; with shrink: stop once the queue is
    empty and at most `shrink` lanes walk (they finish in a narrower loop)."""
    n_active = jnp.sum(_cells(dev, s.lanes) >= 0)
    queued = s.nxt < dev.S0.shape[0]
    go = (n_active > 0) | queued
    return go if shrink is None else go & (queued | (n_active > shrink))


def _narrow(dev: Device, s: LoopState, width) -> LoopState:
    """The state with its walking lanes moved to a batch of `width` lanes."""
    L = s.lanes.shape[1]
    idx, _ = _slots(_cells(dev, s.lanes) >= 0, width)
    tail = s.lanes[:, jnp.minimum(idx, L - 1)]
    return LoopState(_idle(dev, tail, idx >= L), s.nxt, s.out, s.it)


def _device(model, cfg: Config, solver: Solver, S0, clock0, steps, reading):
    """(the `Device` of the cells S0, a Cells entry: the results' packing and rows), its
    method with the lags' weights tabled once for every step size (`tabled`)."""
    method, proto = _proto(model, S0[0])  # S0[0] is a cell: padding rows come last
    method = tabled(model, method, proto)
    lane = _packing(proto, _row_of(proto, "cell"))
    dev = Device(model, cfg, solver, method, S0, clock0, steps, reading, proto, lane,
                 _packing(trial(model, method, solver, proto)), None)
    example = _result(dev, proto, jnp.zeros((), int))
    return dev._replace(out=_packing(example)), example


def run_device(model, cfg: Config, solver: Solver, S0, clock0, steps, rule, window, target,
               band):
    """Walk the cells S0: Float[n 5] of one device (rows that are not finite are skipped),
    `steps` steps each, with the solver settings `solver` (the model's own are not read);
    returns the Cells of its cells."""
    dev, example = _device(model, cfg, solver, S0, clock0, steps,
                           (rule, window, target, band * target))
    L, K, R = cfg.lanes, min(cfg.event_slots, cfg.lanes), min(cfg.refill_slots, cfg.lanes)
    # without neural states a take-off's condition costs what the others do: every slot
    # samples every phase's
    J = K if dev.method.lags is None else min(cfg.load_slots, K)
    # at most lanes / TAIL_SHRINK cells: every one starts at once; compile only a loop of
    # that width
    narrow = max(L // TAIL_SHRINK, 1)
    few = S0.shape[0] <= narrow
    L_tail = narrow if few else tail_width(cfg, dev.method)
    K_tail = max(K * L_tail // L, 1)  # the event slots in proportion
    R = min(R, L_tail)
    if few:
        L, K, R = L_tail, K_tail, 0
    zero = jnp.zeros((), int)
    lanes = jax.vmap(lambda c: _fresh(dev, c), out_axes=1)(jnp.arange(L))
    out = jnp.zeros((dev.out.pack(example).shape[0], S0.shape[0]))
    out, lanes = _finish(dev, lanes, out, zero)
    s = LoopState(lanes, jnp.asarray(min(L, S0.shape[0])), out, zero)
    if not few and L_tail < L:  # the last walks in a loop of fewer lanes, which cost less
        s = jax.lax.while_loop(lambda s: cond(dev, s, L_tail),
                               lambda s: body(dev, s, K, R, J), s)
        s = _narrow(dev, s, L_tail)
        K, R = K_tail, 0  # the queue is empty
    # the narrow loop's few events: every slot samples every phase's (a wait is latency)
    s = jax.lax.while_loop(lambda s: cond(dev, s, None), lambda s: body(dev, s, K, R, K), s)
    return _lanewise(dev.out.unpack, s.out, out_axes=0)


def _row_of(proto: Lane, field):
    """Row of a scalar Lane field in the packed vector (leaves are packed in order)."""
    before = proto[: Lane._fields.index(field)]
    return sum(int(np.prod(np.shape(a))) for a in jax.tree.leaves(before))


def _proto(model, S):
    """(the method of the model's states, `rk.method_for`; a lane with every field of the
    right type, values overwritten by `fresh`)."""
    U = step_gains(model, S)
    q, z = start_of_step(model.body, model.controller.with_gains(U), S)
    method = rk.method_for(z)
    zero = jnp.zeros_like(q.y)
    i0 = jnp.zeros((), int)
    f = jax.tree.map(jnp.zeros_like, (q, None if method.lags is not None else z))
    return method, Lane(
        y=(q, z), f=f, t=zero, h=jnp.full_like(zero, 1e-3), h0=(zero,) * len(PHASES), phase=i0,
        t_phase=zero,
        foot=(zero, zero), td=(zero, zero), U=U, g=zero, m=zero, n=i0, tries=i0, cause=i0,
        cell=i0, S=S, clock=zero, tr=verdict.Trackers(zero, i0, jnp.asarray(True)),
        trials=i0, accepted=i0, waits=i0)

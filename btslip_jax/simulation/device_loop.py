"""One device's loop of the batched engine (`engine`): `lanes` walks side by side in one
`while_loop`, each lane one adaptive solver step per iteration (`lane`), events and new walks
on a few slot lanes, finished lanes refilled from the device's queue, the tail moved to a
narrower loop."""

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

from btslip_jax.simulation import rk
from btslip_jax.simulation.dynamics import start_of_step
from btslip_jax.simulation.lane import (
    Config,
    Lane,
    at_event,
    stability,
    start_walk,
    step_gains,
    trial,
)

TAIL_SHRINK = 8
"""Once the queue is empty and at most lanes / TAIL_SHRINK walks are left, they are moved to a
loop that many times narrower (the last walks would otherwise pay for every idle lane)."""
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


def _packer(example):
    """(pack, unpack) between a pytree of scalars and one float vector: a batch of lanes is
    one Float[W L] array, so gathering or scattering lanes is one operation, not one per
    field. Integer and boolean fields round-trip exactly through float64."""
    _, unravel = ravel_pytree(example)
    return (lambda tree: ravel_pytree(tree)[0]), unravel


def _lanewise(f, *args, out_axes=1):
    """f over the lanes of packed Float[W L] arrays (vmap over axis 1)."""
    return jax.vmap(f, in_axes=1, out_axes=out_axes)(*args)


def run_device(model, cfg: Config, S0, clock0, rule, window, target, band):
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
    pack_trial, unpack_trial = _packer(trial(model, method, proto))
    cell_row = _row_of(proto, "cell")

    def fresh(cell):
        i = jnp.minimum(cell, n_cells - 1)
        real = (cell < n_cells) & jnp.all(jnp.isfinite(S0[i]))
        return pack(start_walk(model, method, proto, S_safe[i], clock0[i],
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
        tr = trial(model, method, ln)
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
        return pack(at_event(model, method, unpack(v), unpack_trial(w), target, tol))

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
                 stable=stability(cfg, ln, rule, window, target, tol), trials=ln.trials,
                 accepted=ln.accepted, waits=ln.waits, finished=it)


def _where(mask, a, b):
    return jax.tree.map(lambda x, y: jnp.where(mask, x, y), a, b)


def _proto_state(model, S):
    return start_of_step(model.body, model.controller.with_gains(step_gains(model, S)), S)


def _proto(model, S):
    """A lane with every field of the right type (values overwritten by `fresh`)."""
    U = step_gains(model, S)
    q, z = start_of_step(model.body, model.controller.with_gains(U), S)
    zero = jnp.zeros_like(q.y)
    i0 = jnp.zeros((), int)
    f = jax.tree.map(jnp.zeros_like, (q, z))
    return Lane(y=(q, z), f=f, t=zero, h=jnp.full_like(zero, 1e-3), phase=i0, t_phase=zero,
                foot=(zero, zero), td=(zero, zero), U=U, g=zero, m=zero, n=i0, tries=i0,
                cause=i0, cell=i0, S=S, clock=zero, v_prev=zero, run=i0,
                inband=jnp.asarray(True), trials=i0, accepted=i0, waits=i0)

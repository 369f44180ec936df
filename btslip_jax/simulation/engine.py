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

from btslip_jax.constants import RULES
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
from btslip_jax.simulation.step import default_clock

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

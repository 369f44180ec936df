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
  (``event_slots``, ``refill_slots``) instead of being computed, masked, on every lane. An
  event is sampled on the step's dense output at a few points; only a take-off's condition
  (the trailing leg's load) reads the forces, and with them nmF's muscles, so only a few of
  the event slots (``load_slots``) sample it. A lane whose event finds no free slot repeats
  the same trial step in the next iteration, so its walk is the same whatever its
  neighbours do.
* **One array per scalar.** The state is a pytree of scalars per lane (`BodyState`, the
  controllers' neural states); XLA keeps one contiguous array per component.
* **Every core.** The cells are split over all local devices (`jax.shard_map`); each device
  runs its own loop, with no collective inside it. On CPU, `devices.use_all_cores` (called by
  the CLI and the benchmarks) makes one device per core.
* **The stiff neural lags exactly.** nmF's 1 ms lags take exponential stages (`rk.Lags`),
  exact for a cubic forcing, so their stiffness does not set the step size; the activations
  integrate their linear dependence on the delayed force with it (`rk.Coupling`), so its
  transients do not either.

Every lane's result depends on its own start state only (not on the batch, the lane count or
the device count): identical verdicts, steps and causes on any number of devices.
"""

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, PartitionSpec

from btslip_jax.constants import RULES, check_rule
from btslip_jax.mechanics.model import Model, model_meta
from btslip_jax.mechanics.muscle import static_clips
from btslip_jax.simulation.device_loop import TAIL_SHRINK, Cells, run_device
from btslip_jax.simulation.lane import Config, Solver
from btslip_jax.simulation.step import default_clock

__all__ = ["Cells", "Params", "batch_fn", "make_params", "walk_cells"]


class Params(eqx.Module):
    """What a batch of walks shares: the model (`model`: its parameters, traced arrays, in
    `arrays`; the rest, static, in `form`: its structure, its static solver settings at
    `Model`'s defaults, unread, and a Sat without smoothing, `as_arrays`), the solver
    settings as traced scalars (`lane.Solver`), the steps per walk, the stability reading
    (rule: index into RULES; window: steps; target speed and band, m/s), and the static
    Config. Only the Config and the model's form decide the compilation: not its parameter
    values, tolerances, phase time limit or step budget."""

    arrays: eqx.Module
    solver: Solver
    steps: jnp.ndarray
    rule: jnp.ndarray
    window: jnp.ndarray
    target: jnp.ndarray
    band: jnp.ndarray
    form: eqx.Module = eqx.field(static=True)
    cfg: Config = eqx.field(static=True)

    @property
    def model(self):
        return eqx.combine(self.arrays, self.form)


LANES = 256
"""Default walks side by side per device. Wider batches cost less per walk and iteration
until the lanes outnumber the device's walks; see benchmarks/basin.py."""


def make_params(model, *, steps=50, rule="settled", target_speed=None, band=0.05, window=10,
                lanes=LANES, event_slots=None, refill_slots=None, load_slots=None,
                tail_lanes=None) -> Params:
    """Params of `batch_fn` (see `walk_cells` for the arguments), validated. event_slots,
    refill_slots, load_slots default to lanes / 8, lanes / 16 and 3/8 of event_slots (an
    event every ~9 solver steps, a third of them take-offs); tail_lanes (None) to the
    model's (`device_loop.tail_width`)."""
    event_slots = max(8, lanes // 8) if event_slots is None else event_slots
    refill_slots = max(4, lanes // 16) if refill_slots is None else refill_slots
    load_slots = max(1, 3 * event_slots // 8) if load_slots is None else load_slots
    check_rule(rule)
    counts = [("steps", steps), ("window", window), ("lanes", lanes),
              ("event_slots", event_slots), ("refill_slots", refill_slots),
              ("load_slots", load_slots)]
    if tail_lanes is not None:  # None: the model's (`device_loop.tail_width`)
        counts.append(("tail_lanes", tail_lanes))
    for name, v in counts:
        if int(v) != v or v < 1:
            raise ValueError(f"{name} must be a positive integer, got {v!r}")
    target = model.speed if target_speed is None else float(target_speed)
    cfg = Config(lanes=int(lanes), event_slots=int(event_slots), refill_slots=int(refill_slots),
                 load_slots=int(load_slots),
                 tail_lanes=None if tail_lanes is None else int(tail_lanes))
    arrays, form = eqx.partition(as_arrays(_without_solver(model)), eqx.is_array)
    return Params(arrays, Solver.of(model), jnp.asarray(int(steps)),
                  jnp.asarray(RULES.index(rule)), jnp.asarray(int(window)),
                  jnp.asarray(target, float), jnp.asarray(band, float), form, cfg)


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
    shared = (params.steps, params.rule, params.window, params.target, params.band)
    if d == 1:
        return run_device(params.model, params.cfg, params.solver, S0, clock0, *shared)
    mesh = Mesh(np.asarray(devices), ("cells",))
    spec = PartitionSpec("cells")

    def local(arrays, solver, S0, clock0, *shared):
        return run_device(eqx.combine(arrays, params.form), params.cfg, solver, S0, clock0,
                          *shared)

    cells = jax.shard_map(local, mesh=mesh, in_specs=(PartitionSpec(),) * 2 + (spec, spec) +
                          (PartitionSpec(),) * len(shared), out_specs=spec,
                          check_vma=False)(params.arrays, params.solver, S0[deal], clock0[deal],
                                           *shared)
    return jax.tree.map(lambda a: a[back], cells)


def _without_solver(model):
    """The model with its static solver settings (`lane.Solver`'s fields) at `Model`'s
    defaults, so that they do not key the compilation (the engine reads `Params.solver`)."""
    return dataclasses.replace(model, **{f.name: f.default for f in dataclasses.fields(Model)
                                         if f.name in Solver._fields})


def as_arrays(model):
    """The model with every Python number leaf a float64 array: parameter values are then
    traced arguments of the compiled engine, not constants (one compilation for all values).
    Except a Sat without smoothing (`muscle.static_clips`): it stays static, so that the
    engine traces the clip alone (nmF's sweeps about 1.2x faster, docs/engine.md, "Sat's form
    at trace time"); a smoothing > 0 compiles its own program."""
    def conv(x):
        if isinstance(x, int | float) and not isinstance(x, bool):
            return jnp.asarray(x, float)
        return x

    return static_clips(jax.tree.map(conv, model))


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


SMALL = LANES // TAIL_SHRINK
"""Cells per call for a sweep of at most that many: a device then compiles only the narrow
tail loop (`device_loop.run_device`), about half the first compilation."""


def chunk_for(n):
    """Cells per call for a sweep of n cells: SMALL, or a power of two from 256 up to CHUNK,
    so that a few compiled shapes serve every sweep (the rows beyond n are padding, never
    walked)."""
    if n <= SMALL:
        return SMALL
    return min(CHUNK, 1 << max(8, int(n - 1).bit_length()))


def walk_cells(model, S0, clock=None, *, chunk_size=None, checkpoint=None, progress=False,
               meta=None, **options):
    """Walk from every row of S0: Float[N 5] (section states, SI units, rad).

    clock: Float[N] preflex clocks (s; default the model's). options: steps (50), rule
    ("settled"), target_speed (m/s, default the model's), band (0.05), window (10): the
    stability reading (`walk.is_stable`); lanes (LANES), event_slots (lanes / 8),
    refill_slots (lanes / 16), load_slots (3/8 of event_slots), tail_lanes (lanes / 8, or /
    4 for models with neural states): the engine's widths per device (module docstring).
    chunk_size (default `chunk_for(N)`), checkpoint, progress, meta: as `simulation.sweep` (a
    checkpointed sweep stopped and started again resumes; the model (`model_meta`: its
    parameters and solver settings) and the engine's settings are added to meta, so a
    checkpoint of another model or tolerance is refused, not resumed).
    Returns (Cells of numpy arrays [N], the sweep's info dict). Compiled once per model kind,
    engine Config and chunk size (every parameter value, tolerance and step count shares it).
    """
    from btslip_jax.simulation.sweep import sweep

    S0 = check_states(S0)
    n = len(S0)
    clock = np.full(n, float(default_clock(model))) if clock is None else \
        np.asarray(clock, float)
    params = make_params(model, **options)
    chunk = chunk_for(n) if chunk_size is None else int(chunk_size)
    meta = {**(meta or {}), "model": model_meta(model), "steps": int(params.steps),
            "engine": params.cfg._asdict(),
            "reading": {k: v for k, v in options.items() if k in ("rule", "band", "window")},
            "target_speed": float(params.target), "cells": n}
    out, info = sweep(batch_fn, (S0, clock), params=params, pad_value=np.nan, chunk_size=chunk,
                      checkpoint=checkpoint, meta=meta, progress=progress,
                      label=f"{model.name}, {n} walks of {int(params.steps)} steps")
    return Cells(*out), info

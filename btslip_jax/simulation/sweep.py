"""Chunked, resumable, multi-device evaluation of a batched JAX function over many cells.

``sweep(fn, inputs)`` evaluates an already-batched ``fn`` over the leading axis of ``inputs``
(e.g. a flattened grid of initial conditions for a basin-of-attraction map) in fixed-size chunks:

* one compilation: every chunk is padded to the same batch shape (with copies of the chunk's first
  row; the padded outputs are dropped), and the executable from ``jax.jit(fn).lower(..).compile()``
  is reused for all chunks. With ``params`` (a pytree replicated on every device: model
  parameters, say), fn is called as ``fn(params, batch)``; params are traced arguments, not
  constants, so a module-level fn is compiled once for all calls with params of the same
  structure and shapes (JAX caches the executable);
* multi-device: each chunk's leading axis is sharded over all devices with
  ``NamedSharding(Mesh(jax.devices(), ("cells",)), PartitionSpec("cells"))``; the same code runs on
  one device. The logical chunk size (checkpoint granularity) need not be a multiple of the device
  count: the compute batch is the chunk size rounded up to one, so a checkpoint written on one
  device count can be resumed on another;
* checkpoint/resume: finished chunks are written atomically to ``checkpoint/chunk_XXXXXX.npz``;
  ``checkpoint/manifest.json`` holds a fingerprint (sha256 of ``meta`` JSON + input bytes + chunk
  size). A rerun with the same arguments loads finished chunks instead of recomputing them; a
  directory written by a different sweep raises ``ValueError`` naming what differs, and so does
  one written by other code of the package or other library versions (``meta['_package']``,
  from `btslip_jax.cache`), so a resumed sweep never mixes old and new results.
  ``fn`` itself is not fingerprinted: describe it (model, parameters, solver settings) in ``meta``.

Automatic chunk size (``chunk_size=None``)
    If the checkpoint directory already has a manifest with matching meta and inputs, its chunk size
    is reused (so resuming never depends on how much memory happens to be free). Otherwise::

        per_cell  = (argument + output + temp bytes) / cells_per_device   # compiled memory analysis
                    of fn on a probe batch of 32 cells per device (fallback: max(1 MiB, 64 x the
                    input + output bytes of one cell) if memory analysis is unavailable)
        avail     = device.memory_stats() bytes_limit - bytes_in_use      (accelerators), else
                    MemAvailable from /proc/meminfo (or os.sysconf) / number of local devices
        per_dev   = clamp(floor(0.5 * avail / per_cell), 1, 8192)
        chunk     = min(n_devices * per_dev, N rounded up to a multiple of n_devices)

    The probe costs one extra (small-batch) compilation; pass ``chunk_size`` explicitly to avoid it
    or to get finer checkpoint/progress granularity.

Multi-host
    Call ``jax.distributed.initialize()`` (or `distributed.initialize`) in every process before
    JAX's first computation, and call ``sweep`` with identical arguments in every process. The
    mesh spans the global ``jax.devices()``; each process supplies its addressable shards of
    every chunk (``jax.make_array_from_callback``) and the executable all-gathers the outputs
    (replicated ``out_shardings``), so every process returns the full result. Only process 0
    (``jax.process_index() == 0``) writes the checkpoint and prints progress lines (a progress
    callable is called in every process). The checkpoint must live on a filesystem shared by
    all processes: all of them read it, and they agree before computing (two small gathers):
    the chunk size is the smallest any process chose (the manifest's when resuming; a manifest
    seen by some processes only raises ValueError), and a chunk is resumed only if every
    process could read it (else it is recomputed). Processes given different inputs or meta
    raise ValueError (`distributed` has the setup; tests/test_distributed.py runs two).

Shapes: ``inputs: PyTree[Array["N ..."]]``;
``fn: PyTree[Array["B ..."]] -> PyTree[Array["B ..."]]``; result ``PyTree[np.ndarray["N ..."]]``.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import numpy as np

from btslip_jax import cache
from btslip_jax.simulation.checkpoint import (
    MANIFEST_VERSION,
    canonical_meta,
    check_chunk,
    describe_mismatch,
    fingerprint,
    hash_inputs,
    load_chunk,
    read_manifest,
    save_chunk,
    write_manifest,
)
from btslip_jax.simulation.distributed import process_gather
from btslip_jax.simulation.memory import (
    PROBE_CELLS_PER_DEVICE,
    available_bytes_per_device,
    choose_chunk_size,
    fallback_bytes_per_cell,
    memory_bytes_per_cell,
)
from btslip_jax.simulation.progress import emit
from btslip_jax.simulation.sharding import (
    batch_structs,
    cell_sharding,
    lower_and_compile,
    output_sharding,
    run_chunk,
)

PyTree = Any


# --------------------------------------------------------------------------- pure helpers


def _leaves(inputs: PyTree) -> tuple[list[np.ndarray], Any]:
    """Host copies of the input leaves (user dtypes) and the treedef."""
    leaves, treedef = jax.tree_util.tree_flatten(inputs)
    if not leaves:
        raise ValueError("sweep: `inputs` has no array leaves")
    return [np.asarray(x) for x in leaves], treedef


def _num_cells(leaves: list[np.ndarray]) -> int:
    """Common leading-axis length N of all leaves."""
    sizes = {x.shape[0] if x.ndim else None for x in leaves}
    if len(sizes) != 1 or None in sizes:
        shapes = [x.shape for x in leaves]
        raise ValueError(f"sweep: all input leaves need the same leading axis N; got {shapes}")
    return int(sizes.pop())


def _round_up(n: int, m: int) -> int:
    return -(-n // m) * m


def chunk_bounds(n_cells: int, chunk_size: int) -> list[tuple[int, int]]:
    """[(start, stop)] of consecutive chunks covering range(n_cells)."""
    return [(s, min(s + chunk_size, n_cells)) for s in range(0, n_cells, chunk_size)]


# --------------------------------------------------------------------------- driver


def _resolve_checkpoint(
    directory: Path | None,
    chunk_size: int | None,
    meta_c: dict,
    inputs_sha: str,
    n_cells: int,
) -> tuple[dict | None, int | None]:
    """Stored manifest (validated unless chunk size still undecided) and the chunk size to use."""
    if directory is None:
        return None, chunk_size
    stored = read_manifest(directory)
    if stored is None:
        return None, chunk_size
    if chunk_size is None:
        chunk_size = stored.get("chunk_size")
    reasons = describe_mismatch(stored, meta_c, inputs_sha, n_cells, chunk_size)
    if reasons:
        raise ValueError(
            f"sweep: checkpoint directory {str(directory)!r} belongs to a different sweep: "
            + "; ".join(reasons)
            + ". Refusing to mix results; use another directory or delete this one."
        )
    return stored, chunk_size


def _agree_chunk_size(chunk_size: int, stored: dict | None, directory: Path | None,
                      sweep_id: str) -> int:
    """The chunk size of every process: the smallest any process chose (the manifest's when
    resuming). A manifest that only some processes see, or processes given different inputs
    or meta (sweep_id: their fingerprint), raise ValueError. A collective."""
    ident = int(sweep_id[:15], 16)
    got = process_gather(np.array([chunk_size, stored is not None, ident], dtype=np.int64))
    if len(set(got[:, 2].tolist())) > 1:
        raise ValueError("sweep: the processes were given different sweeps (inputs or meta "
                         "differ); call it with the same arguments in every process")
    seen = got[:, 1].astype(bool)
    if seen.any() and not seen.all():
        raise ValueError(
            f"sweep: the checkpoint manifest in {str(directory)!r} is visible to some processes "
            "only; the checkpoint must live on a filesystem that all processes share"
        )
    return int(got[:, 0].min())


def sweep(
    fn: Callable[[PyTree], PyTree],
    inputs: PyTree,
    *,
    params: PyTree = None,
    pad_value=None,
    chunk_size: int | None = None,
    checkpoint: str | os.PathLike | None = None,
    meta: dict | None = None,
    progress: bool | Callable[[dict], None] = True,
    label: str = "sweep",
) -> tuple[PyTree, dict]:
    """Evaluate ``fn`` over the leading axis of ``inputs`` in chunks.

    fn: batched (already vmapped) ``PyTree[Array["B ..."]] -> PyTree[Array["B ..."]]``; jitted and
        compiled once for the padded chunk shape (last chunk padded with copies of its first row).
    inputs: ``PyTree[Array["N ..."]]``.
    params: None, or a pytree passed whole (replicated) as fn's first argument: traced, so
        calls with other values of the same structure reuse the compiled executable. It is not
        fingerprinted: describe it in ``meta``.
    pad_value: None (padding rows of the last chunk are copies of its first row) or the value
        that fills them (e.g. NaN, for a fn that skips such rows).
    chunk_size: cells per chunk (checkpoint granularity); None -> memory rule of the module
        docstring. The compute batch is rounded up to a multiple of the device count.
    checkpoint: directory for atomic per-chunk ``.npz`` files + ``manifest.json``; reruns with the
        same arguments resume; a different meta/inputs/chunk size raises ValueError.
    meta: JSON-serializable dict describing fn's parameters; part of the fingerprint.
    progress: True -> one line per computed chunk on stderr (cells done/total, cells/s, ETA,
        resumed chunks); False -> silent; callable -> called with the event dict instead.
    Returns ``(result, info)``: result is ``PyTree[np.ndarray["N ..."]]``; info has 'compile_s',
    'run_s', 'cells_per_s', 'chunks', 'resumed_chunks', 'chunk_size', 'devices' (plus 'probe_s',
    'batch_size', 'bytes_per_cell').
    """
    leaves, in_tree = _leaves(inputs)
    n_cells = _num_cells(leaves)
    if n_cells == 0:
        raise ValueError("sweep: `inputs` has zero cells (leading axis N == 0)")
    meta_c = canonical_meta(meta)
    if checkpoint is not None:  # chunks of other code never meet this run's (`cache`)
        meta_c["_package"] = {"code": cache.code_hash(), "libraries": cache.libraries()}
    devices = jax.devices()
    n_dev = len(devices)
    sharding = cell_sharding(devices)
    multi = not sharding.is_fully_addressable  # the mesh spans processes
    out_sharding = output_sharding(sharding)
    directory = Path(checkpoint) if checkpoint is not None else None
    if chunk_size is not None and (int(chunk_size) != chunk_size or chunk_size < 1):
        raise ValueError(f"sweep: chunk_size must be a positive integer, got {chunk_size!r}")

    inputs_sha = hash_inputs(leaves, in_tree) if directory is not None or multi else ""
    stored, chunk_size = _resolve_checkpoint(directory, chunk_size, meta_c, inputs_sha, n_cells)

    compiled, out_info, probe_s, bytes_per_cell = None, None, 0.0, None
    if chunk_size is None:
        probe_batch = PROBE_CELLS_PER_DEVICE * n_dev
        structs = batch_structs(leaves, in_tree, probe_batch, sharding)
        compiled, out_info, probe_s = lower_and_compile(fn, structs, params, out_sharding)
        bytes_per_cell = memory_bytes_per_cell(compiled, PROBE_CELLS_PER_DEVICE)
        if bytes_per_cell is None:
            bytes_per_cell = fallback_bytes_per_cell(structs, out_info, probe_batch)
        avail = available_bytes_per_device(devices)
        chunk_size = choose_chunk_size(n_cells, n_dev, bytes_per_cell, avail)
    if multi:
        chunk_size = _agree_chunk_size(int(chunk_size), stored, directory,
                                       fingerprint(meta_c, inputs_sha, 0))
    if compiled is not None and chunk_size != probe_batch:
        compiled, out_info = None, None
    chunk_size = int(chunk_size)
    batch = _round_up(chunk_size, n_dev)

    writer = directory is not None and jax.process_index() == 0
    if writer:
        directory.mkdir(parents=True, exist_ok=True)
        if stored is None:
            manifest = {
                "version": MANIFEST_VERSION,
                "fingerprint": fingerprint(meta_c, inputs_sha, chunk_size),
                "meta": meta_c,
                "inputs_sha256": inputs_sha,
                "n_cells": n_cells,
                "chunk_size": chunk_size,
                "label": label,
            }
            write_manifest(directory, manifest)

    bounds = chunk_bounds(n_cells, chunk_size)
    loaded = {}
    if directory is not None and directory.exists():
        for i, _ in enumerate(bounds):
            got = load_chunk(directory, i)
            if got is not None:
                loaded[i] = got
    if multi:  # resume a chunk only where every process has it
        mask = np.isin(np.arange(len(bounds)), list(loaded))
        everywhere = process_gather(mask).all(axis=0)
        loaded = {i: c for i, c in loaded.items() if everywhere[i]}
    resumed = len(loaded)

    compile_s = 0.0
    if len(loaded) < len(bounds) and compiled is None:
        structs = batch_structs(leaves, in_tree, batch, sharding)
        compiled, out_info, compile_s = lower_and_compile(fn, structs, params, out_sharding)
    elif compiled is not None:
        compile_s, probe_s = probe_s, 0.0  # the probe executable is the one used
    if out_info is None:  # everything resumed: only the output structure is needed
        structs = batch_structs(leaves, in_tree, batch, sharding)
        out_info = (jax.eval_shape(fn, structs) if params is None else
                    jax.eval_shape(fn, params, structs))
    out_leaves_info, out_tree = jax.tree_util.tree_flatten(out_info)

    parts: list[list[np.ndarray]] = []
    run_s, computed, done = 0.0, 0, 0
    for i, (start, stop) in enumerate(bounds):
        if i in loaded:
            check_chunk(i, loaded[i], out_leaves_info, stop - start)
            parts.append(loaded[i])
            done += stop - start
            continue
        t0 = time.perf_counter()
        host = run_chunk(compiled, leaves, in_tree, start, stop, batch, sharding, pad_value)
        run_s += time.perf_counter() - t0
        if writer:
            save_chunk(directory, i, host)
        parts.append(host)
        computed += stop - start
        done += stop - start
        rate = computed / run_s if run_s > 0 else 0.0
        ev = {
            "label": label,
            "chunk": i,
            "chunks": len(bounds),
            "cells_done": done,
            "cells_total": n_cells,
            "cells_per_s": rate,
            "eta_s": (n_cells - done) / rate if rate > 0 else math.inf,
            "resumed_chunks": resumed,
            "elapsed_s": run_s,
        }
        emit(progress, ev)

    result = jax.tree_util.tree_unflatten(
        out_tree, [np.concatenate(col, axis=0) for col in zip(*parts, strict=True)]
    )
    info = {
        "compile_s": compile_s,
        "run_s": run_s,
        "cells_per_s": computed / run_s if run_s > 0 else 0.0,
        "chunks": len(bounds),
        "resumed_chunks": resumed,
        "chunk_size": chunk_size,
        "devices": n_dev,
        "batch_size": batch,
        "probe_s": probe_s,
        "bytes_per_cell": bytes_per_cell,
    }
    return result, info

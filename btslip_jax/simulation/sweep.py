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
  directory written by a different sweep raises ``ValueError`` naming what differs.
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
    Call ``jax.distributed.initialize()`` in every process before ``sweep`` and call ``sweep`` with
    identical arguments in every process. The mesh spans the global ``jax.devices()``; each process
    supplies its addressable shards of every chunk (``jax.make_array_from_callback``) and the
    outputs are all-gathered, so every process returns the full result. Only process 0
    (``jax.process_index() == 0``) writes the checkpoint, which must live on a filesystem shared by
    all processes (all of them read it to decide which chunks to skip).

Shapes: ``inputs: PyTree[Array["N ..."]]``;
``fn: PyTree[Array["B ..."]] -> PyTree[Array["B ..."]]``; result ``PyTree[np.ndarray["N ..."]]``.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

MANIFEST = "manifest.json"
MANIFEST_VERSION = 1
PROBE_CELLS_PER_DEVICE = 32
MAX_CELLS_PER_DEVICE = 8192
MEMORY_FRACTION = 0.5
FALLBACK_BYTES_PER_CELL = 1 << 20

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


def pad_rows(x: np.ndarray, size: int, value=None) -> np.ndarray:
    """Pad ``x: (b, ...)`` to ``(size, ...)`` with copies of its first row, or with `value`."""
    b = x.shape[0]
    if b == size:
        return x
    fill = np.repeat(x[:1], size - b, axis=0) if value is None else \
        np.full((size - b, *x.shape[1:]), value, x.dtype)
    return np.concatenate([x, fill], axis=0)


def canonical_meta(meta: dict | None) -> dict:
    """JSON round-trip of ``meta`` (sorted keys); raises TypeError if not JSON-serializable."""
    if meta is None:
        return {}
    if not isinstance(meta, dict):
        raise TypeError(f"sweep: meta must be a dict, got {type(meta).__name__}")
    return json.loads(json.dumps(meta, sort_keys=True))


def hash_inputs(leaves: list[np.ndarray], treedef: Any) -> str:
    """sha256 over the input tree structure, dtypes, shapes and bytes."""
    h = hashlib.sha256(str(treedef).encode())
    for x in leaves:
        h.update(f"|{x.dtype.str}|{x.shape}|".encode())
        h.update(np.ascontiguousarray(x).tobytes())
    return h.hexdigest()


def fingerprint(meta_c: dict, inputs_sha: str, chunk_size: int) -> str:
    """sha256 of meta JSON + inputs hash + chunk size."""
    payload = json.dumps(meta_c, sort_keys=True) + "\n" + inputs_sha + "\n" + str(chunk_size)
    return hashlib.sha256(payload.encode()).hexdigest()


def diff_meta(old: dict, new: dict) -> list[str]:
    """Sorted keys whose values differ (or exist on one side only)."""
    return sorted(k for k in set(old) | set(new) if old.get(k, _MISSING) != new.get(k, _MISSING))


_MISSING = object()


def describe_mismatch(
    stored: dict, meta_c: dict, inputs_sha: str, n_cells: int, chunk_size: int
) -> list[str]:
    """Human-readable reasons why a stored manifest does not match this sweep."""
    reasons = []
    keys = diff_meta(stored.get("meta", {}), meta_c)
    if keys:
        old, new = stored.get("meta", {}), meta_c
        shown = ", ".join(
            f"{k!r}: stored {old.get(k, '<absent>')!r} vs now {new.get(k, '<absent>')!r}"
            for k in keys[:5]
        )
        more = f" (+{len(keys) - 5} more)" if len(keys) > 5 else ""
        reasons.append(f"meta keys differ: {keys} ({shown}{more})")
    if stored.get("inputs_sha256") != inputs_sha:
        reasons.append(
            "grid/inputs differ (sha256 of input arrays, shapes, dtypes or tree structure; "
            f"stored N={stored.get('n_cells')}, now N={n_cells})"
        )
    if stored.get("chunk_size") != chunk_size:
        reasons.append(f"chunk size differs: stored {stored.get('chunk_size')} vs now {chunk_size}")
    return reasons


def format_seconds(s: float) -> str:
    if not math.isfinite(s):
        return "?"
    s = int(round(s))
    h, rem = divmod(s, 3600)
    m, sec = divmod(rem, 60)
    return f"{h}:{m:02d}:{sec:02d}" if h else f"{m:d}:{sec:02d}"


def format_progress(ev: dict) -> str:
    """One progress line from a progress event dict."""
    return (
        f"[{ev['label']}] chunk {ev['chunk'] + 1}/{ev['chunks']}: "
        f"{ev['cells_done']}/{ev['cells_total']} cells "
        f"({100.0 * ev['cells_done'] / max(ev['cells_total'], 1):.1f}%), "
        f"{ev['cells_per_s']:.3g} cells/s, ETA {format_seconds(ev['eta_s'])}, "
        f"resumed {ev['resumed_chunks']} chunks"
    )


def host_available_bytes() -> int:
    """MemAvailable from /proc/meminfo, else free pages via os.sysconf, else 2 GiB."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return 2 << 30


def available_bytes_per_device(devices: list) -> int:
    """Free memory per device: accelerator memory_stats if reported, else host share."""
    local = [d for d in devices if d.process_index == jax.process_index()] or devices
    free = []
    for d in local:
        try:
            stats = d.memory_stats()
        except Exception:  # backends without memory stats
            stats = None
        if stats and "bytes_limit" in stats:
            free.append(int(stats["bytes_limit"]) - int(stats.get("bytes_in_use", 0)))
    if len(free) == len(local):
        return min(free)
    return host_available_bytes() // len(local)


def choose_chunk_size(
    n_cells: int, n_devices: int, bytes_per_cell: float, avail_per_device: int
) -> int:
    """Memory rule (see module docstring); result is a multiple of ``n_devices``."""
    per_dev = int(MEMORY_FRACTION * avail_per_device // max(bytes_per_cell, 1.0))
    per_dev = min(max(per_dev, 1), MAX_CELLS_PER_DEVICE)
    return min(n_devices * per_dev, _round_up(n_cells, n_devices))


def memory_bytes_per_cell(compiled: Any, cells_per_device: int) -> float | None:
    """Per-device bytes per cell from compiled memory analysis, or None if unavailable."""
    try:
        m = compiled.memory_analysis()
        total = m.argument_size_in_bytes + m.output_size_in_bytes + m.temp_size_in_bytes
    except Exception:  # not all backends implement it
        return None
    return total / cells_per_device if total > 0 else None


def fallback_bytes_per_cell(in_structs: PyTree, out_structs: PyTree, batch: int) -> float:
    """Conservative guess: max(1 MiB, 64 x (input + output bytes of one cell))."""
    nbytes = sum(
        math.prod(s.shape) * np.dtype(s.dtype).itemsize
        for s in jax.tree_util.tree_leaves((in_structs, out_structs))
    )
    return max(float(FALLBACK_BYTES_PER_CELL), 64.0 * nbytes / batch)


# --------------------------------------------------------------------------- device helpers


def cell_sharding(devices: list) -> NamedSharding:
    """Leading axis split over all devices."""
    return NamedSharding(Mesh(np.asarray(devices), ("cells",)), PartitionSpec("cells"))


def batch_structs(leaves: list[np.ndarray], treedef: Any, batch: int, sharding) -> PyTree:
    """ShapeDtypeStructs of a padded batch (jax-canonical dtypes)."""
    structs = [
        jax.ShapeDtypeStruct(
            (batch, *x.shape[1:]), jax.dtypes.canonicalize_dtype(x.dtype), sharding=sharding
        )
        for x in leaves
    ]
    return jax.tree_util.tree_unflatten(treedef, structs)


def put(x: np.ndarray, sharding: NamedSharding) -> jax.Array:
    """Host array -> global array with ``sharding`` (multi-process safe)."""
    if sharding.is_fully_addressable:
        return jax.device_put(x, sharding)
    return jax.make_array_from_callback(x.shape, sharding, lambda idx: x[idx])


def fetch(x: jax.Array) -> np.ndarray:
    """Global array -> full host copy (all-gathers across processes if needed)."""
    if x.is_fully_addressable:
        return np.asarray(x)
    from jax.experimental import multihost_utils

    return np.asarray(multihost_utils.process_allgather(x, tiled=True))


def lower_and_compile(fn: Callable, structs: PyTree, params: PyTree = None
                      ) -> tuple[Any, Any, float]:
    """(compiled, out_info, seconds) for ``jax.jit(fn)`` at the given input structs (called
    as ``fn(params, batch)`` when params is not None; the compiled function then takes
    params too)."""
    t0 = time.perf_counter()
    if params is None:
        lowered = jax.jit(fn).lower(structs)
        compiled = lowered.compile()
    else:
        lowered = jax.jit(fn).lower(params, structs)
        executable = lowered.compile()

        def compiled(batch):
            return executable(params, batch)

        compiled.memory_analysis = executable.memory_analysis
    return compiled, lowered.out_info, time.perf_counter() - t0


def run_chunk(
    compiled: Any,
    leaves: list[np.ndarray],
    in_tree: Any,
    start: int,
    stop: int,
    batch: int,
    sharding: NamedSharding,
    pad_value=None,
) -> list[np.ndarray]:
    """Outputs (host leaves, ``(stop - start, ...)``) of ``compiled`` on rows start:stop."""
    xs = [
        put(pad_rows(x[start:stop].astype(jax.dtypes.canonicalize_dtype(x.dtype)), batch,
                     pad_value), sharding)
        for x in leaves
    ]
    out = compiled(jax.tree_util.tree_unflatten(in_tree, xs))
    return [fetch(y)[: stop - start] for y in jax.tree_util.tree_leaves(out)]


# --------------------------------------------------------------------------- checkpoint I/O


def _atomic_write(path: Path, write: Callable[[Any], None], mode: str = "wb") -> None:
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    with open(tmp, mode) as f:
        write(f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def chunk_path(directory: Path, i: int) -> Path:
    return directory / f"chunk_{i:06d}.npz"


def save_chunk(directory: Path, i: int, out_leaves: list[np.ndarray]) -> None:
    arrays = {f"leaf_{k}": x for k, x in enumerate(out_leaves)}
    _atomic_write(chunk_path(directory, i), lambda f: np.savez(f, **arrays))


def load_chunk(directory: Path, i: int) -> list[np.ndarray] | None:
    """Leaves of a finished chunk, or None if absent/unreadable."""
    p = chunk_path(directory, i)
    if not p.exists():
        return None
    try:
        with np.load(p) as z:
            return [z[f"leaf_{k}"] for k in range(len(z.files))]
    except (OSError, ValueError, EOFError, KeyError) as e:
        print(f"sweep: ignoring unreadable checkpoint {p} ({e}); recomputing", file=sys.stderr)
        return None


def read_manifest(directory: Path) -> dict | None:
    p = directory / MANIFEST
    if not p.exists():
        return None
    with open(p) as f:
        return json.load(f)


def write_manifest(directory: Path, manifest: dict) -> None:
    text = json.dumps(manifest, indent=2, sort_keys=True)
    _atomic_write(directory / MANIFEST, lambda f: f.write(text), mode="w")


def check_chunk(i: int, got: list[np.ndarray], out_leaves_info: list, rows: int) -> None:
    """Raise if a stored chunk does not match fn's output structure."""
    want = [((rows, *s.shape[1:]), np.dtype(s.dtype)) for s in out_leaves_info]
    have = [(x.shape, x.dtype) for x in got]
    if want != have:
        raise ValueError(
            f"sweep: checkpoint chunk {i} holds outputs {have} but fn now returns {want}; fn "
            "changed without a change in `meta`? Use a fresh checkpoint directory."
        )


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


def _emit(progress: bool | Callable, ev: dict) -> None:
    if callable(progress):
        progress(ev)
    elif progress:
        print(format_progress(ev), file=sys.stderr, flush=True)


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
    devices = jax.devices()
    n_dev = len(devices)
    sharding = cell_sharding(devices)
    directory = Path(checkpoint) if checkpoint is not None else None
    if chunk_size is not None and (int(chunk_size) != chunk_size or chunk_size < 1):
        raise ValueError(f"sweep: chunk_size must be a positive integer, got {chunk_size!r}")

    inputs_sha = hash_inputs(leaves, in_tree) if directory is not None else ""
    stored, chunk_size = _resolve_checkpoint(directory, chunk_size, meta_c, inputs_sha, n_cells)

    compiled, out_info, probe_s, bytes_per_cell = None, None, 0.0, None
    if chunk_size is None:
        probe_batch = PROBE_CELLS_PER_DEVICE * n_dev
        structs = batch_structs(leaves, in_tree, probe_batch, sharding)
        compiled, out_info, probe_s = lower_and_compile(fn, structs, params)
        bytes_per_cell = memory_bytes_per_cell(compiled, PROBE_CELLS_PER_DEVICE)
        if bytes_per_cell is None:
            bytes_per_cell = fallback_bytes_per_cell(structs, out_info, probe_batch)
        avail = available_bytes_per_device(devices)
        chunk_size = choose_chunk_size(n_cells, n_dev, bytes_per_cell, avail)
        if chunk_size != probe_batch:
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
    resumed = len(loaded)

    compile_s = 0.0
    if len(loaded) < len(bounds) and compiled is None:
        structs = batch_structs(leaves, in_tree, batch, sharding)
        compiled, out_info, compile_s = lower_and_compile(fn, structs, params)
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
        _emit(progress, ev)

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

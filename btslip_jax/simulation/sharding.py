"""Chunks of a sweep on devices: the cell sharding, host <-> device transfers (multi-process
aware) and one compiled executable for every chunk."""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from typing import Any

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from btslip_jax.simulation.memory import release_memory

PyTree = Any


def pad_rows(x: np.ndarray, size: int, value=None) -> np.ndarray:
    """Pad ``x: (b, ...)`` to ``(size, ...)`` with copies of its first row, or with `value`."""
    b = x.shape[0]
    if b == size:
        return x
    fill = np.repeat(x[:1], size - b, axis=0) if value is None else \
        np.full((size - b, *x.shape[1:]), value, x.dtype)
    return np.concatenate([x, fill], axis=0)


def cell_sharding(devices: list) -> NamedSharding:
    """Leading axis split over all devices."""
    return NamedSharding(Mesh(np.asarray(devices), ("cells",)), PartitionSpec("cells"))


def output_sharding(sharding: NamedSharding) -> NamedSharding | None:
    """Where a chunk's outputs go: None (as fn leaves them: split over the devices) in a
    single process; replicated over the mesh when it spans processes, so the executable
    all-gathers them itself and every process holds the whole chunk (no gathers afterwards)."""
    if sharding.is_fully_addressable:
        return None
    return NamedSharding(sharding.mesh, PartitionSpec())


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
    if x.sharding.is_fully_replicated:  # every process holds all of it
        return np.asarray(x.addressable_data(0))
    from jax.experimental import multihost_utils

    return np.asarray(multihost_utils.process_allgather(x, tiled=True))


RELEASE_AFTER_S = 1.0
"""s: a `lower_and_compile` that took at least this long compiled a program (or loaded it
from the persistent cache) and gives the memory of that back (`release_memory`). One that
found its program in JAX's in-memory caches returns in milliseconds and allocated nothing
worth giving back: it skips the garbage collection, which costs 0.1-0.5 s in a process that
holds many programs, more than a warm engine call of a small sweep (docs/engine.md, "The
warm call's overhead")."""


CPU_OPTIONS = {"xla_cpu_prefer_vector_width": 512}
"""XLA options of a sweep's compilation on CPU devices: vectors of 512 bits where the CPU has
them (AVX-512; XLA prefers 256 by default, and a CPU without AVX-512 keeps its own width).
The engine's sweeps run 11-16 % faster on the 2-core AMD EPYC (Zen 4), with the same walks
bit for bit (docs/engine.md, "Vectors of 512 bits"). An option that XLA_FLAGS sets is left
to it (e.g. --xla_cpu_prefer_vector_width=256, XLA's default)."""


def compiler_options() -> dict:
    """The options of `lower_and_compile` (`CPU_OPTIONS` on CPU devices, less those that
    XLA_FLAGS sets; none on other platforms)."""
    if jax.devices()[0].platform != "cpu":
        return {}
    flags = os.environ.get("XLA_FLAGS", "")
    return {k: v for k, v in CPU_OPTIONS.items() if f"--{k}" not in flags}


def lower_and_compile(fn: Callable, structs: PyTree, params: PyTree = None,
                      out_sharding: NamedSharding | None = None) -> tuple[Any, Any, float]:
    """(compiled, out_info, seconds) for ``jax.jit(fn)`` at the given input structs (called
    as ``fn(params, batch)`` when params is not None; the compiled function then takes
    params too), its outputs placed by out_sharding (None: as fn leaves them), compiled
    with `compiler_options`. Memory is released after a compilation (`RELEASE_AFTER_S`),
    not after a cache hit."""
    t0 = time.perf_counter()
    jitted = jax.jit(fn) if out_sharding is None else jax.jit(fn, out_shardings=out_sharding)
    options = compiler_options()
    if params is None:
        lowered = jitted.lower(structs)
        compiled = lowered.compile(options)
    else:
        lowered = jitted.lower(params, structs)
        executable = lowered.compile(options)

        def compiled(batch):
            return executable(params, batch)

        compiled.memory_analysis = executable.memory_analysis
    if time.perf_counter() - t0 >= RELEASE_AFTER_S:
        release_memory()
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

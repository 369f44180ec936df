"""How many cells of a sweep fit in memory (`sweep`'s automatic chunk size), and giving
memory back after a compilation."""

from __future__ import annotations

import ctypes
import ctypes.util
import functools
import gc
import math
import os
from typing import Any

import jax
import numpy as np

PROBE_CELLS_PER_DEVICE = 32
MAX_CELLS_PER_DEVICE = 8192
MEMORY_FRACTION = 0.5
FALLBACK_BYTES_PER_CELL = 1 << 20

PyTree = Any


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
    return min(n_devices * per_dev, -(-n_cells // n_devices) * n_devices)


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


@functools.cache
def _libc():
    try:
        return ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
    except OSError:
        return None


def release_memory(compiled: bool = False) -> None:
    """Hand freed heap memory back to the operating system (Python's garbage collector, then
    glibc's ``malloc_trim``; without glibc only the former). XLA's compilation of an engine
    program allocates about 1 GB (nmF, 2 cores) and frees it, but the C heap keeps it
    resident, so that the next compilation's peak adds to it. compiled: also drop every
    compiled program held in memory (`jax.clear_caches`; an engine executable holds 0.2-0.3
    GB), for a long run whose stages share few programs: later calls compile again, from
    the persistent compilation cache where one is set (the command line sets one)."""
    if compiled:
        jax.clear_caches()
    gc.collect()
    libc = _libc()
    if libc is not None and hasattr(libc, "malloc_trim"):
        libc.malloc_trim(0)

"""Checkpoints of a sweep (`sweep`): a manifest with the sweep's fingerprint, and one atomically
written .npz file per finished chunk."""

from __future__ import annotations

import hashlib
import io
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from btslip_jax.cache import atomic_write

MANIFEST = "manifest.json"
MANIFEST_VERSION = 1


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


def chunk_path(directory: Path, i: int) -> Path:
    return directory / f"chunk_{i:06d}.npz"


def save_chunk(directory: Path, i: int, out_leaves: list[np.ndarray]) -> None:
    buf = io.BytesIO()
    np.savez(buf, **{f"leaf_{k}": x for k, x in enumerate(out_leaves)})
    atomic_write(chunk_path(directory, i), buf.getvalue())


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
    atomic_write(directory / MANIFEST, json.dumps(manifest, indent=2, sort_keys=True).encode())


def check_chunk(i: int, got: list[np.ndarray], out_leaves_info: list, rows: int) -> None:
    """Raise if a stored chunk does not match fn's output structure."""
    want = [((rows, *s.shape[1:]), np.dtype(s.dtype)) for s in out_leaves_info]
    have = [(x.shape, x.dtype) for x in got]
    if want != have:
        raise ValueError(
            f"sweep: checkpoint chunk {i} holds outputs {have} but fn now returns {want}; fn "
            "changed without a change in `meta`? Use a fresh checkpoint directory."
        )

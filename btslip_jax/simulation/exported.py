"""Compiled entry points that outlive the process: `jax.export` artifacts on disk.

JAX's persistent compilation cache stores executables, but every new process still traces and
lowers the Python function before it can look one up; for a step map with events and its
forward-mode Jacobian that is 5-15 s per function, every run. `exported_jit(fn)` is
`equinox.filter_jit(fn)` that, when the environment variable ``BTSLIP_EXPORT_DIR`` names a
directory, serializes the lowered function there (`jax.export`) on its first call and, in later
processes, deserializes it instead of tracing (milliseconds), so that only the (cached)
compilation is left. The command line sets the variable (beside the compilation cache); without
it, and for any call inside a transformation (vmap, jacfwd, jit), this is plain `filter_jit`.

What is an input, what is baked in
    Arrays and Python floats are inputs of the exported function: a model's parameters (its
    float fields), states, gains, tolerances. Everything else (ints such as a step count,
    strings such as a stability rule, bools, None, the classes and static fields of the
    modules) is baked in and part of the key, so one export serves every parameter value of
    one model kind and call signature.

Key
    sha256 of: the function's module and name; the package's source (every ``.py`` of
    btslip_jax), the versions of jax, jaxlib, equinox and diffrax, and the backend; the input
    tree structure with its baked-in values; the shapes and dtypes of the inputs. A change to
    any of them is a new file, never a stale hit. Baked-in values whose repr is not stable
    across processes (an object at a memory address) make the call uncacheable: plain
    `filter_jit`.

Custom calls that JAX does not guarantee across versions (LAPACK's ormqr behind `lstsq`) are
allowed: the key holds the jaxlib version, so an artifact is only read by the jaxlib that wrote
it. Host callbacks cannot be exported; such a function is traced as usual, with a warning.

Files: ``KEY.jaxexport`` (`jax.export.Exported.serialize`) and ``KEY.tree`` (pickle of the
output's structure and its non-array parts), written atomically. Deleting the directory is
always safe.
"""

from __future__ import annotations

import functools
import hashlib
import os
import pickle
import re
import warnings
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp

ENV = "BTSLIP_EXPORT_DIR"
_PACKAGE = Path(__file__).resolve().parents[1]


def _is_input(x) -> bool:
    """Arrays and Python floats are inputs of the exported function."""
    return eqx.is_array(x) or isinstance(x, float)


@functools.cache
def environment() -> str:
    """Package source and library versions: part of every key."""
    h = hashlib.sha256()
    for path in sorted(_PACKAGE.rglob("*.py")):
        h.update(str(path.relative_to(_PACKAGE)).encode())
        h.update(path.read_bytes())
    for dist in ("jax", "jaxlib", "equinox", "diffrax"):
        try:
            h.update(f"{dist}={version(dist)}".encode())
        except PackageNotFoundError:
            h.update(f"{dist}=?".encode())
    return h.hexdigest()


def _key(fn, treedef, leaves, static) -> str | None:
    """The artifact name of one call signature, or None if it has no stable name."""
    baked = repr((str(treedef), jax.tree.structure(static), jax.tree.leaves(static)))
    if " at 0x" in baked:
        return None
    h = hashlib.sha256()
    for part in (fn.__module__, fn.__qualname__, environment(), jax.default_backend(), baked,
                 repr([(x.shape, x.dtype.name) for x in leaves])):
        h.update(part.encode())
        h.update(b"\0")
    return h.hexdigest()[:32]


def atomic_write(path: Path, data: bytes) -> None:
    tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


class _Entry(eqx.Module):
    """A loaded export: its jitted call and the output's skeleton and static parts."""

    call: object
    skeleton: object
    static: object

    def __call__(self, leaves):
        out = self.call(*leaves)
        return eqx.combine(jax.tree.unflatten(jax.tree.structure(self.skeleton), out),
                           self.static)


def _export(fn, treedef, static, leaves):
    """(Exported, skeleton, static output parts) of fn at these input shapes."""
    found = {}

    def flat(*xs):
        args, kwargs = eqx.combine(jax.tree.unflatten(treedef, xs), static)
        out_dyn, out_static = eqx.partition(fn(*args, **kwargs), eqx.is_array)
        out_leaves, out_tree = jax.tree.flatten(out_dyn)
        found["skeleton"] = jax.tree.unflatten(out_tree, range(len(out_leaves)))
        found["static"] = out_static
        return out_leaves

    structs = [jax.ShapeDtypeStruct(x.shape, x.dtype) for x in leaves]
    try:
        exported = jax.export.export(jax.jit(flat))(*structs)
    except ValueError as e:
        # Custom calls without JAX's cross-version guarantee (e.g. LAPACK's ormqr behind
        # lstsq) are safe here: the key holds the jaxlib version, so an artifact is only
        # read by the jaxlib that wrote it. Host callbacks cannot be serialized at all.
        targets = sorted(set(re.findall(r"custom_call @(\w+)", str(e))))
        if not targets or any("callback" in t for t in targets):
            raise
        checks = [jax.export.DisabledSafetyCheck.custom_call(t) for t in targets]
        exported = jax.export.export(jax.jit(flat), disabled_checks=checks)(*structs)
    return exported, found["skeleton"], found["static"]


def _load(directory: Path, key: str) -> _Entry | None:
    try:
        exported = jax.export.deserialize(bytearray((directory / f"{key}.jaxexport")
                                                    .read_bytes()))
        skeleton, static = pickle.loads((directory / f"{key}.tree").read_bytes())
    except Exception:  # missing, truncated or foreign: export again
        return None
    return _Entry(jax.jit(exported.call), skeleton, static)


def _store(directory: Path, key: str, exported, skeleton, static) -> None:
    try:
        tree = pickle.dumps((skeleton, static))
    except (pickle.PicklingError, TypeError, AttributeError):
        return
    directory.mkdir(parents=True, exist_ok=True)
    atomic_write(directory / f"{key}.tree", tree)
    atomic_write(directory / f"{key}.jaxexport", bytes(exported.serialize()))


def exported_jit(fn):
    """`equinox.filter_jit(fn)`, persisted across processes with `jax.export` when
    ``$BTSLIP_EXPORT_DIR`` is set (module docstring). Same arguments, same results."""
    jitted = eqx.filter_jit(fn)
    entries: dict[str, _Entry | None] = {}

    @functools.wraps(fn)
    def call(*args, **kwargs):
        directory = os.environ.get(ENV)
        if not directory:
            return jitted(*args, **kwargs)
        dyn, static = eqx.partition((args, kwargs), _is_input)
        leaves, treedef = jax.tree.flatten(dyn)
        if any(isinstance(x, jax.core.Tracer) for x in leaves):
            return jitted(*args, **kwargs)
        # committed to one device, so that fresh inputs and outputs of earlier calls (which
        # are committed) meet the same compiled call
        leaves = [jax.device_put(jnp.asarray(x), jax.local_devices()[0]) for x in leaves]
        key = _key(fn, treedef, leaves, static)
        if key is None:
            return jitted(*args, **kwargs)
        if key not in entries:
            entries[key] = _load(Path(directory), key) or _fresh(Path(directory), key, fn,
                                                                  treedef, static, leaves)
        entry = entries[key]
        return jitted(*args, **kwargs) if entry is None else entry(leaves)

    return call


def _fresh(directory, key, fn, treedef, static, leaves) -> _Entry | None:
    """Export, store and load one call signature (None, with a warning, if fn cannot be
    exported: the caller then traces it as usual)."""
    try:
        exported, skeleton, out_static = _export(fn, treedef, static, leaves)
    except Exception as e:  # export refuses some programs (e.g. host callbacks)
        warnings.warn(f"exported_jit: {fn.__qualname__} is not exportable ({type(e).__name__}: "
                      f"{e}); it is traced in every process", stacklevel=3)
        return None
    try:
        _store(directory, key, exported, skeleton, out_static)
    except OSError as e:
        warnings.warn(f"exported_jit: cannot write {directory}: {e}", stacklevel=3)
    return _Entry(jax.jit(exported.call), skeleton, out_static)

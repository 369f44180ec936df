"""Compiled entry points that outlive the process: `jax.export` artifacts on disk.

JAX's persistent compilation cache stores executables, but every new process still traces and
lowers the Python function before it can look one up; for a step map with events and its
forward-mode Jacobian that is 5-15 s per function, every run. `exported_jit(fn)` is
`equinox.filter_jit(fn)` with every float an input (one compilation serves every parameter
value of a model kind), that, when the environment variable ``BTSLIP_EXPORT_DIR`` names a
directory, serializes the lowered function there (`jax.export`) on its first call and, in later
processes, deserializes it instead of tracing (milliseconds), so that only the (cached)
compilation is left. The command line sets the variable (beside the compilation cache); a call
inside a transformation (vmap, jacfwd, jit) is plain `filter_jit`.

What is an input, what is baked in
    Arrays and Python floats are inputs of the exported function: a model's parameters (its
    float fields), states, gains, tolerances. Everything else (ints such as a step count,
    strings such as a stability rule, bools, None, the classes and static fields of the
    modules) is baked in and part of the key, so one export serves every parameter value of
    one model kind and call signature. One parameter value is baked in too: a muscle's
    smoothing of 0 (`muscle.static_clips`), which makes Sat the clip alone when traced.

Key
    `btslip_jax.cache.key` (the one key of every cache of the package: the package's code,
    the library versions) of kind ``"export"`` and these parameters: the function's module
    and name, the backend, the input tree structure with its baked-in values, the shapes and
    dtypes of the inputs. A change to any of them is a new file, never a stale hit (an edit of
    a comment or a docstring is not a change). Baked-in values whose repr is not stable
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
import os
import pickle
import re
import warnings
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp

from btslip_jax import cache
from btslip_jax.mechanics.muscle import static_clips

ENV = "BTSLIP_EXPORT_DIR"


def _is_input(x) -> bool:
    """Arrays and Python floats are inputs of the exported function."""
    return eqx.is_array(x) or isinstance(x, float)


def _strong(x):
    """x as an array without a weak type (a Python float: float64), so that a parameter given
    as a float and the same parameter given as an array meet one compilation."""
    a = jnp.asarray(x)
    return jnp.asarray(a, a.dtype) if a.weak_type else a


def _key(fn, treedef, leaves, static) -> str | None:
    """The artifact name of one call signature, or None if it has no stable name."""
    baked = repr((str(treedef), jax.tree.structure(static), jax.tree.leaves(static)))
    if " at 0x" in baked:
        return None
    return cache.key("export", [fn.__module__, fn.__qualname__, jax.default_backend(),
                                baked, repr([(x.shape, x.dtype.name) for x in leaves])])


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
    cache.atomic_write(directory / f"{key}.tree", tree)
    cache.atomic_write(directory / f"{key}.jaxexport", bytes(exported.serialize()))


def exported_jit(fn):
    """`equinox.filter_jit(fn)`, persisted across processes with `jax.export` when
    ``$BTSLIP_EXPORT_DIR`` is set (module docstring). Same arguments, same results."""
    jitted = eqx.filter_jit(fn)
    entries: dict[str, _Entry | None] = {}

    @functools.wraps(fn)
    def call(*args, **kwargs):
        args, kwargs = static_clips((args, kwargs))  # a Sat without smoothing: baked in
        dyn, static = eqx.partition((args, kwargs), _is_input)
        leaves, treedef = jax.tree.flatten(dyn)
        if any(isinstance(x, jax.core.Tracer) for x in leaves):
            return jitted(*args, **kwargs)
        # inputs as strongly typed arrays (Python floats included: one compilation serves
        # every parameter value, with or without the export directory), committed to one
        # device, so that fresh inputs and outputs of earlier calls (which are committed) meet
        # the same compiled call
        leaves = [jax.device_put(_strong(x), jax.local_devices()[0]) for x in leaves]
        directory = os.environ.get(ENV)
        key = _key(fn, treedef, leaves, static) if directory else None
        if key is not None and key not in entries:
            entries[key] = _load(Path(directory), key) or _fresh(Path(directory), key, fn,
                                                                  treedef, static, leaves)
        entry = entries.get(key)
        if entry is None:
            a, kw = eqx.combine(jax.tree.unflatten(treedef, leaves), static)
            return jitted(*a, **kw)
        return entry(leaves)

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

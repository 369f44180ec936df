"""The one key of every result the package keeps across runs, and the one way it writes them.

Three caches keep results across processes: `simulation.exported` (functions lowered with
`jax.export`), `app.memo` (gaits found) and `app.reproduce` (the raw results of the paper's
experiments). Each names an entry by `key(kind, params)`, sha256 of

- the package's code (`code_hash`): for every ``.py`` of btslip_jax, its path and its
  compiled code without docstrings, file name or line numbers (`code_of`; comments never
  reach the code), so an edit of a comment or a docstring keeps every entry and any other
  edit (a constant, the physics, a solver setting) makes them all new;
- the Python version and the versions of jax, jaxlib, equinox, diffrax, optimistix, lineax
  and numpy (`libraries`);
- what the result is of: `kind` (``"export"``, ``"memo/gait"``, ``"reproduce/push"``) and a
  canonical serialization of its parameters (`serialize`: JSON with sorted keys for plain
  data such as a preset, else a pickle, e.g. of a model with all its parameters).

An entry is therefore only ever read by the code, libraries and parameters that wrote it: an
edit, an upgrade or another parameter value is a new entry, never a stale hit. `atomic_write`
writes a file under a temporary name and renames it, so a process killed while writing
leaves either the old file or the new one, never half of one.

`code_hash` compiles the package (about 0.1 s, C's compiler; the same from the syntax tree in
Python would be 0.3-0.4 s) once per process, on the first use of a cache.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import pickle
import sys
import threading
import types
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

PACKAGE = Path(__file__).resolve().parent
LIBRARIES = ("jax", "jaxlib", "equinox", "diffrax", "optimistix", "lineax", "numpy")
_SCHEME = "btslip-key-1"  # bump if what is hashed changes


class Unkeyable(TypeError):
    """The parameters have no canonical serialization (neither JSON nor pickle)."""


def atomic_write(path: Path, data: bytes) -> None:
    """Write `data` to `path` through a temporary file and `os.replace`: readers (and a rerun
    after a kill) see the old file or the whole new one."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}-{threading.get_ident()}.tmp")
    try:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def _canonical(c):
    """A code object (and its constants, nested functions and classes) as plain data, without
    its file name and line numbers; sets in a fixed order."""
    if isinstance(c, types.CodeType):
        return ("code", c.co_name, c.co_argcount, c.co_posonlyargcount, c.co_kwonlyargcount,
                c.co_flags, c.co_code, tuple(_canonical(k) for k in c.co_consts), c.co_names,
                c.co_varnames, c.co_freevars, c.co_cellvars,
                getattr(c, "co_exceptiontable", b""))
    if isinstance(c, tuple):
        return ("tuple", tuple(_canonical(x) for x in c))
    if isinstance(c, frozenset):
        return ("frozenset", tuple(sorted(repr(_canonical(x)) for x in c)))
    return (type(c).__name__, c)


def code_of(source: bytes) -> str:
    """The code of one module as text: its compiled bytecode, constants and names, without
    docstrings, file name or line numbers (comments and layout never reach the bytecode).

    Compiled with ``optimize=2``, which drops docstrings; it would drop ``assert`` statements
    and ``if __debug__:`` blocks too, so a module that mentions either is compiled with
    ``optimize=0`` instead (its docstrings then count as code: a needless miss, never a stale
    hit). Unparsable text is taken as it is."""
    optimize = 0 if b"assert" in source or b"__debug__" in source else 2
    try:
        code = compile(source, "<btslip_jax>", "exec", dont_inherit=True, optimize=optimize)
    except (SyntaxError, ValueError):
        return "text:" + hashlib.sha256(source).hexdigest()
    return f"optimize={optimize}:{_canonical(code)!r}"


@functools.cache
def code_hash(package: Path = PACKAGE) -> str:
    """sha256 of the code (not the text) of every ``.py`` under `package` (`code_of`)."""
    h = hashlib.sha256(f"{_SCHEME}\0{sys.version}".encode())
    for path in sorted(package.rglob("*.py")):
        code = code_of(path.read_bytes()).encode()
        h.update(f"\0{path.relative_to(package).as_posix()}\0{len(code)}\0".encode())
        h.update(code)
    return h.hexdigest()


@functools.cache
def libraries() -> dict[str, str]:
    """The Python version and the versions of `LIBRARIES` ("?" where one is not installed)."""
    found = {"python": sys.version.split()[0]}
    for dist in LIBRARIES:
        try:
            found[dist] = version(dist)
        except PackageNotFoundError:
            found[dist] = "?"
    return found


def serialize(params) -> bytes:
    """Canonical bytes of `params`: JSON with sorted keys when it is plain data (dicts, lists,
    strings, numbers), else a pickle; `Unkeyable` if neither."""
    try:
        return b"json\0" + json.dumps(params, sort_keys=True, separators=(",", ":")).encode()
    except (TypeError, ValueError):
        pass
    try:
        return b"pickle\0" + pickle.dumps(params, protocol=4)
    except (pickle.PicklingError, TypeError, AttributeError) as e:
        raise Unkeyable(f"cannot serialize the parameters of a cached result: {e}") from e


def key(kind: str, params=None, length: int = 32) -> str:
    """The name of the result `kind` of `params` under this package's code and libraries:
    the first `length` hex digits of a sha256 (module docstring). `Unkeyable` if params have
    no canonical serialization."""
    h = hashlib.sha256()
    for part in (_SCHEME.encode(), kind.encode(), code_hash().encode(),
                 json.dumps(libraries(), sort_keys=True).encode(), serialize(params)):
        h.update(f"{len(part)}\0".encode())
        h.update(part)
    return h.hexdigest()[:length]

"""The `btslip` command line: a thin layer over the library.

Units: the library works in SI units and radians; the CLI reads and prints trunk angles in
DEGREES (phi in deg, phid in deg/s). Every other quantity is SI (m, s, m/s).

The commands live in btslip_jax.app.commands (adding one: write `add_NAME_args(parser)` and
`cmd_NAME(args) -> dict` there and append a `Command` to COMMANDS). `main` builds the parser
from COMMANDS, enables JAX's persistent compilation cache, runs the command and prints its
dict with `emit`: one JSON object on stdout with --json, a readable summary otherwise.
Progress goes to stderr through `args.progress` (`app.progress.Progress`; --quiet: none).
"""

import argparse
import importlib
import json
import math
import os
import sys
from pathlib import Path

from btslip_jax.app.arguments import join_cluster
from btslip_jax.app.commands import COMMANDS, Command
from btslip_jax.app.progress import Progress
from btslip_jax.simulation.devices import use_all_cores
from btslip_jax.simulation.distributed import is_main_process

__all__ = ["COMMANDS", "Command", "build_parser", "emit", "main"]


class Parser(argparse.ArgumentParser):
    """ArgumentParser whose errors are one line: `btslip: error: MESSAGE`, exit code 2."""

    def error(self, message):
        fail(message, 2)


def fail(message, code=2):
    """Print `btslip: error: MESSAGE` (one line) to stderr and exit with `code`."""
    print(f"btslip: error: {' '.join(str(message).split())}", file=sys.stderr)
    raise SystemExit(code)


# ---- output ----------------------------------------------------------------------------------


def jsonable(x):
    """Plain JSON types: numpy scalars/arrays to Python, non-finite floats to None."""
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [jsonable(v) for v in x]
    if hasattr(x, "tolist"):  # numpy / jax arrays and scalars
        return jsonable(x.tolist())
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    return x


def _fmt(v):
    if isinstance(v, float):
        return f"{v:.6g}"
    if isinstance(v, list):
        return "[" + ", ".join(_fmt(e) for e in v) + "]"
    return str(v).lower() if isinstance(v, bool) else str(v)


def emit(result, as_json=False, units=None, out=None):
    """Print a command's dict: one JSON object (as_json) or `key  value unit` lines."""
    out = sys.stdout if out is None else out
    result = jsonable(result)
    if as_json:
        print(json.dumps(result, allow_nan=False), file=out)
        return
    units = units or {}
    width = max((len(k) for k in result), default=0)
    for k, v in result.items():
        unit = f" {units[k]}" if k in units else ""
        print(f"{k:<{width}}  {_fmt(v)}{unit}", file=out)


# ---- main ----------------------------------------------------------------------------------


def enable_compilation_cache():
    """JAX's persistent compilation cache in $BTSLIP_CACHE (default ~/.cache/btslip_jax/jax),
    the exported step, walk and gait functions (`simulation.exported`) in its folder
    btslip-export and the gaits found (`app.memo`) in btslip-results (or $BTSLIP_EXPORT_DIR,
    $BTSLIP_RESULTS_DIR), so that a new process neither traces nor compiles them again."""
    import jax

    from btslip_jax.app import memo
    from btslip_jax.simulation import exported

    path = os.environ.get("BTSLIP_CACHE") or str(Path.home() / ".cache" / "btslip_jax" / "jax")
    jax.config.update("jax_compilation_cache_dir", path)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    os.environ.setdefault(exported.ENV, str(Path(path) / "btslip-export"))
    os.environ.setdefault(memo.ENV, str(Path(path) / "btslip-results"))
    return path


def build_parser(commands=None):
    commands = COMMANDS if commands is None else commands
    parser = Parser(
        prog="btslip",
        description="BTSLIP bipedal walker (Davoodi et al. 2019) in JAX. Units: SI, except "
        "trunk angles, which the CLI reads and prints in DEGREES (phi deg, phid deg/s; the "
        "library uses radians).",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for c in commands:
        p = sub.add_parser(c.name, help=c.help, description=f"{c.help}. Angles in degrees "
                           "(phi deg, phid deg/s); the library uses radians.")
        c.add_args(p)
        p.add_argument("--json", action="store_true",
                       help="print exactly one JSON object to stdout")
        p.add_argument("--quiet", action="store_true",
                       help="no progress on stderr (default: bars on a terminal, lines "
                       "otherwise)")
        p.set_defaults(_command=c)
    return parser


def resolve(run):
    """A command's function: the callable itself, or "module:function" imported now."""
    if callable(run):
        return run
    module, _, name = run.partition(":")
    return getattr(importlib.import_module(module), name)


def main(argv=None):
    args = build_parser().parse_args(argv)
    command = args._command
    try:  # basin --coordinator ...: join the other processes (before JAX starts)
        join_cluster(args)
    except (ValueError, RuntimeError) as e:
        fail(e, 2 if isinstance(e, ValueError) else 1)
    use_all_cores(warn=False)  # sweeps split their walks over one CPU device per core
    enable_compilation_cache()
    args.progress = Progress(quiet=args.quiet)
    try:
        result = resolve(command.run)(args)
    except ValueError as e:
        fail(e, 2)
    except RuntimeError as e:
        fail(e, 1)
    except KeyboardInterrupt:
        fail("interrupted", 130)
    finally:
        args.progress.close()
    if is_main_process():  # a multi-process run reports from process 0 only
        emit(result, args.json, command.units)
    return 0


if __name__ == "__main__":
    main()

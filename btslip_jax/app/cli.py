"""The `btslip` command line: a thin layer over the library.

Units: the library works in SI units and radians; the CLI reads and prints trunk angles in
DEGREES (phi in deg, phid in deg/s). Every other quantity is SI (m, s, m/s).

Adding a command: write `add_NAME_args(parser)` and `cmd_NAME(args) -> dict` (a JSON-serializable
dict; import the library inside the function so that argument errors stay fast) and append a
`Command` to COMMANDS. `run` may also be a "module:function" string, resolved only when the
command runs, so a command can live in its own module. `main` builds the parser from COMMANDS,
enables JAX's persistent compilation cache, runs the command and prints its dict with `emit`:
one JSON object on stdout with --json, a readable summary otherwise.
"""

import argparse
import importlib
import json
import math
import os
import sys
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

from btslip_jax.app import commands
from btslip_jax.simulation.devices import use_all_cores

MODELS = ("fmch", "nmf")
RULES = ("settled", "final", "every", "survive")  # simulation.walk.RULES (checked in tests)
DEG = math.pi / 180.0


class Command(NamedTuple):
    """One subcommand: name, one-line help, add_args(parser), run(args) -> dict (or a
    "module:function" string), and units {key: unit} for the readable summary."""

    name: str
    help: str
    add_args: Callable[[argparse.ArgumentParser], None]
    run: Callable[[argparse.Namespace], dict] | str
    units: dict | None = None


class Parser(argparse.ArgumentParser):
    """ArgumentParser whose errors are one line: `btslip: error: MESSAGE`, exit code 2."""

    def error(self, message):
        fail(message, 2)


def fail(message, code=2):
    """Print `btslip: error: MESSAGE` (one line) to stderr and exit with `code`."""
    print(f"btslip: error: {' '.join(str(message).split())}", file=sys.stderr)
    raise SystemExit(code)


def progress(message):
    """A progress line on stderr (stdout is kept for the result)."""
    print(message, file=sys.stderr, flush=True)


# ---- argument types: argparse names the argument in front of these messages ----------------


def _number(text):
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None


def finite_float(text):
    """A finite float."""
    x = _number(text)
    if not math.isfinite(x):
        raise argparse.ArgumentTypeError(f"must be a finite number, got {text!r}")
    return x


def positive_float(text):
    """A finite float > 0."""
    x = _number(text)
    if not (math.isfinite(x) and x > 0):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text!r}")
    return x


def trunk_angle_deg(text):
    """A trunk angle in degrees, in the open interval (0, 180)."""
    x = _number(text)
    if not (math.isfinite(x) and 0 < x < 180):
        raise argparse.ArgumentTypeError(f"must be in (0, 180) degrees, got {text!r}")
    return x


def positive_int(text):
    """An integer >= 1."""
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}") from None
    if n < 1:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {text!r}")
    return n


def add_model_args(p, speed=True):
    """--model (fmch|nmf) and, with speed=True, --speed (m/s)."""
    p.add_argument("--model", choices=MODELS, default="fmch",
                   help="hip controller: fmch or nmf (default fmch)")
    if speed:
        p.add_argument("--speed", type=positive_float, default=1.0, metavar="M_PER_S",
                       help="mid-stance speed of the gait, m/s, > 0 (default 1.0)")


def make_model(args):
    """The library Model named by --model, with target speed --speed when present."""
    from btslip_jax import fmch, nmf

    kw = {"speed": args.speed} if getattr(args, "speed", None) is not None else {}
    return {"fmch": fmch, "nmf": nmf}[args.model](**kw)


# ---- gait ----------------------------------------------------------------------------------


def add_gait_args(p):
    add_model_args(p)


def gait_dict(gait):
    """A Gait as a JSON-ready dict, trunk angle in degrees."""
    xd, y, yd, phi, phid = (float(v) for v in gait.S)
    mult = [complex(m) for m in gait.multipliers]
    return {
        "xd": xd,
        "y": y,
        "yd": yd,
        "phi": phi / DEG,
        "phid": phid / DEG,
        "multipliers": [[m.real, m.imag] for m in mult],
        "multiplier_moduli": [abs(m) for m in mult],
        "step_time": gait.step_time,
        "step_length": gait.step_length,
        "duty_factor": gait.duty_factor,
        "com_excursion": gait.com_excursion,
        "speed": gait.speed,
        "residual": gait.residual,
    }


def find_model_gait(args):
    from btslip_jax.analysis.gait import find_gait

    model = make_model(args)
    progress(f"finding gait ({args.model}, {args.speed} m/s; compiling takes up to a minute)...")
    return model, find_gait(model, args.speed)


def cmd_gait(args):
    """The periodic gait (fixed point of the step map) of a model."""
    _, gait = find_model_gait(args)
    return {"model": args.model, **gait_dict(gait)}


GAIT_UNITS = {"xd": "m/s", "y": "m", "yd": "m/s", "phi": "deg", "phid": "deg/s",
              "step_time": "s", "step_length": "m", "com_excursion": "m", "speed": "m/s"}


# ---- walk ----------------------------------------------------------------------------------


def add_walk_args(p):
    add_model_args(p)
    p.add_argument("--phi", type=trunk_angle_deg, default=None, metavar="DEG",
                   help="initial trunk angle, degrees, in (0, 180) (default: the gait's)")
    p.add_argument("--phid", type=finite_float, default=None, metavar="DEG_PER_S",
                   help="initial trunk rate, deg/s (default: the gait's)")
    p.add_argument("--steps", type=positive_int, default=50,
                   help="steps to walk, >= 1 (default 50)")
    p.add_argument("--rule", choices=RULES, default="settled",
                   help="stability reading of MODEL.md (default settled)")


def cmd_walk(args):
    """Walk from the gait with the trunk rotated about the hip to --phi and rate --phid."""
    import numpy as np

    from btslip_jax.analysis.perturb import rotate_trunk
    from btslip_jax.simulation.step import CAUSES
    from btslip_jax.simulation.walk import walk_jit

    model, gait = find_model_gait(args)
    phi = float(gait.S[3]) if args.phi is None else args.phi * DEG
    phid = float(gait.S[4]) if args.phid is None else args.phid * DEG
    S0 = rotate_trunk(model, gait.S, phi, phid)
    progress(f"walking {args.steps} steps...")
    w = walk_jit(model, S0, args.steps, rule=args.rule)
    return {
        "model": args.model,
        "phi": phi / DEG,
        "phid": phid / DEG,
        "rule": args.rule,
        "steps_requested": args.steps,
        "stable": bool(w.stable),
        "steps": int(w.n_steps),
        "cause": CAUSES[int(w.cause)],
        "final_speed": float(np.asarray(w.final_speed)),
    }


WALK_UNITS = {"phi": "deg", "phid": "deg/s", "final_speed": "m/s"}


def add_tune_args(p):
    """`btslip tune` (run: btslip_jax.analysis.tune:cmd_tune)."""
    p.add_argument("--model", choices=("nmf",), default="nmf", help="hip controller (nmf)")
    p.add_argument("--objective", choices=("stability", "robustness", "energy"),
                   default="stability", help="objective to tune for (default stability)")
    p.add_argument("--params", nargs="+", default=None, metavar="NAME",
                   help="parameters: G_HAM G_RF (gains, F_max units), G_scale (both gains by "
                        "one factor), STIM0, phi_ref_HAM, ... (default: G_scale for "
                        "robustness, G_HAM G_RF otherwise)")
    p.add_argument("--steps", type=positive_int, default=20, help="optimizer steps (default 20)")
    p.add_argument("--lr", type=positive_float, default=1e-2, help="adam step size (1e-2)")
    p.add_argument("--pushes", type=positive_int, default=32,
                   help="pushes of the robustness surrogate (default 32)")
    p.add_argument("--speed-weight", type=float, default=0.0,
                   help="hold the gait's speed: loss + W (v - v0)^2, W in 1/(m/s)^2 (default 0)")
    p.add_argument("--stim-smooth", type=float, default=1e-3,
                   help="round Sat's corners by this width (eq. 2.16; 0: the paper's clip, "
                        "whose multiplier gradients are 5-10 %% off; default 1e-3)")
    p.add_argument("--quasi-static", action="store_true",
                   help="quasi-static activation (nmf(dynamics=False), ~10x cheaper)")


COMMANDS = [
    Command("gait", "periodic gait of a model: section state, multipliers, step figures",
            add_gait_args, cmd_gait, GAIT_UNITS),
    Command("walk", "walk from the gait with a rotated trunk; stable or the cause of the fall",
            add_walk_args, cmd_walk, WALK_UNITS),
    Command("push", "push recovery from the steady gait (Fig. 5): per-stride figures",
            commands.add_push_args, "btslip_jax.app.commands:cmd_push", commands.PUSH_UNITS),
    Command("basin", "basin of attraction over (phi, phid) (Fig. 8), resumable with --out",
            commands.add_basin_args, "btslip_jax.app.commands:cmd_basin", commands.BASIN_UNITS),
    Command("reproduce", "run every experiment of the paper and write DIR/report.md",
            commands.add_reproduce_args, "btslip_jax.app.commands:cmd_reproduce"),
    Command("report", "rebuild DIR/report.md and its figures from DIR/raw, no simulation",
            commands.add_report_args, "btslip_jax.app.commands:cmd_report"),
    Command("tune", "tune the nmF reflex gains by gradient (optax) for an objective",
            add_tune_args, "btslip_jax.analysis.tune:cmd_tune"),
]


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
    """JAX's persistent compilation cache in $BTSLIP_CACHE or ~/.cache/btslip_jax/jax."""
    import jax

    path = os.environ.get("BTSLIP_CACHE") or str(Path.home() / ".cache" / "btslip_jax" / "jax")
    jax.config.update("jax_compilation_cache_dir", path)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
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
    use_all_cores(warn=False)  # sweeps split their walks over one CPU device per core
    enable_compilation_cache()
    try:
        result = resolve(command.run)(args)
    except ValueError as e:
        fail(e, 2)
    except RuntimeError as e:
        fail(e, 1)
    except KeyboardInterrupt:
        fail("interrupted", 130)
    emit(result, args.json, command.units)
    return 0


if __name__ == "__main__":
    main()

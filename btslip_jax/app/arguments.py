"""Argument types and shared options of the `btslip` commands (argparse names the argument
in front of each type's message)."""

import argparse
import math

from btslip_jax.mechanics.model import MODELS, build_model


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
    """--model (a name of MODELS) and, with speed=True, --speed (m/s)."""
    p.add_argument("--model", choices=tuple(MODELS), default="fmch",
                   help="walker: fmch, nmf or vpp (virtual pivot) (default fmch)")
    if speed:
        p.add_argument("--speed", type=positive_float, default=1.0, metavar="M_PER_S",
                       help="mid-stance speed of the gait, m/s, > 0 (default 1.0)")


def make_model(args):
    """The library Model named by --model, with target speed --speed when present."""
    kw = {"speed": args.speed} if getattr(args, "speed", None) is not None else {}
    return build_model(args.model, **kw)

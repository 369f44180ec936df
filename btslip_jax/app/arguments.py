"""Argument types and shared options of the `btslip` commands (argparse names the argument
in front of each type's message)."""

import argparse
import math

from btslip_jax.mechanics.model import MODELS, build_model
from btslip_jax.simulation.distributed import check_coordinator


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


def int_at_least(lo):
    """The argument type of an integer >= lo."""

    def parse(text):
        try:
            n = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer >= {lo}, got {text!r}") \
                from None
        if n < lo:
            raise argparse.ArgumentTypeError(f"must be an integer >= {lo}, got {text!r}")
        return n

    return parse


positive_int = int_at_least(1)
nonnegative_int = int_at_least(0)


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


def host_port(text):
    """HOST:PORT, port in 1..65535 (`distributed.check_coordinator`)."""
    try:
        return check_coordinator(text, "the coordinator")
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def add_cluster_args(p):
    """--coordinator, --num-processes, --process-id: one process of a multi-process run
    (`simulation.distributed`; all three, or none: then BTSLIP_COORDINATOR,
    BTSLIP_NUM_PROCESSES, BTSLIP_PROCESS_ID, or a SLURM / Open MPI launch, decide)."""
    g = p.add_argument_group(
        "multi-process run", "start one process per host (or several on one host) with the "
        "same arguments; process 0 prints the result and writes the files (all three options, "
        "or none: then BTSLIP_COORDINATOR, BTSLIP_NUM_PROCESSES, BTSLIP_PROCESS_ID or a SLURM "
        "/ Open MPI launch decide; none of these: one process)")
    g.add_argument("--coordinator", type=host_port, default=None, metavar="HOST:PORT",
                   help="address of process 0 and a free port on it, the same in every process")
    g.add_argument("--num-processes", type=positive_int, default=None, metavar="N",
                   help="number of processes")
    g.add_argument("--process-id", type=nonnegative_int, default=None, metavar="I",
                   help="this process, 0 .. N-1")


def join_cluster(args):
    """For a command with `add_cluster_args`: join the other processes of a multi-process run
    if asked (`distributed.initialize`; before JAX's first computation); every process but 0
    then runs quietly (args.quiet). Raises ValueError for inconsistent settings."""
    if not hasattr(args, "process_id"):
        return False
    from btslip_jax.simulation import distributed

    joined = distributed.initialize(args.coordinator, args.num_processes, args.process_id)
    if joined and distributed.process_index() != 0:
        args.quiet = True
    return joined

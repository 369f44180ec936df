"""The `btslip` commands: for each, `add_NAME_args(parser)`, `cmd_NAME(args) -> dict` (JSON
ready; the library is imported inside the function, so argument errors stay fast) and the units
of its summary, registered in COMMANDS (btslip_jax.app.cli runs them).

Units: the library works in SI units and radians; the commands read and print trunk angles in
DEGREES (phi in deg, phid in deg/s). Every other quantity is SI (m, s, m/s).
"""

import argparse
import math
import time
from collections.abc import Callable
from typing import NamedTuple

from btslip_jax.app.arguments import (
    add_cluster_args,
    add_model_args,
    finite_float,
    make_model,
    nonnegative_int,
    positive_float,
    positive_int,
    trunk_angle_deg,
)
from btslip_jax.app.continue_command import CONTINUE_UNITS, add_continue_args
from btslip_jax.app.stability_commands import (
    SHOCK_UNITS,
    STABILITY_UNITS,
    add_shock_args,
    add_stability_args,
)
from btslip_jax.constants import CAUSES, DEG, GRIDS, RULES, TUNING_OBJECTIVES
from btslip_jax.mechanics.model import build_model

EXPERIMENT_MODELS = ("fmch", "nmf", "adaptive", "preflex")


class Command(NamedTuple):
    """One subcommand: name, one-line help, add_args(parser), run(args) -> dict (or a
    "module:function" string, resolved only when the command runs), and units {key: unit}
    for the readable summary."""

    name: str
    help: str
    add_args: Callable[[argparse.ArgumentParser], None]
    run: Callable[[argparse.Namespace], dict] | str
    units: dict | None = None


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
    from btslip_jax.app.memo import gait_of

    model = make_model(args)
    args.progress.line(f"finding gait ({args.model}, {args.speed} m/s; the first run "
                       "compiles, about a minute)...")
    return model, gait_of(model, args.speed)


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
                   help="stability reading (docs/conventions.md; default settled)")


def cmd_walk(args):
    """Walk from the gait with the trunk rotated about the hip to --phi and rate --phid."""
    import numpy as np

    from btslip_jax.analysis.perturb import rotate_trunk
    from btslip_jax.simulation.walk import walk_jit

    model, gait = find_model_gait(args)
    phi = float(gait.S[3]) if args.phi is None else args.phi * DEG
    phid = float(gait.S[4]) if args.phid is None else args.phid * DEG
    S0 = rotate_trunk(model, gait.S, phi, phid)
    args.progress.line(f"walking {args.steps} steps...")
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
    p.add_argument("--model", choices=("nmf",), default="nmf", help="hip controller (nmf)")
    p.add_argument("--objective", choices=TUNING_OBJECTIVES,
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


def add_push_args(p):
    p.add_argument("--model", choices=EXPERIMENT_MODELS, default="nmf",
                   help="fmch, nmf, adaptive (nmF + LQR, Q = R = I) or preflex (default nmf)")
    p.add_argument("--push", type=float, default=-50.0, metavar="DEG_PER_S",
                   help="trunk rate set at the touchdown, deg/s (default -50)")
    p.add_argument("--stride", type=int, default=4, help="stride whose touchdown is pushed (4)")
    p.add_argument("--strides", type=int, default=42,
                   help="strides walked (default 42: 78 steps after a push at stride 4)")


def cmd_push(args):
    """Push recovery from the steady gait (paper Fig. 5): per-stride figures, the time onto
    the limit cycle and the paper's test over the 50 steps after the push (`app.claims`)."""
    from btslip_jax.analysis.push import push
    from btslip_jax.app.reproduce import Context

    if not 2 <= args.stride < args.strides:
        raise ValueError(f"--stride must be in [2, --strides), got {args.stride}")
    if not math.isfinite(args.push):
        raise ValueError(f"--push must be finite, got {args.push}")
    from btslip_jax.app.claims import THRESHOLDS, settle, speed_test
    from btslip_jax.app.reproduce import push_dict

    ctx = Context(progress=args.progress)
    r = push(ctx.model(args.model), ctx.gait(args.model), phid=args.push * DEG,
             stride=args.stride, strides=args.strides)
    d = push_dict(r, args.stride)
    passes, in_band = speed_test(d, THRESHOLDS["robust_steps"][0], "every")
    return {"model": args.model, "recovered": r.recovered, "settle_time": r.settle_time,
            "limit_cycle_time": settle(d), "paper_test": passes, "steps_in_band": in_band,
            "fell": r.fell, "fall_time": r.fall_time, "cause": r.cause,
            "phi_range": r.phi_range.tolist(), "peak_phid": r.peak_phid.tolist(),
            "gains": r.gains.tolist(), "energy": r.energy.tolist(),
            "peak_power": r.peak_power.tolist()}


PUSH_UNITS = {"settle_time": "s", "limit_cycle_time": "s", "fall_time": "s",
              "phi_range": "deg", "peak_phid": "deg/s", "energy": "J", "peak_power": "W"}


def add_basin_args(p):
    p.add_argument("--model", choices=EXPERIMENT_MODELS[:3], default="fmch",
                   help="fmch, nmf or adaptive (default fmch)")
    p.add_argument("--grid", choices=tuple(GRIDS), default="paper",
                   help="paper: 61 x 62 cells; coarse: 16 x 21; fine: 601 x 611 (default paper)")
    p.add_argument("--steps", type=int, default=50, help="steps per walk (default 50)")
    p.add_argument("--rule", choices=RULES, default="settled",
                   help="stability reading (docs/conventions.md; default settled)")
    p.add_argument("--rtol", type=float, default=1e-6, help="solver rtol (default 1e-6)")
    p.add_argument("--chunk", type=int, default=None,
                   help="cells per engine call and checkpoint (default: a power of two, <= 4096)")
    p.add_argument("--out", default=None, metavar="FILE",
                   help="save FILE.npz, FILE.json, FILE.png and checkpoint to FILE.ckpt/ "
                        "(multi-process: on a filesystem every process shares)")
    p.add_argument("--refine", action="store_true",
                   help="walk only near the boundary (adaptive refinement, refine_basin; "
                        "docs/stability.md): the same grid, a fraction of the walks")
    p.add_argument("--margin", type=nonnegative_int, default=0, metavar="K",
                   help="with --refine: also walk every new lattice point within K lattice "
                        "cells of the boundary seen (finds islands beside it; default 0)")
    add_cluster_args(p)


def cmd_basin(args):
    """Basin of attraction over (phi, phid), paper Fig. 8; resumable with --out. In a
    multi-process run (`add_cluster_args`; cli.main joins it) every process walks its share
    of the cells and process 0 writes the files."""
    from pathlib import Path

    import jax

    from btslip_jax.analysis.basin import basin, save_basin
    from btslip_jax.app import figures
    from btslip_jax.app.reproduce import Context
    from btslip_jax.mechanics.model import replace
    from btslip_jax.simulation import distributed

    if args.steps < 11 and args.rule == "settled":
        raise ValueError("--steps must be >= 11 for the settled rule")
    if not 0 < args.rtol < 1e-2:
        raise ValueError(f"--rtol must be in (0, 1e-2), got {args.rtol}")
    if args.refine:
        from btslip_jax.app.stability_commands import cmd_basin_refine

        return cmd_basin_refine(args)
    many = jax.distributed.is_initialized()
    with distributed.stdout_to_stderr(many):  # gloo announces its connections on stdout
        ctx = Context(progress=args.progress)
        model = replace(ctx.model(args.model), rtol=args.rtol, atol=args.rtol / 100)
        phi, phid = GRIDS[args.grid]()
        ckpt = None if args.out is None else str(Path(args.out).with_suffix(".ckpt"))
        t0 = time.perf_counter()
        b = basin(model, phi, phid, args.steps, gait=ctx.gait(args.model), rule=args.rule,
                  chunk_size=args.chunk, checkpoint=ckpt, progress=args.progress)
    result = {"model": args.model, "grid": args.grid, "cells": int(b.stable.size),
              "stable_cells": int(b.stable.sum()), "area": b.area, "fraction": b.fraction,
              "wall_s": time.perf_counter() - t0}
    if many:
        result.update(processes=jax.process_count(), devices=jax.device_count())
    if args.out and distributed.is_main_process():
        path = save_basin(b, args.out)
        figures.fig8_basin({args.model: {"phi_deg": b.phi / DEG, "phid_deg_s": b.phid / DEG,
                                         "stable": b.stable, "area": b.area}},
                           path.with_suffix(".png"))
        result["saved"] = str(path) + ".{npz,json,png}"
    return result


BASIN_UNITS = {"area": "deg^2/s", "wall_s": "s"}


def add_reproduce_args(p):
    p.add_argument("--out", required=True, metavar="DIR", help="output directory")
    p.add_argument("--preset", choices=("quick", "paper"), default="quick",
                   help="quick: < 10 min on 2 cores (coarse basins, 12 strides); paper: the "
                   "paper's grids (default quick)")


def cmd_reproduce(args):
    """Run every experiment of the paper and write DIR/report.md with all figures."""
    from btslip_jax.app.reproduce import reproduce

    t0 = time.perf_counter()
    path, timings = reproduce(args.out, args.preset, progress=args.progress)
    return {"report": str(path), "preset": args.preset, "wall_s": time.perf_counter() - t0,
            "experiments_s": timings}


def add_report_args(p):
    p.add_argument("dir", metavar="DIR", help="a directory written by `btslip reproduce`")


def cmd_report(args):
    """Rebuild DIR/report.md and its figures from DIR/raw without simulating."""
    from pathlib import Path

    from btslip_jax.app.report import report

    if not (Path(args.dir) / "raw").is_dir():
        raise ValueError(f"DIR {args.dir!r} has no raw/ results: run `btslip reproduce` first")
    return {"report": str(report(args.dir))}


def cmd_tune(args):
    """Tune the nmF reflex gains by gradient (optax) for an objective."""
    import optax

    from btslip_jax.analysis.tuning import tune

    model = build_model("nmf", dynamics=not args.quasi_static, stim_smooth=args.stim_smooth)
    params = args.params or (["G_scale"] if args.objective == "robustness" else ["G_HAM", "G_RF"])
    tuned, h = tune(model, args.objective, tuple(params), optax.adam(args.lr), args.steps,
                    progress=args.progress, n_pushes=args.pushes, speed_weight=args.speed_weight)
    return {"model": args.model, "quasi_static": args.quasi_static, "objective": args.objective,
            "sense": "maximize" if h["sense"] < 0 else "minimize", "lr": args.lr,
            "steps": args.steps, "params": h["params_names"], "stim_smooth": args.stim_smooth,
            "speed_weight": args.speed_weight,
            "params_before": h["params"][0], "params_after": h["params"][h["best"]],
            "objective_before": h["objective"][0], "objective_after": h["objective"][h["best"]],
            "objective_history": h["objective"], "rho_history": h["rho"],
            "compile_time_s": h["compile_time_s"], "step_time_s": h["step_time_s"],
            "stopped": h["stopped"]}


COMMANDS = [
    Command("gait", "periodic gait of a model: section state, multipliers, step figures",
            add_gait_args, cmd_gait, GAIT_UNITS),
    Command("walk", "walk from the gait with a rotated trunk; stable or the cause of the fall",
            add_walk_args, cmd_walk, WALK_UNITS),
    Command("push", "push recovery from the steady gait (Fig. 5): per-stride figures",
            add_push_args, cmd_push, PUSH_UNITS),
    Command("basin", "basin of attraction over (phi, phid) (Fig. 8), resumable with --out",
            add_basin_args, cmd_basin, BASIN_UNITS),
    Command("reproduce", "run every experiment of the paper and write DIR/report.md",
            add_reproduce_args, cmd_reproduce),
    Command("report", "rebuild DIR/report.md and its figures from DIR/raw, no simulation",
            add_report_args, cmd_report),
    Command("tune", "tune the nmF reflex gains by gradient (optax) for an objective",
            add_tune_args, cmd_tune),
    Command("continue", "a branch of gaits as a parameter changes: special points, stability",
            add_continue_args, "btslip_jax.app.continue_command:cmd_continue", CONTINUE_UNITS),
    Command("stability", "basin stability: the fraction of random starts that walk stably",
            add_stability_args, "btslip_jax.app.stability_commands:cmd_stability",
            STABILITY_UNITS),
    Command("shock", "critical push (both signs) and critical shocks along directions",
            add_shock_args, "btslip_jax.app.stability_commands:cmd_shock", SHOCK_UNITS),
]

"""CLI commands for the experiments: push, basin, reproduce, report (registered in cli.py)."""

import math
import time

DEG = math.pi / 180.0
EXPERIMENT_MODELS = ("fmch", "nmf", "adaptive", "preflex")


def add_push_args(p):
    p.add_argument("--model", choices=EXPERIMENT_MODELS, default="nmf",
                   help="fmch, nmf, adaptive (nmF + LQR, Q = R = I) or preflex (default nmf)")
    p.add_argument("--push", type=float, default=-50.0, metavar="DEG_PER_S",
                   help="trunk rate set at the touchdown, deg/s (default -50)")
    p.add_argument("--stride", type=int, default=4, help="stride whose touchdown is pushed (4)")
    p.add_argument("--strides", type=int, default=20, help="strides walked (default 20)")


def cmd_push(args):
    """Push recovery from the steady gait (paper Fig. 5): per-stride figures."""
    from btslip_jax.analysis.push import push
    from btslip_jax.app.reproduce import Context

    if not 2 <= args.stride < args.strides:
        raise ValueError(f"--stride must be in [2, --strides), got {args.stride}")
    if not math.isfinite(args.push):
        raise ValueError(f"--push must be finite, got {args.push}")
    ctx = Context()
    r = push(ctx.model(args.model), ctx.gait(args.model), phid=args.push * DEG,
             stride=args.stride, strides=args.strides)
    return {"model": args.model, "recovered": r.recovered, "settle_time": r.settle_time,
            "fell": r.fell, "fall_time": r.fall_time, "cause": r.cause,
            "phi_range": r.phi_range.tolist(), "peak_phid": r.peak_phid.tolist(),
            "gains": r.gains.tolist(), "energy": r.energy.tolist(),
            "peak_power": r.peak_power.tolist()}


PUSH_UNITS = {"settle_time": "s", "fall_time": "s", "phi_range": "deg", "peak_phid": "deg/s",
              "energy": "J", "peak_power": "W"}


def add_basin_args(p):
    p.add_argument("--model", choices=EXPERIMENT_MODELS[:3], default="fmch",
                   help="fmch, nmf or adaptive (default fmch)")
    p.add_argument("--grid", choices=("paper", "coarse", "fine"), default="paper",
                   help="paper: 61 x 62 cells; coarse: 16 x 21; fine: 601 x 611 (default paper)")
    p.add_argument("--steps", type=int, default=50, help="steps per walk (default 50)")
    p.add_argument("--rule", choices=("settled", "final", "every", "survive"),
                   default="settled", help="stability reading (default settled)")
    p.add_argument("--rtol", type=float, default=1e-6, help="solver rtol (default 1e-6)")
    p.add_argument("--chunk", type=int, default=None,
                   help="cells per engine call and checkpoint (default: a power of two, <= 4096)")
    p.add_argument("--out", default=None, metavar="FILE",
                   help="save FILE.npz, FILE.json, FILE.png and checkpoint to FILE.ckpt/")


def cmd_basin(args):
    """Basin of attraction over (phi, phid), paper Fig. 8; resumable with --out."""
    from pathlib import Path

    from btslip_jax.analysis.basin import GRIDS, basin, save_basin
    from btslip_jax.app import figures
    from btslip_jax.app.reproduce import Context
    from btslip_jax.mechanics.model import replace

    if args.steps < 11 and args.rule == "settled":
        raise ValueError("--steps must be >= 11 for the settled rule")
    if not 0 < args.rtol < 1e-2:
        raise ValueError(f"--rtol must be in (0, 1e-2), got {args.rtol}")
    ctx = Context()
    model = replace(ctx.model(args.model), rtol=args.rtol, atol=args.rtol / 100)
    phi, phid = GRIDS[args.grid]()
    ckpt = None if args.out is None else str(Path(args.out).with_suffix(".ckpt"))
    t0 = time.perf_counter()
    b = basin(model, phi, phid, args.steps, gait=ctx.gait(args.model), rule=args.rule,
              chunk_size=args.chunk, checkpoint=ckpt)
    result = {"model": args.model, "grid": args.grid, "cells": int(b.stable.size),
              "stable_cells": int(b.stable.sum()), "area": b.area, "fraction": b.fraction,
              "wall_s": time.perf_counter() - t0}
    if args.out:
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
    path, timings = reproduce(args.out, args.preset)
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

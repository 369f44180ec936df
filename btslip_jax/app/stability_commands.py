"""`btslip stability`, `btslip shock` and `btslip basin --refine`: the robustness measures of
issue 23 (docs/stability.md), thin over `analysis.stability`, `analysis.boundary`,
`analysis.shock` and `analysis.directions`.

Units as in every command: trunk angles in degrees (phi deg, phid deg/s), everything else
SI; a critical shock along a direction in scaled units (one unit: one band of
`analysis.push.SECTION_SCALE`: 0.05 m/s, 0.01 m, 0.05 m/s, 1 deg, 10 deg/s). `--out FILE`
writes FILE.json (the result and every parameter of the run), FILE.npz (the per-start or
per-cell arrays) and, where there is a picture, FILE.png.
"""

import argparse
import json
import time
from pathlib import Path

import numpy as np

from btslip_jax.app.arguments import finite_float, positive_float, positive_int
from btslip_jax.constants import CAUSES, DEG, RULES, paper_grid

MODELS = ("fmch", "nmf", "adaptive", "vpp")
SECTION = ("xd", "y", "yd", "phi", "phid")
CLI_UNITS = np.array([1.0, 1.0, 1.0, 1 / DEG, 1 / DEG])  # SI / rad -> the CLI's units


def add_rtol_arg(p):
    p.add_argument("--rtol", type=positive_float, default=1e-6,
                   help="solver rtol of the walks, atol = rtol / 100 (default 1e-6, as basin)")


def model_and_gait(args):
    """The model named by --model with the walks' --rtol, and its gait at 1 m/s (found at
    the model's own tolerances; adaptive nmF: the nmF gait)."""
    from btslip_jax.app.memo import gait_of
    from btslip_jax.app.reproduce import Context
    from btslip_jax.mechanics.model import build_model, replace

    if not args.rtol < 1e-2:
        raise ValueError(f"--rtol must be in (0, 1e-2), got {args.rtol}")
    if args.model == "vpp":
        model = build_model("vpp")
        args.progress.line("finding the vpp gait (the first run compiles)...")
        gait = gait_of(model, 1.0)
    else:
        ctx = Context(progress=args.progress)
        model, gait = ctx.model(args.model), ctx.gait(args.model)
    return replace(model, rtol=args.rtol, atol=args.rtol / 100), gait


def check_settled(args):
    if args.rule == "settled" and args.steps < 11:
        raise ValueError("--steps must be >= 11 for the settled rule (a 10-step window)")


def save(path, result, arrays):
    """FILE.json (result) and FILE.npz (arrays) of --out FILE; returns FILE without suffix."""
    from btslip_jax.app.cli import jsonable

    path = Path(path).with_suffix("")
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez(path.with_suffix(".npz"), **arrays)
    path.with_suffix(".json").write_text(json.dumps(jsonable(result), indent=1))
    return path


def parameters(args):
    """The command's arguments as saved with its results."""
    return {k: v for k, v in vars(args).items() if k not in ("progress", "_command")}


# ---- btslip stability ----------------------------------------------------------------------


def box_item(text):
    """NAME=LO:HI, NAME a section component, LO < HI in the CLI's units (deg for phi, deg/s
    for phid). Returns (name, lo, hi) in SI units / rad."""
    name, eq, rng = text.partition("=")
    lo, colon, hi = rng.partition(":")
    if not (eq and colon) or name not in SECTION:
        raise argparse.ArgumentTypeError(f"expected NAME=LO:HI with NAME in {SECTION}, got "
                                         f"{text!r}")
    lo, hi = finite_float(lo), finite_float(hi)
    if not lo < hi:
        raise argparse.ArgumentTypeError(f"LO must be below HI (an empty or inverted box), got "
                                         f"{text!r}")
    unit = CLI_UNITS[SECTION.index(name)]
    return name, lo / unit, hi / unit


def add_stability_args(p):
    p.add_argument("--model", choices=MODELS, default="fmch",
                   help="fmch, nmf, adaptive (nmF + LQR) or vpp (default fmch)")
    p.add_argument("--box", type=box_item, action="append", default=None,
                   metavar="NAME=LO:HI",
                   help="a coordinate of the box the starts are drawn from, repeatable: phi "
                   "(deg), phid (deg/s) (the trunk rotated about the hip, as `basin`) or xd, "
                   "y, yd (m/s, m, m/s: the others held at the gait's); default the paper's "
                   "box phi=60:120 phid=-200:149.5")
    p.add_argument("--n", type=positive_int, default=None,
                   help="starts, >= 1 (default 1000, or from --width)")
    p.add_argument("--width", type=positive_float, default=None,
                   help="Wilson 95 %% interval width wanted, in (0, 1]: n from "
                   "samples_for_width (worst case p = 0.5)")
    p.add_argument("--seed", type=int, default=0, help="seed of the draws (default 0)")
    p.add_argument("--steps", type=positive_int, default=50, help="steps per walk (50)")
    p.add_argument("--rule", choices=RULES, default="settled",
                   help="stability reading (docs/conventions.md; default settled)")
    add_rtol_arg(p)
    p.add_argument("--out", default=None, metavar="FILE",
                   help="save FILE.json, FILE.npz, FILE.png; checkpoint to FILE.ckpt/")


def stability_box(args):
    """The --box options as a `check_box` dict (SI / rad), the paper's box by default."""
    from btslip_jax.analysis.stability import check_box

    if args.box is None:
        phi, phid = paper_grid()
        return {"phi": (phi[0], phi[-1]), "phid": (phid[0], phid[-1])}
    names = [b[0] for b in args.box]
    if len(set(names)) != len(names):
        raise ValueError(f"--box gives a coordinate twice: {names}")
    box = {name: (lo, hi) for name, lo, hi in args.box}
    check_box(box)
    return box


def cmd_stability(args):
    """Basin stability: the fraction of uniform starts from a box that walk stably."""
    from btslip_jax.analysis.stability import basin_stability, samples_for_width

    box = stability_box(args)
    check_settled(args)
    if args.n is not None and args.width is not None:
        raise ValueError("give --n or --width, not both")
    n = samples_for_width(args.width) if args.width is not None else (args.n or 1000)
    model, gait = model_and_gait(args)
    args.progress.line(f"walking {n} starts of {args.steps} steps...")
    ckpt = None if args.out is None else str(Path(args.out).with_suffix(".ckpt"))
    t0 = time.perf_counter()
    r = basin_stability(model, gait, box, n, seed=args.seed, rule=args.rule, steps=args.steps,
                        checkpoint=ckpt, progress=args.progress)
    causes = np.bincount(r.cause, minlength=len(CAUSES))
    result = {"model": args.model, "fraction": r.fraction, "interval": list(r.interval),
              "stderr": r.stderr, "n": r.n, "stable": int(r.stable.sum()), "seed": r.seed,
              "rule": r.rule, "steps": r.steps,
              "box": {k: [round(lo * u, 9), round(hi * u, 9)] for k, lo, hi, u in
                      ((k, lo, hi, CLI_UNITS[SECTION.index(k)])
                       for k, lo, hi in zip(*r.box, strict=True))},
              "causes": {CAUSES[i]: int(c) for i, c in enumerate(causes) if c},
              "wall_s": time.perf_counter() - t0}
    if args.out:
        path = save(args.out, {**result, "parameters": parameters(args), "meta": r.meta},
                    {"samples": r.samples, "starts": r.starts, "stable": r.stable,
                     "cause": r.cause, "n_steps": r.n_steps})
        saved = ".{npz,json}"
        if len(r.box.names) == 2:
            stability_figure(r, path.with_suffix(".png"))
            saved = ".{npz,json,png}"
        result["saved"] = str(path) + saved
    return result


def stability_figure(r, path):
    """The starts of a two-coordinate `BasinStability`, stable ones filled (CLI units)."""
    from btslip_jax.app.figures import _plt, _save

    plt = _plt()
    u = np.array([CLI_UNITS[SECTION.index(k)] for k in r.box.names])
    x = r.samples * u
    fig, a = plt.subplots(figsize=(5.2, 4.4))
    a.plot(*x[~r.stable].T, ".", ms=2, color="0.75", label="unstable")
    a.plot(*x[r.stable].T, ".", ms=2, color="tab:blue", label="stable")
    names = [f"{k} ({'deg' if k == 'phi' else 'deg/s' if k == 'phid' else 'SI'})"
             for k in r.box.names]
    a.set_xlabel(names[0])
    a.set_ylabel(names[1])
    a.set_title(f"basin stability {r.fraction:.3f} [{r.interval[0]:.3f}, "
                f"{r.interval[1]:.3f}], n = {r.n}", fontsize=10)
    a.legend(loc="upper right", fontsize=8)
    return _save(fig, path)


STABILITY_UNITS = {"wall_s": "s"}


# ---- btslip basin --refine -------------------------------------------------------------------


def cmd_basin_refine(args):
    """`btslip basin --refine`: the basin on --grid by adaptive refinement near its boundary
    (`refine_basin`), walking a fraction of the grid's cells."""
    from btslip_jax.analysis.boundary import refine_basin
    from btslip_jax.app import figures
    from btslip_jax.app.reproduce import Context
    from btslip_jax.constants import GRIDS
    from btslip_jax.mechanics.model import replace
    from btslip_jax.simulation.engine import chunk_for

    ctx = Context(progress=args.progress)
    model = replace(ctx.model(args.model), rtol=args.rtol, atol=args.rtol / 100)
    phi, phid = GRIDS[args.grid]()
    cells = len(phi) * len(phid)
    t0 = time.perf_counter()
    r = refine_basin(model, ctx.gait(args.model), (phi[0], phi[-1]), (phid[0], phid[-1]),
                     target=(len(phi), len(phid)), margin=args.margin, rule=args.rule,
                     steps=args.steps, chunk_size=args.chunk or chunk_for(cells),
                     progress=args.progress)
    result = {"model": args.model, "grid": args.grid, "refine": True, "cells": cells,
              "stable_cells": int(r.stable.sum()), "area": r.area, "fraction": r.fraction,
              "walks": r.walks, "walk_share": r.walks / cells,
              "boundary_cells": int(r.boundary.sum()), "levels": list(r.levels),
              "wall_s": time.perf_counter() - t0}
    if args.out:
        path = save(args.out, {**result, "parameters": parameters(args), "meta": r.meta},
                    {"phi": r.phi, "phid": r.phid, "stable": r.stable, "walked": r.walked,
                     "cause": r.cause, "boundary": r.boundary})
        figures.refined_basin_figure(r, path.with_suffix(".png"))
        result["saved"] = str(path) + ".{npz,json,png}"
    return result


# ---- btslip shock ----------------------------------------------------------------------------


def direction_item(text):
    """XD,Y,YD,PHI,PHID: five numbers, a direction in scaled units."""
    parts = text.split(",")
    if len(parts) != 5:
        raise argparse.ArgumentTypeError(f"expected 5 comma-separated numbers (xd, y, yd, "
                                         f"phi, phid in scaled units), got {text!r}")
    return [finite_float(x) for x in parts]


def add_shock_args(p):
    p.add_argument("--model", choices=MODELS, default="fmch",
                   help="fmch, nmf, adaptive (nmF + LQR) or vpp (default fmch)")
    p.add_argument("--what", choices=("push", "directions", "both"), default="both",
                   help="the critical push (phid set at a touchdown), the critical shock "
                   "along directions of the section state, or both (default both)")
    g = p.add_argument_group("critical push (bj.critical_push)")
    g.add_argument("--sign", choices=("-1", "1", "both"), default="both",
                   help="sign of the push, phid := sign x magnitude (default both)")
    g.add_argument("--stride", type=positive_int, default=4,
                   help="stride whose touchdown is pushed (default 4)")
    g.add_argument("--steps-after", type=positive_int, default=76,
                   help="steps walked from the push step on (default 76)")
    g.add_argument("--push-tol", type=positive_float, default=0.1, metavar="DEG_PER_S",
                   help="bracket width, deg/s (default 0.1)")
    g.add_argument("--push-hi", type=positive_float, default=400.0, metavar="DEG_PER_S",
                   help="largest magnitude tried, deg/s (default 400)")
    g = p.add_argument_group("critical shock along directions (bj.critical_shock)")
    g.add_argument("--directions", type=positive_int, default=64, metavar="N",
                   help="random unit directions in scaled coordinates (default 64)")
    g.add_argument("--direction", type=direction_item, action="append", default=None,
                   metavar="XD,Y,YD,PHI,PHID",
                   help="a given direction in scaled units (repeatable; replaces --directions)")
    g.add_argument("--seed", type=int, default=0, help="seed of the directions (default 0)")
    g.add_argument("--steps", type=positive_int, default=50, help="steps per walk (50)")
    g.add_argument("--rule", choices=RULES, default="survive",
                   help="instability reading (default survive: a fall)")
    g.add_argument("--tol", type=positive_float, default=0.01,
                   help="bracket width, scaled units (default 0.01)")
    g.add_argument("--hi", type=positive_float, default=40.0,
                   help="largest magnitude tried, scaled units (default 40)")
    add_rtol_arg(p)
    p.add_argument("--out", default=None, metavar="FILE",
                   help="save FILE.json, FILE.npz and FILE.png")


def push_dict(c):
    """A `CriticalPush` in deg/s."""
    return {"value": c.value / DEG, "bracket": [b / DEG for b in c.bracket], "cause": c.cause,
            "fall_step": c.fall_step, "found": c.found}


def cmd_shock(args):
    """Critical push (both signs) and critical shocks along directions of the section."""
    from btslip_jax.analysis.directions import check_directions, critical_shock
    from btslip_jax.analysis.shock import critical_push

    check_settled(args)
    if args.hi <= args.tol:
        raise ValueError(f"--hi must be above --tol, got {args.hi} <= {args.tol}")
    if args.push_hi <= args.push_tol:
        raise ValueError(f"--push-hi must be above --push-tol, got {args.push_hi} <= "
                         f"{args.push_tol}")
    given = None if args.direction is None else check_directions(args.direction)
    model, gait = model_and_gait(args)
    t0 = time.perf_counter()
    result, arrays = {"model": args.model}, {}
    if args.what in ("push", "both"):
        for sign in (-1, 1) if args.sign == "both" else (int(args.sign),):
            args.progress.line(f"critical push, sign {sign:+d}: bisection to "
                               f"{args.push_tol} deg/s...")
            c = critical_push(model, gait, sign=sign, stride=args.stride,
                              steps_after=args.steps_after, tol=args.push_tol * DEG,
                              hi=args.push_hi * DEG)
            result[f"push_{'minus' if sign < 0 else 'plus'}"] = push_dict(c)
    if args.what in ("directions", "both"):
        s = critical_shock(model, gait, given, n_directions=args.directions, seed=args.seed,
                           steps=args.steps, rule=args.rule, tol=args.tol, hi=args.hi,
                           progress=args.progress)
        result.update(
            minimum=s.minimum, argmin=s.argmin, direction=s.direction.tolist(),
            minimum_shock=(s.shock[s.argmin] * CLI_UNITS).tolist() if s.argmin >= 0 else None,
            minimum_cause=s.cause[s.argmin] if s.argmin >= 0 else None,
            n_directions=len(s.value), found=int(s.found.sum()),
            median=float(np.median(s.value)), rounds=s.rounds, walks=s.walks,
            values=s.value.tolist(), causes=list(s.cause))
        arrays = {"directions": s.directions, "value": s.value, "bracket": s.bracket,
                  "shock_cli_units": s.shock * CLI_UNITS, "cause": np.array(s.cause),
                  "steps": s.steps, "S": s.S, "scale": s.scale}
    result["wall_s"] = time.perf_counter() - t0
    if args.out:
        path = save(args.out, {**result, "parameters": parameters(args)}, arrays)
        saved = ".{npz,json}"
        if arrays:
            shock_figure(arrays, result, path.with_suffix(".png"))
            saved = ".{npz,json,png}"
        result["saved"] = str(path) + saved
    return result if args.json else readable_shock(result)


def readable_shock(result):
    """The summary printed without --json: a push per line, no per-direction lists."""
    out = {}
    for k, v in result.items():
        if k.startswith("push_"):
            lo, up = v["bracket"]
            out[k] = (f"{v['value']:.4g} deg/s (bracket {lo:.4g}..{up:.4g}), {v['cause']}"
                      if v["found"] else f"none up to {lo:.4g} deg/s")
        elif k not in ("values", "causes"):
            out[k] = v
    return out


def shock_figure(arrays, result, path):
    """Critical shock per direction (scaled units), sorted, each coloured by the component
    its direction leans on most."""
    from btslip_jax.app.figures import _plt, _save

    plt = _plt()
    v, d = arrays["value"], arrays["directions"]
    order = np.argsort(v)
    main = np.argmax(np.abs(d), axis=1)
    fig, a = plt.subplots(figsize=(6, 4))
    for k, name in enumerate(SECTION):
        sel = main[order] == k
        a.plot(np.flatnonzero(sel), v[order][sel], "o", ms=4, label=f"mostly {name}")
    a.set_xlabel("direction (sorted by critical shock)")
    a.set_ylabel("critical shock (scaled units)")
    a.set_title(f"{result['model']}: minimal critical shock {result['minimum']:.3g}",
                fontsize=10)
    a.grid(alpha=0.3)
    a.legend(fontsize=8)
    return _save(fig, path)


SHOCK_UNITS = {"wall_s": "s"}

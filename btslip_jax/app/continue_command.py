"""`btslip continue`: a branch of gaits by pseudo-arclength continuation (`bj.continuation`).

The command finds the starting gait (`find_gait(model, --from-speed)`, memoized as `btslip
gait`'s; with --free-gain I the gait at exactly that speed with gain I solved for),
continues it in `--param` towards `--to` and prints the branch: its points, the parameter
range covered, the stable ranges, the special points and why it stopped. `--out` saves the
branch (`save_branch`), `--plot` draws `figures.branch_figure`.

Units: the continued parameter in the library's units (SI / rad; m/s for "speed"); in the
printed section states the trunk angle and rate are in degrees (phi deg, phid deg/s), as in
every command. The arguments are checked (`continuation.check_arguments`: the parameter's name, `to`
in its valid range, a freed gain) before the gait is sought, so bad input fails in a second,
before anything compiles.
"""

import numpy as np

from btslip_jax.app.arguments import (
    add_model_args,
    finite_float,
    int_at_least,
    make_model,
    nonnegative_int,
    positive_float,
)
from btslip_jax.constants import DEG

_DEG = np.array([1.0, 1.0, 1.0, 1 / DEG, 1 / DEG])  # S in the CLI's units (phi, phid in deg)


def add_continue_args(p):
    add_model_args(p, speed=False)
    p.add_argument("--param", required=True, metavar="NAME",
                   help="parameter to continue in: speed (fmch, vpp; nmf with --free-gain) or "
                   "a name of bj.parameters(model): k_N, mu, G, r, HAM_G, ... (SI units / rad)")
    p.add_argument("--to", type=finite_float, required=True, metavar="VALUE",
                   help="end value of the parameter (its units: SI / rad, m/s for speed)")
    p.add_argument("--from-speed", dest="speed", type=positive_float, default=1.0,
                   metavar="M_PER_S", help="mid-stance speed of the starting gait, m/s, > 0 "
                   "(default 1.0; nmf: only a seed, unless --free-gain)")
    p.add_argument("--free-gain", type=nonnegative_int, default=None, metavar="I",
                   help="index of a gain solved for so that the speed stays the gait's (nmf)")
    p.add_argument("--max-points", type=int_at_least(2), default=200, metavar="N",
                   help="most points of the branch, >= 2 (default 200)")
    p.add_argument("--h", type=positive_float, default=0.02, metavar="H",
                   help="first arclength step, in units of the span |to - start| (default 0.02)")
    p.add_argument("--out", default=None, metavar="FILE",
                   help="save the branch as FILE.npz and FILE.json (bj.load_branch reads it)")
    p.add_argument("--plot", default=None, metavar="FILE.png",
                   help="draw the bifurcation diagram (speed and multipliers against the "
                   "parameter) to FILE.png")


def special_dict(s):
    """A SpecialPoint as a JSON-ready dict, S in the CLI's units."""
    mult = np.asarray(s.multipliers)
    return {"kind": s.kind, "p": float(s.p), "index": int(s.index),
            "S": (np.asarray(s.S) * _DEG).tolist(),
            "multiplier_moduli": np.abs(mult).tolist(),
            "multipliers": [[float(m.real), float(m.imag)] for m in mult]}


def branch_summary(branch):
    """The dict `btslip continue --json` prints (without the command's own keys)."""
    b = branch
    moduli = np.abs(b.multipliers)
    points = [{"p": float(b.p[i]), "speed": float(b.speed[i]),
               "S": (b.S[i] * _DEG).tolist(), "multiplier_moduli": moduli[i].tolist(),
               "stable": bool(b.stable[i])} for i in range(len(b))]
    return {"n_points": len(b),
            "p_range": [float(b.p.min()), float(b.p.max())] if len(b) else [],
            "speed_range": [float(b.speed.min()), float(b.speed.max())] if len(b) else [],
            "stable_ranges": [list(r) for r in b.ranges(True)],
            "special": [special_dict(s) for s in b.special], "stop": b.stop,
            "points": points, "settings": b.settings}


def _readable(result):
    """The summary printed without --json: one line per special point, no per-point table."""
    out = {k: v for k, v in result.items() if k not in ("points", "special", "settings")}
    stop = out.pop("stop")
    for i, s in enumerate(result["special"], 1):
        moduli = ", ".join(f"{m:.4g}" for m in s["multiplier_moduli"])
        out[f"special_{i}"] = f"{s['kind']} at {result['param']} = {s['p']:.6g} " \
                              f"(|multipliers| {moduli})"
    if not result["special"]:
        out["special"] = "none"
    out["stop"] = stop
    return out


def cmd_continue(args):
    """Continue the gait of --model at --from-speed in --param towards --to."""
    from btslip_jax.analysis.continuation import check_arguments, continuation
    from btslip_jax.analysis.gait import find_gait
    from btslip_jax.app.memo import gait_of, memo

    model = make_model(args)
    check_arguments(model, args.param, args.to, args.free_gain)  # before any compilation
    args.progress.line(f"finding the starting gait ({args.model}, {args.speed} m/s; the first "
                       "run compiles)...")
    try:
        gait = gait_of(model, args.speed) if args.free_gain is None else \
            memo("gait_free_gain", (model, args.speed, args.free_gain),
                 lambda: find_gait(model, args.speed, free_gain=args.free_gain))
    except RuntimeError as e:  # no gait there: the start is bad input
        raise ValueError(f"no gait of {args.model} at --from-speed {args.speed}: {e}") \
            from None
    args.progress.line(f"continuing in {args.param} to {args.to} (at most {args.max_points} "
                       "points; the first run compiles, about a minute)...")
    branch = continuation(model, gait, args.param, args.to, free_gain=args.free_gain,
                          max_points=args.max_points, h=args.h,
                          h_max=max(args.h, 0.1), progress=args.progress)
    result = {"model": args.model, "param": args.param, "from_speed": args.speed,
              "to": args.to, **branch_summary(branch)}
    if args.out:
        from btslip_jax.analysis.branch import save_branch

        result["saved"] = str(save_branch(branch, args.out)) + ".{npz,json}"
    if args.plot and len(branch):
        from btslip_jax.app.figures import branch_figure

        result["plot"] = str(branch_figure(branch, args.plot))
    return result if args.json else _readable(result)


CONTINUE_UNITS = {"speed_range": "m/s", "from_speed": "m/s"}

"""Should the nmF neural states count in the engine's error norm? Speed against accuracy.

    python benchmarks/nmf_error_norm.py [--out benchmarks/results]

Runs the nmF anchor basin (1116 cells, rtol 1e-6 / atol 1e-8, 50 steps, all cores) twice, each
in its own process: with the engine's error norm over every state (the package) and over the
mechanics only (rk.error_norm patched for this experiment). Prints both warm times and, for
every cell whose steps or verdict differ, the walk of `bj.walk_jit` at rtol 1e-10 (the
reference). Saves benchmarks/results/nmf_error_norm.json.
"""

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

S_SEED = [1.0237, 1.0901, 0.0010, 1.5716, 0.0303]


def grid():
    deg = np.pi / 180
    return np.arange(60, 121, 2.0) * deg, np.arange(-200, 151, 10.0) * deg


def run_one(norm, path):
    """One warm anchor sweep with the given norm; arrays saved to path (.npz)."""
    import btslip_jax as bj

    bj.use_all_cores(warn=False)
    from btslip_jax.simulation import rk

    if norm == "mechanics":
        full = rk.error_norm
        rk.error_norm = lambda err, y0, y1, rtol, atol: full(err[0], y0[0], y1[0], rtol, atol)
    model = bj.nmf(rtol=1e-6, atol=1e-8)
    gait = bj.find_gait(model, S0=S_SEED)
    for _ in range(2):  # the second call is warm
        t0 = time.perf_counter()
        b = bj.basin(model, *grid(), 50, gait=gait, progress=False)
        wall = time.perf_counter() - t0
    np.savez(path, stable=b.stable, steps=b.steps, cause=b.cause, wall=wall,
             gait_S=gait.S, speed=gait.speed)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(Path(__file__).parent / "results"))
    ap.add_argument("--one", nargs=2, metavar=("NORM", "PATH"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.one:
        return run_one(*args.one)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    runs = {}
    for norm in ("full", "mechanics"):
        path = out / f"_nmf_norm_{norm}.npz"
        subprocess.run([sys.executable, __file__, "--one", norm, str(path)], check=True)
        runs[norm] = dict(np.load(path))
        path.unlink()
        print(f"{norm:9s} norm: warm {float(runs[norm]['wall']):.2f} s", flush=True)
    import jax.numpy as jnp

    import btslip_jax as bj

    a, b = runs["full"], runs["mechanics"]
    differ = np.flatnonzero((a["steps"] != b["steps"]).ravel()
                            | (a["stable"] != b["stable"]).ravel())
    P, PD = np.meshgrid(*grid(), indexing="ij")
    base, tight = bj.nmf(rtol=1e-6, atol=1e-8), bj.nmf(rtol=1e-10, atol=1e-12)
    rows = []
    for i in differ:
        S0 = bj.rotate_trunk(base, jnp.asarray(a["gait_S"]), P.ravel()[i], PD.ravel()[i])
        w = bj.walk_jit(tight, S0, 50, target_speed=float(a["speed"]))
        row = {"phi_deg": float(np.degrees(P.ravel()[i])),
               "phid_deg_s": float(np.degrees(PD.ravel()[i])),
               "full": [int(a["steps"].ravel()[i]), bool(a["stable"].ravel()[i])],
               "mechanics": [int(b["steps"].ravel()[i]), bool(b["stable"].ravel()[i])],
               "walk_rtol_1e-10": [int(w.n_steps), bool(w.stable)]}
        rows.append(row)
        print(row, flush=True)
    result = {"warm_s": {k: float(v["wall"]) for k, v in runs.items()}, "cells": int(P.size),
              "differ": rows,
              "full_agrees_with_reference": sum(r["full"] == r["walk_rtol_1e-10"] for r in rows),
              "mechanics_agrees_with_reference": sum(r["mechanics"] == r["walk_rtol_1e-10"]
                                                     for r in rows)}
    (out / "nmf_error_norm.json").write_text(json.dumps(result, indent=1))
    print(json.dumps({k: v for k, v in result.items() if k != "differ"}))


if __name__ == "__main__":
    main()

"""The engine's nmF solver: exponential lags (rk.TSIT5_LAGS) against the IMEX KenCarp5 step.

    python benchmarks/nmf_solver.py [--cells 200] [--variant table3|slow] [--anchor]
                                    [--out benchmarks/results]

Random nmF starts in the paper's box (phi 60..120 deg, phid -200..150 deg/s, the other
section components from the nmF gait; seed 0), walked 50 steps by the engine at rtol 1e-6 /
atol 1e-8 with each method (rk.method_for patched for the old one), against `walk_jit` at
rtol 1e-10 / atol 1e-12 (the diffrax path; the reference): how many cells have the same
(steps, cause, stable). With --anchor, the 1116-cell anchor grid (phi 60:2:120 deg x phid
-200:10:150 deg/s) for FMCH, nmF-old and nmF-new back to back in this process, each warm
(second call): wall time, trial solver steps per walking step (Cells.trials / Cells.steps)
and vector-field evaluations per trial step. The variants: table3 (T = dP = 1 ms, one lag)
and slow (T = 10 ms, dP = 20 ms, 4 lags). Prints its figures; saves
benchmarks/results/nmf_solver.json (merged with earlier runs, one key per variant).
"""

import argparse
import json
import time
from pathlib import Path

import numpy as np

S_SEED = [1.0237, 1.0901, 0.0010, 1.5716, 0.0303]  # near the nmF gait (tests/conftest.py)
VARIANTS = {"table3": {}, "slow": {"T": 0.01, "dP": 0.02, "lags": 4}}
EVALS = {"kencarp5": 8, "tsit5_lags": 6, "tsit5": 6}
"""Full vector-field evaluations per trial step (FSAL methods: the last stage is the next
step's first). TSIT5_LAGS adds, per stage, cheap evaluations of the neural forcing only (its
fixed-point iterations, `rk.Lags`), which XLA prunes to the legs' kinematics and the lags."""


def starts(model, gait, n, seed=0):
    """n random starts in the paper's box (phi, phid uniform), the rest from the gait."""
    import btslip_jax as bj

    rng = np.random.default_rng(seed)
    phi = np.radians(rng.uniform(60, 120, n))
    phid = np.radians(rng.uniform(-200, 150, n))
    return np.array([np.asarray(bj.rotate_trunk(model, gait.S, a, b))
                     for a, b in zip(phi, phid, strict=True)])


def anchor(model, gait):
    import btslip_jax as bj

    phi, phid = np.arange(60, 121, 2.0), np.arange(-200, 151, 10.0)
    P, PD = np.meshgrid(np.radians(phi), np.radians(phid), indexing="ij")
    return np.array([np.asarray(bj.rotate_trunk(model, gait.S, a, b))
                     for a, b in zip(P.ravel(), PD.ravel(), strict=True)])


def engine(model, S0, target, method=None, repeat=1):
    """walk_cells with rk.method_for returning `method` (None: the package's choice); the
    last of `repeat` calls, its wall time (s) and the method's name."""
    import jax

    from btslip_jax.simulation import rk
    from btslip_jax.simulation.engine import walk_cells

    chosen = rk.method_for
    if method is not None:
        rk.method_for = lambda z: method
    jax.clear_caches()  # the engine is compiled once per model kind, whatever the method
    try:
        for _ in range(repeat):
            t0 = time.perf_counter()
            cells = walk_cells(model, S0, target_speed=target)[0]
            wall = time.perf_counter() - t0
    finally:
        rk.method_for = chosen
        jax.clear_caches()
    return cells, wall


def name_of(method):
    from btslip_jax.simulation import rk

    return {id(rk.KENCARP5): "kencarp5", id(rk.TSIT5_LAGS): "tsit5_lags",
            id(rk.TSIT5): "tsit5"}[id(method)]


def cost(cells, method, wall):
    steps = int(np.sum(cells.steps))
    trials = float(np.sum(cells.trials)) / max(steps, 1)
    return {"warm_s": wall, "walking_steps": steps, "trials_per_step": trials,
            "evals_per_trial": EVALS[name_of(method)],
            "evals_per_step": trials * EVALS[name_of(method)]}


def agreement(model, S0, target, methods):
    """Per method: the cells whose (steps, cause, stable) equal walk_jit's at rtol 1e-10."""
    import jax.numpy as jnp

    import btslip_jax as bj

    tight = bj.replace(model, rtol=1e-10, atol=1e-12)
    ref = []
    for s in S0:
        w = bj.walk_jit(tight, jnp.asarray(s), 50, target_speed=target)
        ref.append((int(w.n_steps), int(w.cause), bool(w.stable)))
    out = {}
    for m in methods:
        cells, wall = engine(model, S0, target, m)
        got = list(zip(np.asarray(cells.steps).tolist(), np.asarray(cells.cause).tolist(),
                       np.asarray(cells.stable).tolist(), strict=True))
        differ = [i for i, (a, b) in enumerate(zip(got, ref, strict=True)) if tuple(a) != b]
        out[name_of(m)] = {"agree": len(S0) - len(differ), "cells": len(S0),
                           "differ": [{"cell": i, "engine": list(got[i]), "walk": list(ref[i])}
                                      for i in differ],
                           **cost(cells, m, wall)}
        print(name_of(m), {k: v for k, v in out[name_of(m)].items() if k != "differ"},
              out[name_of(m)]["differ"], flush=True)
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cells", type=int, default=200)
    ap.add_argument("--variant", choices=sorted(VARIANTS), default="table3")
    ap.add_argument("--anchor", action="store_true")
    ap.add_argument("--out", default=str(Path(__file__).parent / "results"))
    args = ap.parse_args()
    import btslip_jax as bj

    bj.use_all_cores(warn=False)
    from btslip_jax.simulation import rk

    model = bj.nmf(rtol=1e-6, atol=1e-8, **VARIANTS[args.variant])
    gait = bj.find_gait(model, S0=S_SEED)
    result = {"gait_speed": float(gait.speed), "rtol": 1e-6, "atol": 1e-8}
    if args.cells:
        result["random"] = agreement(model, starts(model, gait, args.cells), float(gait.speed),
                                     (rk.KENCARP5, rk.TSIT5_LAGS))
        save(Path(args.out), args.variant, result)
    if args.anchor:
        fmch = bj.fmch(rtol=1e-6, atol=1e-8)
        fg = bj.find_gait(fmch)
        runs = {"fmch": (fmch, anchor(fmch, fg), float(fg.speed), rk.TSIT5)}
        S0 = anchor(model, gait)
        runs.update({f"nmf_{name_of(m)}": (model, S0, float(gait.speed), m)
                     for m in (rk.KENCARP5, rk.TSIT5_LAGS)})
        result["anchor"] = {}
        for key, (m, S, target, method) in runs.items():
            cells, wall = engine(m, S, target, method, repeat=2)
            result["anchor"][key] = cost(cells, method, wall)
            print(key, result["anchor"][key], flush=True)
        base = result["anchor"]["fmch"]
        for key in ("nmf_kencarp5", "nmf_tsit5_lags"):
            r = result["anchor"][key]
            r["vs_fmch"] = {"time_per_step": (r["warm_s"] / r["walking_steps"])
                            / (base["warm_s"] / base["walking_steps"]),
                            "evals_per_step": r["evals_per_step"] / base["evals_per_step"]}
            print(key, "vs fmch", r["vs_fmch"], flush=True)
        save(Path(args.out), args.variant, result)


def save(out, variant, result):
    """Merge result into out/nmf_solver.json under its variant."""
    out.mkdir(parents=True, exist_ok=True)
    path = out / "nmf_solver.json"
    saved = json.loads(path.read_text()) if path.exists() else {}
    saved[variant] = {**saved.get(variant, {}), **result}
    path.write_text(json.dumps(saved, indent=1))


if __name__ == "__main__":
    main()

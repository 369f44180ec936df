"""Basin benchmark: the JAX sweep against the scipy reference of the tests, same machine, same run.

    python benchmarks/basin.py [--model fmch] [--grid paper] [--rtol 1e-6] [--scipy-cells 20]

Prints and saves (benchmarks/results/basin_<model>_<grid>_<host>.json): compile time, run time,
trajectories per second, walking steps per second, peak memory (max RSS), and the ratio of the
JAX walking-step rate to the scipy reference's (a random subset of the same cells, timed per
trajectory, at the same rtol/atol).
"""

import argparse
import json
import platform
import resource
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--model", choices=("fmch", "nmf"), default="fmch")
    ap.add_argument("--grid", choices=("paper", "coarse", "fine"), default="paper")
    ap.add_argument("--rtol", type=float, default=1e-6)
    ap.add_argument("--scipy-cells", type=int, default=20)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results"))
    args = ap.parse_args()
    atol = args.rtol / 100

    import jax
    from reference import walk_ref

    import btslip_jax as bj
    from btslip_jax.basin import GRIDS, basin, versions
    from btslip_jax.gait import find_gait
    from btslip_jax.perturb import rotate_trunk

    build = {"fmch": bj.fmch, "nmf": bj.nmf}[args.model]
    gait = find_gait(build())
    model = build(rtol=args.rtol, atol=atol)
    phi, phid = GRIDS[args.grid]()
    t0 = time.perf_counter()
    b = basin(model, phi, phid, 50, gait=gait, progress=True)
    wall = time.perf_counter() - t0
    compile_s = sum(s["compile_s"] for s in b.meta["sweep"])
    run_s = sum(s["run_s"] for s in b.meta["sweep"])
    steps = int(b.steps.sum())
    jax_rate = steps / run_s

    rng = np.random.default_rng(0)
    P, PD = np.meshgrid(phi, phid, indexing="ij")
    pick = rng.choice(P.size, size=min(args.scipy_cells, P.size), replace=False)
    params = {} if args.model == "fmch" else {"phi_ref_HAM": 2 * np.pi - 3.246}
    ref_steps, ref_time, agree = 0, 0.0, 0
    for i in pick:
        S0 = np.asarray(rotate_trunk(model, gait.S, P.flat[i], PD.flat[i]))
        t1 = time.perf_counter()
        r = walk_ref(S0, 50, controller=args.model, params=params, rtol=args.rtol, atol=atol)
        ref_time += time.perf_counter() - t1
        n = len(r["step_time"])
        ref_steps += n
        agree += int(n == int(b.steps.flat[i]))
    ref_rate = ref_steps / ref_time
    result = {
        "model": args.model, "grid": args.grid, "cells": int(b.stable.size),
        "rtol": args.rtol, "atol": atol, "stable_fraction": b.fraction, "area": b.area,
        "jax": {"compile_s": compile_s, "run_s": run_s, "wall_s": wall,
                "trajectories_per_s": b.stable.size / run_s, "steps": steps,
                "walking_steps_per_s": jax_rate},
        "scipy": {"cells": len(pick), "steps": ref_steps, "time_s": ref_time,
                  "s_per_trajectory": ref_time / len(pick), "walking_steps_per_s": ref_rate,
                  "steps_survived_agree": f"{agree}/{len(pick)}"},
        "ratio_jax_over_scipy": jax_rate / ref_rate,
        "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "machine": versions(), "cpu_count": __import__("os").cpu_count(),
        "backend": jax.default_backend(), "x64": bool(jax.config.jax_enable_x64),
    }
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"basin_{args.model}_{args.grid}_{platform.node() or 'host'}.json"
    path.write_text(json.dumps(result, indent=1))
    print(json.dumps({k: v for k, v in result.items() if k != "machine"}, indent=1))
    print(f"saved {path}")


if __name__ == "__main__":
    main()

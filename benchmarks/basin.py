"""Basin benchmark: the batched engine against a lean scipy walker, on the same cells.

    python benchmarks/basin.py [--models fmch nmf] [--grid anchor] [--rtol 1e-6]
                               [--scipy-cells 60] [--devices 1 2] [--out benchmarks/results]

For each model and device count, one process (started with that many JAX CPU devices) runs
the basin sweep twice (the first call compiles; the second, warm call is the figure) and then
the lean scipy walker (`benchmarks/scipy_walker.py`, one process, RK45 for FMCH, LSODA for nmF)
on a random subset of the same cells, and checks that both walk the same number of steps with
the same failure cause on every one of them. The parent also runs the scipy walker on all
cores (a multiprocessing pool). Rates count walking steps (completed steps only) per second of
wall time. Prints a table and saves benchmarks/results/basin_<grid>_<host>.json.

Grids: anchor (phi 60:2:120 deg x phid -200:10:150 deg/s, 1116 cells: the workload of
../shared/bench), paper (61 x 62), coarse (16 x 21), fine (601 x 611).
"""

import argparse
import json
import math
import multiprocessing
import os
import platform
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

DEG = math.pi / 180
SCIPY_METHOD = {"fmch": "RK45", "nmf": "LSODA"}


def grid(name):
    """(phi, phid) in rad, rad/s."""
    if name == "anchor":
        return np.arange(60, 121, 2.0) * DEG, np.arange(-200, 151, 10.0) * DEG
    from btslip_jax.analysis.basin import GRIDS

    return GRIDS[name]()


def build(name, **kw):
    import btslip_jax as bj

    return {"fmch": bj.fmch, "nmf": bj.nmf}[name](**kw)


def _scipy_one(args):
    import scipy_walker

    S, ctrl, rtol, atol = args
    return scipy_walker.walk(S, 50, ctrl, rtol=rtol, atol=atol, method=SCIPY_METHOD[ctrl])


def scipy_rate(S0, ctrl, rtol, atol, processes=1):
    """(walking steps/s, per-cell (steps, cause)) of the scipy walker on the rows of S0."""
    jobs = [(S, ctrl, rtol, atol) for S in S0]
    t0 = time.perf_counter()
    if processes == 1:
        res = [_scipy_one(j) for j in jobs]
    else:
        with multiprocessing.get_context("spawn").Pool(processes) as pool:
            res = pool.map(_scipy_one, jobs, chunksize=1)
    dt = time.perf_counter() - t0
    return sum(n for n, _ in res) / dt, res


def child(args):
    """One device count: the JAX sweep (first and warm call), then scipy on the subset."""
    import btslip_jax as bj

    devices = bj.use_all_cores(args.devices[0])
    import jax

    from btslip_jax.analysis.basin import basin, versions
    from btslip_jax.simulation.engine import LANES

    gait = json.loads(args.gait)

    class Gait:
        S, speed = np.asarray(gait["S"]), gait["speed"]

    model = build(args.model, rtol=args.rtol, atol=args.rtol / 100)
    phi, phid = grid(args.grid)
    runs = []
    for _ in range(2):
        t0 = time.perf_counter()
        b = basin(model, phi, phid, 50, gait=Gait, progress=False)
        runs.append(time.perf_counter() - t0)
    steps = int(b.steps.sum())
    eng = b.meta["sweep"][0]["engine"]
    pick = np.asarray(json.loads(args.pick))
    P, PD = np.meshgrid(phi, phid, indexing="ij")
    from btslip_jax.analysis.perturb import rotate_trunk

    S0 = np.array([np.asarray(rotate_trunk(model, Gait.S, P.flat[i], PD.flat[i])) for i in pick])
    rate, res = scipy_rate(S0, args.model, args.rtol, args.rtol / 100)
    agree = [(int(b.steps.flat[i]), int(b.cause.flat[i])) == r for i, r in zip(pick, res,
                                                                                 strict=True)]
    out = {
        "model": args.model, "grid": args.grid, "cells": int(b.stable.size),
        "devices": devices, "rtol": args.rtol, "atol": args.rtol / 100,
        "first_call_s": runs[0], "warm_s": runs[1], "compile_s": runs[0] - runs[1],
        "walking_steps": steps, "walking_steps_per_s": steps / runs[1],
        "stable_cells": int(b.stable.sum()), "area_deg2_s": b.area,
        "solver_steps_per_walking_step": eng["trials"] / steps,
        "event_waits": eng["waits"],
        "lanes_per_device": LANES,
        "scipy_1_process": {"cells": len(pick), "walking_steps_per_s": rate,
                            "method": SCIPY_METHOD[args.model],
                            "agree": int(sum(agree)),
                            "disagree": [(int(i), r, (int(b.steps.flat[i]), int(b.cause.flat[i])))
                                         for i, r, a in zip(pick, res, agree, strict=True)
                                         if not a]},
        "ratio_vs_scipy_1_process": steps / runs[1] / rate,
        "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "versions": versions(), "backend": jax.default_backend(),
    }
    print(json.dumps(out))


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--models", nargs="+", default=["fmch", "nmf"], choices=["fmch", "nmf"])
    ap.add_argument("--grid", default="anchor", choices=["anchor", "paper", "coarse", "fine"])
    ap.add_argument("--rtol", type=float, default=1e-6)
    ap.add_argument("--scipy-cells", type=int, default=60)
    ap.add_argument("--devices", type=int, nargs="+", default=None)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results"))
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--model", help=argparse.SUPPRESS)
    ap.add_argument("--gait", help=argparse.SUPPRESS)
    ap.add_argument("--pick", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        return child(args)

    cores = len(os.sched_getaffinity(0))
    devices = args.devices or sorted({1, cores})
    import btslip_jax as bj  # noqa: F401  (the parent computes the gaits only)
    from btslip_jax.analysis.gait import find_gait
    from btslip_jax.analysis.perturb import rotate_trunk

    phi, phid = grid(args.grid)
    n = len(phi) * len(phid)
    rng = np.random.default_rng(0)
    pick = np.sort(rng.choice(n, size=min(args.scipy_cells, n), replace=False))
    results = []
    for m in args.models:
        g = find_gait(build(m))
        gait = json.dumps({"S": np.asarray(g.S).tolist(), "speed": g.speed})
        model = build(m, rtol=args.rtol, atol=args.rtol / 100)
        P, PD = np.meshgrid(phi, phid, indexing="ij")
        S0 = np.array([np.asarray(rotate_trunk(model, g.S, P.flat[i], PD.flat[i]))
                       for i in pick])
        pool_rate, _ = scipy_rate(S0, m, args.rtol, args.rtol / 100, processes=cores)
        for d in devices:
            env = {**os.environ, "PYTHONUNBUFFERED": "1"}
            cmd = [sys.executable, __file__, "--child", "--model", m, "--grid", args.grid,
                   "--rtol", str(args.rtol), "--devices", str(d), "--gait", gait,
                   "--pick", json.dumps(pick.tolist())]
            print(f"[{m}, {d} device(s)] running ...", file=sys.stderr, flush=True)
            r = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False)
            if r.returncode != 0:
                sys.exit(f"child failed:\n{r.stderr[-3000:]}")
            res = json.loads(r.stdout.strip().splitlines()[-1])
            res["scipy_all_cores"] = {"processes": cores, "walking_steps_per_s": pool_rate}
            res["ratio_vs_scipy_all_cores"] = res["walking_steps_per_s"] / pool_rate
            results.append(res)

    print(f"\n{args.grid} grid, rtol {args.rtol:g}, atol {args.rtol / 100:g}, 50 steps, "
          f"{platform.processor() or platform.machine()} x {cores} cores")
    head = ("model", "devices", "cells", "JAX steps/s", "warm s", "compile s",
            "scipy 1 proc", "ratio", f"scipy {cores} procs", "ratio", "agree")
    print(" | ".join(head))
    for r in results:
        s1 = r["scipy_1_process"]
        print(" | ".join(str(x) for x in (
            r["model"], r["devices"], r["cells"], f"{r['walking_steps_per_s']:,.0f}",
            f"{r['warm_s']:.2f}", f"{r['compile_s']:.1f}", f"{s1['walking_steps_per_s']:,.0f}",
            f"{r['ratio_vs_scipy_1_process']:.0f}x",
            f"{r['scipy_all_cores']['walking_steps_per_s']:,.0f}",
            f"{r['ratio_vs_scipy_all_cores']:.0f}x", f"{s1['agree']}/{s1['cells']}")))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"basin_{args.grid}_{platform.node() or 'host'}.json"
    path.write_text(json.dumps(results, indent=1))
    print(f"saved {path}")


if __name__ == "__main__":
    main()

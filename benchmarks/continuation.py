"""Cost of continuation: a branch point against a warm gait search, and a fan of branches in
one batched call against one branch.

    python benchmarks/continuation.py [--model fmch] [--rtol 1e-8] [--lanes 16] [--to 1.1]

The baseline is `find_gait` warm (compiled), started from the gait at the neighbouring
speed of the branch (the situation of a continuation step: a good guess), at the same
tolerance: its own time is printed. A branch point is the wall time of a warm `continuation`
(special points located) divided by its points. The fan: `continuation_fan` of `--lanes`
branches (G from 0.20 to 0.32 m/rad, the speed from 1 m/s to `--to`) in one call, against one
branch of the same call, both warm. Goals (issue 20): a point at most 2 warm solves, the
fan of 16 at most 4x one branch. Prints and saves
benchmarks/results/continuation_<model>_<host>.json.
"""

import argparse
import json
import platform
import time
from pathlib import Path

import numpy as np


def timed(f, repeat=3):
    """(best wall time of `repeat` warm calls, the last result); one call first to warm."""
    out = f()
    best = np.inf
    for _ in range(repeat):
        t = time.perf_counter()
        out = f()
        best = min(best, time.perf_counter() - t)
    return best, out


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--model", choices=("fmch", "vpp"), default="fmch")
    ap.add_argument("--rtol", type=float, default=1e-8)
    ap.add_argument("--lanes", type=int, default=16)
    ap.add_argument("--to", type=float, default=1.1)
    args = ap.parse_args()

    import btslip_jax as bj
    from btslip_jax.analysis.basin import versions

    model = bj.build_model(args.model, rtol=args.rtol, atol=args.rtol / 10)
    gait = bj.find_gait(model, 1.0)
    t0 = time.perf_counter()
    branch = bj.continuation(model, gait, "speed", args.to)
    cold = time.perf_counter() - t0
    t_branch, branch = timed(lambda: bj.continuation(model, gait, "speed", args.to))
    n = len(branch)
    # the baseline: a warm gait search at each point's speed from its neighbour's gait
    solves = []
    for k in range(1, n):
        solves.append(timed(lambda k=k: bj.find_gait(model, float(branch.p[k]),
                                                     S0=branch.S[k - 1]))[0])
    t_solve = float(np.median(solves))
    per_point = t_branch / n

    values = np.linspace(0.20, 0.32, args.lanes)
    starts = [bj.find_gait(bj.replace(model, G=float(g)), 1.0) for g in values]
    t0 = time.perf_counter()
    bj.continuation_fan(model, starts, "speed", args.to, "G", values)
    fan_cold = time.perf_counter() - t0
    t_fan, fan = timed(lambda: bj.continuation_fan(model, starts, "speed", args.to, "G", values),
                       repeat=2)
    i = int(np.argmax([len(b) for b in fan]))  # the longest lane, alone
    t_one, one = timed(lambda: bj.continuation(bj.replace(model, G=float(values[i])), starts[i],
                                               "speed", args.to))
    res = {
        "model": args.model, "rtol": args.rtol, "to": args.to,
        "branch_points": n, "branch_s": t_branch, "branch_cold_s": cold,
        "point_s": per_point, "find_gait_warm_s": t_solve,
        "point_over_find_gait": per_point / t_solve, "point_goal": 2.0,
        "fan_lanes": args.lanes, "fan_points": [len(b) for b in fan], "fan_s": t_fan,
        "fan_cold_s": fan_cold, "one_branch_s": t_one, "one_branch_points": len(one),
        "fan_over_one": t_fan / t_one, "fan_goal": 4.0,
        "fan_stops": [b.stop for b in fan],
        "versions": versions(),
    }
    print(f"baseline: warm find_gait from the neighbouring gait {1e3 * t_solve:.1f} ms "
          f"(median of {len(solves)})")
    print(f"branch: {n} points in {t_branch:.3f} s warm ({cold:.1f} s cold): "
          f"{1e3 * per_point:.1f} ms a point = {per_point / t_solve:.2f} warm find_gait "
          f"(goal <= 2)")
    print(f"fan: {args.lanes} branches ({sum(res['fan_points'])} points) in {t_fan:.3f} s warm "
          f"({fan_cold:.1f} s cold); one branch ({len(one)} points) {t_one:.3f} s: "
          f"{t_fan / t_one:.2f}x (goal <= 4)")
    out = Path(__file__).parent / "results" / \
        f"continuation_{args.model}_{platform.node() or 'host'}.json"
    out.parent.mkdir(exist_ok=True)
    out.write_text(json.dumps(res, indent=1))
    print(f"saved {out}")


if __name__ == "__main__":
    main()

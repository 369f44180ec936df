"""Basin stability over a grid of two parameters in one compilation (issue 23, item 5).

    python experiments/robustness.py [--model nmf] [--params HAM_G RF_G] [--size 8]
                                     [--span 0.2] [--n 2000] [--seed 0] [--name NAME]

Each parameter takes `size` values evenly from (1 - span) to (1 + span) times its default;
every grid point finds its own gait (`find_gait` by natural continuation: seeded by the gaits
of the nearest points already found, else the default gait, else its warm-up walk; a point
without one is left out) and walks the same n starts (seed) uniform in the paper's
(phi, phid) box relative to it (the trunk rotated about the hip, Fig. 8; 50 steps, rule
settled) through one compiled engine (`bj.basin_stability_grid`). Writes
experiments/results/NAME.json (S, its Wilson 95 % interval, per-point gait speed, the reason
each point without a gait has none, and timings) and NAME.png (the heat map with the
intervals); NAME is robustness_<model> by default.
"""

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "experiments" / "results"


def point_line(ev):
    """Progress: one line per grid point on stderr (not the sweeps' chunk lines)."""
    if "cells_done" not in ev:
        print(ev["line"], file=sys.stderr, flush=True)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default="nmf", choices=("fmch", "nmf"))
    ap.add_argument("--params", nargs=2, default=["HAM_G", "RF_G"])
    ap.add_argument("--size", type=int, default=8)
    ap.add_argument("--span", type=float, default=0.2)
    ap.add_argument("--name", default=None,
                    help="file name of the results (default robustness_<model>)")
    ap.add_argument("--n", type=int, default=2000)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    import btslip_jax as bj
    from btslip_jax.analysis.basin import versions
    from btslip_jax.app.figures import stability_grid_figure
    from btslip_jax.constants import DEG

    bj.use_all_cores()
    model = bj.build_model(args.model)
    g0 = bj.find_gait(model)
    defaults = bj.parameters(model)
    values = [defaults[p] * np.linspace(1 - args.span, 1 + args.span, args.size)
              for p in args.params]
    gaits = {}  # grid index (i, j) -> Gait, or the reason none was found

    def gait(m):
        """Natural continuation over the grid: the gait at a point is found by Newton from
        the gaits already found at the nearest points (the grid is walked row by row, so a
        neighbour is found first), else from the default gait, else from find_gait's
        warm-up walk."""
        at = bj.parameters(m)
        i, j = (int(np.argmin(abs(v - at[p]))) for v, p in zip(values, args.params,
                                                              strict=True))
        found = sorted(((abs(a - i) + abs(b - j), g.S) for (a, b), g in gaits.items()
                        if not isinstance(g, str)), key=lambda t: t[0])
        for seed in [S for _, S in found[:2]] + [g0.S, None]:
            try:
                gaits[i, j] = bj.find_gait(m, g0.speed, S0=seed)
                return gaits[i, j]
            except RuntimeError as err:  # no gait from this seed
                gaits[i, j] = str(err)
        return None

    box = {"phi": (60 * DEG, 120 * DEG), "phid": (-200 * DEG, 150 * DEG)}
    t0 = time.perf_counter()
    grid = bj.basin_stability_grid(model, gait, tuple(args.params), values, box, args.n,
                                   seed=args.seed, progress=point_line)
    wall = time.perf_counter() - t0
    name = args.name or f"robustness_{args.model}"
    out = {"model": args.model, "params": args.params, "values": [v.tolist() for v in values],
           "n": args.n, "seed": args.seed,
           "box_deg": [[lo / DEG, hi / DEG] for lo, hi in box.values()],
           "fraction": grid.fraction.tolist(), "lo": grid.lo.tolist(), "hi": grid.hi.tolist(),
           "stderr": grid.stderr.tolist(),
           "gait_speed": [[None if r is None else r.meta["gait_speed"] for r in row]
                          for row in grid.points],
           "failed_gaits": {str(k): v for k, v in gaits.items() if isinstance(v, str)},
           "wall_s": wall, "engine": grid.meta, "versions": versions()}
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / f"{name}.json").write_text(json.dumps(out, indent=1))
    stability_grid_figure(grid, RESULTS / f"{name}.png")
    compile_s = [p["compile_s"] for p in grid.meta["points"]]
    print(f"{args.model} {args.params[0]} x {args.params[1]}, {args.size} x {args.size} points "
          f"x {args.n} starts in {wall:.0f} s (engine compile {compile_s[0]:.1f} s at the "
          f"first point, at most {max(compile_s[1:] or [0]):.1f} s after); S from "
          f"{np.nanmin(grid.fraction):.3f} to {np.nanmax(grid.fraction):.3f} -> "
          f"{RESULTS / name}.json")


if __name__ == "__main__":
    main()

"""Adaptive basin refinement (`bj.refine_basin`) against the full grid (issue 23, item 2).

    python benchmarks/refine.py [--models fmch nmf] [--coarse 8 8] [--margin 0 1] [--rerun]
                                [--out benchmarks/results]

fmch: the fine grid (601 x 611 cells over the paper's box, rule settled, 50 steps) walked in
full by `bj.basin` and by refinement to the same cells; nmf: the paper's grid (61 x 62). Both
use one compiled engine (chunks of 4096 cells, compiled by a warm-up call first, so neither
timing includes the compilation; a full grid's sweep has its compile time subtracted). The
full grid's basin is saved in out/refine_<model>_full_<code>.npz/.json (git-ignored; 9 MB for
the fine grid; <code> the package's code hash, `cache.code_hash`) and reused by later runs of
the same code (--rerun to walk it again).
Prints and saves benchmarks/results/refine_<model>.json: area, walks and wall time of the full
grid and of a refinement for each margin, the relative area error, the walk and time ratios,
and the cells where the two differ; refine_<model>_margin<k>.png draws each refinement.
"""

import argparse
import json
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
CHUNK = 4096


def grid(name):
    """(grid name, phi axis, phid axis) of the comparison (rad, rad/s)."""
    from btslip_jax.constants import fine_grid, paper_grid

    return ("fine", *fine_grid()) if name == "fmch" else ("paper", *paper_grid())


def run(name, args):
    import btslip_jax as bj
    from btslip_jax import cache
    from btslip_jax.analysis.basin import load_basin, save_basin, versions

    model = bj.fmch() if name == "fmch" else bj.nmf()
    gait = bj.find_gait(model)
    kind, phi, phid = grid(name)
    t0 = time.perf_counter()
    bj.sweep_states(model, np.tile(gait.S, (4, 1)), 50, chunk_size=CHUNK, progress=False)
    compile_s = time.perf_counter() - t0
    # keyed by the package's code: a full grid walked by other code is walked again
    full_path = ROOT / "out" / f"refine_{name}_full_{cache.code_hash()[:12]}"
    if full_path.with_suffix(".npz").exists() and not args.rerun:
        full = load_basin(full_path)
    else:
        full = bj.basin(model, phi, phid, 50, gait=gait, chunk_size=CHUNK, progress=True)
        save_basin(full, full_path)
    settings = {"model": name, "grid": kind, "cells": int(full.stable.size), "rule": "settled",
                "steps": 50, "coarse": args.coarse, "chunk_size": CHUNK, "compile_s": compile_s}
    full_s = full.meta["wall_s"] - sum(s["compile_s"] for s in full.meta["sweep"])
    out = {**settings, "full": {"area_deg2_s": full.area, "walks": int(full.stable.size),
                            "wall_s": full_s}, "refined": [], "versions": versions()}
    from btslip_jax.app.figures import refined_basin_figure

    for margin in args.margin:
        r = bj.refine_basin(model, gait, (phi[0], phi[-1]), (phid[0], phid[-1]),
                            coarse=tuple(args.coarse), target=(len(phi), len(phid)),
                            margin=margin, chunk_size=CHUNK, progress=False)
        one = {"margin": margin, "area_deg2_s": r.area, "walks": r.walks,
               "levels": list(r.levels), "wall_s": r.meta["wall_s"],
               "boundary_cells": int(r.boundary.sum()),
               "area_rel_error": (r.area - full.area) / full.area,
               "walk_ratio": r.walks / full.stable.size,
               "time_ratio": r.meta["wall_s"] / full_s,
               "cells_differing": int((r.stable != full.stable).sum()),
               "walked_cells_differing": int((r.stable[r.walked] != full.stable[r.walked]).sum())}
        out["refined"].append(one)
        refined_basin_figure(r, args.out / f"refine_{name}_margin{margin}.png")
        print(f"{name} ({kind}, {out['cells']} cells): full {full.area:.1f} deg^2/s in "
              f"{full_s:.1f} s; margin {margin}: refined {r.area:.1f} deg^2/s "
              f"({100 * one['area_rel_error']:+.2f} %) from {r.walks} walks "
              f"({100 * one['walk_ratio']:.1f} %) in {r.meta['wall_s']:.1f} s "
              f"({100 * one['time_ratio']:.1f} %, {len(r.levels)} engine calls); "
              f"{one['cells_differing']} cells differ")
    path = args.out / f"refine_{name}.json"
    path.write_text(json.dumps(out, indent=1))
    print(f"-> {path}")
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--models", nargs="+", default=["fmch", "nmf"], choices=("fmch", "nmf"))
    ap.add_argument("--coarse", nargs=2, type=int, default=[8, 8])
    ap.add_argument("--margin", nargs="+", type=int, default=[0, 1],
                    help="refine_basin's margin, one refinement each (default 0 1)")
    ap.add_argument("--rerun", action="store_true", help="walk the full grids again")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    import btslip_jax as bj

    bj.use_all_cores()
    for name in args.models:
        run(name, args)


if __name__ == "__main__":
    main()

"""Failure causes on both integrators (issue 19, item 1): no walk may end with 'solver' or
'timeout' (causes 5 and 4), only with a physical cause.

For FMCH, nmF and adaptive nmF (LQR with Q = I, R = I at the nmF gait): the paper's basin
grid (61 x 62 trunk rotations of the gait, Fig. 8) at rtol 1e-6 / atol 1e-8 and rtol 1e-8 /
atol 1e-10, and 3000 starts drawn uniformly around the gait in all five section components
(spread 0.15 m/s, 0.02 m, 0.1 m/s, 0.35 rad, 1.5 rad/s; seed 1) at rtol 1e-6, each walked 50
steps by the batched engine (`walk_cells`) and by the differentiable diffrax path (`walk`,
vmapped in chunks). Prints and saves the count of every cause per model, workload and path,
and the cells where the two paths disagree in (steps, cause, verdict).

Run: python experiments/solver_causes.py [--models nmf adaptive] [--paths engine walk]
     [--workloads paper_rtol1e-06 ...]   (results merge into the saved file)
Writes experiments/results/solver_causes.json. On 2 CPU cores the engine takes about a minute
per workload and the diffrax path about 6 minutes per nmF paper grid at rtol 1e-6 (most of an
hour for nmF and adaptive nmF on both paths).
"""

import argparse
import json
import time
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import btslip_jax as bj
from btslip_jax.constants import CAUSES

RESULTS = Path(__file__).resolve().parent / "results"
SPREAD = np.array([0.15, 0.02, 0.1, 0.35, 1.5])
TOLERANCES = ((1e-6, 1e-8), (1e-8, 1e-10))
CHUNK = 64


def gait_model(name):
    """(model at its default tolerance, its gait)."""
    if name == "fmch":
        m = bj.fmch()
        return m, bj.find_gait(m, 1.0)
    nmf = bj.nmf()
    g = bj.find_gait(nmf)
    return (nmf if name == "nmf" else bj.with_lqr(nmf, g)[0]), g


def workloads(model, gait):
    """{name: (start states Float[N 5], rtol, atol)}."""
    phi, phid = bj.paper_grid()
    P, PD = np.meshgrid(phi, phid, indexing="ij")
    grid = np.asarray(jax.vmap(lambda a, b: bj.rotate_trunk(model, jnp.asarray(gait.S), a, b))(
        P.ravel(), PD.ravel()))
    rng = np.random.default_rng(1)
    rand = np.asarray(gait.S) + rng.uniform(-1, 1, (3000, 5)) * SPREAD
    out = {f"paper_rtol{rtol:g}": (grid, rtol, atol) for rtol, atol in TOLERANCES}
    out["random3000_rtol1e-06"] = (rand, 1e-6, 1e-8)
    return out


def by_walk(model, S0, target):
    """(steps, cause, stable) of `walk` from every row of S0, vmapped in chunks."""
    arrays = jax.tree.map(jnp.asarray, model)  # parameters traced: one compilation

    @eqx.filter_jit
    def chunk(m, S):
        w = jax.vmap(lambda s: bj.walk(m, s, 50, target_speed=target))(S)
        return w.n_steps, w.cause, w.stable

    outs = []
    for i in range(0, len(S0), CHUNK):
        part = S0[i:i + CHUNK]
        pad = np.concatenate([part, np.repeat(part[-1:], CHUNK - len(part), 0)])
        outs.append([np.asarray(a)[: len(part)] for a in chunk(arrays, jnp.asarray(pad))])
    return tuple(np.concatenate(c) for c in zip(*outs, strict=True))


def by_engine(model, S0, target):
    c = bj.walk_cells(model, S0, target_speed=target, progress=False)[0]
    return np.asarray(c.steps), np.asarray(c.cause), np.asarray(c.stable)


def counts(cause):
    return {CAUSES[i]: int(n) for i, n in enumerate(np.bincount(cause, minlength=len(CAUSES)))
            if n}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--models", nargs="+", default=["fmch", "nmf", "adaptive"])
    ap.add_argument("--paths", nargs="+", default=["engine", "walk"])
    ap.add_argument("--workloads", nargs="+", help="a subset of: paper_rtol1e-06, "
                    "paper_rtol1e-08, random3000_rtol1e-06 (default all)")
    args = ap.parse_args()
    bj.use_all_cores()
    path = RESULTS / "solver_causes.json"
    results = json.loads(path.read_text()) if path.exists() else {}
    for name in args.models:
        model, gait = gait_model(name)
        for wl, (S0, rtol, atol) in workloads(model, gait).items():
            if args.workloads and wl not in args.workloads:
                continue
            m = bj.replace(model, rtol=rtol, atol=atol)
            runs = {}
            for p in args.paths:
                t0 = time.perf_counter()
                runs[p] = (by_engine if p == "engine" else by_walk)(m, S0, gait.speed)
                entry = {"cells": len(S0), "causes": counts(runs[p][1]),
                         "wall_s": round(time.perf_counter() - t0, 1)}
                results.setdefault(name, {}).setdefault(wl, {})[p] = entry
                print(name, wl, p, entry, flush=True)
            if len(runs) == 2:
                a, b = (np.stack(runs[p], 1) for p in ("engine", "walk"))
                differ = np.flatnonzero(np.any(a != b, axis=1))
                results[name][wl]["differ"] = [
                    {"cell": int(c), "S0": S0[c].tolist(), "engine": a[c].tolist(),
                     "walk": b[c].tolist()} for c in differ]
                print(name, wl, "cells that differ:", len(differ), flush=True)
            RESULTS.mkdir(exist_ok=True)
            path.write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()

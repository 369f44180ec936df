"""The vectorized sin, cos, atan2 and softplus (`btslip_jax.mechanics.trig`) for and against:
their cost per element beside the C library's (what `jnp.sin`, `jnp.cos`, `jnp.arctan2` and
`jax.nn.softplus`'s log1p call on XLA's CPU backend), and the engine's warm sweep with each,
side by side in one process on one core.

    python benchmarks/trig.py [--models fmch nmf] [--repeats 3] [--out DIR]

Per element: a batch of 256 float64 values through 20,000 dependent applications of each
function in one compiled loop (the best of 5 runs). The sweep: the anchor grid (1116 cells,
rtol 1e-6, atol 1e-8, 50 steps), one JAX device pinned to one core, the package as it is
against the package with `trig.sincos`, `trig.atan2` and `trig.softplus` replaced by the jnp
and jax.nn functions (two
compilations, refill slots 16 and 17 so that each is its own; the refill width does not
change a walk), warm sweeps alternated `repeats` times. Prints the medians, their ratio and
the cells whose steps or cause differ between the two; saves benchmarks/results/trig.json.
"""

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

from basin import build, grid, save, starts, timed  # noqa: E402

BATCH, APPLICATIONS = 256, 20_000


def per_element():
    """ns per element of each function, C library (jnp) and trig."""
    import jax
    import jax.numpy as jnp

    from btslip_jax.mechanics import trig

    fns = {
        "jnp.sin": jnp.sin, "trig.sin": trig.sin, "jnp.cos": jnp.cos, "trig.cos": trig.cos,
        "jnp.sin + jnp.cos": lambda x: 0.5 * (jnp.sin(x) + jnp.cos(x)),
        "trig.sincos": lambda x: 0.5 * sum(trig.sincos(x)),
        "jnp.arctan2": lambda x: jnp.arctan2(x, 1.3 - 0.1 * x),
        "trig.atan2": lambda x: trig.atan2(x, 1.3 - 0.1 * x),
        "x ** -0.2 (pow)": lambda x: (x + 0.1) ** -0.2,
        "exp(-0.2 log x)": lambda x: jnp.exp(-0.2 * jnp.log(x + 0.1)),
        "jax.nn.softplus": jax.nn.softplus, "trig.softplus": trig.softplus,
        "jnp.exp": lambda x: jnp.exp(-x), "x + c": lambda x: x + 1e-9,
    }
    x0 = jnp.linspace(0.1, 1.2, BATCH)
    out = {}
    for name, f in fns.items():
        g = jax.jit(lambda x, f=f: jax.lax.fori_loop(0, APPLICATIONS,
                                                     lambda i, x: 0.5 * f(x) + 0.3, x))
        g(x0).block_until_ready()
        best = min(timed(lambda g=g: g(x0).block_until_ready())[1] for _ in range(5))
        out[name] = 1e9 * best / APPLICATIONS / BATCH
        print(f"  {name:20s} {out[name]:6.2f} ns per element", flush=True)
    return out


def sweeps(model_name, repeats):
    """Warm sweeps of the anchor grid with trig and with the C library's functions."""
    import jax
    import jax.numpy as jnp

    from btslip_jax.analysis.gait import find_gait
    from btslip_jax.mechanics import trig
    from btslip_jax.simulation.engine import walk_cells

    gait = find_gait(build(model_name))
    model = build(model_name, rtol=1e-6, atol=1e-8)
    S0 = starts(model, gait.S, *grid("anchor"))
    ours = trig.sincos, trig.atan2, trig.softplus
    libm = (lambda x: (jnp.sin(x), jnp.cos(x))), jnp.arctan2, jax.nn.softplus
    variants = {"trig": (ours, 16), "C library": (libm, 17)}

    def sweep(label):
        (trig.sincos, trig.atan2, trig.softplus), refill = variants[label]  # read when traced
        try:
            return walk_cells(model, S0, target_speed=gait.speed, refill_slots=refill)[0]
        finally:
            trig.sincos, trig.atan2, trig.softplus = ours

    first = {label: timed(lambda lb=label: sweep(lb)) for label in variants}
    warm = {label: [] for label in variants}
    for _ in range(repeats):
        for label in variants:
            warm[label].append(timed(lambda lb=label: sweep(lb))[1:])
    cells = {label: first[label][0] for label in variants}
    a, b = cells["trig"], cells["C library"]
    differ = np.nonzero((a.steps != b.steps) | (a.cause != b.cause))[0]
    med = {label: float(np.median([w for w, _ in warm[label]])) for label in variants}
    row = {"model": model_name, "cells": len(S0), "walking_steps": int(a.steps.sum()),
           "first_call_s": {lb: first[lb][1] for lb in variants},
           "warm_s": {lb: [w for w, _ in warm[lb]] for lb in variants},
           "warm_cpu_s": {lb: [c for _, c in warm[lb]] for lb in variants},
           "median_warm_s": med, "speedup": med["C library"] / med["trig"],
           "cells_that_differ": differ.tolist()}
    print(f"  {model_name}: warm {med['trig']:.2f} s with trig, {med['C library']:.2f} s with "
          f"the C library's functions ({row['speedup']:.2f}x); {len(differ)} of {len(S0)} "
          f"cells differ in steps or cause", flush=True)
    return row


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--models", nargs="+", default=["fmch", "nmf"], choices=["fmch", "nmf"])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results"))
    args = ap.parse_args()
    os.sched_setaffinity(0, sorted(os.sched_getaffinity(0))[:1])  # one core
    import btslip_jax as bj

    bj.use_all_cores(1)
    from btslip_jax.analysis.basin import versions

    print(f"per element (batch of {BATCH}, one core):")
    costs = per_element()
    print("anchor sweep, one device on one core:")
    rows = [sweeps(m, args.repeats) for m in args.models]
    out = {"per_element_ns": costs, "sweeps": rows, "versions": versions(),
           "date": time.strftime("%Y-%m-%d")}
    save(out, args.out, "trig.json")


if __name__ == "__main__":
    main()

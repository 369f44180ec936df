"""What one trial step of the engine's lanes costs: us per iteration of 256 lanes.

    python benchmarks/trial_step.py [--models fmch nmf] [--iterations 300] [--repeats 5]
                                    [--out benchmarks/results]

One JAX device pinned to one core. For each model, 256 lanes start from the anchor grid's
cells nearest the gait (benchmarks/basin.py's starts) and take `iterations` trial steps each
(`device_loop._advance`: the step, its acceptance and its crossings; no event is located and
no walk restarts, so a lane at an event repeats its step, which costs the same) in one
compiled loop, as the engine's loop does with every lane busy. Variants, each compiled in
the same process and their runs alternated `repeats` times:
- the engine as it is (for a model with neural lags, the lags' weights read from the
  engine call's table, `rk.tabled`);
- for those models, each step computing its own weights (`rk._step_weights` without a
  table, in its buffer), the engine before the table.
Prints the medians and the count of fusions (kernels) in each optimized program; saves
benchmarks/results/trial_step.json.
"""

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

from basin import build, grid, save, starts  # noqa: E402

LANES = 256


def program(model, gait, S0, table, iterations):
    """(the compiled loop of `iterations` trial steps of LANES lanes, its arguments)."""
    import equinox as eqx
    import jax
    import jax.numpy as jnp

    from btslip_jax.simulation import device_loop as dl
    from btslip_jax.simulation import engine
    from btslip_jax.simulation.sharding import compiler_options

    p = engine.make_params(model, target_speed=gait.speed)

    def run(arrays, solver, S0):
        m = eqx.combine(arrays, p.form)  # the parameters traced, as in the engine
        dev = dl._device(m, p.cfg, solver, S0, jnp.zeros(S0.shape[0]), p.steps,
                         (p.rule, p.window, p.target, p.band * p.target))[0]
        lanes = jax.vmap(lambda c: dl._fresh(dev, c), out_axes=1)(jnp.arange(LANES))
        return jax.lax.fori_loop(0, iterations, lambda i, v: dl._lanewise(
            lambda x: dl._advance(dev, x), v, out_axes=(1, 0, 0, 1))[0], lanes)

    args = (p.arrays, p.solver, jnp.asarray(S0))
    tabled = dl.tabled
    if not table:  # read while tracing: the untabled method, each step its own weights
        dl.tabled = lambda model, method, ln: method
    try:
        return jax.jit(run).lower(*args).compile(compiler_options()), args
    finally:
        dl.tabled = tabled


def measure(name, iterations, repeats):
    import jax

    from btslip_jax.analysis.basin import nearest_first
    from btslip_jax.analysis.gait import find_gait

    gait = find_gait(build(name))
    model = build(name, rtol=1e-6, atol=1e-8)
    phi, phid = grid("anchor")
    P, PD = np.meshgrid(phi, phid, indexing="ij")
    S0 = starts(model, gait.S, phi, phid)[nearest_first(P.ravel(), PD.ravel(), gait.S[3])]
    S0 = S0[:LANES]
    lags = name != "fmch"
    variants = {"engine": True, "weights per step": False} if lags else {"engine": False}
    compiled = {}
    for label, table in variants.items():
        t0 = time.perf_counter()
        compiled[label] = program(model, gait, S0, table, iterations)
        print(f"  {name}, {label}: compiled in {time.perf_counter() - t0:.1f} s", flush=True)
    us = {label: [] for label in variants}
    for _ in range(repeats):
        for label, (fn, args) in compiled.items():
            t0 = time.perf_counter()
            jax.block_until_ready(fn(*args))
            us[label].append(1e6 * (time.perf_counter() - t0) / iterations)
    fusions = {label: sum(1 for line in fn.as_text().splitlines() if " fusion(" in line)
               for label, (fn, _) in compiled.items()}
    med = {label: float(np.median(v)) for label, v in us.items()}
    for label in variants:
        print(f"  {name}, {label}: {med[label]:.0f} us per iteration of {LANES} lanes "
              f"({med[label] / LANES * 1e3:.0f} ns per lane), {fusions[label]} fusions",
              flush=True)
    return {"model": name, "us_per_iteration": us, "median_us": med, "fusions": fusions}


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--models", nargs="+", default=["fmch", "nmf"], choices=["fmch", "nmf"])
    ap.add_argument("--iterations", type=int, default=300)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results"))
    args = ap.parse_args()
    os.sched_setaffinity(0, sorted(os.sched_getaffinity(0))[:1])  # one core
    import btslip_jax as bj

    bj.use_all_cores(1)
    from btslip_jax.analysis.basin import versions

    rows = [measure(m, args.iterations, args.repeats) for m in args.models]
    med = {r["model"]: r["median_us"]["engine"] for r in rows}
    if "fmch" in med and "nmf" in med:
        print(f"nmF / FMCH per trial step: {med['nmf'] / med['fmch']:.2f}x")
    out = {"lanes": LANES, "iterations": args.iterations, "rows": rows, "versions": versions(),
           "date": time.strftime("%Y-%m-%d")}
    save(out, args.out, "trial_step.json")


if __name__ == "__main__":
    main()

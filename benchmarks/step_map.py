"""Time of one step_map after compilation: single, vmapped over 1000 section states, and the
linearization (A_s, B_s by jax.jacfwd through the step) against one forward step.

    python benchmarks/step_map.py [--model fmch|nmf] [--rtol 1e-8]

Prints and saves benchmarks/results/step_map_<model>_<host>.json. Times are the best of
repeated warm calls at the model's gait.
"""

import argparse
import json
import platform
import time
from pathlib import Path

import numpy as np


def best_of(f, *args, repeat=5):
    import jax

    jax.block_until_ready(f(*args))
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        jax.block_until_ready(f(*args))
        times.append(time.perf_counter() - t)
    return min(times)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--model", choices=("fmch", "nmf"), default="fmch")
    ap.add_argument("--rtol", type=float, default=1e-8)
    args = ap.parse_args()
    import jax
    import jax.numpy as jnp

    import btslip_jax as bj
    from btslip_jax.analysis.basin import versions
    from btslip_jax.analysis.gait import find_gait
    from btslip_jax.analysis.linearize import jacobians

    build = {"fmch": bj.fmch, "nmf": bj.nmf}[args.model]
    gait = find_gait(build())
    model = build(rtol=args.rtol, atol=args.rtol / 10)
    one = jax.jit(lambda S: bj.step_map(model, S))
    U = jnp.asarray(gait.U)
    many = jax.jit(jax.vmap(lambda S: bj.step_map(model, S)))
    rng = np.random.default_rng(0)
    S = jnp.asarray(gait.S) + jnp.asarray(rng.normal(0, 1e-3, (1000, 5)))
    t0 = time.perf_counter()
    jax.block_until_ready(many(S))
    compile_s = time.perf_counter() - t0
    single = best_of(one, jnp.asarray(gait.S))
    batch = best_of(many, S)
    lin = best_of(jacobians, model, jnp.asarray(gait.S), U)
    res = {"model": args.model, "rtol": args.rtol, "single_s": single,
           "vmap1000_s": batch, "vmap1000_per_step_s": batch / 1000,
           "speedup_per_step": single / (batch / 1000), "vmap_compile_s": compile_s,
           "linearize_s": lin, "linearize_over_step": lin / single,
           "machine": versions()}
    out = Path(__file__).resolve().parent / "results"
    out.mkdir(exist_ok=True)
    (out / f"step_map_{args.model}_{platform.node() or 'host'}.json").write_text(
        json.dumps(res, indent=1))
    print(json.dumps({k: v for k, v in res.items() if k != "machine"}, indent=1))


if __name__ == "__main__":
    main()

"""One process of tests/test_distributed.py, alone or as one process of a multi-process run:
a small FMCH basin (``--job basin``: `bj.sweep_states` from a grid of `bj.basin`'s start
states, one lane per device, which halves the compile time of the default 256 lanes) or a
sweep of a logistic map (``--job logistic``: `bj.sweep`, cheap to compile). Writes
OUT.<process index>.npz (the result) and .json (the sweep's info). --stop-after K ends the
run (exit code 3) after K computed chunks, as if it had been killed there (the checkpoint
keeps them)."""

import argparse
import json
import sys

p = argparse.ArgumentParser()
p.add_argument("--job", choices=("basin", "logistic"), required=True)
p.add_argument("--out", required=True)
p.add_argument("--cache", required=True, help="persistent compilation cache")
p.add_argument("--devices", type=int, default=1, help="local CPU devices")
p.add_argument("--coordinator")
p.add_argument("--num-processes", type=int)
p.add_argument("--process-id", type=int)
p.add_argument("--checkpoint")
p.add_argument("--chunk", type=int, default=4)
p.add_argument("--stop-after", type=int, default=0)
p.add_argument("--seed", type=int, default=0, help="of the logistic sweep's inputs")
a = p.parse_args()

from btslip_jax.simulation import distributed  # noqa: E402 (imports jax; starts nothing)

# before JAX starts: first join the run, then set this process's device count
distributed.initialize(a.coordinator, a.num_processes, a.process_id, initialization_timeout=120)
import btslip_jax as bj  # noqa: E402

bj.use_all_cores(a.devices)
import jax  # noqa: E402
import numpy as np  # noqa: E402

jax.config.update("jax_compilation_cache_dir", a.cache)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)

S_STAR = np.array([1.0, 1.0905786, 0.0, np.pi / 2, 0.0183976])  # the FMCH gait (test_basin)


class Stop(Exception):
    pass


computed = []


def progress(ev):
    computed.append(ev["chunk"])
    if a.stop_after and len(computed) >= a.stop_after:
        raise Stop


def logistic(cells):
    """Final state and orbit mean of 300 steps of logistic maps (elementwise: the same bits
    for any batch shape)."""

    def step(carry, _):
        x, total = carry
        x = cells["r"] * x * (1.0 - x)
        return (x, total + x), None

    (x, total), _ = jax.lax.scan(step, (cells["x0"], 0.0 * cells["x0"]), None, length=300)
    return {"x": x, "mean": total / 300}


try:
    if a.job == "basin":
        model = bj.fmch(rtol=1e-6, atol=1e-8)
        phi, phid = bj.GRIDS["coarse"]()
        P, PD = np.meshgrid(phi[::4], phid[::6], indexing="ij")  # 4 x 4 cells
        S0 = np.stack([np.asarray(bj.rotate_trunk(model, S_STAR, x, xd))
                       for x, xd in zip(P.ravel(), PD.ravel(), strict=True)])
        out, info = bj.sweep_states(model, S0, 20, target_speed=1.0, chunk_size=a.chunk,
                                    checkpoint=a.checkpoint, progress=progress, lanes=1)
        out.pop("S")
    else:
        rng = np.random.default_rng(a.seed)
        inputs = {"x0": rng.uniform(0.05, 0.95, 230), "r": rng.uniform(2.5, 3.99, 230)}
        out, info = bj.sweep(logistic, inputs, chunk_size=a.chunk, checkpoint=a.checkpoint,
                             meta={"fn": "logistic", "steps": 300}, progress=progress)
except Stop:
    sys.exit(3)
i = jax.process_index()
np.savez(f"{a.out}.{i}.npz", **out)
info = {**info, "processes": jax.process_count(), "computed": computed}
with open(f"{a.out}.{i}.json", "w") as f:
    json.dump({k: v for k, v in info.items() if isinstance(v, int | float | str | list)}, f)

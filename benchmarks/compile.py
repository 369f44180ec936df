"""Where the first engine call's time goes: tracing, lowering, XLA compilation, first run.

    python benchmarks/compile.py [--models fmch nmf] [--devices 1 2] [--grid anchor]
                                 [--cells N] [--rtol 1e-6] [--note TEXT]
                                 [--out benchmarks/results]

For each model and device count, a fresh process (that many JAX CPU devices,
`bj.use_all_cores`) builds the engine's call as `walk_cells` does for the grid's cells (the
basin starts of benchmarks/basin.py, from the model's gait; `engine.make_params`, the jitted
`engine.batch_fn`, one chunk of `engine.chunk_for(N)` cells sharded over the devices and
padded with NaN rows, as `simulation.sweep` shards and pads it) and times, in seconds:
``jax.jit(batch_fn).trace(params, batch)`` (tracing), ``.lower()`` (lowering to StableHLO),
``.compile()`` (XLA compilation, with the engine's `sharding.compiler_options`), the first
run and a second (warm) run of the executable.
JAX's persistent compilation cache is off in that process (the command line turns it on,
`app.cli.enable_compilation_cache`; the library never does), and every compilation cache
event of `jax.monitoring` is counted and saved: no hit, so the figures are a cold start. From
the optimized HLO (``compiled.as_text()``) it counts instructions, while loops and fusions.
Prints a table and saves benchmarks/results/compile.json (--note: free text saved with it).
--tail-lanes N sets the engine's `tail_lanes` (`Config`; the lane count, 256: no tail loop,
one while loop instead of two) and saves compile_tail<N>.json instead; --cells N takes the
grid's first N starts (nearest the gait first, as `basin` orders them: a small sweep, whose chunk
`engine.chunk_for` sizes) and saves compile_cells<N>.json.
"""

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
from collections import Counter
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

from basin import build, grid, starts, timed  # noqa: E402

STAGES = ("trace", "lower", "compile", "first_run")  # the first call, in order
# an HLO instruction line: [ROOT] name = shape opcode(operands)...; a shape may be a tuple
# "(s32[], f64[256]{0})", whose words never stand right before a "("
INSTRUCTION = re.compile(r"^\s*(?:ROOT\s+)?%?[\w.\-]+ = .*?\s([a-z][\w\-]*)\(", re.M)


def hlo_counts(text):
    """Instructions, while loops and fusions of an optimized HLO module's text, and its size
    (characters)."""
    ops = Counter(INSTRUCTION.findall(text))
    return {"instructions": sum(ops.values()), "while_loops": ops["while"],
            "fusions": ops["fusion"], "hlo_chars": len(text)}


def cache_events():
    """A Counter of the `jax.monitoring` events of the compilation cache (hits, misses,
    requests), filled from now on."""
    import jax

    seen = Counter()

    def listen(event, **kw):
        if event.startswith("/jax/compilation_cache/"):
            seen[event.rsplit("/", 1)[1]] += 1

    jax.monitoring.register_event_listener(listen)
    return seen


def stage(fn, name, times):
    """fn(), its seconds of wall time and of this process's CPU time (`timed`) stored in
    times as name + "_s" and name + "_cpu_s" (wall above CPU: the process waited for a
    core)."""
    out, times[name + "_s"], times[name + "_cpu_s"] = timed(fn)
    return out


def child(args):
    """One model on one device count: the stages of the first engine call, as JSON."""
    import btslip_jax as bj

    devices = bj.use_all_cores(args.devices[0])
    import jax

    jax.config.update("jax_enable_compilation_cache", False)
    jax.config.update("jax_compilation_cache_dir", None)
    events = cache_events()
    from btslip_jax.analysis.basin import versions
    from btslip_jax.simulation.engine import batch_fn, chunk_for, make_params
    from btslip_jax.simulation.sharding import (
        batch_structs,
        cell_sharding,
        compiler_options,
        run_chunk,
    )
    from btslip_jax.simulation.step import default_clock

    model = build(args.model, rtol=args.rtol, atol=args.rtol / 100)
    S0 = np.load(args.starts)
    n = len(S0)
    leaves = [S0, np.full(n, float(default_clock(model)))]
    in_tree = jax.tree_util.tree_structure((0, 0))
    params = make_params(model, target_speed=args.speed, tail_lanes=args.tail_lanes or None)
    batch = -(-chunk_for(n) // devices) * devices  # sweep's compute batch
    sharding = cell_sharding(jax.devices())
    structs = batch_structs(leaves, in_tree, batch, sharding)
    t = {}
    traced = stage(lambda: jax.jit(batch_fn).trace(params, structs), "trace", t)
    lowered = stage(traced.lower, "lower", t)
    compiled = stage(lambda: lowered.compile(compiler_options()), "compile", t)

    def run():
        return run_chunk(lambda b: compiled(params, b), leaves, in_tree, 0, n, batch, sharding,
                         np.nan)

    out = stage(run, "first_run", t)
    stage(run, "warm_run", t)
    text = stage(compiled.as_text, "as_text", t)
    print(json.dumps({
        "model": args.model, "devices": devices, "cells": n, "batch": batch,
        "lanes_per_device": params.cfg.lanes, "rtol": args.rtol, "atol": args.rtol / 100,
        **t, "first_call_s": sum(t[k + "_s"] for k in STAGES),
        "walking_steps": int(out[0].sum()), **hlo_counts(text),
        "cache_events": dict(events), "versions": versions(),
    }))


def run_child(args, model, devices, starts_path, speed):
    """The child's result dict for one model on `devices` JAX CPU devices."""
    cmd = [sys.executable, __file__, "--child", "--model", model, "--rtol", str(args.rtol),
           "--tail-lanes", str(args.tail_lanes),
           "--devices", str(devices), "--starts", starts_path, "--speed", repr(speed)]
    env = {k: v for k, v in os.environ.items() if not k.startswith("JAX_COMPILATION_CACHE")}
    print(f"[{model}, {devices} device(s)] compiling ...", file=sys.stderr, flush=True)
    r = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False)
    if r.returncode != 0:
        sys.exit(f"child failed:\n{r.stderr[-3000:]}")
    res = json.loads(r.stdout.strip().splitlines()[-1])
    if res["cache_events"].get("cache_hits"):
        sys.exit(f"the compilation cache was hit: {res['cache_events']}")
    return res


def print_table(rows, note):
    """Seconds per stage of the first call (wall, and CPU in brackets), and the HLO counts."""
    print("\nfirst engine call: wall s (CPU s of the process), persistent compilation cache off"
          + (f"; {note}" if note else ""))
    head = ("model", "devices", "batch", *(k.replace("_", " ") for k in STAGES), "warm run",
            "first call", "HLO instructions", "while loops", "fusions")
    print(" | ".join(head))
    for r in rows:
        stages = [f"{r[k + '_s']:.2f} ({r[k + '_cpu_s']:.2f})" for k in (*STAGES, "warm_run")]
        print(" | ".join(str(x) for x in (
            r["model"], r["devices"], r["batch"], *stages, f"{r['first_call_s']:.2f}",
            r["instructions"], r["while_loops"], r["fusions"])))


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--models", nargs="+", default=["fmch", "nmf"], choices=["fmch", "nmf"])
    ap.add_argument("--devices", type=int, nargs="+", default=None)
    ap.add_argument("--grid", default="anchor", choices=["anchor", "paper", "coarse", "fine"])
    ap.add_argument("--cells", type=int, default=0,
                    help="only the grid's first N starts, nearest the gait first (0: all)")
    ap.add_argument("--rtol", type=float, default=1e-6)
    ap.add_argument("--note", default="", help="free text saved with the results")
    ap.add_argument("--tail-lanes", type=int, default=0,
                    help="the engine's tail_lanes (0: the engine's own)")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results"))
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--model", help=argparse.SUPPRESS)
    ap.add_argument("--starts", help=argparse.SUPPRESS)
    ap.add_argument("--speed", type=float, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        return child(args)

    from btslip_jax import cache
    from btslip_jax.analysis.basin import nearest_first
    from btslip_jax.analysis.gait import find_gait

    devices = args.devices or sorted({1, len(os.sched_getaffinity(0))})
    phi, phid = grid(args.grid)
    rows, load = [], {"start": os.getloadavg()}
    with tempfile.TemporaryDirectory() as tmp:
        for m in args.models:
            g = find_gait(build(m))
            path = str(Path(tmp) / f"{m}.npy")
            S0 = starts(build(m, rtol=args.rtol, atol=args.rtol / 100), g.S, phi, phid)
            if args.cells:
                P, PD = np.meshgrid(phi, phid, indexing="ij")
                S0 = S0[nearest_first(P.ravel(), PD.ravel(), g.S[3])][: args.cells]
            np.save(path, S0)
            rows += [run_child(args, m, d, path, g.speed) for d in devices]
    load["end"] = os.getloadavg()
    print_table(rows, args.note)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    name = "compile" + (f"_tail{args.tail_lanes}" if args.tail_lanes else "") + \
        (f"_cells{args.cells}" if args.cells else "")
    path = out / f"{name}.json"
    path.write_text(json.dumps({
        "note": args.note, "grid": args.grid, "cores": len(os.sched_getaffinity(0)),
        "load_average_1_5_15_min": load,
        "package": {"path": str(cache.PACKAGE), "code_sha256": cache.code_hash()},
        "runs": rows}, indent=1))
    print(f"saved {path}")


if __name__ == "__main__":
    main()

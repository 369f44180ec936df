"""The first run of a new user: wall time, compile time and peak memory of the main job and
of the first gait, cold (empty caches) and warm (caches kept).

    python benchmarks/first_run.py [--only reproduce gait library] [--source DIR]

- reproduce: `btslip reproduce --out OUT --preset quick`, per experiment of the preset (wall,
  trace + lower + XLA compile time from `jax.monitoring`, peak RSS so far) and in all; cold
  with a fresh cache folder (BTSLIP_CACHE) and output folder, warm with the same cache folder
  and a fresh output folder (so every experiment runs again, from the compiled programs).
- gait: `btslip gait --model fmch --json`, cold and warm.
- library: `bj.find_gait(bj.fmch())` in a fresh Python process without any cache (a library
  user's first call; there is no warm variant).
Goals (issue "Green on any machine"): reproduce cold <= 300 s wall and <= 2 GB peak RSS; the
first `btslip gait` and the first `find_gait` <= 20 s, on 2 cores. --source runs another
checkout of the package (e.g. a `git worktree` of an older commit) for a before/after pair.
Prints and saves benchmarks/results/first_run_<host>.json.
"""

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results"
GOALS = {"reproduce_wall_s": 300.0, "reproduce_rss_gb": 2.0, "gait_s": 20.0, "library_s": 20.0}

CHILD = r"""
import json, resource, sys, time
t_start = time.perf_counter()
import jax.monitoring
EVENTS = ("/jax/core/compile/jaxpr_trace_duration",
          "/jax/core/compile/jaxpr_to_mlir_module_duration",
          "/jax/core/compile/backend_compile_duration")
compile_s = [0.0]
def listen(event, duration, **kw):
    if event in EVENTS:
        compile_s[0] += duration
jax.monitoring.register_event_duration_secs_listener(listen)
def rss_gb():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6
rows = {}
mode = sys.argv[1]
if mode == "library":
    import btslip_jax as bj
    t0 = time.perf_counter()
    g = bj.find_gait(bj.fmch())
    rows["find_gait"] = {"wall_s": time.perf_counter() - t0, "compile_s": compile_s[0],
                         "peak_rss_gb": rss_gb(), "S": g.S.tolist()}
else:
    from btslip_jax.app import cli, reproduce
    def wrap(name, fn):
        def run(ctx, cfg):
            c0, t0 = compile_s[0], time.perf_counter()
            out = fn(ctx, cfg)
            rows[name] = {"wall_s": time.perf_counter() - t0, "compile_s": compile_s[0] - c0,
                          "peak_rss_gb": rss_gb()}
            return out
        return run
    for name, fn in list(reproduce.EXPERIMENTS.items()):
        reproduce.EXPERIMENTS[name] = wrap(name, fn)
    code = cli.main(sys.argv[2:])
    if code:
        sys.exit(code)
import btslip_jax
print("FIRST_RUN " + json.dumps({"rows": rows, "compile_s": compile_s[0], "peak_rss_gb": rss_gb(),
                                 "process_s": time.perf_counter() - t_start,
                                 "package": btslip_jax.__file__}))
"""


def run(mode, argv, env, cwd):
    """Wall time of the process and what it reports about itself. cwd: a folder without a
    btslip_jax of its own (`python -c` puts the working directory first on sys.path)."""
    t = time.perf_counter()
    p = subprocess.run([sys.executable, "-c", CHILD, mode, *argv], env=env, cwd=cwd,
                       capture_output=True, text=True, timeout=3600)
    wall = time.perf_counter() - t
    if p.returncode != 0:
        raise RuntimeError(f"{mode} {' '.join(argv)} failed ({p.returncode}): {p.stderr[-3000:]}")
    line = [s for s in p.stdout.splitlines() if s.startswith("FIRST_RUN ")][-1]
    return {"wall_s": round(wall, 1), **json.loads(line[len("FIRST_RUN "):])}


def rounded(x):
    if isinstance(x, float):
        return round(x, 2)
    if isinstance(x, dict):
        return {k: rounded(v) for k, v in x.items()}
    return x


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", nargs="+", default=["library", "gait", "reproduce"],
                    choices=["library", "gait", "reproduce"])
    ap.add_argument("--source", help="a checkout whose btslip_jax to run (default: this one)")
    args = ap.parse_args()
    base = {k: v for k, v in os.environ.items()
            if not k.startswith(("BTSLIP_", "XLA_", "JAX_"))}
    if args.source:
        base["PYTHONPATH"] = str(Path(args.source).resolve())
    out = {"host": platform.node(), "cpu": platform.processor() or platform.machine(),
           "cores": os.cpu_count(), "source": args.source or "this checkout", "goals": GOALS}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        if "library" in args.only:
            out["library_cold"] = run("library", [], base, tmp)
            print("library find_gait cold:", rounded(out["library_cold"]), flush=True)
        if "gait" in args.only:
            env = {**base, "BTSLIP_CACHE": str(tmp / "gait-cache")}
            for kind in ("cold", "warm"):
                out[f"gait_{kind}"] = run("cli", ["gait", "--model", "fmch", "--json"], env, tmp)
                print(f"btslip gait {kind}:", rounded(out[f"gait_{kind}"]), flush=True)
        if "reproduce" in args.only:
            env = {**base, "BTSLIP_CACHE": str(tmp / "reproduce-cache")}
            for kind in ("cold", "warm"):
                argv = ["reproduce", "--out", str(tmp / f"out-{kind}"), "--preset", "quick",
                        "--quiet"]
                out[f"reproduce_{kind}"] = run("cli", argv, env, tmp)
                print(f"btslip reproduce {kind}:", rounded(out[f"reproduce_{kind}"]), flush=True)
    RESULTS.mkdir(exist_ok=True)
    path = RESULTS / f"first_run_{platform.node() or 'host'}.json"
    path.write_text(json.dumps(rounded(out), indent=1))
    print("saved", path)


if __name__ == "__main__":
    main()

"""Wall time of `btslip` commands, cold (empty caches: the first run traces, exports and
compiles) and warm (later runs: exported programs, the compile cache and the gait memo).

    python benchmarks/cli.py [--repeat 3] [--commands gait walk push]

Each command gets its own fresh cache folder (BTSLIP_CACHE), runs once cold and `repeat` times
warm; the warm figure is the median. Beside them, the time of `python -c "import btslip_jax"`
(the floor of any command) and whether every warm output equals the cold one. Goals (issue
"Beyond one machine"): warm gait < 3 s, warm walk < 4 s on 2 cores. Prints and saves
benchmarks/results/cli_<host>.json.
"""

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

COMMANDS = {
    "gait": ["gait", "--model", "fmch", "--json"],
    "walk": ["walk", "--model", "fmch", "--phi", "85", "--phid", "-20", "--json"],
    "push": ["push", "--model", "fmch", "--json"],
}
GOALS = {"gait": 3.0, "walk": 4.0}


def timed(argv, env):
    """(seconds, stdout) of one process."""
    t = time.perf_counter()
    p = subprocess.run(argv, env=env, capture_output=True, text=True, timeout=1800)
    s = time.perf_counter() - t
    if p.returncode != 0:
        raise RuntimeError(f"{' '.join(argv)} failed ({p.returncode}): {p.stderr[-2000:]}")
    return s, p.stdout


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeat", type=int, default=3, help="warm runs per command (default 3)")
    ap.add_argument("--commands", nargs="+", choices=tuple(COMMANDS), default=list(COMMANDS))
    args = ap.parse_args()
    base = {k: v for k, v in os.environ.items()
            if k not in ("BTSLIP_CACHE", "BTSLIP_EXPORT_DIR", "BTSLIP_RESULTS_DIR")}
    btslip = [sys.executable, "-m", "btslip_jax.app.cli"]
    imports = [timed([sys.executable, "-c", "import btslip_jax"], base)[0] for _ in range(3)]
    res = {"host": platform.node(), "cores": os.cpu_count(),
           "import_s": statistics.median(imports), "commands": {}}
    print(f"import btslip_jax: {res['import_s']:.2f} s (median of 3)")
    for name in args.commands:
        with tempfile.TemporaryDirectory() as cache:
            env = {**base, "BTSLIP_CACHE": cache}
            cold, out = timed(btslip + COMMANDS[name], env)
            warm = [timed(btslip + COMMANDS[name], env) for _ in range(args.repeat)]
        same = all(json.loads(o) == json.loads(out) for _, o in warm)
        w = statistics.median(s for s, _ in warm)
        goal = GOALS.get(name)
        res["commands"][name] = {"argv": COMMANDS[name], "cold_s": cold, "warm_s": w,
                                 "warm_all_s": [s for s, _ in warm], "identical_output": same,
                                 "goal_s": goal, "meets_goal": None if goal is None else w < goal}
        verdict = "" if goal is None else f" (goal < {goal:g} s: {'met' if w < goal else 'MISSED'})"
        print(f"btslip {' '.join(COMMANDS[name])}: cold {cold:.1f} s, warm {w:.2f} s"
              f"{verdict}, warm output identical to cold: {same}", flush=True)
    out = Path(__file__).parent / "results" / f"cli_{platform.node()}.json"
    out.parent.mkdir(exist_ok=True)
    out.write_text(json.dumps(res, indent=2))
    print(f"saved {out}")


if __name__ == "__main__":
    main()

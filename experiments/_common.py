"""Shared by the experiment scripts: run selected experiments of `btslip reproduce` into
experiments/results/<preset>/ (cached by parameters) and rebuild their figures."""

import argparse
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent


def run(experiments, description):
    ap = argparse.ArgumentParser(description=description)
    ap.add_argument("--preset", choices=("quick", "paper"), default="paper")
    ap.add_argument("--out", default=None, help="output dir (default experiments/results/PRESET)")
    args = ap.parse_args()
    from btslip_jax.app.reproduce import reproduce

    out = Path(args.out or HERE / "results" / args.preset)
    path, timings = reproduce(out, args.preset, only=experiments)
    print(f"figures and report: {path}; wall times (s): {timings}", file=sys.stderr)
    return out

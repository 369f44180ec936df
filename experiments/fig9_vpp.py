"""Fig. 9: the virtual pivot point of FMCH, nmF and adaptive nmF at their steady gaits.

Finds each gait, fits the VPP of one stride (btslip_jax.analysis.pivot), prints point / height /
spread,
saves experiments/results/vpp.json and experiments/results/fig9_vpp.png.
Run: python experiments/fig9_vpp.py (a few minutes on 2 CPU cores, most of it compilation).
"""

import json
import time
from pathlib import Path

import numpy as np

import btslip_jax as bj
from btslip_jax.analysis.adaptive import with_lqr
from btslip_jax.analysis.gait import find_gait
from btslip_jax.analysis.pivot import vpp
from btslip_jax.app.figures import fig9_vpp

RESULTS = Path(__file__).resolve().parent / "results"
NMF_S0 = [1.0237, 1.0901, 0.001, 1.5716, 0.0303]
SAMPLES = 60


def summary(v, gait):
    return {
        "point_m": v.point.tolist(),
        "height_above_com_m": v.height,
        "spread_rms_m": v.spread,
        "max_dist_m": v.max_dist,
        "leg_point_m": v.leg_point.tolist(),
        "leg_spread_rms_m": v.leg_spread,
        "n_lines": len(v.t),
        "gait_S": np.asarray(gait.S).tolist(),
        "gait_speed_m_s": gait.speed,
    }


def main():
    RESULTS.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    g_fmch = find_gait(bj.fmch())
    nmf = bj.nmf()
    g_nmf = find_gait(nmf, S0=NMF_S0)
    adaptive, g_ad, _, _ = with_lqr(nmf, g_nmf)
    models = {"FMCH": (bj.fmch(), g_fmch), "nmF": (nmf, g_nmf),
              "adaptive nmF": (adaptive, g_ad)}
    results, out = {}, {}
    for name, (model, gait) in models.items():
        v = vpp(model, gait, SAMPLES)
        vu = vpp(model, gait, SAMPLES, weighted=False)
        results[name] = v
        out[name] = summary(v, gait)
        out[name]["unweighted"] = {"point_m": vu.point.tolist(), "spread_rms_m": vu.spread,
                                   "max_dist_m": vu.max_dist}
        print(f"{name:13s} point = ({v.point[0] * 100:+.3f}, {v.point[1] * 100:+.3f}) cm, "
              f"height = {v.height * 100:.2f} cm, spread = {v.spread * 1000:.3g} mm, "
              f"max = {v.max_dist * 1000:.3g} mm | per-leg fit: height "
              f"{v.leg_point[1] * 100:.2f} cm, spread {v.leg_spread * 1000:.3g} mm | "
              f"unweighted: height {vu.height * 100:.2f} cm, spread {vu.spread * 1000:.3g} mm")
    meta = {
        "frame": "trunk frame: origin CoM, axes rotated by -(phi - pi/2) so the trunk axis is +y'",
        "fit": "least-squares intersection of total-GRF lines (through the foot / CoP), "
               "weights dt * |GRF| (trapezoid time weights); samples with |GRF| < 5% m g dropped",
        "samples_per_phase": SAMPLES,
        "runtime_s": round(time.time() - t0, 1),
    }
    (RESULTS / "vpp.json").write_text(json.dumps({"meta": meta, **out}, indent=2))
    fig9_vpp(results, RESULTS / "fig9_vpp.png")
    print(f"saved {RESULTS / 'vpp.json'} and {RESULTS / 'fig9_vpp.png'} "
          f"({time.time() - t0:.0f} s)")


if __name__ == "__main__":
    main()

"""The claims table: each result claim of the paper (§2.2-4), the metric that reads it off the
raw results, the threshold of its verdict, our number and the verdict.

Every threshold is named once, in THRESHOLDS; `claims(raw, thresholds)` builds the rows from
raw result files alone (no simulation), so a test can move one number across its threshold
and watch the row flip.
"""

import math
from typing import NamedTuple

import numpy as np

from btslip_jax.constants import RULES

THRESHOLDS = {
    "humps": 2,  # local maxima per stride (CoM height, one leg's GRF_y), at least
    "com_excursion_cm": (3.5, 6.5),  # "about 5 cm"
    "torque_corr": 0.8,  # correlation of the nmF torque with the FMCH law, at least
    "duty_factor": 0.6,  # "larger than human walking"
    "nmf_settle_s": 2.0,  # "under about 2 s"
    "adaptive_settle_ratio": 1.25,  # "about as fast": adaptive settles within 1.25x nmF's time
    "gain_return_rtol": 0.05,  # last stride's gains within 5 % of the steady gains
    "basin_ratio": (1.5, 3.0),  # "about twice"
    "energy_strides": 8,  # the recovery window of the energy claims: strides from the push
}
"""The verdict thresholds of the claims, by name."""

class Row(NamedTuple):
    """One claim: section, claim, the paper's statement, the metric read, ours, verdict."""

    section: str
    claim: str
    paper: str
    metric: str
    ours: str
    verdict: str


def _f(x, fmt=".2f"):
    x = float(x)
    return "n/a" if math.isnan(x) else format(x, fmt)


def humps(t, y):
    """Interior local maxima of a sampled curve y(t), each sample time counted once (the dense
    output repeats the samples at phase boundaries)."""
    t, y = np.asarray(t, float), np.asarray(y, float)
    _, first = np.unique(t, return_index=True)
    y = y[np.sort(first)]
    return int(np.sum((y[1:-1] > y[:-2]) & (y[1:-1] >= y[2:])))


def recovery(r):
    """The push outcome in words."""
    if bool(r["fell"]):
        return f"falls {_f(r['fall_time'], '.1f')} s after the push ({r['cause']})"
    if bool(r["recovered"]):
        return f"recovers, settles in {_f(r['settle_time'], '.1f')} s"
    return "walks on, still outside the steady band at the end"


def after(r, key):
    """Mean of a per-stride series over the strides from the pushed one on."""
    v = np.asarray(r[key])
    k = int(r["push_stride"]) - 1
    return float(np.mean(v[k:])) if len(v) > k else math.nan


def excess_energy(r, strides=None):
    """Hip energy above the steady baseline (mean of the strides before the push), summed
    over `strides` strides from the pushed one (None: to the end of the walk), J."""
    v = np.asarray(r["energy"], float)
    k = int(r["push_stride"]) - 1
    end = len(v) if strides is None else k + strides
    return float(np.sum(v[k:end] - np.mean(v[:k]))) if len(v) > k > 0 else math.nan


def settle(r):
    return float(r["settle_time"]) if bool(r["recovered"]) else math.inf


def centroid(b):
    """Mean (phi deg, phid deg/s) of the stable cells."""
    s = np.asarray(b["stable"], bool)
    if not s.any():
        return (math.nan, math.nan)
    P, PD = np.meshgrid(b["phi_deg"], b["phid_deg_s"], indexing="ij")
    return float(P[s].mean()), float(PD[s].mean())


def _gaits(g, th, row):
    h = {n: humps(g[n]["pct"], g[n]["dy"]) for n in ("fmch", "nmf")}
    row("3.1", "double-humped CoM vertical path over a stride", "both models",
        f"local maxima of the CoM height over one stride (>= {th['humps']})",
        f"FMCH {h['fmch']}, nmF {h['nmf']}", min(h.values()) >= th["humps"])
    lo, hi = th["com_excursion_cm"]
    ex = {n: 100 * float(g[n]["com_excursion"]) for n in ("fmch", "nmf")}
    row("3.1", "CoM vertical displacement about 5 cm", "~5 cm",
        f"max - min CoM height over a step, cm (in [{lo}, {hi}])",
        f"FMCH {ex['fmch']:.1f}, nmF {ex['nmf']:.1f}", all(lo <= e <= hi for e in ex.values()))
    t = g["torque"]
    fit = f", least-squares FMCH G = {_f(t['G_fit'], '.3f')} m/rad" if "G_fit" in t else ""
    row("3.1/4", "nmF realizes the FMCH hip torque (same pattern)", "same profile",
        f"correlation of the nmF torque with G F_s (pi - phi_h), G = 0.26 "
        f"(>= {th['torque_corr']})",
        f"{_f(t['corr'])}, RMS difference {_f(t['rms'], '.1f')} N m{fit}",
        float(t["corr"]) >= th["torque_corr"])
    gy = {n: humps(g[n]["pct"], g[n]["grf_y_bw"]) for n in ("fmch", "nmf")}
    row("3.1", "vertical GRF double-humped, comparable to human", "M-shaped",
        f"local maxima of one leg's GRF_y over its stance (>= {th['humps']})",
        f"FMCH {gy['fmch']}, nmF {gy['nmf']}", min(gy.values()) >= th["humps"])
    df = {n: float(g[n]["duty_factor"]) for n in ("fmch", "nmf")}
    row("4", "duty factor larger than human walking (~0.6)", "larger than human",
        f"stance time / stride time (> {th['duty_factor']})",
        f"FMCH {df['fmch']:.2f}, nmF {df['nmf']:.2f}", min(df.values()) > th["duty_factor"])
    mu = np.asarray(g["nmf"]["multipliers"])
    row("2.2", "nmF walks stably at ~1 m/s", "stable gait",
        "Floquet multipliers other than the speed mode inside the unit circle",
        f"speed {float(g['nmf']['speed']):.3f} m/s, |multipliers| {np.round(mu, 3).tolist()}",
        bool(np.all(mu[1:] < 1)))


def _push(p, th, row):
    pf = p["preflex"]
    row("3.2", "preflex falls after the push", "falls after ~7 s",
        "fall within the walk (>= 50 steps after the push)", recovery(pf), bool(pf["fell"]))
    row("3.2", "FMCH recovers, with large trunk oscillations", "recovers, large oscillation",
        "no fall, and mean trunk range per stride after the push above nmF's",
        f"{recovery(p['fmch'])}; {after(p['fmch'], 'phi_range'):.1f} vs nmF "
        f"{after(p['nmf'], 'phi_range'):.1f} deg",
        not bool(p["fmch"]["fell"])
        and after(p["fmch"], "phi_range") > after(p["nmf"], "phi_range"))
    row("3.2", "nmF returns to its pattern in under ~2 s", "< 2 s",
        f"settle time into the steady band (< {th['nmf_settle_s']} s)", recovery(p["nmf"]),
        settle(p["nmf"]) < th["nmf_settle_s"])
    ratio = th["adaptive_settle_ratio"]
    row("3.2", "adaptive nmF settles about as fast, with smaller oscillation",
        "similar settling, less oscillation",
        f"settle time <= {ratio} x nmF's and mean trunk range <= nmF's",
        f"{recovery(p['adaptive'])}; range {after(p['adaptive'], 'phi_range'):.2f} vs nmF "
        f"{after(p['nmf'], 'phi_range'):.2f} deg",
        settle(p["adaptive"]) <= ratio * settle(p["nmf"])
        and after(p["adaptive"], "phi_range") <= after(p["nmf"], "phi_range"))
    gains = np.asarray(p["adaptive"]["gains"])
    rtol = th["gain_return_rtol"]
    row("3.2", "adapted gains return to their previous values", "settle back",
        f"last stride's gains within {100 * rtol:.0f} % of the first",
        f"first {np.round(gains[0], 3).tolist()}, last {np.round(gains[-1], 3).tolist()}",
        bool(np.allclose(gains[-1], gains[0], rtol=rtol)))
    names = [n for n in ("fmch", "fmch_fit", "nmf", "adaptive") if n in p]
    w = th["energy_strides"]
    e = {n: excess_energy(p[n], w) for n in names}
    label = {"fmch": "FMCH", "fmch_fit": "FMCH (fitted G)", "nmf": "nmF", "adaptive": "adaptive"}
    row("3.2", "hip energy in recovery: nmF < FMCH, adaptive lower again",
        "FMCH > nmF > adaptive",
        f"hip energy (eq. 3.1) above the steady baseline over the {w} strides from the push "
        "(in brackets: to the end of the walk)",
        ", ".join(f"{label[n]} {e[n]:.1f} J ({excess_energy(p[n]):.1f} J)" for n in names),
        e["fmch"] > e["nmf"] > e["adaptive"])


def _qr(q, th, row):
    st = {n: settle(q[n]) for n in q}
    pk = {n: float(np.max(q[n]["peak_power"][int(q[n]["push_stride"]) - 1:])) for n in q}
    en = {n: excess_energy(q[n], th["energy_strides"]) for n in q}
    osc = {n: after(q[n], "phi_range") for n in q}
    row("3.3", "Q = 100 I regulates fastest", "fastest", "settle time after the push",
        ", ".join(f"{n} {recovery(q[n])}" for n in q), st["Q100"] <= min(st.values()))
    row("3.3", "Q = 100 I has the highest peak power and energy", "highest",
        f"peak hip power after the push; hip energy above the baseline over "
        f"{th['energy_strides']} strides",
        ", ".join(f"{n} {pk[n]:.0f} W / {en[n]:.1f} J" for n in q),
        pk["Q100"] >= max(pk.values()) and en["Q100"] >= max(en.values()))
    row("3.3", "R = 100 I: least effort, largest oscillation", "lowest effort, largest osc.",
        f"hip energy above the baseline over {th['energy_strides']} strides; mean trunk range "
        "after the push",
        ", ".join(f"{n} {en[n]:.1f} J, range {osc[n]:.2f} deg" for n in q),
        en["R100"] <= min(en.values()) and osc["R100"] >= max(osc.values()))


def _basin(b, th, row):
    a = {n: float(b[n]["area"]) for n in ("fmch", "nmf", "adaptive")}
    lo, hi = th["basin_ratio"]
    by_rule = {n: b[n].get("area_by_rule", {}) for n in ("fmch", "nmf")}
    ratios = {r: float(by_rule["nmf"][r]) / max(float(by_rule["fmch"][r]), 1e-9)
              for r in RULES if r in by_rule["nmf"] and r in by_rule["fmch"]}
    extra = "; ".join(f"{r}: {x:.2f}" for r, x in ratios.items())
    ratio = a["nmf"] / max(a["fmch"], 1e-9)
    row("3.4", "nmF basin about twice the FMCH basin", "ratio ~2",
        f"stable area nmF / FMCH, rule settled (in [{lo}, {hi}])",
        f"areas FMCH {a['fmch']:.0f}, nmF {a['nmf']:.0f} deg^2/s: ratio {ratio:.2f}"
        + (f" (by rule {extra})" if extra else ""), lo <= ratio <= hi)
    row("3.4", "adaptive nmF has the largest basin", "largest", "stable area, rule settled",
        f"adaptive {a['adaptive']:.0f} deg^2/s", a["adaptive"] >= max(a.values()))
    cen = {n: centroid(b[n]) for n in ("fmch", "nmf", "adaptive")}
    row("3.4", "basin expands towards bottom-right (larger phi, lower phid)",
        "shift to bottom-right", "centroid of the stable cells, adaptive against FMCH",
        "; ".join(f"{n} ({c[0]:.1f} deg, {c[1]:.0f} deg/s)" for n, c in cen.items()),
        cen["adaptive"][0] >= cen["fmch"][0] and cen["adaptive"][1] <= cen["fmch"][1])


def _vpp(v, th, row):
    row("4", "GRFs intersect at a virtual pivot point above the CoM (all three models)",
        "VPP above CoM", "least-squares intersection of the total-GRF lines, trunk frame",
        "; ".join(f"{n} {100 * float(v[n]['height']):.1f} cm above, spread "
                  f"{100 * float(v[n]['spread']):.1f} cm" for n in v),
        all(float(v[n]["height"]) > 0 for n in v))


READERS = {"gaits": _gaits, "push": _push, "qr": _qr, "basin": _basin, "vpp": _vpp}


def claims(results, thresholds=None):
    """Rows for every result claim, from `results`: dict experiment name -> raw result (the
    experiments present; missing ones give no rows). thresholds: THRESHOLDS with overrides."""
    th = {**THRESHOLDS, **(thresholds or {})}
    rows = []

    def row(sec, claim, paper, metric, ours, ok):
        rows.append(Row(sec, claim, paper, metric, ours, "agree" if ok else "differ"))

    for name, read in READERS.items():
        if results.get(name):
            read(results[name], th, row)
    return rows

"""The reproduction report: figures and a claims table rebuilt from raw result files alone."""

import json
import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from btslip_jax.app import figures
from btslip_jax.app.results import load_raw

FIGURES = {
    "fig4_gait.png": "Fig. 4: one stride of FMCH and nmF at their gaits",
    "fig4b_torque_nmf_vs_fmch.png": "nmF hip torque against the FMCH law on the same motion",
    "fig5_push.png": "Fig. 5: push recovery (phid := -50 deg/s at the touchdown of stride 4)",
    "fig6_phase.png": "Fig. 6: phase portraits after the push",
    "fig7_qr.png": "Fig. 7: adaptive nmF for three LQR weightings",
    "fig8_basin.png": "Fig. 8: basins of attraction (rule `settled`)",
    "fig9_vpp.png": "Fig. 9: GRFs in the trunk frame and the virtual pivot point",
}


def _load(raw, name):
    return load_raw(raw, name) if (raw / f"{name}.npz").exists() else None


def _f(x, fmt=".2f"):
    x = float(x)
    return "n/a" if math.isnan(x) else format(x, fmt)


def _humps(y):
    """Number of interior local maxima of a sampled curve."""
    y = np.asarray(y)
    return int(np.sum((y[1:-1] > y[:-2]) & (y[1:-1] >= y[2:])))


def _recovery(r):
    if bool(r["fell"]):
        return f"falls {_f(r['fall_time'], '.1f')} s after the push ({r['cause']})"
    if bool(r["recovered"]):
        return f"recovers, settles in {_f(r['settle_time'], '.1f')} s"
    return "walks on, still outside the steady band at the end"


def _after(r, key):
    """Mean of a per-stride series over the strides after the push."""
    v = np.asarray(r[key])
    k = int(r["push_stride"]) - 1
    return float(np.mean(v[k:])) if len(v) > k else math.nan


def claims(raw):
    """Rows (section, claim, paper, ours, verdict) for every result claim of §3.1-3.4 and §4."""
    g, p, q, b, v = (_load(raw, n) for n in ("gaits", "push", "qr", "basin", "vpp"))
    rows = []

    def row(sec, claim, paper, ours, ok):
        rows.append((sec, claim, paper, ours, "agree" if ok else "differ"))

    if g:
        h = {n: _humps(g[n]["dy"]) for n in ("fmch", "nmf")}
        row("3.1", "double-humped CoM vertical path over a stride", "both models",
            f"maxima per stride: FMCH {h['fmch']}, nmF {h['nmf']}",
            h["fmch"] >= 2 and h["nmf"] >= 2)
        ex = {n: 100 * float(g[n]["com_excursion"]) for n in ("fmch", "nmf")}
        row("3.1", "CoM vertical displacement about 5 cm", "~5 cm",
            f"FMCH {ex['fmch']:.1f} cm, nmF {ex['nmf']:.1f} cm",
            all(3.5 <= e <= 6.5 for e in ex.values()))
        t = g["torque"]
        row("3.1/4", "nmF realizes the FMCH hip torque (same pattern)", "same profile",
            f"correlation {_f(t['corr'])}, RMS difference {_f(t['rms'], '.1f')} N m",
            float(t["corr"]) > 0.8)
        gy = {n: _humps(g[n]["grf_y_bw"]) for n in ("fmch", "nmf")}
        row("3.1", "vertical GRF double-humped, comparable to human", "M-shaped",
            f"maxima: FMCH {gy['fmch']}, nmF {gy['nmf']}", min(gy.values()) >= 2)
        df = {n: float(g[n]["duty_factor"]) for n in ("fmch", "nmf")}
        row("4", "duty factor larger than human walking (~0.6)", "larger than human",
            f"FMCH {df['fmch']:.2f}, nmF {df['nmf']:.2f}", min(df.values()) > 0.6)
        mu = np.asarray(g["nmf"]["multipliers"])
        row("2.2", "nmF walks stably at ~1 m/s", "stable gait",
            f"speed {float(g['nmf']['speed']):.3f} m/s, multipliers {np.round(mu, 3).tolist()}",
            bool(np.all(mu[1:] < 1)))
    if p:
        row("3.2", "preflex falls after the push", "falls after ~7 s", _recovery(p["preflex"]),
            bool(p["preflex"]["fell"]))
        row("3.2", "FMCH recovers, with large trunk oscillations", "recovers, large oscillation",
            f"{_recovery(p['fmch'])}; mean trunk range after push "
            f"{_after(p['fmch'], 'phi_range'):.1f} deg",
            not bool(p["fmch"]["fell"]) and _after(p["fmch"], "phi_range")
            > _after(p["nmf"], "phi_range"))
        row("3.2", "nmF returns to its pattern in under ~2 s", "< 2 s", _recovery(p["nmf"]),
            bool(p["nmf"]["recovered"]) and float(p["nmf"]["settle_time"]) < 2.5)
        row("3.2", "adaptive nmF settles about as fast, with smaller oscillation",
            "similar settling, less oscillation",
            f"{_recovery(p['adaptive'])}; mean range {_after(p['adaptive'], 'phi_range'):.2f}"
            f" vs nmF {_after(p['nmf'], 'phi_range'):.2f} deg",
            bool(p["adaptive"]["recovered"])
            and _after(p["adaptive"], "phi_range") <= _after(p["nmf"], "phi_range"))
        gains = np.asarray(p["adaptive"]["gains"])
        row("3.2", "adapted gains return to their previous values", "settle back",
            f"first {np.round(gains[0], 3).tolist()}, last {np.round(gains[-1], 3).tolist()}",
            bool(np.allclose(gains[-1], gains[0], rtol=0.05)))
        e = {n: _after(p[n], "energy") for n in ("fmch", "nmf", "adaptive")}
        row("3.2", "hip energy per stride in recovery: nmF < FMCH, adaptive lower again",
            "FMCH > nmF > adaptive",
            f"FMCH {e['fmch']:.1f}, nmF {e['nmf']:.1f}, adaptive {e['adaptive']:.1f} J",
            e["fmch"] > e["nmf"] > e["adaptive"])
    if q:
        st = {n: float(q[n]["settle_time"]) for n in q}
        pk = {n: float(np.max(q[n]["peak_power"][int(q[n]["push_stride"]) - 1:])) for n in q}
        en = {n: _after(q[n], "energy") for n in q}
        osc = {n: _after(q[n], "phi_range") for n in q}
        row("3.3", "Q = 100 I regulates fastest", "fastest",
            ", ".join(f"{n} {_f(st[n], '.1f')} s" for n in q),
            st["Q100"] <= min(st.values()))
        row("3.3", "Q = 100 I has the highest peak power and energy", "highest",
            ", ".join(f"{n} {pk[n]:.0f} W / {en[n]:.1f} J" for n in q),
            pk["Q100"] >= max(pk.values()) and en["Q100"] >= max(en.values()))
        row("3.3", "R = 100 I: least effort, largest oscillation", "lowest effort, largest osc.",
            ", ".join(f"{n} {en[n]:.1f} J, range {osc[n]:.2f} deg" for n in q),
            en["R100"] <= min(en.values()) and osc["R100"] >= max(osc.values()))
    if b:
        a = {n: float(b[n]["area"]) for n in b}
        row("3.4", "nmF basin about twice the FMCH basin", "ratio ~2",
            f"areas FMCH {a['fmch']:.0f}, nmF {a['nmf']:.0f} deg^2/s: ratio "
            f"{a['nmf'] / max(a['fmch'], 1e-9):.2f}", 1.5 <= a["nmf"] / max(a["fmch"], 1e-9) <= 3)
        row("3.4", "adaptive nmF has the largest basin", "largest",
            f"adaptive {a['adaptive']:.0f} deg^2/s", a["adaptive"] >= max(a.values()))
        cen = {n: _centroid(b[n]) for n in b}
        row("3.4", "basin expands towards bottom-right (larger phi, lower phid)",
            "shift to bottom-right",
            "; ".join(f"{n} centroid ({c[0]:.1f} deg, {c[1]:.0f} deg/s)" for n, c in cen.items()),
            cen["adaptive"][0] >= cen["fmch"][0] and cen["adaptive"][1] <= cen["fmch"][1])
    if v:
        ok = all(float(v[n]["height"]) > 0 for n in v)
        row("4", "GRFs intersect at a virtual pivot point above the CoM (all three models)",
            "VPP above CoM",
            "; ".join(f"{n} {100 * float(v[n]['height']):.1f} cm above, spread "
                      f"{100 * float(v[n]['spread']):.1f} cm" for n in v), ok)
    return rows


def _centroid(b):
    s = np.asarray(b["stable"], bool)
    if not s.any():
        return (math.nan, math.nan)
    P, PD = np.meshgrid(b["phi_deg"], b["phid_deg_s"], indexing="ij")
    return float(P[s].mean()), float(PD[s].mean())


def make_figures(out, raw):
    """Every figure whose raw data exists; returns the list of PNG names written."""
    made = []
    g, p, q, b, v = (_load(raw, n) for n in ("gaits", "push", "qr", "basin", "vpp"))
    if g:
        figures.fig4_gait({n: g[n] for n in ("fmch", "nmf")}, out / "fig4_gait.png")
        figures.fig_torque(g["torque"], out / "fig4b_torque_nmf_vs_fmch.png")
        made += ["fig4_gait.png", "fig4b_torque_nmf_vs_fmch.png"]
    if p:
        figures.fig5_push(p, out / "fig5_push.png")
        figures.fig6_phase(p, out / "fig6_phase.png")
        made += ["fig5_push.png", "fig6_phase.png"]
    if q:
        figures.fig7_qr(q, out / "fig7_qr.png")
        made.append("fig7_qr.png")
    if b:
        figures.fig8_basin(b, out / "fig8_basin.png")
        made.append("fig8_basin.png")
    if v:
        fits = {n: SimpleNamespace(**{k: np.asarray(x) for k, x in d.items()})
                for n, d in v.items()}
        figures.fig9_vpp(fits, out / "fig9_vpp.png")
        made.append("fig9_vpp.png")
    return made


def report(out):
    """Write out/report.md and its figures from out/raw; returns the report's path."""
    out = Path(out)
    raw = out / "raw"
    if not raw.is_dir():
        raise FileNotFoundError(f"no raw results under {raw}: run `btslip reproduce` first")
    made = make_figures(out, raw)
    metas = {f.stem: json.loads(f.read_text()) for f in sorted(raw.glob("*.json"))}
    presets = sorted({m.get("preset", "?") for m in metas.values()})
    lines = ["# btslip-jax: reproduction of Davoodi et al. 2019 (R. Soc. open sci. 6:181911)",
             "", f"Preset: {', '.join(presets)}. "]
    if "quick" in presets:
        lines.append("The quick preset uses the coarse basin grid (16 x 21 cells instead of "
                     "61 x 62) and 12 strides of push recovery instead of 20.")
    lines += ["", "## Claims", "", "| § | claim | paper | ours | verdict |",
              "|---|---|---|---|---|"]
    lines += [f"| {' | '.join(r)} |" for r in claims(raw)]
    lines += ["", "## Figures", ""]
    for name in made:
        lines += [f"### {FIGURES[name]}", "", f"![{name}]({name})", ""]
    lines += ["## Run", "", "| experiment | wall time (s) | parameters |", "|---|---|---|"]
    lines += [f"| {k} | {m.get('wall_s', float('nan')):.0f} | `{json.dumps(m.get('cfg'))}` |"
              for k, m in metas.items()]
    path = out / "report.md"
    path.write_text("\n".join(lines) + "\n")
    return path

"""The reproduction report: figures and a claims table rebuilt from raw result files alone."""

import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from btslip_jax.app import figures
from btslip_jax.app.claims import READERS, claims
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


def load_results(raw):
    """dict experiment name -> raw result, for the experiments whose files exist in raw."""
    return {n: r for n in READERS if (r := _load(Path(raw), n)) is not None}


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
                     "61 x 62).")
    lines += ["", "## Claims", "", "Each row names the metric it reads and its threshold "
              "(btslip_jax/app/claims.py); docs/model.md explains every row that differs.", "",
              "| § | claim | paper | metric | ours | verdict |", "|---|---|---|---|---|---|"]
    lines += [f"| {' | '.join(r)} |" for r in claims(load_results(raw))]
    lines += ["", "## Figures", ""]
    for name in made:
        lines += [f"### {FIGURES[name]}", "", f"![{name}]({name})", ""]
    lines += ["## Run", "", "| experiment | wall time (s) | parameters |", "|---|---|---|"]
    lines += [f"| {k} | {m.get('wall_s', float('nan')):.0f} | `{json.dumps(m.get('cfg'))}` |"
              for k, m in metas.items()]
    path = out / "report.md"
    path.write_text("\n".join(lines) + "\n")
    return path

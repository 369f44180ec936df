"""Figures of the paper (Figs. 4-9) from raw experiment results (dicts of numpy arrays).

Each function takes the raw results of one experiment (btslip_jax.app.reproduce) and a PNG path.
matplotlib is imported inside the functions (Agg backend), so the library runs without it.
"""

import numpy as np

STYLE = {
    "fmch": dict(color="k", marker="*", markevery=12, label="FMCH"),
    "fmch_fit": dict(color="0.5", ls="-.", label="FMCH, G fitted to nmF"),
    "nmf": dict(color="tab:blue", ls="--", label="nmF"),
    "adaptive": dict(color="tab:red", label="adaptive nmF"),
    "preflex": dict(color="tab:green", ls=":", label="preflex"),
    "Q100": dict(color="tab:purple", label="Q = 100 I, R = I"),
    "QR1": dict(color="tab:red", ls="--", label="Q = R = I"),
    "R100": dict(color="tab:orange", ls=":", label="Q = I, R = 100 I"),
}


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path):
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    _plt().close(fig)
    return path


def fig4_gait(gaits, path):
    """Fig. 4: one stride of one leg, touchdown (0 %) to its next touchdown (100 %): CoM
    vertical displacement, that leg's hip torque / BW and its horizontal and vertical GRF /
    BW; its take-off marked by dots."""
    plt = _plt()
    fig, ax = plt.subplots(2, 2, figsize=(10, 7))
    for name, g in gaits.items():
        st = STYLE[name]
        pct = g["pct"]
        series = [g["dy"] * 100, g["tau_bw"], g["grf_x_bw"], g["grf_y_bw"]]
        for a, y in zip(ax.flat, series, strict=True):
            a.plot(pct, y, **st)
            i = int(np.argmin(np.abs(pct - g["toe_off_pct"])))
            a.plot(pct[i], y[i], "o", color=st["color"], ms=7)
    titles = ["(a) CoM vertical displacement from touchdown (cm)",
              "(b) hip torque of the leg / BW (m)", "(c) horizontal GRF of the leg / BW",
              "(d) vertical GRF of the leg / BW"]
    for a, t in zip(ax.flat, titles, strict=True):
        a.set_title(t, fontsize=10)
        a.set_xlabel("stride (%)")
        a.grid(alpha=0.3)
    ax[0, 0].legend()
    return _save(fig, path)


def fig5_push(push, path):
    """Fig. 5: trunk angle and rate after the push, gains and hip energy per stride."""
    plt = _plt()
    fig, ax = plt.subplots(2, 2, figsize=(11, 7))
    for name, r in push.items():
        st = {k: v for k, v in STYLE[name].items() if k != "markevery"} | {"marker": None}
        ax[0, 0].plot(r["t"], r["phi"], **st)
        ax[0, 1].plot(r["t"], r["phid"], **st)
        n = np.arange(1, len(r["energy"]) + 1)
        ax[1, 1].plot(n, r["energy"], marker="o", ms=3, **{k: v for k, v in st.items()
                                                           if k != "marker"})
        if name in ("nmf", "adaptive"):
            g = r["gains"]
            ax[1, 0].plot(n[: len(g)], g[:, 0], marker="s", ms=3, color=st["color"],
                          label=f"HAM ({st['label']})")
            ax[1, 0].plot(n[: len(g)], g[:, 1], marker="^", ms=3, color=st["color"], ls=":",
                          label=f"RF ({st['label']})")
    for a in ax[0]:
        a.axvline(next(iter(push.values()))["t_push"], color="gray", lw=0.8)
        a.set_xlabel("time (s)")
    ax[0, 0].set_ylabel("trunk angle (deg)")
    ax[0, 1].set_ylabel("trunk rate (deg/s)")
    ax[1, 0].set_ylabel("reflex gain (x F_max)")
    ax[1, 1].set_ylabel("hip energy per stride (J)")
    for a in ax[1]:
        a.set_xlabel("stride")
    for a in ax.flat:
        a.grid(alpha=0.3)
        a.legend(fontsize=7)
    return _save(fig, path)


def fig6_phase(push, path):
    """Fig. 6: phase portraits (phi, phid) after the push."""
    plt = _plt()
    names = [n for n in ("fmch", "nmf", "adaptive") if n in push]
    fig, ax = plt.subplots(1, len(names), figsize=(4.2 * len(names), 4), sharex=True,
                           sharey=True, squeeze=False)
    for a, name in zip(ax[0], names, strict=True):
        r = push[name]
        after = r["t"] >= r["t_push"]
        a.plot(r["phi"][after], r["phid"][after], color=STYLE[name]["color"], lw=0.8)
        a.plot(r["phi"][~after], r["phid"][~after], color="gray", lw=2, label="before push")
        a.set_title(STYLE[name]["label"])
        a.set_xlabel("trunk angle (deg)")
        a.grid(alpha=0.3)
    ax[0, 0].set_ylabel("trunk rate (deg/s)")
    ax[0, 0].legend(fontsize=8)
    return _save(fig, path)


def fig7_qr(qr, path):
    """Fig. 7: adaptive nmF with three (Q, R), one row per scaling of S and U (`qr`: scaling
    -> case -> push result): trunk angle and rate, peak power and energy per stride."""
    plt = _plt()
    fig, ax = plt.subplots(len(qr), 4, figsize=(18, 3.6 * len(qr)), squeeze=False)
    labels = [("time (s)", "trunk angle (deg)"), ("time (s)", "trunk rate (deg/s)"),
              ("stride", "peak hip power (W)"), ("stride", "hip energy per stride (J)")]
    for row, (scaling, cases) in zip(ax, qr.items(), strict=True):
        for name, r in cases.items():
            st = {k: v for k, v in STYLE[name].items() if k != "markevery"}
            row[0].plot(r["t"], r["phi"], **st)
            row[1].plot(r["t"], r["phid"], **st)
            n = np.arange(1, len(r["energy"]) + 1)
            row[2].plot(n, r["peak_power"], marker="o", ms=3, **st)
            row[3].plot(n, r["energy"], marker="o", ms=3, **st)
        for a, (x, y) in zip(row, labels, strict=True):
            a.set_xlabel(x)
            a.set_ylabel(y)
            a.grid(alpha=0.3)
            a.legend(fontsize=7)
        row[0].set_title(f"S, U in {scaling} units", fontsize=9, loc="left")
    return _save(fig, path)


def fig8_basin(basins, path):
    """Fig. 8: basins of attraction side by side (stable cells filled)."""
    plt = _plt()
    names = list(basins)
    fig, ax = plt.subplots(1, len(names), figsize=(4.2 * len(names), 4), sharey=True,
                           squeeze=False)
    for a, name in zip(ax[0], names, strict=True):
        b = basins[name]
        phi, phid = b["phi_deg"], b["phid_deg_s"]
        a.pcolormesh(phi, phid, b["stable"].T.astype(float), cmap="Blues", vmin=0, vmax=1.3,
                     shading="nearest")
        a.set_title(f"{STYLE[name]['label']}: area {float(b['area']):.0f} deg$^2$/s")
        a.set_xlabel("initial trunk angle (deg)")
        a.grid(alpha=0.3)
    ax[0, 0].set_ylabel("initial trunk rate (deg/s)")
    return _save(fig, path)


def fig_torque(torque, path):
    """nmF hip torque over a stance next to the FMCH law evaluated on the same trajectory."""
    plt = _plt()
    fig, a = plt.subplots(figsize=(6, 4))
    a.plot(torque["pct"], torque["tau_nmf"], color="tab:blue", label="nmF (muscles)")
    a.plot(torque["pct"], torque["tau_fmch"], color="k", ls="--", label="FMCH law, same motion")
    a.set_xlabel("stance (%)")
    a.set_ylabel("hip torque (N m)")
    a.set_title(f"correlation {float(torque['corr']):.2f}, RMS diff "
                f"{float(torque['rms']):.1f} N m", fontsize=10)
    a.grid(alpha=0.3)
    a.legend()
    return _save(fig, path)


def _evenly(t, n):
    """Indices (unique, ascending) of the samples of sorted times t nearest to n even times."""
    t = np.asarray(t)
    if len(t) == 0:
        return np.zeros(0, int)
    grid = np.linspace(t[0], t[-1], n)
    i = np.searchsorted(t, grid).clip(1, len(t) - 1)
    i -= (grid - t[i - 1]) < (t[i] - grid)
    return np.unique(i)


def fig9_vpp(results, path, *, forces="legs", r_h=0.1, mg=80 * 9.81, arrows=24,
             titles=None):
    """Fig. 9: GRF vectors in the trunk frame, one panel per model; saves a PNG at `path`.

    results: dict name -> PivotFit (or any object with its fields, e.g. read from raw
    results). forces: "legs" draws each stance leg's GRF from its own foot (as in the paper's
    figure), "total" the total GRF from its point of application (foot or CoP; the lines the
    VPP is fitted to); single support blue, double support orange. About `arrows` vectors per
    leg (or in all), evenly spaced in time over the stride, at 1 m per body weight `mg` (N);
    faint grey lines extend the fitted total-force lines. Marks: VPP (red circle), CoM (green
    circle, the origin), hip (black square at (0, -r_h), m) and a schematic trunk outline (not
    to the model's mass distribution). titles: optional dict name -> panel title. Returns path.
    """
    plt = _plt()
    from matplotlib.patches import Circle, FancyBboxPatch

    if forces not in ("legs", "total"):
        raise ValueError(f"forces must be 'legs' or 'total', got {forces!r}")
    names = list(results)
    fig, axes = plt.subplots(1, len(names), figsize=(2.8 * len(names) + 0.5, 6.6), squeeze=False,
                             sharey=True)
    colors = ("tab:blue", "tab:orange")
    for k, (ax, name) in enumerate(zip(axes[0], names, strict=True)):
        v = results[name]
        for i in _evenly(v.t, 60):  # the fitted lines of action, extended past the VPP
            o, u = v.origins[i], v.directions[i]
            ax.plot(*np.stack([o, o + 1.55 * u]).T, color="0.55", lw=0.5, alpha=0.45, zorder=1)
        if forces == "legs":
            idx = np.concatenate([j[_evenly(v.leg_t[j], arrows)]
                                  for j in (np.flatnonzero(v.leg == leg) for leg in (0, 1))])
            origins, grf, double = v.leg_origins[idx], v.leg_grf[idx], v.leg_double[idx]
        else:
            idx = _evenly(v.t, arrows)
            origins, grf, double = v.origins[idx], v.grf[idx], v.double[idx]
        for o, f, dbl in zip(origins, grf / mg, double, strict=True):
            ax.annotate("", xy=o + f, xytext=o, zorder=3,
                        arrowprops=dict(arrowstyle="-|>", lw=1.0, mutation_scale=8,
                                        color=colors[int(dbl)], alpha=0.9, shrinkA=0,
                                        shrinkB=0))
        ax.add_patch(FancyBboxPatch((-0.11, -r_h), 0.22, 0.72, zorder=2,
                                    boxstyle="round,pad=0,rounding_size=0.05", fill=False,
                                    ec="0.2", lw=1.6))
        ax.plot(0, -r_h, "ks", ms=6, zorder=6)
        ax.add_patch(Circle((0, 0), 0.03, fc="tab:green", ec="k", zorder=7))
        ax.add_patch(Circle(tuple(v.point), 0.03, fc="tab:red", ec="k", zorder=8))
        ax.set_aspect("equal")
        ax.set_xlim(-0.4, 0.4)
        ax.set_ylim(-1.15, 0.75)
        ax.grid(alpha=0.3)
        ax.set_xlabel("x' (forward), m")
        if k == 0:
            ax.set_ylabel("y' (along the trunk), m")
        title = (titles or {}).get(name, name)
        ax.set_title(f"({chr(97 + k)}) {title}\nVPP {v.height * 100:.1f} cm above CoM\n"
                     f"spread {v.spread * 1000:.2g} mm (RMS)", fontsize=10)
    if forces == "legs":
        labels = ("leg GRF, single support", "leg GRFs, double support")
    else:
        labels = ("total GRF, single support", "total GRF, double support (from CoP)")
    handles = [plt.Line2D([], [], color=c, lw=2, label=lab)
               for c, lab in zip(colors, labels, strict=True)]
    handles += [
        plt.Line2D([], [], color="0.55", lw=1, label="fitted line of action"),
        plt.Line2D([], [], marker="o", ls="", mfc="tab:red", mec="k", ms=9, label="VPP"),
        plt.Line2D([], [], marker="o", ls="", mfc="tab:green", mec="k", ms=9, label="CoM"),
        plt.Line2D([], [], marker="s", ls="", color="k", ms=6, label="hip"),
    ]
    fig.legend(handles=handles, loc="lower center", ncol=2, frameon=False, fontsize=9,
               columnspacing=1.2, handlelength=1.6)
    fig.suptitle("GRFs in the trunk frame over one stride\n(origin CoM, y' along the trunk;"
                 " arrow length 1 m = body weight)", fontsize=10)
    fig.tight_layout(rect=(0, 0.11, 1, 1))
    fig.savefig(path, dpi=150)
    plt.close(fig)
    return path


BRANCH_Y = {"speed": ("mean walking speed (m/s)", None),
            "step_time": ("step time (s)", None),
            "xd": ("mid-stance speed xd (m/s)", 0), "y": ("mid-stance height y (m)", 1),
            "yd": ("mid-stance vertical speed yd (m/s)", 2),
            "phi": ("mid-stance trunk angle phi (deg)", 3),
            "phid": ("mid-stance trunk rate phid (deg/s)", 4)}
"""The quantities `branch_figure` can draw against the parameter: (axis label, index of the
section state S, or None for a Branch field)."""

SPECIAL_STYLE = {
    "fold": dict(marker="o", mfc="w", mec="k", ms=8, label="fold"),
    "period_doubling": dict(marker="s", mfc="tab:red", mec="k", ms=7, label="period doubling"),
    "neimark_sacker": dict(marker="D", mfc="tab:purple", mec="k", ms=7,
                           label="Neimark-Sacker"),
    "unit_multiplier": dict(marker="^", mfc="tab:orange", mec="k", ms=8,
                            label="unit multiplier"),
}
"""The marker of each special point kind (`branch.KINDS`) in `branch_figure`."""


def _branch_y(branch, y):
    """The values of `y` (`BRANCH_Y`) at the points of `branch`; angles in degrees."""
    i = BRANCH_Y[y][1]
    if i is None:
        return np.asarray(getattr(branch, y), float)
    v = np.asarray(branch.S, float)[:, i]
    return np.rad2deg(v) if y in ("phi", "phid") else v


def _special_y(branch, s, ys):
    """The value drawn at special point s: its own state component, or (speed, step time,
    which a SpecialPoint does not hold) interpolated between its neighbouring points along
    the branch's scaled unknowns."""
    i = BRANCH_Y[ys[0]][1]
    if i is not None:
        v = float(np.asarray(s.S, float)[i])
        return np.rad2deg(v) if ys[0] in ("phi", "phid") else v
    y = ys[1]
    k = int(np.clip(s.index, 0, len(y) - 1))
    if k + 1 >= len(y):
        return float(y[k])
    za, zb = np.asarray(branch.zeta[k], float), np.asarray(branch.zeta[k + 1], float)
    d = zb - za
    frac = float(np.clip((np.asarray(s.zeta, float) - za) @ d / max(d @ d, 1e-300), 0, 1))
    return float(y[k] + frac * (y[k + 1] - y[k]))


def _runs(stable):
    """(start, stop) index ranges of constant stability, each sharing its last point with
    the next run so that the drawn polyline stays connected."""
    stable = np.asarray(stable, bool)
    cuts = np.flatnonzero(stable[1:] != stable[:-1]) + 1
    edges = np.r_[0, cuts, len(stable)]
    return [(int(a), int(min(b + 1, len(stable)))) for a, b in zip(edges[:-1], edges[1:],
                                                                   strict=True)]


def branch_figure(branches, path, y="speed", *, labels=None, title=None):
    """A bifurcation diagram of one Branch or a list of them (a fan); saves a PNG at `path`.

    Top: `y` against the continued parameter, y one of `BRANCH_Y` ("speed": the mean
    walking speed, "step_time", or a section state component "xd", "y", "yd", "phi",
    "phid"; angles in degrees); stable parts solid, unstable parts dashed, special points
    marked by kind (`SPECIAL_STYLE`). Bottom: the moduli of the multipliers against the
    parameter, the unit circle's modulus 1 as a grey line. One colour per branch; labels:
    one legend label per branch (default: none for one branch, "branch 1", ... for several).
    Returns path.
    """
    plt = _plt()
    from matplotlib.lines import Line2D

    if y not in BRANCH_Y:
        raise ValueError(f"y must be one of {tuple(BRANCH_Y)}, got {y!r}")
    branches = list(branches) if isinstance(branches, list | tuple) else [branches]
    if not branches:
        raise ValueError("no branch to draw")
    if labels is None:
        labels = [None] if len(branches) == 1 else [f"branch {i + 1}"
                                                    for i in range(len(branches))]
    if len(labels) != len(branches):
        raise ValueError(f"{len(labels)} labels for {len(branches)} branches")
    params = {b.param for b in branches}
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(7, 7), sharex=True,
                                      gridspec_kw={"height_ratios": [3, 2]})
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    kinds, top_mod = [], 1.0
    for j, (b, label) in enumerate(zip(branches, labels, strict=True)):
        color = colors[j % len(colors)] if len(branches) > 1 else "k"
        if not len(b):  # a lane that did not start: nothing to draw
            continue
        p, v = np.asarray(b.p, float), _branch_y(b, y)
        for a, e in _runs(b.stable):
            top.plot(p[a:e], v[a:e], color=color, lw=1.6, ls="-" if b.stable[a] else "--")
        if label is not None:
            top.plot([], [], color=color, lw=1.6, label=label)
        for s in b.special:
            top.plot(s.p, _special_y(b, s, (y, v)), ls="", zorder=5,
                     **{k: w for k, w in SPECIAL_STYLE[s.kind].items() if k != "label"})
            kinds.append(s.kind)
        moduli = np.abs(np.asarray(b.multipliers))
        if moduli.size:
            bottom.plot(p, moduli, color=color, lw=1.0, marker=".", ms=3)
            top_mod = max(top_mod, float(moduli.max()))
    bottom.axhline(1.0, color="0.5", lw=0.8)
    bottom.set_ylim(0, min(1.05 * top_mod, 3.0) + 0.05)
    param = params.pop() if len(params) == 1 else "parameter"
    unit = " (m/s, mid-stance)" if param == "speed" else ""
    bottom.set_xlabel(f"{param}{unit}")
    bottom.set_ylabel("|multipliers|")
    top.set_ylabel(BRANCH_Y[y][0])
    handles = [Line2D([], [], color="0.3", lw=1.6, label="stable"),
               Line2D([], [], color="0.3", lw=1.6, ls="--", label="unstable")]
    handles += [Line2D([], [], ls="", **SPECIAL_STYLE[k]) for k in SPECIAL_STYLE if k in kinds]
    first = top.legend(handles=handles, fontsize=8, loc="best")
    if any(label is not None for label in labels):
        top.add_artist(first)
        top.legend(fontsize=8, loc="lower right")
    for a in (top, bottom):
        a.grid(alpha=0.3)
    if title:
        top.set_title(title, fontsize=10)
    return _save(fig, path)


def refined_basin_figure(r, path, title=None):
    """A `RefinedBasin` (`analysis.boundary.refine_basin`): stable cells filled, the walked
    cells dotted, the boundary cells in red."""
    plt = _plt()
    fig, a = plt.subplots(figsize=(5.2, 4.4))
    phi, phid = np.degrees(r.phi), np.degrees(r.phid)
    a.pcolormesh(phi, phid, r.stable.T.astype(float), cmap="Blues", vmin=0, vmax=1.3,
                 shading="nearest")
    i, j = np.nonzero(r.walked)
    a.plot(phi[i], phid[j], ",", color="0.4")
    i, j = np.nonzero(r.boundary)
    a.plot(phi[i], phid[j], ",", color="tab:red")
    a.set_title(title or f"area {r.area:.0f} deg$^2$/s, {r.walks} walks of "
                f"{r.stable.size} cells", fontsize=10)
    a.set_xlabel("initial trunk angle (deg)")
    a.set_ylabel("initial trunk rate (deg/s)")
    return _save(fig, path)


def uncertainty_figure(results, path):
    """Uncertain fraction f(eps) against eps, log-log, per model ({name: UncertaintyExponent
    or a dict with eps, f, alpha}), with the fitted slope alpha in the legend."""
    plt = _plt()
    fig, a = plt.subplots(figsize=(5.2, 4.2))
    for name, u in results.items():
        u = u if isinstance(u, dict) else u._asdict()
        style = {k: v for k, v in STYLE.get(name, {"label": name}).items() if k != "markevery"}
        label = f"{style.pop('label', name)}: alpha = {float(u['alpha']):.2f}"
        f = np.asarray(u["f"], float)
        a.loglog(u["eps"], np.where(f > 0, f, np.nan), marker="o", label=label,
                 **{k: v for k, v in style.items() if k != "marker"})
    a.set_xlabel("eps (fraction of the box's width)")
    a.set_ylabel("uncertain fraction f(eps)")
    a.grid(alpha=0.3, which="both")
    a.legend(fontsize=8)
    return _save(fig, path)


def stability_grid_figure(grid, path):
    """A `StabilityGrid` (`analysis.stability.basin_stability_grid`): basin stability as a
    heat map over its two parameters, each point labelled S and its Wilson 95 % interval
    ("no gait" where the point has none)."""
    plt = _plt()
    fig, a = plt.subplots(figsize=(1.1 * len(grid.values[1]) + 2.5,
                                   0.8 * len(grid.values[0]) + 1.8))
    top = float(np.nanmax(grid.hi)) if np.isfinite(grid.hi).any() else 1.0
    top = min(1.0, max(0.05, top))  # the colour scale spans 0 to the largest upper bound
    im = a.imshow(grid.fraction, origin="lower", cmap="viridis", vmin=0, vmax=top,
                  aspect="auto")
    for i in range(grid.fraction.shape[0]):
        for j in range(grid.fraction.shape[1]):
            label = "no gait" if np.isnan(grid.fraction[i, j]) else (
                f"{grid.fraction[i, j]:.3f}\n[{grid.lo[i, j]:.3f}, {grid.hi[i, j]:.3f}]")
            a.text(j, i, label, ha="center", va="center", fontsize=6,
                   color="w" if grid.fraction[i, j] < 0.6 * top else "k")
    a.set_xticks(range(len(grid.values[1])), [f"{v:.3g}" for v in grid.values[1]], fontsize=7)
    a.set_yticks(range(len(grid.values[0])), [f"{v:.3g}" for v in grid.values[0]], fontsize=7)
    a.set_xlabel(grid.params[1])
    a.set_ylabel(grid.params[0])
    a.set_title(f"basin stability, {grid.n} starts per point", fontsize=10)
    fig.colorbar(im, ax=a, label="S")
    return _save(fig, path)

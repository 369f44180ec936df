"""Gradient-based tuning of the nmF reflex gains (issue 7): what it buys, and at what cost.

(a) Robustness: maximize the smooth basin surrogate (btslip_jax.analysis.tune, "robustness", pushes:
    all 336 cells of the coarse grid, 12 steps) over the common scale of U = (g_HAM, g_RF)
    ("G_scale"; their ratio sets nmF's speed, and along it the surrogate misleads: see the
    tune docstring) and measure the real basin (btslip_jax.analysis.basin.basin, 50 steps,
    "settled",
    the paper's 61 x 62 grid, as in the basin issue) before and after: the area factor.
    --dynamics-basin also measures the nmF with activation dynamics at the same gains.
(b) Energy: minimize the hip energy per stride (eq. 3.1) with the stability penalty
    (max multiplier modulus <= its initial value): energy drop at equal stability.
(c) Gradient-free baseline: scipy Nelder-Mead on the same energy objective (same theta,
    same start), budget (1 + n_params) x the gradient run's evaluations (a forward-mode
    gradient of n parameters costs about n + 1 values); evaluations needed to reach the
    gradient run's final objective value, and the gradient run's evaluations to reach
    Nelder-Mead's best.

Model: quasi-static nmF (bj.nmf(dynamics=False), Table 3, ~10x cheaper to simulate than with
activation dynamics) with Sat's corners rounded (stim_smooth 1e-3, so that the multipliers'
gradients are right), default solver tolerances. Writes experiments/results/tune.json and
tune_basin.png, tune_history.png. Run: python experiments/tune_nmf.py [--quick]
(16 min on 2 CPU cores with --dynamics-basin, as for the committed results; --quick: a
few steps of each).
"""

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

RESULTS = Path(__file__).resolve().parent / "results"
DEG = math.pi / 180.0


def log(msg):
    print(msg, file=sys.stderr, flush=True)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="a few steps of each (smoke test)")
    ap.add_argument("--robust-steps", type=int, default=20)
    ap.add_argument("--robust-lr", type=float, default=5e-2)
    ap.add_argument("--robust-n-steps", type=int, default=12, help="steps of each push walk")
    ap.add_argument("--energy-steps", type=int, default=40)
    ap.add_argument("--energy-lr", type=float, default=1e-2)
    ap.add_argument("--speed-weight", type=float, default=1e4,
                    help="speed hold of the equal-speed energy run, J/(m/s)^2")
    ap.add_argument("--grid", default="paper", choices=("coarse", "paper"),
                    help="grid of the measured basins (default: the paper's)")
    ap.add_argument("--dynamics-basin", action="store_true",
                    help="also measure the basins of nmF with activation dynamics (~10 min)")
    ap.add_argument("--out", default=str(RESULTS / "tune.json"))
    a = ap.parse_args(argv)
    if a.quick:
        a.robust_steps, a.energy_steps = 2, 3

    from btslip_jax.app.cli import enable_compilation_cache

    enable_compilation_cache()
    import equinox as eqx
    import jax.numpy as jnp
    import optax
    import scipy.optimize as so

    import btslip_jax as bj
    from btslip_jax.analysis import tuning as T
    from btslip_jax.analysis.basin import GRIDS, basin
    from btslip_jax.analysis.basin import versions as stack_versions
    from btslip_jax.analysis.gait import find_gait
    from btslip_jax.simulation.step import step_map

    t_all = time.perf_counter()
    model = bj.nmf(dynamics=False, stim_smooth=1e-3)
    params = ("G_HAM", "G_RF")
    out = {"model": "nmf(dynamics=False, stim_smooth=1e-3) (quasi-static activation), Table 3, "
                    "rtol 1e-8", "params": list(params), "versions": stack_versions()}
    step_info = eqx.filter_jit(step_map)

    # ---- (a) robustness ---------------------------------------------------------------------
    log("(a) robustness tuning ...")
    params_r = ("G_scale",)
    coarse = GRIDS["coarse"]()
    pushes = T.push_sample(coarse[0].size * coarse[1].size, 0, coarse)  # every cell
    kw_r = {"pushes": pushes, "n_steps": a.robust_n_steps}
    tuned_r, hr = T.tune(model, "robustness", params_r, optax.adam(a.robust_lr),
                         a.robust_steps, **kw_r)
    obj_r, theta0 = T.make_objective(model, "robustness", params_r, **kw_r)
    i_best = hr["best"]
    theta_best = np.asarray(hr["theta"][i_best])
    phi, phid = GRIDS[a.grid]()
    basins, dyn_basins = {}, {}
    for label, theta in (("before", np.asarray(theta0)), ("after", theta_best)):
        m = obj_r.model_at(jnp.asarray(theta))
        S = np.asarray(hr["S_star"][0 if label == "before" else i_best])
        _, info = step_info(m, jnp.asarray(S))
        gait = _Gait(S=S, speed=float(info.step_length / info.step_time))
        log(f"basin {label} ({len(phi)} x {len(phid)} cells) ...")
        b = basin(m, phi, phid, 50, gait=gait, progress=False)
        basins[label] = b
        log(f"basin {label}: area {b.area:.0f} deg^2/s, fraction {b.fraction:.3f}")
        if a.dynamics_basin:  # the same gains on nmF with activation dynamics
            md = bj.nmf(stim_smooth=1e-3)
            md = eqx.tree_at(lambda mo: mo.controller, md,
                             md.controller.with_gains(m.controller.gains()))
            bd = basin(md, phi, phid, 50, gait=find_gait(md, S0=S), progress=False)
            dyn_basins[label] = bd
            log(f"basin {label} (activation dynamics): area {bd.area:.0f} deg^2/s")
    out["robustness"] = {
        "params": list(params_r), "lr": a.robust_lr, "steps": a.robust_steps,
        "n_pushes": int(obj_r.pushes.shape[0]), "pushes": "all cells of the coarse grid",
        "surrogate": {"n_steps": obj_r.n_steps, "d0": obj_r.d0, "s": obj_r.s,
                      "scale": np.asarray(obj_r.scale).tolist(), "seed": 0},
        "history": _hist(hr),
        "params_before": hr["params"][0], "params_after": hr["params"][i_best],
        "surrogate_before": hr["objective"][0], "surrogate_after": hr["objective"][i_best],
        "basin_grid": a.grid, "basin_rule": "settled", "basin_steps": 50,
        "basin_area_before": basins["before"].area, "basin_area_after": basins["after"].area,
        "basin_fraction_before": basins["before"].fraction,
        "basin_fraction_after": basins["after"].fraction,
        "basin_factor": basins["after"].area / max(basins["before"].area, 1e-300),
        "basin_wall_s": [basins[k].meta["wall_s"] for k in ("before", "after")],
        "gains_before": np.asarray(obj_r.model_at(jnp.asarray(theta0)).controller.gains()),
        "gains_after": np.asarray(obj_r.model_at(jnp.asarray(theta_best)).controller.gains()),
        "dynamics_basin_area_before": dyn_basins["before"].area if dyn_basins else None,
        "dynamics_basin_area_after": dyn_basins["after"].area if dyn_basins else None,
        "gait_speed_before": basins["before"].meta["gait_speed"],
        "gait_speed_after": basins["after"].meta["gait_speed"],
    }
    log(f"(a) basin factor {out['robustness']['basin_factor']:.3f}")

    # ---- (b) energy at equal stability (speed free, and speed held) ---------------------------
    out["energy"] = {}
    runs = {}
    for label, sw in (("free_speed", 0.0), ("equal_speed", a.speed_weight)):
        log(f"(b) energy tuning, {label} ...")
        _, he = T.tune(model, "energy", params, optax.adam(a.energy_lr), a.energy_steps,
                       speed_weight=sw)
        runs[label] = he
        j = he["best"]
        obj_e, theta0e = T.make_objective(model, "energy", params, rho_max=he["rho_max"],
                                          speed_weight=sw, speed_ref=he["speed_ref"])
        _, _, aux0 = T.value_and_grad(obj_e, theta0e, he["S_star"][0])
        _, _, aux1 = T.value_and_grad(obj_e, he["theta"][j], he["S_star"][j])
        e0, e1 = float(aux0["energy"]), float(aux1["energy"])
        out["energy"][label] = {
            "lr": a.energy_lr, "steps": a.energy_steps, "weight": obj_e.weight,
            "speed_weight": sw, "history": _hist(he), "backtracks": he["backtracks"],
            "params_before": he["params"][0], "params_after": he["params"][j],
            "energy_before_J": e0, "energy_after_J": e1, "energy_drop": 1 - e1 / e0,
            "speed_before": float(aux0["speed"]), "speed_after": float(aux1["speed"]),
            "energy_per_distance_before_J_per_m": e0 / (2 * _step_length(aux0)),
            "energy_per_distance_after_J_per_m": e1 / (2 * _step_length(aux1)),
            "rho_before": float(aux0["rho"]), "rho_after": float(aux1["rho"]),
            "multipliers_before": aux0["multipliers"].tolist(),
            "multipliers_after": aux1["multipliers"].tolist(),
            "gait_before": np.asarray(he["S_star"][0]).tolist(),
            "gait_after": np.asarray(he["S_star"][j]).tolist(),
        }
        log(f"(b) {label}: energy {e0:.4f} -> {e1:.4f} J per stride, speed "
            f"{float(aux0['speed']):.4f} -> {float(aux1['speed']):.4f} m/s, rho "
            f"{float(aux0['rho']):.5f} -> {float(aux1['rho']):.5f}")
    he = runs["free_speed"]
    obj_e, theta0e = T.make_objective(model, "energy", params, rho_max=he["rho_max"],
                                      speed_ref=he["speed_ref"])

    # ---- (c) gradient-free baseline: Nelder-Mead on the same objective --------------------------
    log("(c) Nelder-Mead on the energy objective ...")
    n_grad = len(he["objective"])
    budget = (1 + len(params)) * n_grad
    trace, S_warm = [], [np.asarray(he["S_star"][0])]
    T.value(obj_e, theta0e, S_warm[0])  # compile outside the timing
    t_nm = time.perf_counter()

    def f(theta):
        try:
            v, aux = T.value(obj_e, theta, S_warm[-1])
            T.check_aux(obj_e, aux)
            S_warm.append(np.asarray(aux["S_star"]))
        except RuntimeError:
            v = np.inf  # lost the gait: reject the point
        trace.append(float(v))
        return v if np.isfinite(v) else 1e6

    res = so.minimize(f, np.asarray(theta0e), method="Nelder-Mead",
                      options={"maxfev": budget, "xatol": 1e-9, "fatol": 1e-9,
                               "initial_simplex": _simplex(np.asarray(theta0e), 0.05)})
    nm_wall = time.perf_counter() - t_nm
    best_nm = np.minimum.accumulate(np.where(np.isfinite(trace), trace, np.inf))
    best_grad = np.minimum.accumulate(he["loss"])
    target = float(best_grad[-1])
    reach_nm = _first(best_nm <= target)
    reach_grad = _first(best_grad <= best_nm[-1])
    out["gradient_free"] = {
        "method": "scipy Nelder-Mead on theta (log gains), initial simplex +-5 %",
        "objective": "energy (with the stability penalty)", "budget_evaluations": budget,
        "gradient_evaluations": n_grad, "gradient_final": target,
        "nm_evaluations": len(trace), "nm_best": float(best_nm[-1]),
        "nm_params": dict(zip(params, np.exp(res.x).tolist(), strict=True)),
        "nm_evals_to_reach_gradient_final": reach_nm,
        "gradient_evals_to_reach_nm_best": reach_grad,
        "nm_time_per_eval_s": nm_wall / max(len(trace), 1),
        "gradient_time_per_eval_s": he["step_time_s"],
        "nm_trace": trace,
    }
    log(f"(c) NM best {best_nm[-1]:.5f} in {len(trace)} evals (gradient {target:.5f} in "
        f"{n_grad}); NM evals to reach it: {reach_nm}")

    out["time_per_step_s"] = {"robustness": hr["step_time_s"],
                              "energy": runs["free_speed"]["step_time_s"],
                              "energy_equal_speed": runs["equal_speed"]["step_time_s"]}
    out["compile_s"] = {"robustness": hr["compile_time_s"],
                        "energy": runs["free_speed"]["compile_time_s"]}
    out["wall_s"] = time.perf_counter() - t_all
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(_jsonable(out), indent=1))
    _figures(out, basins, obj_r, Path(a.out).parent)
    log(f"wrote {a.out} ({out['wall_s']:.0f} s)")
    return out


class _Gait:
    """The two fields of a Gait that basin() reads."""

    def __init__(self, S, speed):
        self.S, self.speed = np.asarray(S), speed


def _step_length(aux):
    return float(aux["step_length"])


def _simplex(x0, step):
    return np.vstack([x0] + [x0 + step * e for e in np.eye(len(x0))])


def _first(mask):
    idx = np.flatnonzero(mask)
    return int(idx[0]) + 1 if len(idx) else None


def _hist(h):
    keys = ("objective", "loss", "params", "grad", "rho", "time_s")
    return {**{k: h[k] for k in keys}, "stopped": h["stopped"], "best": h["best"],
            "compile_time_s": h["compile_time_s"], "step_time_s": h["step_time_s"]}


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_jsonable(v) for v in x]
    if hasattr(x, "tolist"):
        return _jsonable(x.tolist())
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def _figures(out, basins, obj_r, folder):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4), sharey=True)
    pushes = np.asarray(obj_r.pushes)
    for ax, key in zip(axes, ("before", "after"), strict=True):
        b = basins[key]
        g = out["robustness"][f"gains_{key}"]
        ext = [b.phid[0] / DEG, b.phid[-1] / DEG, b.phi[0] / DEG, b.phi[-1] / DEG]
        ax.imshow(b.stable, origin="lower", aspect="auto", extent=ext, cmap="Greens",
                  vmin=0, vmax=1.5)
        ax.plot(pushes[:, 1] / DEG, pushes[:, 0] / DEG, "k.", ms=1.5, label="surrogate pushes")
        ax.set_title(f"{key}: g_HAM={g[0]:.3f}, g_RF={g[1]:.3f}\n"
                     f"area {b.area:.0f} deg$^2$/s ({b.fraction:.0%} of cells)", fontsize=9)
        ax.set_xlabel("phid (deg/s)")
    axes[0].set_ylabel("phi (deg)")
    axes[0].legend(fontsize=7, loc="upper right")
    fig.suptitle(f"quasi-static nmF basin (50 steps, settled), robustness tuning: "
                 f"factor {out['robustness']['basin_factor']:.2f}", fontsize=10)
    fig.tight_layout()
    fig.savefig(folder / "tune_basin.png", dpi=120)
    plt.close(fig)

    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6))
    r, e, g = out["robustness"], out["energy"]["free_speed"], out["gradient_free"]
    axes[0].plot(r["history"]["objective"], "o-", ms=3)
    axes[0].set(xlabel="adam step", ylabel="robustness surrogate", title="(a) robustness")
    ax = axes[1]
    ax.plot(e["history"]["objective"], "o-", ms=3, label="speed free")
    ax.plot(out["energy"]["equal_speed"]["history"]["objective"], "s-", ms=3,
            label="speed held")
    ax.legend(fontsize=7, loc="center right")
    ax.set(xlabel="adam step", ylabel="J per stride", title="(b) energy at equal stability")
    ax2 = ax.twinx()
    ax2.plot(e["history"]["rho"], "r--", lw=1, label="max |multiplier|")
    ax2.set_ylabel("max |multiplier|", color="r")
    ax = axes[2]
    nm = np.minimum.accumulate(np.where(np.isfinite(g["nm_trace"]), g["nm_trace"], np.inf))
    ax.plot(np.arange(1, len(nm) + 1), nm, label="Nelder-Mead (values)")
    gl = np.minimum.accumulate(e["history"]["loss"])
    ax.plot(np.arange(1, len(gl) + 1), gl, label="adam (value + jacfwd)")
    ax.plot(3 * np.arange(1, len(gl) + 1), gl, ":", label="adam, x3 (cost of a gradient)")
    ax.set(xlabel="objective evaluations", ylabel="best energy objective (J)",
           title="(c) gradient vs gradient-free")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(folder / "tune_history.png", dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    main()

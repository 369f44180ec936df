"""Gait families, the first scientific use of continuation (issue 20, item 7).

(a) FMCH (Table 2, G = 0.26 m/rad): the speed branch from the 1 m/s gait down to 0.5 and up
    to 1.5 m/s, its multipliers, special points and the speeds where it is stable; the branch
    in G at 1 m/s (0 to 1 m/rad), its period doubling, and the two-step map from there
    (`switch_branch`); a fan of speed branches for 16 values of G in one call (the stable
    speed range against G).
(b) nmF (Table 3): the sensitivity table d|lambda_i|/dp of every scalar parameter
    (`multiplier_sensitivity`), the documented readings (front leg, the delay as lags, the
    HAM reference angle's side, Sat's lower bound) as extra rows (their leading multiplier);
    continuation from Table 3 in the strongest levers (and the HAM gain) to where the speed
    mode crosses 1 and on; every stable gait found is walked 100 steps from a perturbed start.

Writes experiments/results/continuation.json (the summary the docs quote),
experiments/results/continuation/*.npz|json (every branch: `bj.load_branch`) and the figures
experiments/results/continuation_{fmch,fmch_fan,nmf}.png.

Run: python experiments/continuation.py [--part fmch|nmf|walks|all]   (all: ~20 min on 2
cores, most of it compilation: each parameter name is a compilation of its own; walks: the
stable nmF gaits found, walked, from the saved branches; ift: the derivative of nmF's fold in
HAM_G with respect to mu, against central differences)
"""

import argparse
import json
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
OUT = HERE / "results"


def summary(b):
    """The JSON-able essentials of a branch."""
    return {"param": b.param, "points": len(b), "stop": b.stop,
            "p_range": [float(b.p.min()), float(b.p.max())],
            "speed_range": [float(b.speed.min()), float(b.speed.max())],
            "stable_ranges": b.ranges(True),
            "special": [{"kind": s.kind, "p": s.p, "xd": float(s.S[0]),
                         "multipliers_abs": np.abs(s.multipliers).round(6).tolist()}
                        for s in b.special],
            "leading_abs_first_last": [float(np.abs(b.multipliers[0, 0])),
                                       float(np.abs(b.multipliers[-1, 0]))]}


def save(b, name):
    import btslip_jax as bj

    bj.save_branch(b, OUT / "continuation" / name)
    return summary(b)


def walk_check(model, S, steps, kick):
    """Walk `steps` from S + kick (Float[5]); (steps walked, cause, max |S_k - S| over the
    last 10 sections)."""
    import btslip_jax as bj

    w = bj.walk_jit(model, np.asarray(S) + np.asarray(kick), steps)
    n = int(w.n_steps)
    tail = np.asarray(w.S[max(n - 9, 0):n + 1])
    return {"steps": n, "cause": bj.CAUSES[int(w.cause)],
            "final_deviation": float(np.max(np.abs(tail - np.asarray(S))))}


def both_ways(m, g, param, lo, hi, res, log):
    """The FMCH branches in `param` from the gait g down to lo and up to hi, saved and
    summarized in res as PARAM_down and PARAM_up; returns (down, up)."""
    import btslip_jax as bj

    t = time.perf_counter()
    out = []
    for way, to in (("down", lo), ("up", hi)):
        b = bj.continuation(m, g, param, to)
        res[f"{param}_{way}"] = save(b, f"fmch_{param}_{way}")
        out.append(b)
    log(f"FMCH {param}: down {res[f'{param}_down']}\n  up {res[f'{param}_up']} "
        f"({time.perf_counter() - t:.0f} s)")
    return out


def fmch_part(log):
    import btslip_jax as bj
    from btslip_jax.app.figures import branch_figure

    res = {}
    m = bj.fmch()
    g = bj.find_gait(m, 1.0)
    down, up = both_ways(m, g, "speed", 0.5, 1.5, res, log)
    branch_figure([down, up], OUT / "continuation_fmch.png", labels=["to 0.5 m/s", "to 1.5 m/s"],
                  title="FMCH (G = 0.26 m/rad): gaits by speed")
    _, g_up = both_ways(m, g, "G", 0.0, 1.0, res, log)
    pd = [s for s in g_up.special if s.kind == "period_doubling"]
    if pd:
        two = bj.switch_branch(g_up, pd[0], 1.0, max_points=60)
        res["period_two"] = save(two, "fmch_G_period2")
        # the same, beta let free: the drift of the asymmetric motion along the speed family
        drift = bj.switch_branch(g_up, pd[0], 1.0, max_points=60, beta_max=1e-2)
        res["period_two_drift"] = save(drift, "fmch_G_period2_drift")
        asym = []
        for p, S in zip(drift.p, drift.S, strict=True):
            S1, _ = bj.step_map(bj.replace(m, G=float(p)), S)
            asym.append(float(np.linalg.norm(np.asarray(S1) - S)))
        res["period_two_drift"]["beta"] = drift.zeta[:, 4].tolist()
        res["period_two_drift"]["asymmetry"] = asym
        log(f"FMCH period 2 from G = {pd[0].p:.6f}: {res['period_two']}\n  beta free: "
            f"{res['period_two_drift']}")
    values = np.linspace(0.1, 0.7, 16)
    starts = [bj.find_gait(bj.replace(m, G=float(v)), 1.0) for v in values]
    t = time.perf_counter()
    fan_down = bj.continuation_fan(m, starts, "speed", 0.5, "G", values)
    fan_up = bj.continuation_fan(m, starts, "speed", 1.5, "G", values)
    res["fan_s"] = time.perf_counter() - t
    rows = []
    for v, a, b in zip(values, fan_down, fan_up, strict=True):
        stable = a.ranges(True) + b.ranges(True)
        lo = min((r[0] for r in stable), default=None)
        hi = max((r[1] for r in stable), default=None)
        rows.append({"G": float(v), "stable_speed": [lo, hi],
                     "special_down": [(s.kind, round(s.p, 6)) for s in a.special],
                     "special_up": [(s.kind, round(s.p, 6)) for s in b.special],
                     "stops": [a.stop, b.stop]})
    res["fan"] = rows
    log("FMCH fan (stable speed range by G): " + "; ".join(
        f"G {r['G']:.3f}: {r['stable_speed']}" for r in rows) + f" ({res['fan_s']:.0f} s)")
    branch_figure(fan_up, OUT / "continuation_fmch_fan.png",
                  labels=[f"G {v:.2f}" for v in values],
                  title="FMCH speed branches up from 1 m/s, 16 values of G (one call)")
    return res


READINGS = {
    "default (Table 3, HAM reference angle on the other side)": {},
    "HAM reference angle as printed (3.246 rad)": {"HAM_phi_ref": 3.246},
    "front leg: arctan": {"front": "arctan"},
    "front leg: mirrored": {"front": "mirrored"},
    "delay as 4 lags": {"lags": 4},
    "delay as 8 lags": {"lags": 8},
    "Sat lower bound 0 (stim_min)": {"stim_min": 0.0},
}
"""The documented readings of docs/model.md that are library options (the VBLA timing
reading is not: its row there stands)."""


def nmf_part(log):
    import btslip_jax as bj
    from btslip_jax.app.figures import branch_figure

    res = {}
    m = bj.nmf()
    g = bj.find_gait(m)
    t = time.perf_counter()
    sens = bj.multiplier_sensitivity(m, g)
    res["sensitivity"] = sens.to_dict()
    lead = sens.leading
    order = np.argsort(-np.abs(np.nan_to_num(sens.elasticity[:, lead])))
    res["levers"] = [{"name": sens.names[i], "value": float(sens.values[i]),
                      "d_lambda1": float(sens.d_modulus[i, lead]),
                      "elasticity": float(sens.elasticity[i, lead])} for i in order[:12]]
    log(f"nmF sensitivity ({time.perf_counter() - t:.0f} s):\n" + sens.table(rows=12))
    readings = {}
    for label, kw in READINGS.items():
        try:
            model = bj.nmf(**kw)
            gait = bj.find_gait(model, S0=g.S)
            readings[label] = {"speed": gait.speed,
                               "multipliers_abs": np.abs(gait.multipliers).round(6).tolist()}
        except (RuntimeError, ValueError) as err:
            readings[label] = {"error": str(err)}
        log(f"reading {label}: {readings[label]}")
    res["readings"] = readings
    branches, labels = [], []
    levers = [res["levers"][k]["name"] for k in range(3)] + ["HAM_G", "RF_G"]
    res["continuations"] = {}
    for name in dict.fromkeys(levers):
        i = sens.names.index(name)
        p0 = float(sens.values[i])
        span = 0.1 if name.endswith("phi_ref") else 0.05 * abs(p0)  # rad, or 5 %
        for sign in (-1, 1):  # both ways: a stable part can lie past a fold
            to = p0 + sign * span
            t = time.perf_counter()
            b = bj.continuation(m, g, name, to, max_points=150)
            key = f"{name}_{'down' if sign < 0 else 'up'}"
            s = save(b, f"nmf_{key}")
            s["to"] = to
            stable = np.flatnonzero(b.stable)
            if stable.size:
                k = stable[np.argmin(np.abs(b.p[stable] - p0))]  # the one nearest Table 3
                model = bj.replace(m, **{name: float(b.p[k])})
                s["nearest_stable"] = {
                    "p": float(b.p[k]), "relative_change": float(b.p[k] / p0 - 1),
                    "S": b.S[k].tolist(), "speed": float(b.speed[k]),
                    "multipliers_abs": np.abs(b.multipliers[k]).tolist(),
                    "walk_phid_0.01": walk_check(model, b.S[k], 200, (0, 0, 0, 0, 0.01)),
                    "walk_phid_0.1": walk_check(model, b.S[k], 200, (0, 0, 0, 0, 0.1))}
            res["continuations"][key] = s
            log(f"nmF {name} {p0:.6g} -> {to:.6g} ({time.perf_counter() - t:.0f} s): {s}")
            branches.append(b)
            labels.append(key)
    ham = [b for b, k in zip(branches, labels, strict=True) if k.startswith("HAM_G")]
    if ham:
        branch_figure(ham, OUT / "continuation_nmf.png", labels=["HAM_G down", "HAM_G up"],
                      title="nmF: gaits by the HAM reflex gain G_HAM (1/N), speed free")
    return res


def walks_part(log):
    """Every stable part of the saved nmF branches: its most stable point (smallest leading
    modulus) walked 200 steps from the gait and after kicks of the trunk rate."""
    import btslip_jax as bj

    out = {}
    for path in sorted((OUT / "continuation").glob("nmf_*.json")):
        b = bj.load_branch(path)
        stable = np.flatnonzero(b.stable)
        if not stable.size:
            continue
        k = stable[np.argmin(np.abs(b.multipliers[stable, 0]))]
        p0 = bj.parameters(b.model)[b.param]
        model = bj.replace(b.model, **{b.param: float(b.p[k])})
        row = {"p": float(b.p[k]), "relative_change": float(b.p[k] / p0 - 1),
               "speed": float(b.speed[k]), "S": b.S[k].tolist(),
               "multipliers_abs": np.abs(b.multipliers[k]).round(6).tolist()}
        for kick in (0.0, 0.01, 0.05, 0.1):
            row[f"walk_phid_{kick}"] = walk_check(model, b.S[k], 200, (0, 0, 0, 0, kick))
        out[path.stem] = row
        log(f"{path.stem}: {row}")
    return out


def ift_part(log):
    """How the HAM gain at which nmF's speed mode crosses 1 (the fold of the HAM_G branch,
    fast side) moves with mu: the implicit function theorem against central differences of
    the fold re-located at mu +- h."""
    import btslip_jax as bj

    b = bj.load_branch(OUT / "continuation" / "nmf_HAM_G_up")
    fold = next(s for s in b.special if s.kind == "fold")
    mu = bj.parameters(b.model)["mu"]
    t = time.perf_counter()
    d = bj.special_sensitivity(b, fold, "mu")
    t_ift = time.perf_counter() - t
    h = 1e-4
    lo, hi = (bj.relocate(b, fold, mu=mu + s * h) for s in (-1, 1))
    fd = (hi.p - lo.p) / (2 * h)
    out = {"fold_HAM_G": fold.p, "d_fold_HAM_G_d_mu_ift": d["dp"], "central_difference": fd,
           "relative_difference": abs(d["dp"] - fd) / abs(fd), "h": h, "ift_s": t_ift}
    log(f"nmF fold in HAM_G vs mu: {out}")
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--part", choices=("fmch", "nmf", "walks", "ift", "all"), default="all")
    args = ap.parse_args()
    import btslip_jax as bj  # noqa: F401 (float64, the cache)
    from btslip_jax.analysis.basin import versions

    (OUT / "continuation").mkdir(parents=True, exist_ok=True)
    path = OUT / "continuation.json"
    res = json.loads(path.read_text()) if path.exists() else {}

    def log(msg):
        print(msg, flush=True)

    t0 = time.perf_counter()
    if args.part in ("fmch", "all"):
        res["fmch"] = fmch_part(log)
    if args.part in ("nmf", "all"):
        res["nmf"] = nmf_part(log)
    if args.part in ("walks", "all"):
        res["nmf_walks"] = walks_part(log)
    if args.part in ("ift", "all"):
        res["nmf_ift"] = ift_part(log)
    res["versions"] = versions()
    res[f"wall_s_{args.part}"] = time.perf_counter() - t0
    path.write_text(json.dumps(res, indent=1, default=float))
    log(f"saved {path} ({time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()

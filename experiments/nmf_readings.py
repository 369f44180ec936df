"""nmF: readings of Table 3, and the smallest change for a strictly stable gait (issue 3).

Prints one table (each row a reading or a change of Table 3: its period-one gait at mid-stance,
Floquet multipliers, 50-step walk) and writes experiments/results/nmf_readings.json.

Readings (all: Table 2 body, Table 3 muscles, docs/conventions.md, the package's defaults
rtol 1e-8 / atol 1e-9):
- literal: Table 3 as printed (phi_ref_HAM = 3.246 rad), walked 50 steps from upright starts;
- default: phi_ref_HAM read on the other side of the hip (2 pi - 3.246), the package default;
- reference angles: each of RF/HAM read literally or on the other side;
- w = 0.2 (Table 3) vs 0.4 / 0.56 (Geyer's), with Table 3 gains and with g_HAM re-solved for
  1 m/s;
- T (1 ms) vs 0.1 ms and 10 ms; the delay dP as a first-order lag (package) vs dP = 0.1 ms vs a
  chain of n lags of dP/n (n = 4, 8; n -> inf is the exact delay; Richardson in 1/n gives the
  exact-delay limit) vs quasi-static activation;
- activation limits: Sat's lower bound at 0 instead of 0.01 (= STIM0) (`stim_min`);
- g_HAM re-solved so that the gait's own speed is exactly 1 m/s;
- strict-stability candidates: the smallest changes found (by the searches in docs/model.md)
  that bring every multiplier inside the unit circle at 1 m/s.
With --full also: parametric sensitivities of the speed multiplier at 1 m/s (speed held by
g_HAM), the f_v decomposition (STIM0 = 0, clip 0, quasi-static, v_max -> inf: the multiplier
goes to 1). (The VBLA-timing reading of docs/model.md, the angle of attack held from the
mid-stance section, was computed by an earlier version of this script with a private Body
subclass; it is recorded there and no longer rerun.)

Run: python experiments/nmf_readings.py [--full]   (default ~3 min on 2 CPU cores, most of it jit
compilation; --full ~6 min)
"""

import argparse
import json
import math
import sys
import time
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import btslip_jax as bj
from btslip_jax.analysis.gait import describe_gait, initial_guess

RESULTS = Path(__file__).resolve().parent / "results"
DEG = bj.DEG
TWO_PI = 2 * math.pi
TABLE3 = dict(
    g_HAM=0.936,
    g_RF=0.624,
    HAM_STIM0=0.01,
    RF_STIM0=0.01,
    HAM_w=0.2,
    RF_w=0.2,
    HAM_phi_ref=TWO_PI - 3.246,
    RF_phi_ref=3.291,
    T=1e-3,
    dP=1e-3,
)
S_DEFAULT = np.array([1.02368337, 1.09008616, 1.02162063e-03, 1.57156400, 3.02878648e-02])
G_HAM = 0  # the index of g_HAM in the nmF gains U = (g_HAM, g_RF)


def log(msg):
    print(msg, file=sys.stderr, flush=True)


# ----------------------------------------------------------------------------- models


def arrayify(model):
    """Every float leaf as a jnp array, so that changing a value does not recompile."""

    def conv(x):
        if isinstance(x, float | int) and not isinstance(x, bool):
            return jnp.asarray(x, float)
        return x

    return jax.tree.map(conv, model)


def make(dynamics=True, lags=1, **p):
    """nmF model with Table 3 (HAM angle on the other side) and overrides p (any `bj.nmf`
    keyword; gains g_HAM, g_RF in F_max units)."""
    q = {**TABLE3, **p}
    g = jnp.asarray([q.pop("g_HAM"), q.pop("g_RF")], float)
    if not dynamics:
        q.pop("T"), q.pop("dP")
    model = bj.nmf(dynamics=dynamics, lags=lags, **q)
    return arrayify(with_gains(model, g))


def with_gains(model, U):
    return eqx.tree_at(lambda m: m.controller, model, model.controller.with_gains(U))


def get_gHAM(model):
    return float(model.controller.gains()[G_HAM])


def set_field(model, path, value):
    return eqx.tree_at(path, model, jnp.asarray(value, float))


# ----------------------------------------------------------------------------- fixed points

_fixed_point = eqx.filter_jit(bj.fixed_point)


def mults(J):
    m = np.linalg.eigvals(np.asarray(J))
    return m[np.argsort(-np.abs(m))]


def _solved(fp):
    if int(fp.cause) != 0:
        return f"step fails ({bj.CAUSES[int(fp.cause)]})"
    if not float(fp.residual) < 1e-8:
        return f"Newton does not converge (residual {float(fp.residual):.1e})"
    return "ok"


def newton(model, S):
    """The gait (all five components free): ((S, J), "ok") or (None, reason)."""
    fp = _fixed_point(model, jnp.asarray(S, float), tol=1e-10, max_dx=0.05)
    msg = _solved(fp)
    return ((np.asarray(fp.S), np.asarray(fp.J)) if msg == "ok" else None), msg


def newton_pinned(model, S, v=1.0):
    """The gait at speed v with g_HAM solved for: ((model, S, J), "ok") or (None, reason)."""
    fp = _fixed_point(model, jnp.asarray(S, float), pin_speed=v, free_gain=G_HAM, tol=1e-10,
                      max_dx=jnp.array([0.05] * 4 + [jnp.inf]))  # the gain's step unbounded
    msg = _solved(fp)
    if msg != "ok":
        return None, msg
    return (with_gains(model, fp.U), np.asarray(fp.S), np.asarray(fp.J)), msg


def continue_pinned(model, S, changes, n_sub=5, v=1.0):
    """Move fields (dict path-name -> (getter, target)) to their targets in n_sub steps,
    re-solving the 1 m/s gait (g_HAM free) after each."""
    start = {k: float(g(model)) for k, (g, _) in changes.items()}
    for j in range(1, n_sub + 1):
        for k, (g, tgt) in changes.items():
            model = set_field(model, g, start[k] + (tgt - start[k]) * j / n_sub)
        out, msg = newton_pinned(model, S, v)
        if out is None:
            return None, msg
        model, S, J = out
    return (model, S, J), "ok"


# ----------------------------------------------------------------------------- figures


def figures(model, S, J):
    """Gait figures at a fixed point: describe_gait plus the mean trunk angle over a step."""
    g = describe_gait(model, jnp.asarray(S), model.controller.gains(), 0.0, J)
    w = bj.walk_jit(model, jnp.asarray(S), 2, dense=40, rule="survive")  # same call: cached
    t = np.asarray(w.trajectory.t)
    phi = np.asarray(w.trajectory.q[:, 2])
    k = t <= float(w.info.step_time[0]) + 1e-12
    t, phi = t[k], phi[k]
    o = np.argsort(t, kind="stable")
    t, phi = t[o], phi[o]
    mean_phi = float(np.trapezoid(phi, t) / (t[-1] - t[0]))
    return dict(
        duty_factor=g.duty_factor,
        com_excursion=g.com_excursion,
        step_time=g.step_time,
        step_length=g.step_length,
        speed=g.speed,
        hip_energy_stride=g.hip_energy,
        mean_trunk_deg=mean_phi / DEG,
        trunk_range_deg=[float(phi.min() / DEG), float(phi.max() / DEG)],
    )


def walk50(model, S0, push_step=None, push=-50 * DEG):
    pushes = np.full(50, np.nan)
    if push_step is not None:
        pushes[push_step] = push
    w = bj.walk_jit(model, jnp.asarray(S0, float), 50, pushes=jnp.asarray(pushes))
    phis = np.asarray(w.S[:, 3]) / DEG
    return dict(
        stable=bool(w.stable),
        n_steps=int(w.n_steps),
        cause=bj.CAUSES[int(w.cause)],
        final_speed=float(w.final_speed),
        phi_deg=[round(float(p), 3) for p in phis],
        xd=[round(float(x), 4) for x in np.asarray(w.S[:, 0])],
    )


def upright_start(model):
    return np.asarray(initial_guess(model, 1.0))


# ----------------------------------------------------------------------------- rows


def row(name, reading, model, S_seed, *, pinned=False, walks=False, figs=True):
    t0 = time.time()
    if pinned:
        out, msg = newton_pinned(model, S_seed)
        if out is not None:
            model, S, J = out
    else:
        out, msg = newton(model, S_seed)
        if out is not None:
            S, J = out
    r = dict(name=name, reading=reading, status=msg)
    if out is not None:
        mu = mults(J)
        r.update(
            S=S.tolist(),
            phi_deg=float(S[3] / DEG),
            mult_abs=np.abs(mu).tolist(),
            mult=[[float(z.real), float(z.imag)] for z in mu],
            g_HAM=get_gHAM(model),
        )
        if figs:
            r.update(figures(model, S, J))
        if walks:
            r["walk_from_gait"] = walk50(model, S)
            r["walk_from_upright"] = walk50(model, upright_start(model))
            r["push_-50degs_stride4"] = walk50(model, S, push_step=6)
    r["seconds"] = round(time.time() - t0, 1)
    log(f"  {name}: {msg} ({r['seconds']} s)")
    return r, (model, S, J) if out is not None else None


def literal_rows():
    """Table 3 as printed: walk 50 steps from two upright starts."""
    rows = []
    lit = make(HAM_phi_ref=3.246)
    for label, S0 in (
        ("upright start (FMCH-like mid-stance state)", upright_start(lit)),
        ("start at the default nmF gait S*", S_DEFAULT),
    ):
        w = walk50(lit, S0)
        rows.append(
            dict(
                name="literal Table 3 (phi_ref_HAM = 3.246)",
                reading=label,
                status=f"{w['n_steps']} steps, cause {w['cause']}",
                walk_from_start=w,
            )
        )
        log(f"  literal from {label}: {w['n_steps']} steps, {w['cause']}")
    # does a periodic gait exist? Newton from the default gait
    out, msg = newton(lit, S_DEFAULT)
    rows.append(
        dict(
            name="literal Table 3 (phi_ref_HAM = 3.246)",
            reading="Newton on P(S) = S from the default gait",
            status=msg,
            **(
                {}
                if out is None
                else dict(S=out[0].tolist(), mult_abs=np.abs(mults(out[1])).tolist())
            ),
        )
    )
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--full",
        action="store_true",
        help="also sensitivities, f_v decomposition and the VBLA-timing reading",
    )
    args = ap.parse_args(argv)
    T0 = time.time()
    rows = []
    log("1. literal Table 3")
    rows += literal_rows()

    log("2. readings")
    base = make()
    r, g_def = row(
        "default",
        "Table 3, phi_ref_HAM = 2 pi - 3.246, T = dP = 1 ms (lag)",
        base,
        S_DEFAULT,
        walks=True,
    )
    rows.append(r)
    S_def, J_def = g_def[1], g_def[2]
    mu_def = mults(J_def)

    for ham, rf, label in (
        (3.246, TWO_PI - 3.291, "RF other side, HAM literal"),
        (TWO_PI - 3.246, TWO_PI - 3.291, "both other side"),
    ):
        rows.append(
            row("reference angles", label, make(HAM_phi_ref=ham, RF_phi_ref=rf), S_DEFAULT)[0]
        )
    for w in (0.4, 0.56):
        m = make(HAM_w=w, RF_w=w)
        rows.append(row(f"w = {w}", "Table 3 gains", m, S_DEFAULT)[0])
        # continuation in w with g_HAM re-solved at 1 m/s
        out, msg = continue_pinned(
            base,
            S_def,
            {"HAM_w": (lambda m: m.controller.HAM.w, w), "RF_w": (lambda m: m.controller.RF.w, w)},
            n_sub=int(round((w - 0.2) / 0.02)),
        )
        if out is None:
            rows.append(dict(name=f"w = {w}", reading="g_HAM re-solved for 1 m/s", status=msg))
        else:
            rows.append(
                row(
                    f"w = {w}",
                    "g_HAM re-solved for 1 m/s (continuation from w = 0.2)",
                    out[0],
                    out[1],
                    pinned=True,
                )[0]
            )
    for T in (1e-4, 1e-2):
        rows.append(row(f"T = {T * 1e3:g} ms", "activation time constant", make(T=T), S_def)[0])
    r01, g01 = row("dP = 0.1 ms", "delay as a lag of 0.1 ms", make(dP=1e-4), S_def)
    rows.append(r01)
    chains = {}
    for n in (4, 8):
        r, g = row(
            f"delay chain n = {n}",
            f"dP = 1 ms as {n} lags of dP/{n} (-> exact delay)",
            make(lags=n),
            S_def,
            figs=False,
        )
        rows.append(r)
        chains[n] = g
    rq, gq = row(
        "quasi-static",
        "dynamics=False: A = Sat(STIM0 + G F_s), no T, no dP",
        make(dynamics=False),
        np.array([1.0632, 1.0888, 4e-4, 1.5714, 0.0407]),
    )
    rows.append(rq)
    rows.append(
        row(
            "clip lower bound 0",
            "Sat(STIM) in [0, 1] (STIM0 = 0.01 kept)",
            make(stim_min=0.0),
            S_def,
            figs=False,
        )[0]
    )

    # delay tolerance: lag (n = 1) vs exact delay (Richardson in 1/n from n = 4, 8)
    delay = {}
    if chains[4] is not None and chains[8] is not None:
        S4, S8 = chains[4][1], chains[8][1]
        S_exact = 2 * S8 - S4
        m_exact = 2 * np.abs(mults(chains[8][2])) - np.abs(mults(chains[4][2]))
        delay = dict(
            S_lag=S_def.tolist(),
            S_chain4=S4.tolist(),
            S_chain8=S8.tolist(),
            S_exact_extrapolated=S_exact.tolist(),
            max_abs_dS_lag_vs_exact=float(np.max(np.abs(S_def - S_exact))),
            max_abs_dS_chain8_vs_exact=float(np.max(np.abs(S8 - S_exact))),
            max_abs_dmult_lag_vs_exact=float(np.max(np.abs(np.abs(mu_def) - m_exact))),
            max_abs_dS_dP1ms_vs_0p1ms=(
                None if g01 is None else float(np.max(np.abs(S_def - g01[1])))
            ),
        )
        log(f"  delay: |S_lag - S_exact| = {delay['max_abs_dS_lag_vs_exact']:.2e}")

    log("3. speed held at 1 m/s, and strict-stability candidates")
    r, g1 = row(
        "1 m/s",
        "g_HAM re-solved so that the gait's own speed is 1 m/s",
        base,
        S_def,
        pinned=True,
        walks=True,
    )
    rows.append(r)
    cands = [
        (
            "strict C1",
            "phi_ref_HAM = 2 pi - 3.246 - 0.2 rad, g_HAM re-solved (1 m/s)",
            {"HAM_phi_ref": (lambda m: m.controller.HAM.phi_ref, TWO_PI - 3.246 - 0.2)},
            5,
        ),
        (
            "strict C2",
            "phi_ref_HAM - 0.3 rad, phi_ref_RF + 0.1 rad, g_HAM re-solved (1 m/s)",
            {
                "HAM_phi_ref": (lambda m: m.controller.HAM.phi_ref, TWO_PI - 3.246 - 0.3),
                "RF_phi_ref": (lambda m: m.controller.RF.phi_ref, 3.291 + 0.1),
            },
            8,
        ),
    ]
    for name, reading, ch, n_sub in cands:
        out, msg = continue_pinned(g1[0], g1[1], ch, n_sub=n_sub)
        if out is None:
            rows.append(dict(name=name, reading=reading, status=msg))
            continue
        rows.append(row(name, reading, out[0], out[1], pinned=True, walks=True)[0])

    log("   scan along phi_ref_HAM (g_HAM re-solved at 1 m/s): speed multiplier = 1 where?")
    scan = []
    m, S = g1[0], g1[1]
    for off in np.round(np.arange(-0.02, -0.2401, -0.02), 3):
        o, msg = continue_pinned(
            m, S, {"h": (lambda q: q.controller.HAM.phi_ref, TWO_PI - 3.246 + off)}, n_sub=2
        )
        if o is None:
            scan.append(dict(offset=float(off), status=msg))
            log(f"  offset {off:+.2f}: {msg}")
            break
        m, S, J = o
        scan.append(
            dict(
                offset=float(off),
                phi_ref_HAM=TWO_PI - 3.246 + off,
                g_HAM=get_gHAM(m),
                S=S.tolist(),
                mult_abs=np.abs(mults(J)).tolist(),
            )
        )
    lam = [(d["offset"], d["mult_abs"][0]) for d in scan if "mult_abs" in d]
    cross = None
    for (a, la), (b, lb) in zip(lam, lam[1:], strict=False):
        if la >= 1 > lb:
            cross = a + (1 - la) * (b - a) / (lb - la)
            break
    rows_scan = dict(scan=scan, offset_at_lambda_1=cross)
    log(f"  speed multiplier crosses 1 at phi_ref_HAM offset {cross}")

    extra = {"phi_ref_HAM_scan": rows_scan}
    if args.full:
        extra.update(full_extras(base, S_def))

    out = dict(rows=rows, delay_tolerance=delay, extra=extra, seconds=round(time.time() - T0))
    RESULTS.mkdir(parents=True, exist_ok=True)
    path = RESULTS / "nmf_readings.json"
    path.write_text(json.dumps(out, indent=1))
    print_table(rows, delay)
    print("\nphi_ref_HAM - (2 pi - 3.246) | g_HAM | |mu| (g_HAM re-solved for 1 m/s)")
    for d in rows_scan["scan"]:
        if "mult_abs" in d:
            print(f"  {d['offset']:+.2f}  {d['g_HAM']:.4f}  {np.round(d['mult_abs'], 4)}")
        else:
            print(f"  {d['offset']:+.2f}  {d['status']}")
    print(f"  speed multiplier = 1 at offset {cross}")
    print(f"\nwritten {path} ({out['seconds']} s)")


# ----------------------------------------------------------------------------- --full


def full_extras(base, S_def):
    extra = {}
    log("4. f_v decomposition (quasi-static, STIM0 = 0, clip 0; v_max -> inf at 1 m/s)")
    m = make(dynamics=False, HAM_STIM0=0.0, RF_STIM0=0.0, stim_min=0.0)
    out, msg = newton_pinned(m, np.array([1.0632, 1.0888, 4e-4, 1.5714, 0.0407]))
    dec = []
    if out is not None:
        m, S, J = out
        for vm in (-12.0, -24.0, -60.0, -120.0, -300.0, -1e3, -1e4, -1e6):
            m2 = eqx.tree_at(
                lambda q: (q.controller.HAM.v_max_rel, q.controller.RF.v_max_rel),
                m,
                (jnp.asarray(vm), jnp.asarray(vm)),
            )
            o, msg = newton_pinned(m2, S)
            if o is None:
                dec.append(dict(v_max_rel=vm, status=msg))
                continue
            m, S, J = o
            dec.append(dict(v_max_rel=vm, g_HAM=get_gHAM(m), mult_abs=np.abs(mults(J)).tolist()))
            log(f"  v_max_rel {vm:g}: |mu| = {np.round(np.abs(mults(J)), 4)}")
    extra["fv_decomposition"] = dec

    log("5. sensitivities of the speed multiplier at 1 m/s (speed held by g_HAM)")
    extra["sensitivities"] = sensitivities(base, S_def)
    return extra


_SENS = {
    "g_RF": lambda m: m.controller.RF.G,
    "HAM_STIM0": lambda m: m.controller.HAM.STIM0,
    "RF_STIM0": lambda m: m.controller.RF.STIM0,
    "HAM_w": lambda m: m.controller.HAM.w,
    "RF_w": lambda m: m.controller.RF.w,
    "HAM_phi_ref": lambda m: m.controller.HAM.phi_ref,
    "RF_phi_ref": lambda m: m.controller.RF.phi_ref,
    "T": lambda m: m.controller.T,
    "dP": lambda m: m.controller.dP,
    "mu": lambda m: m.body.mu,
}


def sensitivities(base, S_def):
    """d|lambda_speed|/d(p) along the 1 m/s branch, by central differences of re-solved gaits
    (h = 1 % of the value, 0.01 rad for angles)."""
    out, msg = newton_pinned(base, S_def)
    m0, S0, J0 = out
    lam0 = float(np.abs(mults(J0))[0])
    res = {}
    for name, g in _SENS.items():
        v0 = float(g(m0))
        h = 0.01 if "phi_ref" in name else 0.01 * abs(v0)
        vals = []
        for sgn in (1, -1):
            o, msg = newton_pinned(set_field(m0, g, v0 + sgn * h), S0)
            vals.append(np.nan if o is None else float(np.abs(mults(o[2]))[0]))
        d = (vals[0] - vals[1]) / (2 * h)
        per = d * (1.0 if "phi_ref" in name else abs(v0))
        res[name] = dict(
            value=v0,
            dlam_dp=d,
            dlam_per_unit=per,
            unit="rad" if "phi_ref" in name else "relative (d ln p)",
        )
        log(f"  {name}: d|lam|/d{'p (rad)' if 'phi_ref' in name else 'ln p'} = {per:+.4f}")
    return dict(lambda_1ms=lam0, d=res)


# ----------------------------------------------------------------------------- printing


def print_table(rows, delay):
    hdr = (
        f"{'row':24s} {'reading':58s} {'status':10s} {'xd':>7s} {'y':>7s} {'phi deg':>8s} "
        f"{'g_HAM':>6s} {'|mu| (by modulus)':34s} {'duty':>5s} {'CoMexc':>6s} {'trunk':>6s} "
        f"{'50 steps':>10s}"
    )
    print(hdr)
    print("-" * len(hdr))
    for r in rows:
        if "S" not in r or "mult_abs" not in r:
            st = r["status"]
            print(f"{r['name'][:24]:24s} {r['reading'][:58]:58s} {st}")
            continue
        S, mu = r["S"], r["mult_abs"]
        w = r.get("walk_from_gait")
        ws = "" if w is None else ("stable" if w["stable"] else f"{w['n_steps']} {w['cause']}")
        print(
            f"{r['name'][:24]:24s} {r['reading'][:58]:58s} {'ok':10s} {S[0]:7.4f} {S[1]:7.4f} "
            f"{S[3] / DEG:8.3f} {r.get('g_HAM', float('nan')):6.4f} "
            f"{' '.join(f'{x:.4f}' for x in mu):34s} "
            f"{r.get('duty_factor', float('nan')):5.3f} "
            f"{r.get('com_excursion', float('nan')):6.4f} "
            f"{r.get('mean_trunk_deg', float('nan')):6.2f} {ws:>10s}"
        )
    if delay:
        print(
            f"\ndelay: max |S*(lag 1 ms) - S*(exact 1 ms delay, extrapolated)| = "
            f"{delay['max_abs_dS_lag_vs_exact']:.2e}; multipliers differ by "
            f"{delay['max_abs_dmult_lag_vs_exact']:.2e}; for scale, dP 1 ms -> 0.1 ms moves "
            f"S* by "
            f"{delay['max_abs_dS_dP1ms_vs_0p1ms']:.2e}"
        )
    for r in rows:
        for k in ("walk_from_upright", "push_-50degs_stride4"):
            if k in r:
                w = r[k]
                print(
                    f"{r['name']}: {k}: stable={w['stable']} steps={w['n_steps']} "
                    f"cause={w['cause']} final speed={w['final_speed']:.4f}"
                )


if __name__ == "__main__":
    main()

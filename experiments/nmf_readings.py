"""nmF: readings of Table 3, and the smallest change for a strictly stable gait (issue 3).

Prints one table (each row a reading or a change of Table 3: its period-one gait at mid-stance,
Floquet multipliers, 50-step walk) and writes experiments/results/nmf_readings.json.

Readings (all: Table 2 body, Table 3 muscles, MODEL.md conventions, the package's defaults
rtol 1e-8 / atol 1e-9):
- literal: Table 3 as printed (phi_ref_HAM = 3.246 rad), walked 50 steps from upright starts;
- default: phi_ref_HAM read on the other side of the hip (2 pi - 3.246), the package default;
- reference angles: each of RF/HAM read literally or on the other side;
- w = 0.2 (Table 3) vs 0.4 / 0.56 (Geyer's), with Table 3 gains and with g_HAM re-solved for
  1 m/s;
- T (1 ms) vs 0.1 ms and 10 ms; the delay dP as a first-order lag (package) vs dP = 0.1 ms vs a
  chain of n lags of dP/n (n = 4, 8; n -> inf is the exact delay; Richardson in 1/n gives the
  exact-delay limit) vs quasi-static activation;
- activation limits: clip of STIM at 0 instead of 0.01 (= STIM0) (subclass, no package edit);
- g_HAM re-solved so that the gait's own speed is exactly 1 m/s;
- strict-stability candidates: the smallest changes found (by the searches in docs/model.md)
  that bring every multiplier inside the unit circle at 1 m/s.
With --full also: parametric sensitivities of the speed multiplier at 1 m/s (speed held by
g_HAM), the f_v decomposition (STIM0 = 0, clip 0, quasi-static, v_max -> inf: the multiplier
goes to 1) and the VBLA-timing reading (angle of attack held from the mid-stance section).

Run: python experiments/nmf_readings.py [--full]   (default ~3 min on 2 CPU cores, most of it jit
compilation; --full ~6.5 min)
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
from btslip_jax.mechanics.body import Body
from btslip_jax.mechanics.controllers import NMF
from btslip_jax.mechanics.muscle import Muscle
from btslip_jax.simulation.step import CAUSES, section_to_state, step_map
from btslip_jax.simulation.walk import walk_jit

RESULTS = Path(__file__).resolve().parent / "results"
DEG = math.pi / 180.0
TWO_PI = 2 * math.pi
F_MAX = 2000.0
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


def make(dynamics=True, **p):
    """nmF model with Table 3 (HAM angle on the other side) and overrides p; gains g in F_max."""
    q = {**TABLE3, **p}
    kw = {k: v for k, v in q.items() if k not in ("g_HAM", "g_RF")}
    if not dynamics:
        kw.pop("T"), kw.pop("dP")
    kw["HAM_G"], kw["RF_G"] = q["g_HAM"] / F_MAX, q["g_RF"] / F_MAX
    return arrayify(bj.nmf(dynamics=dynamics, **{k: jnp.asarray(v, float) for k, v in kw.items()}))


def get_gHAM(model):
    return float(model.controller.HAM.G * model.controller.HAM.F_max)


def set_field(model, path, value):
    return eqx.tree_at(path, model, jnp.asarray(value, float))


class ClipMuscle(Muscle):
    """Muscle whose stimulation is clipped to [lo, 1] (the package clips to [0.01, 1])."""

    lo: float = 0.01

    def stimulation(self, F_leg):
        return jnp.clip(self.STIM0 + self.G * F_leg, self.lo, 1.0)


_MUSCLE_FIELDS = (
    "phi_ref",
    "G",
    "L_mtu0",
    "r0",
    "F_max",
    "l_opt",
    "v_max_rel",
    "STIM0",
    "w",
    "c",
    "N",
    "kappa",
    "rho",
)


def with_clip(model, lo):
    c = model.controller

    def conv(m):
        return ClipMuscle(
            **{f: getattr(m, f) for f in _MUSCLE_FIELDS}, sign=m.sign, lo=jnp.asarray(lo, float)
        )

    c = eqx.tree_at(lambda c: (c.RF, c.HAM), c, (conv(c.RF), conv(c.HAM)))
    return eqx.tree_at(lambda m: m.controller, model, c)


class ChainNMF(NMF):
    """nmF with the delay dP as n first-order lags of dP/n in series (n -> inf: exact delay).

    Neural state per leg (F_1..F_n, A_RF, A_HAM); n = 1 is the package's lag."""

    n: int = eqx.field(static=True, default=1)

    @property
    def n_neural(self):
        return self.n + 2

    def activations(self, lg, z):
        return z[self.n], z[self.n + 1]

    def neural_rhs(self, lg, z, contact):
        n, F = self.n, z[: self.n]
        inp = jnp.concatenate([jnp.stack([contact * lg.F_s]), F[:-1]])
        Fd = F[-1]
        return jnp.concatenate(
            [
                (inp - F) / (self.dP / n),
                jnp.stack(
                    [
                        (self.RF.stimulation(Fd) - z[n]) / self.T,
                        (self.HAM.stimulation(Fd) - z[n + 1]) / self.T,
                    ]
                ),
            ]
        )

    def neural_rest(self, F_s):
        return jnp.concatenate(
            [
                jnp.ones((self.n,)) * F_s,
                jnp.stack([self.RF.stimulation(F_s), self.HAM.stimulation(F_s)]),
            ]
        )


def with_chain(model, n):
    c = model.controller
    new = ChainNMF(RF=c.RF, HAM=c.HAM, T=c.T, dP=c.dP, dynamics=True, n=n)
    return eqx.tree_at(lambda m: m.controller, model, new)


class BlendAlphaBody(Body):
    """alpha = (1 - s) VBLA(current state) + s alpha_set (s = 1: the angle held from the
    section, set per step by `step_map_section_alpha`)."""

    alpha: float = 1.38
    s: float = 0.0

    def attack_angle(self, q):
        return (1.0 - self.s) * Body.attack_angle(self, q) + self.s * self.alpha


def with_blend_alpha(model, s):
    b = model.body
    nb = BlendAlphaBody(
        m=b.m,
        J=b.J,
        r_h=b.r_h,
        L0=b.L0,
        g=b.g,
        mu=b.mu,
        k_N=b.k_N,
        alpha=jnp.asarray(1.38),
        s=jnp.asarray(s, float),
    )
    return eqx.tree_at(lambda m: m.body, model, nb)


def step_map_section_alpha(model, S):
    q0 = section_to_state(model, jnp.asarray(S, float))
    alpha = Body.attack_angle(model.body, q0)
    return step_map(eqx.tree_at(lambda m: m.body.alpha, model, alpha), S)


# ----------------------------------------------------------------------------- fixed points


@eqx.filter_jit
def resjac(model, S):
    def f(S):
        S1, info = step_map(model, S)
        return S1, (S1 - S, info.cause)

    J, (r, cause) = jax.jacfwd(f, has_aux=True)(S)
    return r, J, cause


@eqx.filter_jit
def resjac_sa(model, S):
    def f(S):
        S1, info = step_map_section_alpha(model, S)
        return S1, (S1 - S, info.cause)

    J, (r, cause) = jax.jacfwd(f, has_aux=True)(S)
    return r, J, cause


@eqx.filter_jit
def resjac_g(model, S):
    """Residual, dP/dS and dP/dg_HAM (g_HAM = G_HAM F_max)."""

    def f(x):
        m = eqx.tree_at(
            lambda m: m.controller.HAM.G,
            model,
            model.controller.HAM.G + x[5] / model.controller.HAM.F_max,
        )
        S1, info = step_map(m, x[:5])
        return S1, (S1 - x[:5], info.cause)

    J, (r, cause) = jax.jacfwd(f, has_aux=True)(jnp.concatenate([S, jnp.zeros(1)]))
    return r, J[:, :5], J[:, 5], cause


def mults(J):
    m = np.linalg.eigvals(np.asarray(J))
    return m[np.argsort(-np.abs(m))]


def newton(model, S, tol=1e-10, max_iter=30, rj=resjac):
    """Fixed point of the step map (all five components free). (S, J) or (None, reason)."""
    S = jnp.asarray(S, float)
    res = np.inf
    for _ in range(max_iter):
        r, J, cause = rj(model, S)
        if int(cause) != 0:
            return None, f"step fails ({CAUSES[int(cause)]})"
        res = float(jnp.max(jnp.abs(r)))
        if res < tol:
            return (np.asarray(S), np.asarray(J)), "ok"
        dx = np.linalg.solve(np.asarray(J) - np.eye(5), -np.asarray(r))
        S = S + jnp.asarray(dx) * min(1.0, 0.05 / np.max(np.abs(dx)))
    return None, f"Newton does not converge (residual {res:.1e})"


def newton_pinned(model, S, v=1.0, tol=1e-10, max_iter=30):
    """Fixed point with xd = v, g_HAM as the extra unknown. (model, S, J) or (None, reason)."""
    S = np.asarray(S, float).copy()
    S[0] = v
    res = np.inf
    for _ in range(max_iter):
        r, J, Jg, cause = resjac_g(model, jnp.asarray(S))
        if int(cause) != 0:
            return None, f"step fails ({CAUSES[int(cause)]})"
        r = np.asarray(r)
        res = np.max(np.abs(r))
        if res < tol:
            return (model, S, np.asarray(J)), "ok"
        A = np.column_stack([(np.asarray(J) - np.eye(5))[:, 1:], np.asarray(Jg)])
        dx = np.linalg.lstsq(A, -r, rcond=None)[0]
        sc = min(1.0, 0.05 / max(1e-16, np.max(np.abs(dx[:4]))))
        S[1:] += sc * dx[:4]
        model = set_field(
            model,
            lambda m: m.controller.HAM.G,
            model.controller.HAM.G + sc * dx[4] / model.controller.HAM.F_max,
        )
    return None, f"Newton does not converge (residual {res:.1e})"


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
    w = walk_jit(model, jnp.asarray(S), 2, dense=40, rule="survive")  # same call: cached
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
    w = walk_jit(model, jnp.asarray(S0, float), 50, pushes=jnp.asarray(pushes))
    phis = np.asarray(w.S[:, 3]) / DEG
    return dict(
        stable=bool(w.stable),
        n_steps=int(w.n_steps),
        cause=CAUSES[int(w.cause)],
        final_speed=float(w.final_speed),
        phi_deg=[round(float(p), 3) for p in phis],
        xd=[round(float(x), 4) for x in np.asarray(w.S[:, 0])],
    )


def upright_start(model):
    return np.asarray(initial_guess(model, 1.0))


# ----------------------------------------------------------------------------- rows


def row(name, reading, model, S_seed, *, pinned=False, walks=False, rj=resjac, figs=True):
    t0 = time.time()
    if pinned:
        out, msg = newton_pinned(model, S_seed)
        if out is not None:
            model, S, J = out
    else:
        out, msg = newton(model, S_seed, rj=rj)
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
            with_chain(base, n),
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
            with_clip(base, 0.0),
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
    m = with_clip(make(dynamics=False, HAM_STIM0=0.0, RF_STIM0=0.0), 0.0)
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

    log("5. VBLA angle held from the mid-stance section (homotopy s: 0 continuous -> 1 held)")
    m = with_blend_alpha(base, 0.0)
    s, ds, S, path = 0.0, 0.05, S_def, []
    while s < 1.0 and ds > 1e-3:
        s1 = min(1.0, s + ds)
        o, msg = newton(eqx.tree_at(lambda q: q.body.s, m, jnp.asarray(s1)), S, rj=resjac_sa)
        if o is None:
            ds /= 2
            continue
        s, S = s1, o[0]
        path.append(dict(s=s, S=S.tolist(), mult_abs=np.abs(mults(o[1])).tolist()))
        ds = min(1.5 * ds, 0.1)
    extra["vbla_section"] = dict(reached_s=s, last_status=msg, path=path)
    log(f"  VBLA held: homotopy reached s = {s:.3f} ({msg})")

    log("6. sensitivities of the speed multiplier at 1 m/s (speed held by g_HAM)")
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

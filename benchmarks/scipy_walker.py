"""A lean scipy walker of the BTSLIP model: the baseline that benchmarks/basin.py times.

What a competent user writes for speed with scipy: plain Python floats and the math module in
the vector field (no numpy arrays per call), one `solve_ivp` per phase with terminal events,
the conventions of docs/conventions.md (the same phases, events, failure causes and resets as
btslip_jax), FMCH or nmF. Not part of the package, and independent of its code: it shares
nothing with btslip_jax but the equations.

    walk(S0, steps, controller="fmch", rtol=1e-6, atol=1e-8) -> (steps walked, cause)

Methods: RK45 (Dormand-Prince 5(4)) for FMCH; for nmF, whose 1 ms activation and delay lags
are stiff, LSODA (it switches to BDF when the lags limit an explicit step), the faster of the
scipy methods that we tried on the basin workload (`python benchmarks/scipy_walker.py`).
"""

import math

from scipy.integrate import solve_ivp

M, J, R_H, L0, G, MU, K_N = 80.0, 4.6, 0.1, 1.0, 9.81, 0.34, 40.0
K = K_N * M * G / L0
G_FMCH, PHI_H0 = 0.26, math.pi
# nmF (Table 3, HAM reference angle read on the hip's other side; docs/model.md)
L_MTU0, R0, F_MAX, L_OPT, RHO = 0.11, 0.1, 2000.0, 0.111, 0.5
V_MAX, KAPPA, N_ECC, W, C_FL = -12.0 * 0.111, 5.0, 1.5, 0.2, math.log(0.05)
STIM0, T_ACT, DP = 0.01, 0.001, 0.001
PHI_REF_RF, PHI_REF_HAM = 3.291, 2 * math.pi - 3.246
G_RF, G_HAM = 0.624 / F_MAX, 0.936 / F_MAX
MAX_PHASE_TIME = 1.5
CAUSES = ("none", "low_com", "trunk", "flight", "timeout", "solver", "no_midstance")


def _sat(u):
    return 0.01 if u < 0.01 else (1.0 if u > 1.0 else u)


def _f_v(v):
    if v < 0.0:
        return max((V_MAX - v) / (V_MAX + KAPPA * v), 0.0)
    return N_ECC + (N_ECC - 1.0) * (V_MAX + v) / (7.56 * KAPPA * v - V_MAX)


def _f_l(length):
    return math.exp(C_FL * abs((length - L_OPT) / (L_OPT * W)) ** 3)


def _leg(x, y, phi, xd, yd, phid, xf, nmf, a_rf, a_ham):
    """(F_s, GRF_x, GRF_y, tau, l) of a stance leg with its foot at xf."""
    s, c = math.sin(phi), math.cos(phi)
    dx, dy = x - R_H * c - xf, y - R_H * s
    l2 = dx * dx + dy * dy
    l = math.sqrt(l2)
    fs = K * (L0 - l)
    phi_h = phi - math.atan2(dy, dx) + math.pi
    if nmf:
        xdh, ydh = xd + R_H * s * phid, yd - R_H * c * phid
        phid_h = phid - (dx * ydh - dy * xdh) / l2
        rr = RHO * R0
        f_rf = a_rf * F_MAX * _f_l(L_MTU0 + rr * (phi_h - PHI_REF_RF)) * _f_v(rr * phid_h)
        f_ham = a_ham * F_MAX * _f_l(L_MTU0 + rr * (PHI_REF_HAM - phi_h)) * _f_v(-rr * phid_h)
        tau = R0 * (f_ham - f_rf)
    else:
        tau = G_FMCH * fs * (PHI_H0 - phi_h)
    return fs, (fs * dx + tau * dy / l) / l, (fs * dy - tau * dx / l) / l, tau, l


def _rhs(feet, stance, nmf):
    def f(t, z):
        x, y, phi, xd, yd, phid = z[0], z[1], z[2], z[3], z[4], z[5]
        fx = fy = tau = 0.0
        dz = []
        for i in (0, 1):
            a_rf, a_ham = (z[7 + 3 * i], z[8 + 3 * i]) if nmf else (0.0, 0.0)
            fs = 0.0
            if stance[i]:
                fs, gx, gy, ti, _ = _leg(x, y, phi, xd, yd, phid, feet[i], nmf, a_rf, a_ham)
                fx, fy, tau = fx + gx, fy + gy, tau + ti
            if nmf:
                fd = z[6 + 3 * i]
                dz += [(fs - fd) / DP, (_sat(STIM0 + G_RF * fd) - a_rf) / T_ACT,
                       (_sat(STIM0 + G_HAM * fd) - a_ham) / T_ACT]
        phidd = (tau + R_H * (fx * math.sin(phi) - fy * math.cos(phi))) / J
        return [xd, yd, phid, fx / M, fy / M - G, phidd] + dz

    return f


def _attack(xd, yd):
    ox, oy = (1.0 - MU) * xd, (1.0 - MU) * yd - MU * G
    n = math.hypot(ox, oy)
    return ox / n, -oy / n  # cos(alpha), sin(alpha)


def _ev(fun, direction, cause):
    fun.terminal, fun.direction, fun.cause = True, direction, cause
    return fun


FAILURES = (
    _ev(lambda t, z: z[1] - 0.5 * L0, -1, 1),
    _ev(lambda t, z: z[2] - 0.1, -1, 2),
    _ev(lambda t, z: (math.pi - 0.1) - z[2], -1, 2),
)


def _touchdown(t, z):
    return z[1] - R_H * math.sin(z[2]) - L0 * _attack(z[3], z[4])[1]


def _phase(f, z, events, method, rtol, atol):
    """Integrate until the first terminal event: (cause index or 'ok', z at the event). A
    failure margin already crossed at the event that ends the phase counts (an event with a
    direction misses a margin that was negative from the start)."""
    sol = solve_ivp(f, (0.0, MAX_PHASE_TIME), z, method=method, rtol=rtol, atol=atol,
                    events=events)
    if sol.status == 1:
        k = min((te[0], k) for k, te in enumerate(sol.t_events) if len(te))[1]
        z1 = list(sol.y_events[k][0])
        if events[k].cause == "ok":
            worst = min(((ev(0.0, z1), ev.cause) for ev in events[1:]), default=(1.0, 0))
            if worst[0] < 0:
                return worst[1], z1
        return events[k].cause, z1
    return (4 if sol.status == 0 else 5), None


def walk(S0, steps, controller="fmch", rtol=1e-6, atol=1e-8, method=None):
    """Walk from the section state S0 = (xd, y, yd, phi, phid); returns (steps, cause code)."""
    nmf = controller == "nmf"
    method = method or ("LSODA" if nmf else "RK45")
    xd, y, yd, phi, phid = (float(v) for v in S0)
    for n in range(steps):
        q = [R_H * math.cos(phi), y, phi, xd, yd, phid]  # stance foot at x = 0
        z = q
        if nmf:  # neural states at their quasi-steady values (stance leg a, swing leg b)
            fs = K * (L0 - math.hypot(q[0] - R_H * math.cos(phi), y - R_H * math.sin(phi)))
            z = q + [fs, _sat(STIM0 + G_RF * fs), _sat(STIM0 + G_HAM * fs),
                     0.0, _sat(STIM0), _sat(STIM0)]
        if _touchdown(0.0, z) > 0.0:
            flight = _ev(lambda t, z: L0 - _leg(*z[:6], 0.0, False, 0, 0)[4], -1, 3)
            what, z = _phase(_rhs((0.0, 0.0), (True, False), nmf), z,
                             [_ev(_touchdown, -1, "ok"), *FAILURES, flight], method, rtol, atol)
            if what != "ok":
                return n, what
        ca, _ = _attack(z[3], z[4])
        xb = z[0] - R_H * math.cos(z[2]) + L0 * ca
        feet = (0.0, xb)
        f_ds = _rhs(feet, (True, True), nmf)

        def takeoff(t, z, f_ds=f_ds):  # GRF_y of the trailing leg, from the same leg model
            return _leg(*z[:6], 0.0, nmf, *((z[7], z[8]) if nmf else (0, 0)))[2] / (M * G)

        what, z = _phase(f_ds, z, [_ev(takeoff, -1, "ok"), *FAILURES], method, rtol, atol)
        if what != "ok":
            return n, what
        if z[0] - R_H * math.cos(z[2]) - xb > 0:  # the hip already passed the new foot
            return n, 6
        flight = _ev(lambda t, z, xb=xb: L0 - _leg(*z[:6], xb, False, 0, 0)[4], -1, 3)
        section = _ev(lambda t, z, xb=xb: z[0] - R_H * math.cos(z[2]) - xb, 1, "ok")
        what, z = _phase(_rhs(feet, (False, True), nmf), z, [section, *FAILURES, flight],
                         method, rtol, atol)
        if what != "ok":
            return n, what
        xd, y, yd, phi, phid = z[3], z[1], z[4], z[2], z[5]
    return steps, 0


if __name__ == "__main__":
    import sys
    import time

    import numpy as np

    S_STAR = (1.0, 1.0905786, 0.0, math.pi / 2, 0.0183976)
    rng = np.random.default_rng(0)
    for ctrl in ("fmch", "nmf"):
        for method in (("RK45", "DOP853", "LSODA") if ctrl == "fmch" else
                       ("LSODA", "Radau", "BDF", "RK45")):
            t0, total = time.perf_counter(), 0
            for _ in range(int(sys.argv[1]) if len(sys.argv) > 1 else 10):
                S = np.array(S_STAR)
                S[3] += math.radians(rng.uniform(-10, 10))
                S[4] += math.radians(rng.uniform(-50, 50))
                total += walk(S, 10, ctrl, method=method)[0]
            dt = time.perf_counter() - t0
            print(f"{ctrl} {method}: {total} steps in {dt:.2f} s = {total / dt:.0f} steps/s")

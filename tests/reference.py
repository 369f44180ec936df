"""Independent scipy reference of the BTSLIP walker (FMCH, nmF, zero torque).

Written from docs/conventions.md (the conventions) and Davoodi et al. 2019, eqs. 2.1-2.16,
Tables 2 and 3, without looking at ``btslip_jax``. Plain numpy/math plus
``scipy.integrate.solve_ivp`` (DOP853, terminal events with direction), so the test suite can
compare the JAX simulator against something that shares none of its code.

One step goes from a mid-stance section (stance leg vertical) to the next, the other leg:
single support (old leg) -> touchdown (VBLA) -> double support -> take-off of the trailing leg
(its GRF_y = 0) -> single support (new leg) -> section (x_h = x_f, forward).

Integration state ``z = (x, y, phi, xd, yd, phid)`` and, for nmF only, per leg slot
``(Fd, A_RF, A_HAM)``: slot 0 is the leg that is in stance at the start of the step, slot 1 the
other one. Fd is the first-order-lag approximation of the delayed leg force. At every section the
neural states are reset to quasi-steady values (stance leg Fd = F_s, A = clip(STIM0 + G F_s);
swing leg Fd = 0, A = clip(STIM0)), so the slot labels never need to be carried across steps.
"""

import math
from functools import partial

import numpy as np
from scipy.integrate import solve_ivp

DEFAULTS = {
    # body, Table 2
    "m": 80.0, "J": 4.6, "r_h": 0.1, "L0": 1.0, "g": 9.81, "mu": 0.34, "k_N": 40.0,
    # FMCH (the package's defaults)
    "G": 0.26, "phi_h0": math.pi,
    # nmF, Table 3 (same for RF and HAM unless named per muscle)
    "L_mtu0": 0.11, "phi_ref_RF": 3.291, "phi_ref_HAM": 3.246, "r0": 0.1, "F_max": 2000.0,
    "l_opt": 0.111, "T": 0.001, "dP": 0.001, "STIM0": 0.01, "w": 0.2, "c": math.log(0.05),
    "N": 1.5, "kappa": 5.0, "rho": 0.5,
}
# Derived unless given explicitly: k = k_N m g / L0, v_max = -12 l_opt / s,
# G_RF = 0.624 / F_max, G_HAM = 0.936 / F_max.
DERIVED = ("k", "v_max", "G_RF", "G_HAM")
CONTROLLERS = ("fmch", "nmf", "zero")


def make_params(params=None):
    """Defaults merged with ``params`` (unknown keys raise), derived values filled in."""
    params = dict(params or {})
    bad = set(params) - set(DEFAULTS) - set(DERIVED)
    if bad:
        raise KeyError(f"unknown parameter(s): {sorted(bad)}")
    p = {**DEFAULTS, **params}
    p.setdefault("k", p["k_N"] * p["m"] * p["g"] / p["L0"])
    p.setdefault("v_max", -12.0 * p["l_opt"])
    p.setdefault("G_RF", 0.624 / p["F_max"])
    p.setdefault("G_HAM", 0.936 / p["F_max"])
    return p


def section_energy(S, params=None):
    """Total mechanical energy at a mid-stance section state S = (xd, y, yd, phi, phid)
    (or an (n, 5) array of them); the stance leg is vertical there, so l = y_h."""
    p = make_params(params)
    S = np.asarray(S, dtype=float)
    xd, y, yd, phi, phid = np.moveaxis(S, -1, 0)
    l = y - p["r_h"] * np.sin(phi)
    return (0.5 * p["m"] * (xd**2 + yd**2) + 0.5 * p["J"] * phid**2 + p["m"] * p["g"] * y
            + 0.5 * p["k"] * (p["L0"] - l) ** 2)


# --------------------------------------------------------------------------- kinematics / forces
def _hip(z, p):
    """Hip position and velocity (eq. 2.1)."""
    x, y, phi, xd, yd, phid = z[:6]
    s, c = math.sin(phi), math.cos(phi)
    return x - p["r_h"] * c, y - p["r_h"] * s, xd + p["r_h"] * s * phid, yd - p["r_h"] * c * phid


def _leg(z, xf, p):
    """Leg of foot (xf, 0): (F_s, dx, dy, l, phi_h, phid_h)."""
    xh, yh, xhd, yhd = _hip(z, p)
    dx, dy = xh - xf, yh
    l2 = dx * dx + dy * dy
    l = math.sqrt(l2)
    theta = math.atan2(dy, dx)
    thetad = (dx * yhd - dy * xhd) / l2
    return p["k"] * (p["L0"] - l), dx, dy, l, z[2] - theta + math.pi, z[5] - thetad


def _f_v(v, p):
    """Force-velocity relation, eq. 2.9 (v < 0 shortening; v_max < 0)."""
    vmax, kap, n = p["v_max"], p["kappa"], p["N"]
    if v < 0.0:
        return max((vmax - v) / (vmax + kap * v), 0.0)
    return n + (n - 1.0) * (vmax + v) / (7.56 * kap * v - vmax)


def _f_l(length, p):
    """Force-length relation, eq. 2.8."""
    return math.exp(p["c"] * abs((length - p["l_opt"]) / (p["l_opt"] * p["w"])) ** 3)


def _torque(ctrl, fs, phi_h, phid_h, a_rf, a_ham, p):
    """Hip torque of one stance leg on the trunk (positive raises phi)."""
    if ctrl == "fmch":
        return p["G"] * fs * (p["phi_h0"] - phi_h)
    if ctrl == "zero":
        return 0.0
    rr = p["rho"] * p["r0"]
    l_rf = p["L_mtu0"] + rr * (phi_h - p["phi_ref_RF"])
    l_ham = p["L_mtu0"] + rr * (p["phi_ref_HAM"] - phi_h)
    f_rf = a_rf * p["F_max"] * _f_l(l_rf, p) * _f_v(rr * phid_h, p)
    f_ham = a_ham * p["F_max"] * _f_l(l_ham, p) * _f_v(-rr * phid_h, p)
    return p["r0"] * (f_ham - f_rf)


def _stance_forces(z, feet, stance, ctrl, p):
    """Per stance slot i: (F_s, GRF_x, GRF_y, tau) (eq. 2.2); None for a leg not in stance."""
    out = [None, None]
    for i in (0, 1):
        if not stance[i]:
            continue
        fs, dx, dy, l, phi_h, phid_h = _leg(z, feet[i], p)
        a_rf, a_ham = (z[7 + 3 * i], z[8 + 3 * i]) if ctrl == "nmf" else (0.0, 0.0)
        tau = _torque(ctrl, fs, phi_h, phid_h, a_rf, a_ham, p)
        l2 = l * l
        out[i] = (fs, fs * dx / l + tau * dy / l2, fs * dy / l - tau * dx / l2, tau)
    return out


def _rhs(t, z, feet, stance, ctrl, p):
    m, g, r_h = p["m"], p["g"], p["r_h"]
    legs = _stance_forces(z, feet, stance, ctrl, p)
    fx = sum(leg[1] for leg in legs if leg)
    fy = sum(leg[2] for leg in legs if leg)
    tau = sum(leg[3] for leg in legs if leg)
    phi = z[2]
    phidd = (tau + r_h * (fx * math.sin(phi) - fy * math.cos(phi))) / p["J"]
    dz = [z[3], z[4], z[5], fx / m, fy / m - g, phidd]
    if ctrl == "nmf":
        for i in (0, 1):
            fd, a_rf, a_ham = z[6 + 3 * i: 9 + 3 * i]
            f_contact = legs[i][0] if legs[i] else 0.0
            s_rf = min(max(p["STIM0"] + p["G_RF"] * fd, 0.01), 1.0)
            s_ham = min(max(p["STIM0"] + p["G_HAM"] * fd, 0.01), 1.0)
            dz += [(f_contact - fd) / p["dP"], (s_rf - a_rf) / p["T"], (s_ham - a_ham) / p["T"]]
    return dz


def _alpha(z, p):
    """VBLA angle of attack (eq. 2.14, raw vectors)."""
    mu = p["mu"]
    ox, oy = (1.0 - mu) * z[3], (1.0 - mu) * z[4] - mu * p["g"]
    return math.atan2(-oy, ox)


def _neural_reset(fs_stance, p):
    """Quasi-steady neural states at a section: slot 0 in stance with force fs, slot 1 in swing."""
    def act(fd, gain):
        return min(max(p["STIM0"] + gain * fd, 0.01), 1.0)
    return [fs_stance, act(fs_stance, p["G_RF"]), act(fs_stance, p["G_HAM"]),
            0.0, act(0.0, p["G_RF"]), act(0.0, p["G_HAM"])]


# --------------------------------------------------------------------------- events
def _event(fun, direction, name):
    fun.terminal = True
    fun.direction = direction
    fun.cause = name
    return fun


def _failure_events(p):
    return [
        _event(lambda t, z: z[1] - 0.5 * p["L0"], -1, "low_com"),
        _event(lambda t, z: z[2] - 0.1, -1, "trunk"),
        _event(lambda t, z: (math.pi - 0.1) - z[2], -1, "trunk"),
    ]


def _touchdown_value(z, xf, p):
    """Swing-foot height y_h - L0 sin(alpha); gated: +1 while the hip is behind the stance foot."""
    xh, yh, _, _ = _hip(z, p)
    if xh < xf:
        return 1.0
    return yh - p["L0"] * math.sin(_alpha(z, p))


def _phase(z0, t0, feet, stance, ctrl, p, events, opts):
    """Integrate one phase until a terminal event. Returns (cause, t, z); cause is the event's
    name, 'timeout' when max_phase_time passes without an event, 'solver' if the solver fails."""
    fun = partial(_rhs, feet=feet, stance=stance, ctrl=ctrl, p=p)
    sol = solve_ivp(fun, (t0, t0 + opts["max_phase_time"]), z0, method="DOP853",
                    rtol=opts["rtol"], atol=opts["atol"], events=events)
    if sol.status == 1:
        hits = [(te[0], k) for k, te in enumerate(sol.t_events) if len(te)]
        _, k = min(hits)
        return events[k].cause, sol.t_events[k][0], np.array(sol.y_events[k][0])
    return ("timeout" if sol.status == 0 else "solver"), sol.t[-1], sol.y[:, -1]


def _step(z, t, xf, ctrl, p, opts):
    """One step from a section (slot 0 in stance at foot xf). Returns (cause, t, z, xf_new)."""
    fail = _failure_events(p)
    # 1) single support on slot 0 until the swing foot touches down
    if _touchdown_value(z, xf, p) <= 0.0:  # foot already at/below ground: touchdown at once
        cause = "touchdown"
    else:
        ev = [_event(lambda t, z: _touchdown_value(z, xf, p), -1, "touchdown"),
              _event(lambda t, z: p["L0"] - _leg(z, xf, p)[3], -1, "flight")] + fail
        cause, t, z = _phase(z, t, (xf, math.nan), (True, False), ctrl, p, ev, opts)
        if cause != "touchdown":
            return cause, t, z, math.nan
    xh, _, _, _ = _hip(z, p)
    xf_new = xh + p["L0"] * math.cos(_alpha(z, p))
    feet = (xf, xf_new)

    # 2) double support until the trailing leg's GRF_y falls to zero
    def grf_y0(t, z):
        return _stance_forces(z, feet, (True, True), ctrl, p)[0][2] / (p["m"] * p["g"])

    if grf_y0(t, z) <= 0.0:  # trailing leg already unloaded at touchdown: take off at once
        cause = "takeoff"
    else:
        ev = [_event(grf_y0, -1, "takeoff")] + fail
        cause, t, z = _phase(z, t, feet, (True, True), ctrl, p, ev, opts)
        if cause != "takeoff":
            return cause, t, z, xf_new
    # 3) single support on slot 1 until mid-stance (x_h = x_f_new, forward)
    ev = [_event(lambda t, z: _hip(z, p)[0] - xf_new, 1, "section"),
          _event(lambda t, z: p["L0"] - _leg(z, xf_new, p)[3], -1, "flight")] + fail
    cause, t, z = _phase(z, t, feet, (False, True), ctrl, p, ev, opts)
    return cause, t, z, xf_new


def _section(z):
    return np.array([z[3], z[1], z[4], z[2], z[5]])


def walk_ref(S0, steps, controller="fmch", params=None, rtol=1e-11, atol=1e-12,
             max_phase_time=3.0):
    """From a mid-stance section state S0 = (xd, y, yd, phi, phid) (SI units, radians),
    stance foot at x_f = 0, walk `steps` steps. Returns dict with
      'S': np.ndarray (n_done+1, 5) section states (row 0 = S0),
      'step_time': (n_done,) time from one section to the next,
      'step_length': (n_done,) distance between successive stance feet,
      'cause': str ('none', 'low_com', 'trunk', 'flight', 'timeout'; 'solver' if DOP853 fails),
      'energy': (n_done+1,) total mechanical energy at each section (section_energy).
    controller in {'fmch', 'nmf', 'zero'}."""
    if controller not in CONTROLLERS:
        raise ValueError(f"controller must be one of {CONTROLLERS}, got {controller!r}")
    p = make_params(params)
    opts = {"rtol": rtol, "atol": atol, "max_phase_time": max_phase_time}
    xd, y, yd, phi, phid = (float(s) for s in S0)
    q = [p["r_h"] * math.cos(phi), y, phi, xd, yd, phid]  # x_h = 0 = x_f
    xf, t = 0.0, 0.0
    S, times, lengths, cause = [_section(q)], [], [], "none"
    for _ in range(steps):
        z = list(q)
        if controller == "nmf":
            z += _neural_reset(_leg(q, xf, p)[0], p)
        t_start = t
        cause, t, z, xf_new = _step(np.array(z), t, xf, controller, p, opts)
        if cause != "section":
            break
        cause = "none"
        q = list(z[:6])
        S.append(_section(q))
        times.append(t - t_start)
        lengths.append(xf_new - xf)
        xf = xf_new
    S = np.array(S)
    return {"S": S, "step_time": np.array(times), "step_length": np.array(lengths),
            "cause": cause, "energy": section_energy(S, params)}


if __name__ == "__main__":
    import time

    S0 = (1.0, 1.0905, 0.0, math.pi / 2, 0.015)
    tic = time.perf_counter()
    out = walk_ref(S0, 10, "fmch")
    dt = time.perf_counter() - tic
    print(f"FMCH from S0={S0}: cause={out['cause']}, {len(out['step_time'])} steps, "
          f"{dt / max(len(out['step_time']), 1) * 1e3:.0f} ms/step")
    print(" k    xd       y        yd        phi(deg)  phid      T_step  L_step  energy")
    for k, s in enumerate(out["S"]):
        ts = f"{out['step_time'][k - 1]:.4f}  {out['step_length'][k - 1]:.4f}" if k else " " * 14
        print(f"{k:2d}  {s[0]:.5f}  {s[1]:.5f}  {s[2]:+.5f}  {math.degrees(s[3]):8.4f}  "
              f"{s[4]:+.5f}  {ts}  {out['energy'][k]:.6f}")

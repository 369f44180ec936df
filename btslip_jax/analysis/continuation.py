"""Pseudo-arclength continuation of gaits: branches, fans of branches, and branch switching.

`continuation` follows the fixed point of the step map (or of the k-step map) of a model as
one scalar parameter changes (`augmented` has the system and its corrector): a tangent
predictor, a Newton corrector on the bordered system, an adaptive arclength step, stops at
`to`, at a step failure of the walker, where the parameter leaves its valid range, or after
`max_points`. Special points (`bifurcation`) are detected by sign changes of the test
functions between points and located along the arclength. `continuation_fan` runs branches
from several values of a second parameter as the lanes of one batched corrector (a lane
that stops early is masked); `switch_branch` starts the period-2 branch at a period doubling.

Everything runs through one compiled function, `augmented.correct_batch`; the predictor, the
tangents and the step control are a few numpy operations per point on the host.
"""

import dataclasses
import math

import jax.numpy as jnp
import numpy as np

from btslip_jax.analysis import augmented
from btslip_jax.analysis.augmented import Lanes, System, left_null, tangent
from btslip_jax.analysis.bifurcation import active_tests, locate, multipliers, stable
from btslip_jax.analysis.branch import Branch
from btslip_jax.analysis.fixed_point import tolerances
from btslip_jax.constants import CAUSES, Cause
from btslip_jax.mechanics.model import Model, parameters, replace
from btslip_jax.simulation.progress import emit

DEFAULTS = {"h": 0.02, "h_min": 1e-5, "h_max": 0.1, "max_points": 200, "max_iter": 8,
            "period": 1, "beta_max": 1e-7}
"""Default settings: h the first arclength step (units: the parameter's span |to - p0| and
the state's SI units / rad), h_min / h_max its bounds, max_points, max_iter Newton
evaluations of a correction, beta_max the largest unfolding parameter |beta| of a neutral
model's point: beyond it the branch stops ("beta"). On a period-1 branch beta stays at the
integration noise (~1e-12); from a period doubling of a neutral model the two-step map has,
generically, no fixed point at the pinned speed: the orbit drifts along the speed family by
an amount that grows with the period-2 amplitude, and beta measures that drift."""


def names(model):
    """The parameter names a branch of `model` can follow: `parameters(model)` and, for a
    model whose gaits form a family by speed (or with a gain freed), "speed"."""
    return ("speed",) + tuple(parameters(model))


def check_arguments(model, param, to, free_gain=None):
    """Check a continuation's arguments before anything is solved (ValueError naming the
    problem: an unknown parameter with the valid ones, `to` outside the parameter's valid
    range, a freed gain where the speed is not an outcome, ...). Returns (neutral, to)."""
    if not isinstance(model, Model):
        raise TypeError(f"model must be a btslip_jax Model, got {type(model).__name__}")
    valid = names(model)
    if param not in valid:
        raise ValueError(f"unknown parameter {param!r} for a {type(model.controller).__name__} "
                         f"model; valid: {', '.join(valid)}")
    neutral = bool(model.controller.neutral_speed)
    m = model.controller.gains().shape[0]
    if free_gain is not None:
        if neutral:
            raise ValueError("free_gain needs a model whose speed is an outcome (nmF): the "
                             "gaits of this model form a family by speed")
        if not (isinstance(free_gain, int | np.integer) and 0 <= free_gain < m):
            raise ValueError(f"free_gain must index the {m} gains, got {free_gain!r}")
    if param == "speed" and not (neutral or free_gain is not None):
        raise ValueError("the speed of this model is an outcome: free a gain (free_gain=) "
                         "to continue in speed")
    to = float(to)
    if not math.isfinite(to):
        raise ValueError(f"to must be a finite number, got {to!r}")
    if param == "speed":
        if to <= 0:
            raise ValueError(f"to must be a speed > 0 m/s, got {to!r}")
    else:
        try:
            replace(model, **{param: to})
        except ValueError as err:
            raise ValueError(f"to = {to!r} is outside the valid range of {param}: {err}") \
                from None
    return neutral, to


def _start_state(gait):
    """(S: Float[5], U or None) of a Gait, a SpecialPoint or a section state."""
    S = getattr(gait, "S", gait)
    U = getattr(gait, "U", None)
    S = np.asarray(S, float)
    if S.shape != (5,) or not np.all(np.isfinite(S)):
        raise ValueError(f"the start must be a Gait or a finite section state Float[5], got "
                         f"{S!r}")
    return S, (None if U is None else np.asarray(U, float))


def _lane(model, gait, param, to, free_gain, period):
    """A lane's (System, zeta0, to) from its start, before the start is corrected."""
    neutral, to = check_arguments(model, param, to, free_gain)
    S, U = _start_state(gait)
    if U is not None and U.shape == model.controller.gains().shape:
        model = replace(model, controller=model.controller.with_gains(jnp.asarray(U)))
    p0 = float(S[0]) if param == "speed" else parameters(model)[param]
    if to == p0:
        raise ValueError(f"to = {to!r} is the start's {param} itself")
    x = np.concatenate([S[1:], [0.0 if neutral else float(model.controller.gains()
                                                            [free_gain])]]) \
        if neutral or free_gain is not None else S
    scale = np.r_[np.ones(5), abs(to - p0)]
    system = System(model, jnp.asarray(S[0]), jnp.eye(5)[0], jnp.asarray(scale), param,
                    free_gain, neutral, period)
    return system, np.r_[x, p0] / scale, to


def _null(Fzeta):
    """The null vector of Fzeta: Float[5 6] by SVD, and its smallest singular value over its
    largest (about 0: a second null direction, a branch point)."""
    _, s, Vt = np.linalg.svd(Fzeta)
    return Vt[-1], s[-1] / s[0]


def _begin(lanes, zeta0, to, strict, direction=None, unfold=True):
    """Correct the lanes' starts: the residual there, the unfolding direction w of a neutral
    model, the corrected start, its tangent towards `to` (or along `direction`, branch
    switching; unfold False keeps the systems' w). Returns (the corrections at the starts,
    their tangents, per-lane errors or None). strict: raise ValueError instead of marking a lane."""
    st, B = lanes.settings, lanes.B
    e_p = np.tile(np.eye(6)[5], (B, 1))
    first = lanes.correct(zeta0, e_p, zeta0[:, 5], np.ones(B, int))
    errors = [None] * B
    start_tol = max(1e-6, 100 * st["accept"])
    for i in range(B):
        res = first["residual"][i]
        if strict and not res < start_tol:
            if first["cause"][i] != Cause.none:
                raise ValueError(f"the start is not a gait: its step fails "
                                 f"({CAUSES[int(first['cause'][i])]})")
            raise ValueError(f"the start is not a gait of this model: residual max |P(S) - S| "
                             f"= {res:.3g} (> {start_tol:.1g})")
    for i, s in enumerate(lanes.systems):
        if unfold and s.neutral and np.all(np.isfinite(first["A"][i])):
            lanes.set_w(i, left_null(first["A"][i]))
    if direction is None:
        n, c, start = e_p, zeta0[:, 5], zeta0
    else:  # a step of eps along the new direction, from the bifurcation point
        n, c, start = direction, np.sum(direction * zeta0, 1) + st["eps"], \
            zeta0 + st["eps"] * direction
    r = lanes.correct(start, n, c)
    t = np.zeros((B, 6))
    for i in range(B):
        if not r["converged"][i]:
            cause = int(r["cause"][i])
            errors[i] = "start: " + (f"the step fails ({CAUSES[cause]})" if cause else
                                     f"Newton did not converge (residual "
                                     f"{r['residual'][i]:.3g})")
            continue
        if direction is None:
            v, ratio = _null(r["Fzeta"][i])
            if ratio < 1e-10:  # two null directions: a branch point
                errors[i] = "start: the start is a branch point (two tangents)"
            towards = np.sign(to[i] / lanes.systems[i].scale[5] - zeta0[i, 5])
            if abs(v[5]) < 1e-9:
                errors[i] = "start: the start is a fold (the branch does not move in p)"
            t[i] = v * np.sign(v[5]) * towards
        else:
            t[i] = tangent(r["Fzeta"][i], direction[i])
    if strict and errors[0] is not None:
        raise ValueError(f"the branch cannot start: {errors[0][7:]}")
    return r, t, errors


def _run(lanes, zeta0, to, strict=True, direction=None, unfold=True, progress=None,
         label="branch"):
    """Continue every lane; returns one Branch per lane."""
    st, B = lanes.settings, lanes.B
    r0, t, errors = _begin(lanes, zeta0, to, strict, direction, unfold)
    scale = np.stack([np.asarray(s.scale) for s in lanes.systems])
    to_z = np.asarray(to) / scale[:, 5]
    zeta = r0["zeta"].copy()
    h = np.full(B, st["h"])
    done = np.array([e is not None for e in errors])
    stop = [e or "" for e in errors]
    points = [[] for _ in range(B)]
    last_cause = [0] * B  # the step failure met since the last accepted point
    intervals = []
    tests_on = [active_tests(s) for s in lanes.systems]
    for i in range(B):
        if not done[i]:
            points[i].append(_record(lanes.systems[i], r0, i, t[i]))
    e_p = np.eye(6)[5]
    reported = None
    while not done.all():
        pred = zeta + h[:, None] * t
        cross = (pred[:, 5] - to_z) * (zeta[:, 5] - to_z) <= 0
        sig_to = (to_z - zeta[:, 5]) / np.where(t[:, 5] == 0, 1.0, t[:, 5])
        start = np.where(cross[:, None], zeta + sig_to[:, None] * t, pred)
        n = np.where(cross[:, None], e_p, t)
        c = np.where(cross, to_z, np.sum(t * pred, 1))
        r = lanes.correct(start, n, c, np.where(done, 0, st["max_iter"]))
        for i in np.flatnonzero(~done):
            ok = bool(r["converged"][i]) and \
                np.linalg.norm(r["zeta"][i] - start[i]) <= 2 * h[i] + 1e-12
            if ok:
                t_new = tangent(r["Fzeta"][i], t[i])
                ok = t_new @ t[i] > 0.9 or h[i] <= st["h_min"]
            if not ok:
                h[i] *= 0.5
                last_cause[i] = int(r["cause"][i]) or last_cause[i]
                if h[i] < st["h_min"]:  # the walker's failure where one was met, or Newton's
                    done[i] = True
                    stop[i] = CAUSES[last_cause[i]] if last_cause[i] else "corrector"
                continue
            last_cause[i] = 0
            rec = _record(lanes.systems[i], r, i, t_new)
            if rec is None:
                done[i], stop[i] = True, "range"
                continue
            prev = points[i][-1]
            for k in tests_on[i]:
                if np.sign(prev["tests"][k]) * np.sign(rec["tests"][k]) < 0:
                    intervals.append({"lane": i, "index": len(points[i]) - 1, "test": k,
                                      "zeta": prev["zeta"].copy(), "t": t[i].copy(), "a": 0.0,
                                      "w": np.array(lanes.systems[i].w),
                                      "b": float(t[i] @ (rec["zeta"] - prev["zeta"])),
                                      "fa": prev["tests"][k], "fb": rec["tests"][k]})
            if lanes.systems[i].neutral and abs(rec["zeta"][4]) > st["beta_max"]:
                done[i], stop[i] = True, "beta"  # no gait of P^k: it drifts along the family
                continue
            points[i].append(rec)
            zeta[i], t[i] = rec["zeta"], t_new
            if lanes.systems[i].neutral:  # keep the unfolding regular as the branch goes
                lanes.set_w(i, left_null(rec["A"]))
            k = int(r["evaluations"][i])
            h[i] = min(h[i] * 1.5, st["h_max"]) if k <= 3 else \
                (h[i] * 0.7 if k >= st["max_iter"] - 1 else h[i])
            if cross[i]:
                done[i], stop[i] = True, "to"
            elif len(points[i]) >= st["max_points"]:
                done[i], stop[i] = True, "max_points"
        n_done = sum(len(p) for p in points)
        if (n_done, int(done.sum())) != reported:  # a point or a branch more
            reported = (n_done, int(done.sum()))
            emit(progress, {"label": label, "done": n_done, "total": B * st["max_points"],
                            "unit": "points", "line": f"[{label}] {n_done} points, "
                            f"{reported[1]}/{B} branches done"})
    special = locate(lanes, intervals) if st.get("locate", True) else [[] for _ in range(B)]
    return [_branch(lanes.systems[i], points[i], special[i], stop[i], st) for i in range(B)]


def _record(system, r, i, t):
    """A point of lane i of the correction r, with its tangent t (None: out of range)."""
    pt = system.point(r["zeta"][i])
    if pt is None:
        return None
    p, S, U = pt
    tests = r["tests"][i].copy()
    tests[0] = t[5]  # the fold test from the oriented tangent (any constraint)
    return {"p": p, "S": S, "U": U, "zeta": r["zeta"][i].copy(), "t": t.copy(), "A": r["A"][i],
            "tests": tests, "residual": float(r["residual"][i]),
            "speed": float(r["speed"][i]), "step_time": float(r["step_time"][i])}


def _branch(system, points, special, stop, settings):
    if not points:
        return Branch(system.model, system.param, *(np.zeros((0,) + s) for s in
                      [(), (5,), (system.model.controller.gains().shape[0],), (), ()]),
                      np.zeros((0, 5), complex), np.zeros(0, bool), np.zeros(0),
                      np.zeros((0, 4)), np.zeros((0, 6)), (), stop,
                      _settings(system, settings))
    mult = np.stack([multipliers(p["A"]) for p in points])
    return Branch(
        model=system.model, param=system.param,
        p=np.array([p["p"] for p in points]), S=np.stack([p["S"] for p in points]),
        U=np.stack([p["U"] for p in points]), speed=np.array([p["speed"] for p in points]),
        step_time=np.array([p["step_time"] for p in points]), multipliers=mult,
        stable=np.array([stable(m, system.neutral) for m in mult]),
        residual=np.array([p["residual"] for p in points]),
        tests=np.stack([p["tests"] for p in points]), zeta=np.stack([p["zeta"] for p in points]),
        special=tuple(special), stop=stop, settings=_settings(system, settings))


def _settings(system, settings):
    return {**{k: v for k, v in settings.items() if k != "eps" or system.period > 1},
            "free_gain": system.free_gain, "neutral": system.neutral,
            "period": system.period, "pinned_speed": float(system.speed)
            if system.pinned and system.param != "speed" else None,
            "scale": float(system.scale[5]), "tests": list(augmented.TESTS)}


def _settings_of(model, kw):
    unknown = set(kw) - set(DEFAULTS) - {"tol", "locate"}
    if unknown:
        raise TypeError(f"unknown settings {sorted(unknown)}; valid: "
                        f"{sorted(set(DEFAULTS) | {'tol', 'locate'})}")
    st = {**DEFAULTS, **kw}
    st["tol"], st["accept"] = tolerances(model, kw.get("tol"))
    for key in ("h", "h_min", "h_max"):
        if not (isinstance(st[key], int | float) and st[key] > 0):
            raise ValueError(f"{key} must be > 0, got {st[key]!r}")
    if not st["h_min"] <= st["h"] <= st["h_max"]:
        raise ValueError(f"need h_min <= h <= h_max, got {st['h_min']}, {st['h']}, "
                         f"{st['h_max']}")
    if not (isinstance(st["max_points"], int) and st["max_points"] >= 2):
        raise ValueError(f"max_points must be an integer >= 2, got {st['max_points']!r}")
    return st


def continuation(model, gait, param, to, *, free_gain=None, progress=None, **settings) \
        -> Branch:
    """The branch of gaits of `model` from `gait` as `param` goes to `to`.

    gait: a `Gait` (find_gait) or a section state Float[5] of a gait of `model`. param: a
    `parameters(model)` name (k_N, mu, G, HAM_G, r, ...) or "speed" (models whose gaits form
    a family by speed, FMCH and VirtualPivot, or any model with free_gain). free_gain: None
    or the index of a gain solved for so that the speed stays the gait's (nmF). to: the
    parameter's end value (SI units / rad; m/s for the speed). settings: `DEFAULTS` and tol
    (the Newton target on max |F|; default `fixed_point.tolerances`), locate (False skips
    the location of special points). progress: as `sweep`'s (True: lines on stderr).

    Returns a `Branch`. Raises ValueError on an unknown parameter (listing the valid ones), a
    `to` outside the parameter's valid range, a start that is not a gait (its residual
    named) and a branch that cannot start (the start's Newton fails, a fold or a branch
    point at the start).
    """
    st = _settings_of(model, settings)
    system, zeta0, to = _lane(model, gait, param, to, free_gain, st["period"])
    lanes = Lanes([system], st)
    return _run(lanes, zeta0[None], [to], progress=progress, label="continuation")[0]


def continuation_fan(model, gaits, param, to, over, values, *, free_gain=None, progress=None,
                     **settings) -> list:
    """Branches in `param` (to `to`) for each of `values` of a second parameter `over`, as
    the lanes of one batched corrector (`continuation` for the arguments).

    gaits: one start for every lane (a Gait of `model`; each lane's Newton starts from it at
    its own value of `over`) or a sequence of starts, one per value. A lane whose start
    fails ends at once with its reason in `Branch.stop` (no points); a lane that stops
    early is masked while the others go on. Returns a list of Branches, one per value.
    """
    st = _settings_of(model, settings)
    values = [float(v) for v in values]
    if over == param or over not in parameters(model):
        raise ValueError(f"over must be a parameter other than {param!r}; valid: "
                         f"{', '.join(parameters(model))}")
    starts = list(gaits) if isinstance(gaits, list | tuple) else [gaits] * len(values)
    if len(starts) != len(values):
        raise ValueError(f"{len(starts)} starts for {len(values)} values")
    lanes = []
    for v, g in zip(values, starts, strict=True):
        try:
            m = replace(model, **{over: v})
        except ValueError as err:
            raise ValueError(f"{over} = {v!r}: {err}") from None
        lanes.append(_lane(m, g, param, to, free_gain, st["period"]))
    systems, zeta0, to = zip(*lanes, strict=True)
    return _run(Lanes(list(systems), st), np.stack(zeta0), list(to), strict=False,
                progress=progress, label="fan")


def switch_branch(branch: Branch, special, to, *, eps=1e-3, progress=None, **settings) \
        -> Branch:
    """The period-2 branch (a fixed point of the two-step map: asymmetric steps) that
    starts at the period doubling `special` of `branch`, continued towards `to`.

    The new branch leaves the bifurcation point along the second null direction of the
    two-step system's Jacobian there (the first is the period-1 branch); eps: the first
    step along it (scaled units). The period-2 branch goes to whichever side of the
    bifurcation it exists on: `to` bounds it.
    """
    if special.kind != "period_doubling":
        raise ValueError(f"branch switching starts at a period doubling, got a {special.kind}")
    if branch.settings["period"] != 1:
        raise ValueError("branch switching starts on a period-1 branch")
    st = _settings_of(branch.model, {**settings, "period": 2})
    st["eps"] = float(eps)
    model = branch.model if branch.param == "speed" else \
        replace(branch.model, **{branch.param: special.p})
    s1, zeta0, to = _lane(model, special, branch.param, to, branch.settings["free_gain"], 1)
    lanes = Lanes([s1], st)
    lanes.unfold_at(zeta0)  # the period-1 map's neutral vector (A^2 has two multipliers at 1)
    t1 = _null(lanes.at(zeta0)["Fzeta"])[0]
    lanes = Lanes([dataclasses.replace(lanes.systems[0], period=2)], st)
    Vt = np.linalg.svd(lanes.at(zeta0)["Fzeta"])[2]
    a = Vt[-2:] @ t1  # the two-step map's null space holds t1 and the new direction
    t2 = Vt[-2:].T @ np.array([-a[1], a[0]])
    return _run(lanes, zeta0[None], [to], direction=(t2 / np.linalg.norm(t2))[None],
                unfold=False, progress=progress, label="period 2")[0]

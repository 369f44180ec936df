"""Critical shocks along directions of the section state (issue 23, item 4(b)).

A shock of magnitude m along a direction d (a unit vector in scaled coordinates) moves the
start of a walk from the gait's section state S* to S* + m d scale, component by component,
scale the per-component band `SECTION_SCALE` (0.05 m/s, 0.01 m, 0.05 m/s, 1 deg, 10 deg/s:
one unit is one band). The critical shock along d is the smallest m from which the walk is
unstable by `rule`; the minimal critical shock is the minimum over the directions (the
quantity of Attractors.jl's `minimal_critical_shock`, there found by black-box optimisation
or brute force over all of state space; here by bisection along each of a set of
directions, all directions walked together in one batched engine call per round).
"""

import math
from typing import NamedTuple

import numpy as np

from btslip_jax.analysis.basin import sweep_states
from btslip_jax.analysis.bisection import first_failures
from btslip_jax.analysis.gait import find_gait
from btslip_jax.analysis.push import SECTION_SCALE
from btslip_jax.constants import CAUSES, check_rule
from btslip_jax.simulation.progress import emit


class CriticalShock(NamedTuple):
    """The result of `critical_shock`, per direction (k of them) and over all of them.

    directions: Float[k 5], unit rows in scaled coordinates. value: Float[k], the critical
    magnitude in scaled units (the unstable end of the bracket; inf where none was unstable
    up to hi; 0 for all when S* itself is unstable). bracket: Float[k 2], (stable magnitude,
    unstable magnitude), at most tol apart where found (NaN for an end not found). shock:
    Float[k 5], SI / rad, the perturbation S0 - S* at the unstable end (NaN where not
    found). cause: tuple of k failure causes (CAUSES) of the walk at the unstable end ("none":
    it walked all its steps but is unstable by the rule, or none was unstable). steps:
    Int[k], steps walked there (-1 where not found). found: Bool[k].
    minimum, argmin: the minimal critical shock (scaled units) and its direction's row
    (-1 if none found); direction: Float[5] that row (NaN if none). S: Float[5] S*; scale:
    Float[5] the units of a scaled coordinate; rule, steps_walked (the walks' length), tol,
    hi, rounds (bisection rounds walked) and walks (engine walks in all, S* included).
    """

    directions: np.ndarray
    value: np.ndarray
    bracket: np.ndarray
    shock: np.ndarray
    cause: tuple
    steps: np.ndarray
    found: np.ndarray
    minimum: float
    argmin: int
    direction: np.ndarray
    S: np.ndarray
    scale: np.ndarray
    rule: str
    steps_walked: int
    tol: float
    hi: float
    rounds: int
    walks: int


def random_directions(n, seed=0):
    """n directions drawn uniformly on the unit sphere of the 5-D scaled section space:
    Float[n 5], unit rows (normalised standard normal draws of numpy's default_rng(seed))."""
    if int(n) != n or n < 1:
        raise ValueError(f"n_directions must be an integer >= 1, got {n!r}")
    d = np.random.default_rng(seed).standard_normal((int(n), 5))
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def check_directions(directions):
    """Directions as unit rows: Float[k 5]; ValueError unless finite, of shape (k, 5) with
    k >= 1, and every row nonzero."""
    d = np.asarray(directions, float)
    if d.ndim != 2 or d.shape[1] != 5 or len(d) == 0:
        raise ValueError(f"directions must have shape (k, 5), k >= 1 (xd, y, yd, phi, phid "
                         f"in scaled units), got shape {d.shape}")
    if not np.all(np.isfinite(d)):
        raise ValueError("directions must be finite (no NaN or inf)")
    norm = np.linalg.norm(d, axis=1, keepdims=True)
    if np.any(norm == 0):
        raise ValueError(f"directions must be nonzero rows, rows {np.flatnonzero(norm == 0)} "
                         "are zero")
    return d / norm


def critical_shock(model, gait=None, directions=None, *, n_directions=64, seed=0,
                   scale=SECTION_SCALE, steps=50, rule="survive", tol=0.01, hi=40.0,
                   trials=4, progress=False, **engine):
    """The critical shock of `model`'s gait (default `find_gait(model)`) along each
    direction: the smallest magnitude m (scaled units) for which the walk of `steps` steps
    from S* + m d scale is unstable by `rule` (RULES; default "survive": it falls), the
    gait's speed the target.

    directions: Float[k 5] in scaled coordinates (normalised here), or None for
    `n_directions` random unit directions (`random_directions(n_directions, seed)`). scale:
    Float[5] > 0, SI / rad per scaled unit (default SECTION_SCALE). tol: bracket width in
    scaled units; hi: the largest magnitude tried. Batched bisection: S* is walked first (if
    it is unstable every critical shock is 0), then `analysis.bisection.first_failures` with
    `trials` magnitudes per direction and round, all directions in one engine call
    (`sweep_states`; engine: its options, e.g. lanes), so a bracket shrinks by trials + 1
    per round, down to tol. progress: as
    `simulation.sweep` (one event per round). Returns a `CriticalShock`.
    """
    check_rule(rule)
    if not (isinstance(tol, int | float) and tol > 0):  # NaN fails tol > 0
        raise ValueError(f"tol must be a positive number of scaled units, got {tol!r}")
    if not (isinstance(hi, int | float) and math.isfinite(hi) and hi > tol):
        raise ValueError(f"hi must be a finite number of scaled units above tol, got {hi!r}")
    if int(trials) != trials or trials < 1:
        raise ValueError(f"trials must be an integer >= 1, got {trials!r}")
    if int(steps) != steps or steps < 1:
        raise ValueError(f"steps must be an integer >= 1, got {steps!r}")
    scale = np.asarray(scale, float)
    if scale.shape != (5,) or not np.all(np.isfinite(scale) & (scale > 0)):
        raise ValueError(f"scale must be 5 finite numbers > 0, got {scale!r}")
    d = random_directions(n_directions, seed) if directions is None else \
        check_directions(directions)
    gait = find_gait(model) if gait is None else gait
    S, k, trials = np.asarray(gait.S, float), len(d), int(trials)
    label = f"critical shock, {model.name}, {k} directions"
    walked = [0]

    def fates(rows, mags):
        """Walks from S* + mags d[rows] scale: (unstable, cause, steps), each [n]."""
        out, _ = sweep_states(model, S + mags[:, None] * d[rows] * scale, steps, rule=rule,
                              target_speed=float(gait.speed), progress=False, **engine)
        walked[0] += len(rows)
        return ~np.asarray(out["stable"]), out["cause"], out["steps"]

    def after_round(r, rounds, n_open):
        emit(progress, {"label": label, "done": r, "total": rounds, "unit": "rounds",
                        "line": f"[{label}] round {r}/{rounds}: {n_open} brackets above tol"})

    unstable, c0, n0 = fates(np.zeros(1, int), np.zeros(1))
    if unstable[0]:  # S* itself: every critical shock is 0
        lo, up = np.full(k, np.nan), np.zeros(k)
        cause, n_steps, done = np.full(k, c0[0]), np.full(k, n0[0]), 0
    else:
        lo, up, cause, n_steps, done = first_failures(fates, k, hi, tol, trials, after_round)
    found = np.isfinite(up)
    value = np.where(found, up, np.inf)
    shock = np.where(found[:, None], np.nan_to_num(up)[:, None] * d * scale, np.nan)
    argmin = int(np.argmin(value)) if found.any() else -1
    return CriticalShock(
        directions=d, value=value, bracket=np.stack([lo, up], axis=1), shock=shock,
        cause=tuple(CAUSES[int(x)] for x in cause), steps=np.where(found, n_steps, -1),
        found=found, minimum=float(value[argmin]) if argmin >= 0 else math.inf, argmin=argmin,
        direction=d[argmin] if argmin >= 0 else np.full(5, np.nan), S=S, scale=scale,
        rule=rule, steps_walked=int(steps), tol=float(tol), hi=float(hi), rounds=done,
        walks=walked[0])

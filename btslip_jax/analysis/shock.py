"""The critical push: the smallest trunk-rate push at a touchdown that makes a walker fall.

The push is the paper's (§3.2, `analysis/push.py`): at the touchdown that starts stride
`stride` (the touchdown of step 2 (stride - 1), from the gait's mid-stance section) the trunk
rate phid is *set* to the push value, phid := sign * magnitude. The magnitude is the set
value's distance from 0, as the paper's "phid := -50 deg/s" is a push of 50 deg/s; it is not
the change of phid (at the touchdown the steady gait's phid is a few deg/s, so a magnitude
near that of the steady rate, with its sign, is hardly a push at all). sign -1, the paper's
push, pitches the trunk forward (phi falls; docs/conventions.md), sign +1 backward.
"""

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from btslip_jax.analysis.bisection import first_failures
from btslip_jax.analysis.gait import find_gait
from btslip_jax.constants import CAUSES, DEG, Cause
from btslip_jax.simulation.exported import exported_jit
from btslip_jax.simulation.walk import walk, walk_jit


class CriticalPush(NamedTuple):
    """The result of `critical_push`; rates in rad/s (magnitudes: phid := sign * magnitude).

    value: the smallest falling magnitude found (the falling end of the bracket); inf if the
    walker never fell up to `hi`; 0.0 if it falls within the horizon without a push.
    bracket: (recovering magnitude, falling magnitude), at most tol apart when found (NaN for
    an end not found). cause: failure cause of the walk at the falling end ("none" if none
    fell). fall_step: steps completed from the push step on before that fall (-1 if none
    fell). steps_after: the horizon, steps from the push step on. sign: -1 or +1. found:
    whether a falling magnitude up to `hi` was found.
    """

    value: float
    bracket: tuple
    cause: str
    fall_step: int
    steps_after: int
    sign: int
    found: bool


def _after_push(model, S, clock, phids, steps):
    """Walks of `steps` steps from the section S (Float[5]) with the preflex clock `clock`
    (s), one per push phids: Float[n] (rad/s) set at the first touchdown: (n_steps, cause),
    Int[n] each."""

    def one(phid):
        pushes = jnp.full((steps,), jnp.nan).at[0].set(phid)
        w = walk(model, S, steps, pushes=pushes, rule="survive", clock=clock)
        return w.n_steps, w.cause

    return jax.vmap(one)(phids)


_after_push_jit = exported_jit(_after_push)


def critical_push(model, gait=None, *, sign=-1, stride=4, steps_after=76, tol=0.1 * DEG,
                  hi=400 * DEG, lanes=4):
    """The smallest push magnitude (rad/s) with which `model` falls (any failure cause: rule
    "survive") within `steps_after` steps from the push step on, the push setting
    phid := sign * magnitude at the touchdown that starts stride `stride` of the steady
    `gait` (default `find_gait(model)`).

    Batched bisection (`analysis.bisection.first_failures`): the walk without a push first (a
    walker that falls without one has the critical push 0.0), then rounds of `lanes`
    magnitudes in one vmapped walk each: the first evenly on (0, hi], each later one evenly
    inside the bracket (the last recovering magnitude, the first falling one), so the
    bracket shrinks by lanes + 1 per round, down to `tol`. The steps before the push are
    walked once. Where falls and recoveries alternate, the smallest transition seen at each
    round's resolution is followed.
    Returns a `CriticalPush`.
    """
    if sign not in (-1, 1):
        raise ValueError(f"sign must be -1 or +1, got {sign!r}")
    if not (isinstance(tol, (int, float)) and tol > 0):  # NaN fails tol > 0
        raise ValueError(f"tol must be a positive number of rad/s, got {tol!r}")
    if not (isinstance(hi, (int, float)) and math.isfinite(hi) and hi > tol):
        raise ValueError(f"hi must be a finite number of rad/s above tol, got {hi!r}")
    if int(steps_after) != steps_after or steps_after < 1:
        raise ValueError(f"steps_after must be an integer >= 1, got {steps_after!r}")
    if int(stride) != stride or stride < 1:
        raise ValueError(f"stride must be an integer >= 1, got {stride!r}")
    if int(lanes) != lanes or lanes < 2:
        raise ValueError(f"lanes must be an integer >= 2, got {lanes!r}")
    steps_after, lanes = int(steps_after), int(lanes)
    gait = find_gait(model) if gait is None else gait
    k_push = 2 * (int(stride) - 1)
    S, clock = jnp.asarray(gait.S, float), None
    if k_push:
        w = walk_jit(model, S, k_push, rule="survive")
        if int(w.cause) != Cause.none:
            raise RuntimeError(f"critical_push: the unpushed walk fails before the push "
                               f"({CAUSES[int(w.cause)]} at step {int(w.n_steps)})")
        S, clock = w.S[-1], w.clock
    clock = model.controller.section_clock() if clock is None else clock

    def fates(rows, mags):
        """Walks after the pushes phid := sign mags: (fell, cause, steps), each [n]."""
        n, c = _after_push_jit(model, S, jnp.asarray(clock, float),
                               jnp.asarray(sign * mags, float), steps_after)
        return np.asarray(c) != 0, np.asarray(c), np.asarray(n)

    fell, c0, n0 = fates(None, np.full(lanes, np.nan))  # no push (one batch shape)
    if fell[0]:
        return CriticalPush(0.0, (math.nan, 0.0), CAUSES[int(c0[0])], int(n0[0]), steps_after,
                            sign, True)
    b = first_failures(fates, 1, hi, tol, lanes)
    if np.isnan(b.up[0]):
        return CriticalPush(math.inf, (float(hi), math.nan), "none", -1, steps_after, sign,
                            False)
    return CriticalPush(float(b.up[0]), (float(b.lo[0]), float(b.up[0])), CAUSES[b.cause[0]],
                        int(b.steps[0]), steps_after, sign, True)

"""Event location: the Illinois method (bracketed regula falsi) on a step's interpolant.

One update rule, `illinois_update`, serves both integrators. The diffrax steps use
`Illinois`, an optimistix root finder, as the root finder of their `diffrax.Event`s, on the
event condition along the step's dense output. The batched engine samples the condition at
Chebyshev points of the step in one vectorized evaluation and runs the same update on their
polynomial interpolant (`interpolant_root`): a few evaluations in parallel instead of a
sequence, which is what a batched loop pays for. A bracketing method cannot leave the step
it is given: it converges for any continuous condition that changes sign over the step
(where Newton from the end of the step may not, e.g. when the event lies at the very start
of a step).

References: M. Dowell, P. Jarratt, "A modified regula falsi method for computing the root of
an equation", BIT 11 (1971) 168-174; R. P. Brent, "Algorithms for Minimization without
Derivatives" (1973), ch. 4 (the tolerance step); J.-P. Berrut, L. N. Trefethen, "Barycentric
Lagrange interpolation", SIAM Review 46 (2004) 501-517.
"""

from collections.abc import Callable
from typing import Any, ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx


class Bracket(eqx.Module):
    """A bracket [a, b] with f(a), f(b) of opposite signs (or one zero), the current estimate
    x, and which end the last update replaced (-1: a, +1: b, 0: none yet)."""

    a: jnp.ndarray
    fa: jnp.ndarray
    b: jnp.ndarray
    fb: jnp.ndarray
    x: jnp.ndarray
    side: jnp.ndarray


def _secant(a, fa, b, fb, xtol):
    """The secant point of [a, b], kept at least xtol / 2 inside the bracket (the
    "tolerance step" of Dekker and Brent): where f is tiny at one end, the secant point
    rounds onto that end, and without this step the bracket would never shrink below xtol
    (Illinois halves the far value each time, but from 1e-9 to the near value's 1e-36 is
    over 80 halvings, past any iteration limit)."""
    lo, hi = jnp.minimum(a, b), jnp.maximum(a, b)
    x = (a * fb - b * fa) / (fb - fa)
    ok = jnp.isfinite(x) & (x >= lo) & (x <= hi)
    m = jnp.minimum(0.5 * xtol, 0.5 * (hi - lo))
    x = jnp.clip(jnp.where(ok, x, 0.5 * (a + b)), lo + m, hi - m)
    return jnp.where(fb == 0, b, jnp.where(fa == 0, a, x))


def new_bracket(a, fa, b, fb, xtol=0.0) -> Bracket:
    """The bracket [a, b] with its end values; the first estimate is the secant point (kept
    xtol / 2 inside the bracket, see `illinois_update`)."""
    a, fa, b, fb = (jnp.asarray(v, float) for v in (a, fa, b, fb))
    return Bracket(a, fa, b, fb, _secant(a, fa, b, fb, xtol), jnp.zeros((), int))


def illinois_update(br: Bracket, fx, xtol=0.0) -> Bracket:
    """Replace the end of `br` whose value has the sign of fx = f(br.x) by x; halve the value
    kept at the other end when that end was kept in the previous update too (Illinois). The
    next estimate stays xtol / 2 inside the new bracket, so that a bracket wider than xtol
    shrinks at every update even where the secant point rounds onto one of its ends."""
    keep_a = jnp.sign(fx) == jnp.sign(br.fb)  # x replaces b
    fa = jnp.where(keep_a & (br.side == 1), 0.5 * br.fa, br.fa)
    fb = jnp.where(~keep_a & (br.side == -1), 0.5 * br.fb, br.fb)
    a, fa = jnp.where(keep_a, br.a, br.x), jnp.where(keep_a, fa, fx)
    b, fb = jnp.where(keep_a, br.x, br.b), jnp.where(keep_a, fx, fb)
    return Bracket(a, fa, b, fb, _secant(a, fa, b, fb, xtol), jnp.where(keep_a, 1, -1))


def converged(br: Bracket, xtol):
    """The bracket is narrower than xtol, or the estimate is an exact root."""
    return (jnp.abs(br.b - br.a) <= xtol) | (br.fa == 0) | (br.fb == 0)


def _scalar(f_val):
    """The conditions of a diffrax event as one scalar: diffrax passes every condition but the
    one that fired as exactly zero, so their sum is the condition that fired."""
    return sum(jax.tree.leaves(f_val))


class Illinois(optx.AbstractRootFinder):
    """Illinois root finder for `diffrax.Event`: brackets the root in the step that diffrax
    passes as `options = dict(lower=..., upper=...)` and never leaves it.

    rtol, atol: the bracket is narrowed to atol + rtol |x| (for event times: s).
    """

    rtol: float
    atol: float
    norm: ClassVar[Callable] = jnp.abs

    def _xtol(self, x):
        return self.atol + self.rtol * jnp.abs(x)

    def init(self, fn, y, args, options, f_struct, aux_struct, tags):
        lower = jnp.asarray(options["lower"], float)
        upper = jnp.asarray(options["upper"], float)
        f_lo = _scalar(fn(lower, args)[0])
        f_hi = _scalar(fn(upper, args)[0])
        return new_bracket(lower, f_lo, upper, f_hi, self._xtol(upper))

    def step(self, fn, y, args, options, state: Bracket, tags):
        f_val, aux = fn(state.x, args)
        new = illinois_update(state, _scalar(f_val), self._xtol(state.x))
        return new.x, new, aux

    def terminate(self, fn, y, args, options, state: Bracket, tags):
        return converged(state, self._xtol(state.x)), optx.RESULTS.successful

    def postprocess(self, fn, y, aux, args, options, state: Bracket, tags, result) -> Any:
        return state.x, aux, {}


def chebyshev_points(n):
    """(x: Float[n] Chebyshev-Lobatto points on [0, 1], increasing; their barycentric
    weights w: Float[n])."""
    j = np.arange(n)
    w = (-1.0) ** j
    w[0] *= 0.5
    w[-1] *= 0.5
    return (1.0 - np.cos(np.pi * j / (n - 1))) / 2.0, w


def barycentric(t, x, w, fx):
    """The polynomial interpolant of the values fx at the points x, evaluated at t."""
    d = t - x
    hit = d == 0
    d = jnp.where(hit, 1.0, d)
    p = jnp.sum(w * fx / d) / jnp.sum(w / d)
    return jnp.where(jnp.any(hit), jnp.sum(jnp.where(hit, fx, 0.0)), p)


def interpolant_root(fx, x, w, iterations=12):
    """Root in [0, 1] of the interpolant of fx: Float[n] sampled at the points x of
    `chebyshev_points`: the first sign change among the samples, narrowed by Illinois
    updates on the interpolant (its error at 9 points on a solver step is far below the
    solver's tolerance)."""
    change = jnp.sign(fx[:-1]) != jnp.sign(fx[1:])
    i = jnp.argmax(change)
    br = new_bracket(x[i], fx[i], x[i + 1], fx[i + 1])
    br = jax.lax.fori_loop(0, iterations,
                           lambda _, br: illinois_update(br, barycentric(br.x, x, w, fx)), br)
    return br.x

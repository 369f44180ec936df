"""The augmented system of a gait branch, F(x, p) = 0, its Newton corrector and test functions.

A branch is a curve of fixed points of the k-step map P^k (k = `period`) in (x, p): x are
five unknowns, p the continued parameter. Three kinds of unknowns x (`System`):

- all five section components, x = S (a model whose gaits are isolated, nmF);
- the speed pinned and an unfolding parameter beta, x = (S[1:], beta), for a model whose gaits
  form a family by speed (`controller.neutral_speed`: FMCH, VirtualPivot). Such a map has a
  multiplier 1 at every gait, so P(S) - S = 0 at a pinned speed is five equations of rank
  four. F = P(S) - S + beta w, with w the left null vector of dP/dS - I (at the last point
  of the branch: it is renewed as the branch goes), is square and regular, and beta = 0 at
  every solution, whatever w (Munoz-Almaraz et al. 2003's unfolding
  of a conservative family): the neutral mode never shows up as a fold;
- the speed pinned and a gain freed, x = (S[1:], U[free_gain]) (a gait at a prescribed speed
  of a model whose speed is an outcome, as `fixed_point(free_gain=)`).

p is a model field addressed by its `parameters` name (set with `replace`, traced), or
"speed", the pinned mid-stance speed xd. The corrector works in scaled coordinates
zeta = z / scale (the parameter in units of the branch's span), on the bordered system
[F(zeta); n . zeta - c] = 0: n the previous tangent (pseudo-arclength) or the parameter's
unit vector (a point at a prescribed p).

Test functions (`TESTS`), each a smooth function of the Jacobians whose sign change marks a
special point: fold, the parameter component of the tangent; a real multiplier through +1,
det(A - I) (A = dP^k/dS; for a neutral model the product of lambda - 1 over the multipliers
other than the neutral one); period doubling det(A + I); Neimark-Sacker det(A(2) - I), A(2) the
second compound matrix of A, whose
eigenvalues are the products lambda_i lambda_j (i < j), the bialternate-product test.
"""

import dataclasses
from itertools import combinations
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from btslip_jax.constants import Cause
from btslip_jax.mechanics.model import replace
from btslip_jax.simulation.step import step_map

TESTS = ("fold", "unit_multiplier", "period_doubling", "neimark_sacker")
"""The test functions, in the order of `Correction.tests`."""

_PAIRS = np.array(list(combinations(range(5), 2)))


class System(eqx.Module):
    """The augmented system F(z) = 0, z = (x: Float[5], p), of one branch.

    model: the walker; speed: the pinned mid-stance speed (m/s; where the speed is pinned and
    p is not the speed); w: Float[5] the unfolding direction (neutral models); scale: Float[6]
    the units of zeta = z / scale. param: the continued parameter's name ("speed" or a
    `parameters` name); free_gain: None or the index of the gain solved for; neutral: the
    speed is pinned and beta unfolds the speed family; period: k of P^k.
    """

    model: eqx.Module
    speed: jax.Array
    w: jax.Array
    scale: jax.Array
    param: str = eqx.field(static=True)
    free_gain: int | None = eqx.field(static=True, default=None)
    neutral: bool = eqx.field(static=True, default=False)
    period: int = eqx.field(static=True, default=1)

    @property
    def pinned(self):
        return self.neutral or self.free_gain is not None

    def selection(self):
        """(D: Float[r 6], c: Float[r]) with the raw inputs r = D z + c speed (numpy)."""
        rows = ([5 if self.param == "speed" else None] + [0, 1, 2, 3] if self.pinned
                else [0, 1, 2, 3, 4])
        rows += ([4] if self.free_gain is not None else []) + \
            ([5] if self.param != "speed" else [])
        D, c = np.zeros((len(rows), 6)), np.zeros(len(rows))
        for i, j in enumerate(rows):
            if j is None:
                c[i] = 1.0  # the pinned speed
            else:
                D[i, j] = 1.0
        return D, c

    def inputs(self, z):
        """The raw inputs r = (S: Float[5], the freed gain, p if a model field) at z.

        A matrix product, not slices and a concatenate: XLA on CPU (jaxlib 0.10.2, AVX2)
        miscompiles `jnp.concatenate([(s * z)[5][None], (s * z)[:4]])` under `vmap` with 16
        or more lanes (every other lane comes out shifted; tests/test_continuation.py keeps
        a check of it)."""
        D, c = self.selection()
        return jnp.asarray(D) @ z + jnp.asarray(c) * self.speed

    def point(self, zeta):
        """(p, S: Float[5], U: Float[m]) at a concrete zeta; None where p is outside its
        valid range (the model's field checks; a speed must be > 0)."""
        z = np.asarray(self.scale) * np.asarray(zeta)
        r = np.asarray(self.inputs(jnp.asarray(z)))
        p, model = float(z[5]), self.model
        if self.param == "speed":
            if not p > 0:
                return None
        else:
            try:
                model = replace(model, **{self.param: p})
            except ValueError:
                return None
        U = np.array(model.controller.gains())
        if self.free_gain is not None:
            U[self.free_gain] = r[5]
        return p, r[:5], U

    def beta(self, z):
        return z[4] if self.neutral else jnp.zeros_like(z[4])

    def walk(self, r):
        """P^k at the raw inputs r: (S_k, cause, step length sum m, time sum s)."""
        S, extras = r[:5], list(r[5:])
        model = self.model
        gain = extras.pop(0) if self.free_gain is not None else None
        if self.param != "speed":
            model = replace(model, **{self.param: extras.pop(0)})
        U = model.controller.gains()
        U = U if gain is None else U.at[self.free_gain].set(gain)

        def one(c, _):
            S, cause, L, T = c
            S1, info = step_map(model, S, U)
            return (S1, jnp.where(cause != Cause.none, cause, info.cause), L + info.step_length,
                    T + info.step_time), None

        zero = jnp.zeros_like(S[0])
        out, _ = jax.lax.scan(one, (S, jnp.zeros((), int), zero, zero), None,
                              length=self.period)
        return out


class Evaluation(NamedTuple):
    """F: Float[5]; Fzeta: Float[5 6] dF/dzeta; A: Float[5 5] dP^k/dS; cause (0: every step
    walks); speed: mean speed over the k steps, m/s; step_time: mean step time, s."""

    F: jax.Array
    Fzeta: jax.Array
    A: jax.Array
    cause: jax.Array
    speed: jax.Array
    step_time: jax.Array


def evaluate(system: System, zeta) -> Evaluation:
    """F, its Jacobian and the multipliers' matrix at zeta (one forward-mode pass)."""
    z = system.scale * zeta
    r = system.inputs(z)

    def walk(r):
        out = system.walk(r)
        return out[0], out

    Jr, (S1, cause, L, T) = jax.jacfwd(walk, has_aux=True)(r)
    D = jnp.asarray(system.selection()[0])  # d r / d z
    dbeta = jax.jacfwd(system.beta)(z)
    F = S1 - r[:5] + system.beta(z) * system.w
    Fz = Jr @ D - D[:5] + system.w[:, None] * dbeta[None, :]
    return Evaluation(F, Fz * system.scale[None, :], Jr[:, :5], cause, L / T,
                      T / system.period)


def compound2(A):
    """The second compound matrix of A: Float[5 5] -> Float[10 10], the 2x2 minors
    A[i, k] A[j, l] - A[i, l] A[j, k] over the pairs i < j, k < l."""
    i, j = _PAIRS[:, 0], _PAIRS[:, 1]
    return A[i[:, None], i] * A[j[:, None], j] - A[i[:, None], j] * A[j[:, None], i]


def tests(Fzeta, A, ref, neutral):
    """The test functions `TESTS`: Float[4].

    fold: the parameter component of the unit tangent (the null vector of Fzeta, oriented by
    the reference direction ref: Float[6]): it changes sign where the branch turns back in
    p, whatever the unknowns. unit_multiplier: det(A - I), or for a neutral model (whose A
    always has the multiplier 1) the product of lambda_j - 1 over the other multipliers.
    """
    eye = jnp.eye(5)
    t = jnp.linalg.solve(jnp.concatenate([Fzeta, ref[None]]), jnp.eye(6)[5])
    if neutral:
        lam = jnp.linalg.eigvals(A)
        other = jnp.arange(5) != jnp.argmin(jnp.abs(lam - 1))
        unit = jnp.real(jnp.prod(jnp.where(other, lam - 1, 1)))
    else:
        unit = jnp.linalg.det(A - eye)
    return jnp.stack([t[5] / jnp.linalg.norm(t), unit, jnp.linalg.det(A + eye),
                      jnp.linalg.det(compound2(A) - jnp.eye(10))])


class Correction(NamedTuple):
    """A corrected point: zeta: Float[6]; residual max |F|; Fzeta, A, tests, cause, speed,
    step_time at zeta (`Evaluation`, `tests` with the constraint's n as the reference: the
    fold test is meaningful for an arclength constraint only); evaluations of F; converged
    (residual below `accept`, every step walks, finite Jacobians)."""

    zeta: jax.Array
    residual: jax.Array
    Fzeta: jax.Array
    A: jax.Array
    tests: jax.Array
    cause: jax.Array
    speed: jax.Array
    step_time: jax.Array
    evaluations: jax.Array
    converged: jax.Array


def correct(system: System, zeta0, n, c, tol, accept, max_iter) -> Correction:
    """Newton on [F(zeta); n . zeta - c] = 0 from zeta0 (the bordered system).

    Stops when max |F| < tol, when it stalls below `accept` (the integration noise floor),
    when a step fails, or after max_iter evaluations. Everything returned is evaluated at the
    returned zeta (an iterate is kept only once evaluated).
    """

    def cond(s):
        return ~s["done"] & (s["k"] < max_iter)

    def iterate(s):
        zeta = s["next"]
        ev = evaluate(system, zeta)
        res = jnp.max(jnp.abs(ev.F))
        stalled = (res < accept) & (res > 0.5 * s["res"])
        done = (res < tol) | stalled | (ev.cause != Cause.none) | ~jnp.isfinite(res)
        M = jnp.concatenate([ev.Fzeta, n[None]])
        step = jnp.linalg.solve(M, -jnp.concatenate([ev.F, (n @ zeta - c)[None]]))
        return {"next": zeta + step, "zeta": zeta, "res": res, "ev": ev, "done": done,
                "k": s["k"] + 1}

    ev0 = jax.eval_shape(evaluate, system, zeta0)
    init = {"next": zeta0, "zeta": zeta0, "res": jnp.asarray(jnp.inf),
            "ev": jax.tree.map(lambda a: jnp.full(a.shape, jnp.nan, a.dtype)
                               if jnp.issubdtype(a.dtype, jnp.floating)
                               else jnp.zeros(a.shape, a.dtype), ev0),
            "done": jnp.asarray(False), "k": jnp.asarray(0)}
    s = jax.lax.while_loop(cond, iterate, init)
    ev = s["ev"]
    converged = (s["res"] < accept) & (ev.cause == Cause.none) & jnp.all(jnp.isfinite(ev.A)) & \
        jnp.all(jnp.isfinite(ev.Fzeta))
    return Correction(s["zeta"], s["res"], ev.Fzeta, ev.A,
                      tests(ev.Fzeta, ev.A, n, system.neutral), ev.cause, ev.speed,
                      ev.step_time, s["k"], converged)


correct_batch = eqx.filter_jit(
    eqx.filter_vmap(correct, in_axes=(0, 0, 0, 0, None, None, 0)))
"""`correct` over a batch of systems (stacked with `stack`) and starts: the one compiled
corrector of every branch, fan, location and start."""


def stack(systems):
    """Systems of the same kind stacked along a leading lane axis (numbers become arrays)."""
    return jax.tree.map(lambda *xs: jnp.stack([jnp.asarray(x, float) for x in xs]), *systems)


def tangent(Fzeta, prev):
    """The unit tangent of a branch: the null vector of Fzeta: Float[5 6], along `prev`."""
    t = np.linalg.solve(np.vstack([Fzeta, prev]), np.r_[np.zeros(5), 1.0])
    return t / np.linalg.norm(t)


class Lanes:
    """The branches being continued side by side: their systems (`stack`ed for the batched
    corrector) and the continuation's settings (tol, accept, max_iter, ...)."""

    def __init__(self, systems, settings):
        self.settings = settings
        self.set_systems(systems)

    def set_systems(self, systems):
        self.systems = list(systems)
        self.B = len(self.systems)
        self.stacked = stack(self.systems)

    def set_w(self, i, w):
        """Lane i's unfolding direction (a neutral model's) set to w: Float[5]."""
        w = np.asarray(w, float)
        w = -w if w @ np.asarray(self.systems[i].w) < 0 else w  # keep its orientation
        self.systems[i] = dataclasses.replace(self.systems[i], w=jnp.asarray(w))
        self.stacked = eqx.tree_at(lambda s: s.w, self.stacked, self.stacked.w.at[i].set(w))

    def at(self, zeta):
        """Lane 0's evaluation at zeta: Float[6], no Newton step (a dict of `Correction`'s
        fields)."""
        z = np.asarray(zeta, float)[None]
        return self._first(self.correct(z, np.eye(6)[5][None], z[:, 5], np.ones(1, int)))

    def on_arc(self, z, t, sigma):
        """Lane 0's correction at arclength sigma along the unit direction t from z (both
        Float[6]): Newton with the constraint t . zeta = t . z + sigma."""
        return self._first(self.correct((z + sigma * t)[None], t[None],
                                        np.array([t @ z + sigma])))

    def unfold_at(self, zeta):
        """Lane 0's unfolding direction (a neutral model's) from the multipliers at zeta."""
        if self.systems[0].neutral:
            self.set_w(0, left_null(self.at(zeta)["A"]))

    @staticmethod
    def _first(r):
        return {k: v[0] for k, v in r.items()}

    def correct(self, start, n, c, iters=None, systems=None):
        """`correct_batch` of numpy starts Float[B 6], constraints n: Float[B 6], c:
        Float[B] and evaluation budgets iters: Int[B] (default max_iter; 0: a masked lane)
        on the lanes' systems (or `systems`, stacked); a dict of numpy arrays."""
        st = self.settings
        iters = np.full(self.B, st["max_iter"]) if iters is None else iters
        r = correct_batch(self.stacked if systems is None else systems, jnp.asarray(start),
                          jnp.asarray(n), jnp.asarray(c), jnp.asarray(st["tol"]),
                          jnp.asarray(st["accept"]), jnp.asarray(iters))
        return {k: np.asarray(v) for k, v in r._asdict().items()}


def left_null(A):
    """The unit left eigenvector of A: Float[5 5] for its multiplier nearest 1 (the neutral
    speed mode's), Float[5]: w along it keeps the unfolded system regular (w outside the
    range of A - I). The nearest multiplier, not the null space of A - I, so that a second
    multiplier near 1 (a period-2 branch near its period doubling, A^2) does not pick
    another vector."""
    lam, V = np.linalg.eig(np.asarray(A).T)
    v = np.real(V[:, np.argmin(np.abs(lam - 1))])
    return v / np.linalg.norm(v)

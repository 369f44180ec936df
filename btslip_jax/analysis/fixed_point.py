"""Fixed points of the step map: Newton on P(S, U) - S = 0, and its implicit derivative.

One solver for every periodic gait in the package: `find_gait`, reflex tuning (`tune`) and the
experiments. The unknowns are the five components of the section state S, or, where the speed
is prescribed (`pin_speed`), the four others, plus a freed gain U[free_gain] if one is named (a
gait at a prescribed speed for a model whose speed is an outcome, nmF). With the speed pinned
and no gain freed the system has five equations for four unknowns, solved in least squares
(Gauss-Newton): it is consistent where the gaits form a family by speed (FMCH).

Jittable (a `lax.while_loop` of forward-mode Jacobians) and differentiable in the model's
parameters and the gains U: the derivative of the solution comes from the implicit function
theorem, dx/dp = -(dF/dx)^+ dF/dp at the solution (a custom JVP; the Newton iterations are
not differentiated), so `jax.jacfwd` of anything computed from a gait works.
"""

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp

from btslip_jax.constants import Cause
from btslip_jax.simulation.step import step_map


class FixedPoint(NamedTuple):
    """S: Float[5] the fixed point; U: Float[m] the gains there (U[free_gain] solved for);
    residual: max |P(S, U) - S|; J: Float[5 5] dP/dS at S (from Newton's last Jacobian; not
    differentiated: for derivatives of the multipliers take `jax.jacfwd` of `step_map` at S);
    cause: the failure code of the step from S (0: it walks); iterations: Newton iterations."""

    S: jnp.ndarray
    U: jnp.ndarray
    residual: jnp.ndarray
    J: jnp.ndarray
    cause: jnp.ndarray
    iterations: jnp.ndarray


class Problem(eqx.Module):
    """Which components are unknown: speed pinned or not, and the freed gain."""

    pin_speed: bool = eqx.field(static=True)
    free_gain: int | None = eqx.field(static=True)

    def split(self, S, U):
        x = S[1:] if self.pin_speed else S
        if self.free_gain is not None:
            x = jnp.concatenate([x, U[self.free_gain:self.free_gain + 1]])
        return x

    def join(self, x, S, U):
        n = 4 if self.pin_speed else 5
        S = S.at[1:].set(x[:4]) if self.pin_speed else x[:5]
        if self.free_gain is not None:
            U = U.at[self.free_gain].set(x[n])
        return S, U


def tolerances(model, tol=None, accept=None):
    """(tol, accept) of Newton: the target on max |P(S) - S| (default max(1e-12, 0.05 rtol),
    the integration noise floor) and the largest residual accepted where Newton stalls
    (default max(tol, 10 rtol)). Given values may be traced (`find_gait` passes them as
    inputs of its compiled solve)."""
    tol = max(1e-12, 0.05 * model.rtol) if tol is None else tol
    if accept is None:  # a float stays a float (static where the caller keeps it static)
        accept = max(tol, 10 * model.rtol) if isinstance(tol, float) else \
            jnp.maximum(tol, 10 * model.rtol)
    return tol, accept


def _step_jacobian(model, S, U):
    """P(S, U) - S, dP/d(S, U): Float[5 5+m] (one forward-mode pass), and the step's cause."""

    def P(z):
        S1, info = step_map(model, z[:5], z[5:])
        return S1, (S1, info.cause)

    Jz, (S1, cause) = jax.jacfwd(P, has_aux=True)(jnp.concatenate([S, U]))
    return S1 - S, Jz, cause


def _unknown_jacobian(problem, Jz):
    """d(P - S)/dx: the columns of the unknowns x of dP/d(S, U) - (I 0)."""
    D = Jz - jnp.eye(*Jz.shape)
    cols = list(range(1, 5) if problem.pin_speed else range(5))
    if problem.free_gain is not None:
        cols.append(5 + problem.free_gain)
    return D[:, cols]


def _newton(model, problem, S, U, tol, accept, max_iter, max_dx):
    def cond(c):
        return ~c["done"] & (c["k"] < max_iter)

    def iterate(c):
        x = c["x"]
        r, Jz, cause = _step_jacobian(model, *problem.join(x, S, U))
        Jx = _unknown_jacobian(problem, Jz)
        res = jnp.max(jnp.abs(r))
        better = res < c["best_res"]
        stalled = (res < accept) & (res > 0.5 * c["res"])
        done = (res < tol) | stalled | (cause != Cause.none) | ~jnp.isfinite(res)
        dx = jnp.linalg.lstsq(Jx, -r)[0]
        dx = dx * jnp.minimum(1.0, jnp.min(max_dx / jnp.maximum(jnp.abs(dx), 1e-300)))
        return {"x": jnp.where(done, x, x + dx), "res": res,
                "best": jnp.where(better, x, c["best"]),
                "best_res": jnp.where(better, res, c["best_res"]),
                "best_J": jnp.where(better, Jz, c["best_J"]), "cause": cause,
                "done": done, "k": c["k"] + 1}

    x0 = problem.split(S, U)
    big = jnp.asarray(1e300)
    init = {"x": x0, "res": big, "best": x0, "best_res": big,
            "best_J": jnp.full((5, 5 + U.shape[0]), jnp.nan), "cause": jnp.asarray(0),
            "done": jnp.asarray(False), "k": jnp.asarray(0)}
    c = jax.lax.while_loop(cond, iterate, init)
    return c["best"], c["best_res"], c["best_J"], c["cause"], c["k"]


@eqx.filter_custom_jvp
def _solve(model, U, problem, S, tol, accept, max_iter, max_dx):
    return _newton(model, problem, jax.lax.stop_gradient(S), jax.lax.stop_gradient(U), tol,
                   accept, max_iter, max_dx)


@_solve.def_jvp
def _solve_jvp(primals, tangents):
    model, U, problem, S = primals[:4]
    out = _solve(*primals)
    dmodel, dU = tangents[:2]
    if dmodel is None and dU is None:
        return out, (None,) * 5
    x, Jz, S0 = out[0], out[2], jax.lax.stop_gradient(S)
    dU = jnp.zeros_like(U) if dU is None else dU

    if dmodel is None:
        _, dF = jax.jvp(lambda u: _residual(model, problem, x, S0, u), (U,), (dU,))
    else:
        _, dF = eqx.filter_jvp(lambda m, u: _residual(m, problem, x, S0, u), (model, U),
                               (dmodel, dU))
    dx = -jnp.linalg.lstsq(_unknown_jacobian(problem, Jz), dF)[0]
    return out, (dx, None, None, None, None)


def _residual(model, problem, x, S, U):
    """P(S, U) - S at the unknowns x."""
    S, U = problem.join(x, S, U)
    return step_map(model, S, U)[0] - S


def fixed_point(model, S0, U=None, *, pin_speed=None, free_gain=None, tol=None, accept=None,
                max_iter=30, max_dx=None) -> FixedPoint:
    """The fixed point of the step map of `model` near the section state S0: Float[5].

    U: the gains (default the model's). pin_speed: None (all five components free) or the
    mid-stance speed xd (m/s) to hold. free_gain: None or the index of a gain to solve for
    (with pin_speed: a gait at that speed). tol: target on max |P(S) - S| (default
    max(1e-12, 0.05 rtol)); accept: the largest residual accepted where Newton stalls at the
    integration-noise floor (default max(tol, 10 rtol)); max_dx: the largest Newton step in
    any unknown, a scalar or one bound per unknown (Float[n], in the order of S's free
    components, then the freed gain; SI units / rad; None: undamped); a step that exceeds a
    bound is scaled down as a whole. Jittable; differentiable in the model's
    parameters and in U by the implicit function theorem (S0, the start, is not
    differentiated; nor is U[free_gain], an unknown).
    """
    U = model.controller.gains() if U is None else jnp.asarray(U, float)
    S = jnp.asarray(S0, float)
    if pin_speed is not None:
        S = S.at[0].set(pin_speed)
    problem = Problem(pin_speed=pin_speed is not None, free_gain=free_gain)
    tol, accept = tolerances(model, tol, accept)
    max_dx = jnp.inf if max_dx is None else jnp.asarray(max_dx, float)
    x, res, Jz, cause, k = _solve(model, U, problem, S, tol, accept, max_iter, max_dx)
    S, U = problem.join(x, S, U)
    return FixedPoint(S, U, res, jax.lax.stop_gradient(Jz[:, :5]), cause, k)

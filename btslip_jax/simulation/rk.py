"""One adaptive Runge-Kutta step with dense output, for the batched engine.

The state is y = (q, z): the body state q and the neural states z. A partitioned (IMEX)
Runge-Kutta step treats the mechanics explicitly and the neural dynamics implicitly:

    Q_i = q_n + h sum_{j<i} a_E[i,j] dq_j
    Z_i = z_n + h sum_{j<i} a_I[i,j] dz_j + h gamma dz_i,    (dq_i, dz_i) = f(t_i, Q_i, Z_i),

where the implicit stage equation for Z_i is one implicit-Euler step of the neural ODE from
the explicit sum, given the stage's legs Q_i: the controller solves it
(`neural_implicit`; for nmF's chain of first-order lags in closed form). With neural states
(nmF's 1 ms lags, stiff for an explicit method) the tableau is Kennedy and Carpenter's
ARK5(4)8L[2]SA (diffrax's KenCarp5), whose L-stable implicit part lets the mechanics, not the
lags, set the step size; without them (FMCH, quasi-static nmF) the step is Tsit5's, the
method of the diffrax steps.

The tableaux and interpolation weights are read from diffrax (`diffrax.Tsit5`,
`diffrax.KenCarp5`). Step-size control is diffrax's default PID controller (an I controller:
factor = clip(0.9 err^(-1/5), ...)) on the RMS norm of the error scaled by
atol + rtol max(|y0|, |y1|) over the components of q and z.

References: Ch. Tsitouras, Comput. Math. Appl. 62 (2011) 770-775; C. A. Kennedy, M. H.
Carpenter, Appl. Numer. Math. 136 (2019) 183-205 (ARK5(4)8L[2]SA).
"""

from typing import NamedTuple

import diffrax as dfx
import jax
import jax.numpy as jnp
import numpy as np

SAFETY, FACTOR_MIN, FACTOR_MAX = 0.9, 0.2, 10.0  # diffrax.PIDController's defaults
ERROR_ORDER = 5  # both methods: diffrax's error_order


class Method(NamedTuple):
    """A (possibly additive) Runge-Kutta tableau with s stages.

    a_E, a_I: Float[s s] strictly lower explicit / implicit coefficients; gamma: the
    implicit diagonal (stages 2..s); b, b_err: Float[s]; c: Float[s]; fsal: the last explicit
    stage is f_E(y1); dense: theta -> Float[s] weights w with y(theta) = y0 + h w . k."""

    a_E: np.ndarray
    a_I: np.ndarray | None
    gamma: float
    b: np.ndarray
    b_err: np.ndarray
    c: np.ndarray
    fsal: bool
    dense: object


def _square(tab):
    s = len(tab.b_sol)
    a = np.zeros((s, s))
    for i, row in enumerate(tab.a_lower):
        a[i + 1, : len(row)] = row
    return a


def _weights(interpolation, k, s):
    """theta -> Float[s] weights of diffrax's interpolation (evaluated on unit stage data)."""
    def dense(theta):
        kk = jax.tree.map(jnp.asarray, k)
        return interpolation(t0=0.0, t1=1.0, y0=jnp.zeros(s), y1=None, k=kk).evaluate(theta)

    return dense


def _tsit5():
    tab = dfx.Tsit5.tableau
    s = len(tab.b_sol)
    return Method(_square(tab), None, 0.0, np.asarray(tab.b_sol), np.asarray(tab.b_error),
                  np.concatenate([[0.0], tab.c]), True,
                  _weights(dfx.Tsit5.interpolation_cls, np.eye(s), s))


def _kencarp5():
    e, i = dfx.KenCarp5.tableau.tableaus
    s = len(e.b_sol)
    a_I = _square(i)
    return Method(_square(e), a_I, float(i.a_diagonal[1]), np.asarray(e.b_sol),
                  np.asarray(e.b_error), np.concatenate([[0.0], e.c]), False,
                  _weights(dfx.KenCarp5.interpolation_cls, (np.eye(s), np.zeros((s, s))), s))


TSIT5 = _tsit5()
KENCARP5 = _kencarp5()


def method_for(z) -> Method:
    """KenCarp5 (IMEX) for a state with neural states z (any non-empty leaf), else Tsit5."""
    return KENCARP5 if any(np.size(a) for a in jax.tree.leaves(z)) else TSIT5


class Attempt(NamedTuple):
    """One trial step: y1, the scaled error norm, the stage derivatives k (for the dense
    output) and f(t1, y1) if the method is FSAL."""

    y1: tuple
    err: jnp.ndarray
    k: list
    f1: tuple | None


def attempt(method: Method, f, solve, t, y0, f0, h, rtol, atol) -> Attempt:
    """Trial step of size h from (t, y0 = (q, z)) with f0 = f(t, y0).

    f(t, (q, z)) -> (dq, dz); solve(t, Q, Z_star, dt) -> Z, the neural state with
    Z = Z_star + dt dz(t, Q, Z) (used by implicit methods only)."""
    m = method
    ks = [f0]
    for i in range(1, len(m.b)):
        ti = t + m.c[i] * h
        Q = _combine(y0[0], h, m.a_E[i, :i], [k[0] for k in ks])
        if m.a_I is None:
            Z = _combine(y0[1], h, m.a_E[i, :i], [k[1] for k in ks])
        else:
            Z = solve(ti, Q, _combine(y0[1], h, m.a_I[i, :i], [k[1] for k in ks]),
                      h * m.gamma)
        ks.append(f(ti, (Q, Z)))
    y1 = _combine(y0, h, m.b, ks)
    err = error_norm(_combine(jax.tree.map(jnp.zeros_like, y0), h, m.b_err, ks), y0, y1,
                     rtol, atol)
    return Attempt(y1, err, ks, ks[-1] if m.fsal else None)


def _combine(y0, h, coeffs, ks):
    """y0 + h sum_j coeffs_j k_j over pytrees (zero coefficients skipped)."""
    idx = [j for j in range(len(coeffs)) if float(coeffs[j]) != 0.0]
    if not idx:
        return y0
    return jax.tree.map(lambda y, *kk: y + h * sum(float(coeffs[j]) * kj for j, kj in
                                                   zip(idx, kk, strict=True)),
                        y0, *[ks[j] for j in idx])


def error_norm(err, y0, y1, rtol, atol):
    """RMS of err / (atol + rtol max(|y0|, |y1|)) over every scalar component."""
    sq = jax.tree.map(lambda e, a, b: (e / (atol + rtol * jnp.maximum(jnp.abs(a), jnp.abs(b))))
                      ** 2, err, y0, y1)
    leaves = [x for x in jax.tree.leaves(sq) if x.size]
    n = sum(int(np.prod(x.shape)) for x in leaves)
    return jnp.sqrt(sum(jnp.sum(x) for x in leaves) / n)


def step_factor(err, accepted):
    """Step-size factor of diffrax's default PID (I) controller. err^(-1/5) is written
    exp(-log(err) / 5): XLA's CPU backend vectorizes exp and log, but calls the C library's
    pow per element (about 25 ns)."""
    fac = SAFETY * jnp.exp(jnp.log(err) * (-1.0 / ERROR_ORDER))
    lo = jnp.where(accepted, 1.0, FACTOR_MIN)
    hi = jnp.where(accepted, FACTOR_MAX, SAFETY)
    return jnp.clip(fac, lo, hi)


def dense(method: Method, y0, k, h, theta):
    """y(t0 + theta h) from the step's dense output (theta in [0, 1])."""
    w = method.dense(theta)
    return jax.tree.map(lambda y, *kk: y + h * sum(w[j] * kj for j, kj in enumerate(kk)),
                        y0, *k)

"""One adaptive Runge-Kutta step with dense output, for the batched engine.

The state is y = (q, z): the body state q and the neural states z. Without neural states
(FMCH, quasi-static nmF) the step is Tsit5's, the method of the diffrax steps. With them
(nmF's lags: 1 ms, stiff for an explicit method) `TSIT5_LAGS` is a partitioned step:
the mechanics by Tsit5's tableau, each neural component, z' = -lam z + g (its constant rate
lam, its forcing g from the body state and the components before it in its chain), by an
exponential formula exact for a cubic forcing polynomial, Hermite data of g at the step's
start and at each stage's own state (`Lags`). The lag is integrated exactly, so its stiffness
sets neither the stability nor the accuracy of the step; what remains is the error of the
cubic forcing, estimated from its defect at the midpoint of the step's dense output. The
rates are read off the vector field (-diag of d dz / dz), so the controller needs nothing
beyond its `neural_rhs`.

The engine's default for neural states is still `KENCARP5` (`method_for`: TSIT5_LAGS takes
fewer trial steps but costs more per step; docs/engine.md), the IMEX step of Kennedy and
Carpenter's ARK5(4)8L[2]SA (diffrax's KenCarp5: mechanics explicit, lags implicit, the
implicit stage solved in closed form by the controller's `neural_implicit`):

    Q_i = q_n + h sum_{j<i} a_E[i,j] dq_j
    Z_i = z_n + h sum_{j<i} a_I[i,j] dz_j + h gamma dz_i,    (dq_i, dz_i) = f(t_i, Q_i, Z_i).

Its implicit part has stage order 2, so the local error of nmF's delayed force grows like
h^2-h^3 and holds its step near 2 ms (docs/engine.md, "Where the time goes").

The tableaux and interpolation weights are read from diffrax (`diffrax.Tsit5`,
`diffrax.KenCarp5`). Step-size control is diffrax's default PID controller (an I controller:
factor = clip(0.9 err^(-1/5), ...)) on the RMS norm of the error scaled by
atol + rtol max(|y0|, |y1|) over the components of q and z.

References: Ch. Tsitouras, Comput. Math. Appl. 62 (2011) 770-775; C. A. Kennedy, M. H.
Carpenter, Appl. Numer. Math. 136 (2019) 183-205 (ARK5(4)8L[2]SA); M. Hochbruck, A.
Ostermann, Acta Numer. 19 (2010) 209-286 (exponential integrators, phi functions).
"""

import math
from typing import NamedTuple

import diffrax as dfx
import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

SAFETY, FACTOR_MIN, FACTOR_MAX = 0.9, 0.2, 10.0  # diffrax.PIDController's defaults
ERROR_ORDER = 5  # every method: diffrax's error_order


class Method(NamedTuple):
    """A (possibly additive) Runge-Kutta tableau with s stages.

    a_E, a_I: Float[s s] strictly lower explicit / implicit coefficients; gamma: the
    implicit diagonal (stages 2..s); b, b_err: Float[s]; c: Float[s]; fsal: the last explicit
    stage is f_E(y1); dense: theta -> Float[s] weights w with y(theta) = y0 + h w . k;
    lags: the exponential stages of the neural states (`Lags`; a_E and b then apply to q
    only)."""

    a_E: np.ndarray
    a_I: np.ndarray | None
    gamma: float
    b: np.ndarray
    b_err: np.ndarray
    c: np.ndarray
    fsal: bool
    dense: object
    lags: "Lags | None" = None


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


PHI_SERIES = 2.0
"""|z| below which `phis` sums the Taylor series of its highest phi (and recurs downward)."""


def phis(z, K):
    """phi_0(z), ..., phi_K(z) (Float[K+1 ...]) for z <= 0: phi_0 = e^z, phi_{k+1}(z) =
    (phi_k(z) - 1/k!) / z, phi_k(0) = 1/k!. For |z| >= PHI_SERIES that forward recurrence (its
    error grows by at most prod (k+1)/|z|); below, phi_K from its Taylor series sum_n z^n /
    (n+K)! (to 1e-17 relative for K >= 1), then phi_k = 1/k! + z phi_{k+1} downward.
    (M. Hochbruck, A. Ostermann, Acta Numer. 19 (2010) 209-286, eq. 2.10.)"""
    small = jnp.abs(z) < PHI_SERIES
    zs = jnp.where(small, z, 0.0)
    term = total = jnp.full_like(zs, 1.0 / math.factorial(K))
    for n in range(1, 24):
        term = term * zs / (n + K)
        total = total + term
    down = [total]
    for k in range(K - 1, -1, -1):
        down.insert(0, 1.0 / math.factorial(k) + zs * down[0])
    zl = jnp.where(small, -1.0, z)
    up = [jnp.exp(zl)]
    for k in range(K):
        up.append((up[-1] - 1.0 / math.factorial(k)) / zl)
    return jnp.stack([jnp.where(small, a, b) for a, b in zip(down, up, strict=True)])


class Lags(NamedTuple):
    """Exponential stages for neural states with constant rates: each component obeys
    z' = -lam z + g(t, q, z), lam >= 0 its rate and g its forcing, which depends on the body
    state and on the components before it in a chain, never on itself. Stage i is the exact
    solution at its node c_i for a forcing polynomial P_i in sigma = (t - t0) / h:

        Z_i = e^(-x c_i) z0 + h sum_m a_m int_0^c_i e^(-x (c_i - sigma)) sigma^m dsigma,

    x = lam h, where P_i is the cubic Hermite interpolant of g and dg/dt at the step's start
    (exact data) and at the stage itself (its stage state Q_i, Z_i). So a stiff lag costs
    nothing (x -> inf: Z_i -> g_i / lam, the quasi-steady value at the stage's own state, as
    the reduced system has it), and Z_i depends on no other stage: the mechanics' stages stay
    those of the explicit method, whose low stage order does not enter the lags. The stage's
    own data depend on Z_i only down the chain: fixed-point iteration solves for it exactly in
    as many iterations as z has components.

    vinv: per stage, the inverse confluent Vandermonde matrix, a = vinv @ (g(0), h g'(0),
    g(c_i), h g'(c_i))."""

    vinv: tuple


def _hermite(theta):
    """Inverse confluent Vandermonde matrix of the data (P(0), P'(0), P(theta), P'(theta))."""
    m = np.arange(4)
    return np.linalg.inv(np.array([np.eye(4)[0], np.eye(4)[1], theta ** m,
                                   m * theta ** np.maximum(m - 1, 0)]))


def lag_weights(vinv, theta, x):
    """([W_j], e^(-x theta)): Z(theta) = e^(-x theta) z0 + h sum_j W_j data_j for the
    polynomial forcing a = vinv @ data, with int_0^theta e^(-x (theta - s)) s^m ds =
    theta^(m+1) m! phi_(m+1)(-x theta). theta in [0, 1], x = lam h."""
    n = vinv.shape[0]
    ph = phis(-x * theta, n)
    M = [theta ** (m + 1) * math.factorial(m) * ph[m + 1] for m in range(n)]
    return [sum(float(vinv[m, j]) * M[m] for m in range(n)) for j in range(n)], ph[0]


TSIT5 = _tsit5()
KENCARP5 = _kencarp5()
TSIT5_LAGS = TSIT5._replace(lags=Lags(tuple(_hermite(float(c)) for c in TSIT5.c[1:])))


def method_for(z) -> Method:
    """KenCarp5 (IMEX) for a state with neural states z (any non-empty leaf), else Tsit5.
    TSIT5_LAGS takes 1.8x fewer trial steps on nmF but costs 4x more per trial step in the
    engine, so it is not the default (docs/engine.md, benchmarks/nmf_solver.py)."""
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
    Z = Z_star + dt dz(t, Q, Z) (used by the implicit KENCARP5 only)."""
    m = method
    if m.lags is not None:
        return _attempt_lags(m, f, t, y0, f0, h, rtol, atol)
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


class Forcing(NamedTuple):
    """What the dense output of `Lags` needs besides k: the Hermite data of the last stage's
    forcing polynomial (Float[4 n], z raveled: g(0), h g'(0), g(1), h g'(1)) and the rates lam
    (Float[n], 1/s)."""

    data: jnp.ndarray
    lam: jnp.ndarray


def _attempt_lags(m, f, t, y0, f0, h, rtol, atol) -> Attempt:
    """`attempt` with the neural states z by the exponential stages m.lags, q by m's explicit
    tableau. The rates lam are -diag(d dz / dz) at (t, y0). The error of z: the forcing's
    defect d = g(t0 + h/2) - P(1/2) at the midpoint of the step's dense output (q by m's
    interpolation, z by the last stage's formula) times the effect on z1 of the quartic
    correction d 16 sigma^2 (1 - sigma)^2 that removes it."""
    q0, z0 = y0
    zf0, unravel = ravel_pytree(z0)

    def dz(ti, Q, Z):
        return ravel_pytree(f(ti, (Q, unravel(Z)))[1])[0]

    lam = -jnp.diagonal(jax.jacfwd(lambda Z: dz(t, q0, Z))(zf0))

    def forcing(ti, Q, Z):
        return dz(ti, Q, Z) + lam * Z

    def data(ti, Q, Z, k):
        """g and h dg/dt at a state, along its f = k."""
        return [ravel_pytree(k[1])[0] + lam * Z,
                h * jax.jvp(forcing, (ti, Q, Z), (jnp.ones_like(ti), k[0],
                                                   ravel_pytree(k[1])[0]))[1]]

    start = data(t, q0, zf0, f0)
    ks, Z = [f0], zf0
    for i in range(1, len(m.b)):
        ti = t + m.c[i] * h
        Q = _combine(q0, h, m.a_E[i, :i], [k[0] for k in ks])
        W, decay = lag_weights(m.lags.vinv[i - 1], float(m.c[i]), lam * h)
        known = decay * zf0 + h * (W[0] * start[0] + W[1] * start[1])

        def iterate(_, Z, ti=ti, Q=Q, W=W, known=known):
            own = data(ti, Q, Z, f(ti, (Q, unravel(Z))))
            return known + h * (W[2] * own[0] + W[3] * own[1])

        Z = jax.lax.fori_loop(0, zf0.size, iterate, Z)
        ks.append(f(ti, (Q, unravel(Z))))
    hermite = jnp.stack(start + data(t + h, Q, Z, ks[-1]))
    q1 = _combine(q0, h, m.b, [k[0] for k in ks])
    forcing_mid = _lag_dense(m, Forcing(hermite, lam), zf0, h, 0.5)
    q_mid = _weighted(q0, h, m.dense(0.5), [k[0] for k in ks])
    defect = forcing(t + h / 2, q_mid, forcing_mid[0]) - forcing_mid[1]
    ph = phis(-lam * h, 5)
    err = (_combine(jax.tree.map(jnp.zeros_like, q0), h, m.b_err, [k[0] for k in ks]),
           unravel(16 * h * defect * (2 * ph[3] - 12 * ph[4] + 24 * ph[5])))
    y1 = (q1, unravel(Z))
    return Attempt(y1, error_norm(err, y0, y1, rtol, atol), (ks, Forcing(hermite, lam)),
                   ks[-1])


def _lag_dense(m, forcing, zf0, h, theta):
    """(z(theta), P(theta)): the last stage's formula and its forcing polynomial at theta."""
    vinv = m.lags.vinv[-1]
    W, decay = lag_weights(vinv, theta, forcing.lam * h)
    z = decay * zf0 + h * sum(w * d for w, d in zip(W, forcing.data, strict=True))
    a = jnp.tensordot(jnp.asarray(vinv), forcing.data, 1)
    return z, sum(a[j] * theta ** j for j in range(vinv.shape[0]))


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
    """Step-size factor of diffrax's default PID (I) controller."""
    fac = SAFETY * err ** (-1.0 / ERROR_ORDER)
    lo = jnp.where(accepted, 1.0, FACTOR_MIN)
    hi = jnp.where(accepted, FACTOR_MAX, SAFETY)
    return jnp.clip(fac, lo, hi)


def dense(method: Method, y0, k, h, theta):
    """y(t0 + theta h) from the step's dense output (theta in [0, 1]); with `Lags`, z(theta)
    is the last stage's exponential formula at theta."""
    w = method.dense(theta)
    if method.lags is None:
        return _weighted(y0, h, w, k)
    ks, forcing = k
    zf0, unravel = ravel_pytree(y0[1])
    return (_weighted(y0[0], h, w, [kj[0] for kj in ks]),
            unravel(_lag_dense(method, forcing, zf0, h, theta)[0]))


def _weighted(y0, h, w, ks):
    """y0 + h sum_j w_j k_j over pytrees (w traced)."""
    return jax.tree.map(lambda y, *kk: y + h * sum(w[j] * kj for j, kj in enumerate(kk)),
                        y0, *ks)

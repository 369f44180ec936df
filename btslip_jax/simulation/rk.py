"""One adaptive Runge-Kutta step with dense output, for the batched engine.

The state is y = (q, z): the body state q and the neural states z. The mechanics q take
Tsit5's explicit stages (diffrax's tableau and interpolation, read from `diffrax.Tsit5`).
Neural states (nmF's delay stages and activations, linear lags z' = g - lam z with constant
rates lam = lags / dP, 1 / T) take exponential stages (`Lags`): each stage integrates its
lag exactly for a cubic forcing, so a 1 ms lag, stiff for an explicit method, does not set
the step size. A component whose forcing is linear in another one (nmF's activations in the
delayed force, where Sat is linear) integrates that part exactly against its source's own
formula (`Coupling`), so the source's transients are not interpolated either. Without
neural states (FMCH, quasi-static nmF) the step is plain Tsit5, the method of the diffrax
steps.

Step-size control is diffrax's default PID controller (an I controller: factor =
clip(0.9 err^(-1/5), ...)) on the RMS norm of the error scaled by atol + rtol max(|y0|, |y1|)
over the components of q and z. A method with a table of the lags' weights (`tabled`) takes
the step sizes of a grid (`H_GRID`, 16 per octave) nearest to the controller's (`step_size`),
so that a step reads its weights instead of computing them.

References: Ch. Tsitouras, Comput. Math. Appl. 62 (2011) 770-775; M. Hochbruck,
A. Ostermann, Exponential integrators, Acta Numer. 19 (2010) 209-286.
"""

import math
from typing import NamedTuple

import diffrax as dfx
import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

from btslip_jax.simulation import trees

SAFETY, FACTOR_MIN, FACTOR_MAX = 0.9, 0.2, 10.0  # diffrax.PIDController's defaults
ERROR_ORDER = 5  # Tsit5's: diffrax's error_order


class Method(NamedTuple):
    """An explicit Runge-Kutta tableau with s stages, and exponential stages for the lags.

    a: Float[s s] strictly lower coefficients; b, b_err, c: Float[s]; fsal: the last stage
    is f(y1); dense: theta -> Float[s] weights w with y(theta) = y0 + h w . k; lags: the
    exponential stages of the neural states (`Lags`), or None (every state explicit)."""

    a: np.ndarray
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
    return Method(_square(tab), np.asarray(tab.b_sol), np.asarray(tab.b_error),
                  np.concatenate([[0.0], tab.c]), True,
                  _weights(dfx.Tsit5.interpolation_cls, np.eye(s), s))


PHI_SERIES = 1.0
"""|z| below which `phis` sums the Taylor series of its highest phi (and recurs downward)."""
PHI_TERMS = 15
"""Terms of that series: the first left out is below 4e-15 of the sum for K >= 4."""


def phis(z, K):
    """[phi_0(z), ..., phi_K(z)] (each shaped like z) for z <= 0: phi_0 = e^z, phi_{k+1}(z) =
    (phi_k(z) - 1/k!) / z, phi_k(0) = 1/k!. For |z| >= PHI_SERIES that forward recurrence (its
    error grows by at most prod (k+1)/|z| <= (K+1)!); below, phi_K from its Taylor series
    sum_n z^n / (n+K)! (Horner's scheme), then phi_k = 1/k! + z phi_{k+1} downward. Only
    multiplications, additions and one division and exp (vectorized by XLA). (M. Hochbruck,
    A. Ostermann, Acta Numer. 19 (2010) 209-286, eq. 2.10.)"""
    small = jnp.abs(z) < PHI_SERIES
    zs = jnp.where(small, z, 0.0)
    total = jnp.full_like(zs, 1.0 / math.factorial(PHI_TERMS - 1 + K))
    for n in range(PHI_TERMS - 2, -1, -1):
        total = total * zs + 1.0 / math.factorial(n + K)
    down = [total]
    for k in range(K - 1, -1, -1):
        down.insert(0, 1.0 / math.factorial(k) + zs * down[0])
    zl = jnp.where(small, -1.0, z)
    inv = 1.0 / zl
    up = [jnp.exp(zl)]
    for k in range(K):
        up.append((up[-1] - 1.0 / math.factorial(k)) * inv)
    return [jnp.where(small, a, b) for a, b in zip(down, up, strict=True)]


def phi_pairs(u, v, Pu, Pv):
    """[phi_0[u, v], ..., phi_K[u, v]] for u, v <= 0 from Pu, Pv = `phis`(u, K), `phis`(v,
    K): the divided differences (phi_k(u) - phi_k(v)) / (u - v), phi_k'(u) at u = v. With p
    = max(u, v), q = min(u, v) (|q| >= |p|): phi_k[u, v] = phi_(k+1)(p) + q phi_(k+1)[u, v].
    For |q| >= PHI_SERIES that recurrence upward from phi_0[u, v] = e^p phi_1(q - p)
    (`_phi_1`); below, phi_K[u, v] = sum_(n>=1) h_(n-1)(p, q) / (n + K)! (h_n = sum_j p^j
    q^(n-j), the complete homogeneous polynomial; PHI_TERMS terms, the first left out below
    3e-17), then the recurrence downward (as `phis`)."""
    K = len(Pu) - 1
    first = u >= v
    p, q = jnp.where(first, u, v), jnp.where(first, v, u)
    P = [jnp.where(first, a, b) for a, b in zip(Pu, Pv, strict=True)]
    small = q > -PHI_SERIES
    ps, qs = jnp.where(small, p, 0.0), jnp.where(small, q, 0.0)
    hn, qn = jnp.ones_like(ps), jnp.ones_like(qs)
    total = jnp.zeros_like(ps)
    for n in range(1, PHI_TERMS + 1):
        total = total + hn * (1.0 / math.factorial(n + K))
        qn = qn * qs
        hn = ps * hn + qn
    down = [total]
    for k in range(K - 1, -1, -1):
        down.insert(0, P[k + 1] + qs * down[0])
    inv = 1.0 / jnp.where(small, -1.0, q)
    up = [P[0] * _phi_1(q - p)]
    for k in range(K):
        up.append((up[-1] - P[k + 1]) * inv)
    return [jnp.where(small, a, b) for a, b in zip(down, up, strict=True)]


PHI_1_SERIES = 1e-4
"""|d| below which `_phi_1` sums its Taylor series (4 terms: the first left out below 1e-18)."""


def _phi_1(d):
    """phi_1(d) = (e^d - 1) / d by expm1 (one vectorized call), its series near 0."""
    small = jnp.abs(d) < PHI_1_SERIES
    ds = jnp.where(small, 1.0, d)
    return jnp.where(small, 1.0 + d * (0.5 + d * (1.0 / 6.0 + d / 24.0)), jnp.expm1(ds) / ds)


class Lags(NamedTuple):
    """Exponential stages for neural states z' = g - lam z with constant rates lam >= 0 and
    a forcing g that depends on the body state and on the components before it (in leaf
    order) only (`AbstractController.neural_forcing`). Stage i is the exact solution at its
    node c_i for a forcing polynomial P_i in sigma = (t - t0) / h:

        Z_i = e^(-x c_i) z0 + h sum_m a_m int_0^c_i e^(-x (c_i - sigma)) sigma^m dsigma,

    x = lam h, where P_i is the cubic Hermite interpolant of g and dg/dt at the step's start
    and at the stage itself (its stage state Q_i, Z_i). So a stiff lag costs nothing
    (x -> inf: Z_i -> g_i / lam, the quasi-steady value at the stage's own state), and Z_i
    depends on no other stage: the mechanics' stages stay Tsit5's, whose stage order (1)
    does not enter the lags. The stage's own data depend on Z_i only down the chain, so
    `Neural.depth` substitutions (`AbstractController.neural_depth`) solve for it exactly.
    With a `Coupling` g_i = r_i + J_i z_s, P_i interpolates r_i alone, and J_i z_s(sigma)
    enters as the source's own formula (`pair_weights`).

    vinv: per stage, the inverse confluent Vandermonde matrix, a = vinv @ (g(0), h g'(0),
    g(c_i), h g'(c_i)); table: the weights at every step size of `H_GRID` for one model's
    rates (`LagTable`, `tabled`), or None (each step computes its own)."""

    vinv: tuple
    table: "LagTable | None" = None


def _hermite(theta):
    """Inverse confluent Vandermonde matrix of the data (P(0), P'(0), P(theta), P'(theta))."""
    m = np.arange(4)
    return np.linalg.inv(np.array([np.eye(4)[0], np.eye(4)[1], theta ** m,
                                   m * theta ** np.maximum(m - 1, 0)]))


def lag_weights(vinv, theta, ph):
    """([W_j], e^(-x theta)): Z(theta) = e^(-x theta) z0 + h sum_j W_j data_j for the
    polynomial forcing a = vinv @ data, with int_0^theta e^(-x (theta - s)) s^m ds =
    theta^(m+1) m! phi_(m+1)(-x theta); ph = `phis`(-x theta, n). theta in [0, 1], x = lam
    h."""
    n = vinv.shape[0]
    M = [theta ** (m + 1) * math.factorial(m) * ph[m + 1] for m in range(n)]
    return [sum(float(vinv[m, j]) * M[m] for m in range(n)) for j in range(n)], ph[0]


def pair_weights(vinv, theta, u, v, Pu, Pv):
    """([V_j], K): the effect on Z(theta) of a coupling J z_s in its forcing, where the
    source z_s is the lag of rate xs / h of its own polynomial forcing a = vinv @ data_s:
    h J (K z_s(0) + h sum_j V_j data_s,j), with int_0^theta e^(-x (theta - sigma))
    e^(-xs sigma) dsigma = theta phi_0[u, v] and int_0^theta e^(-x (theta - sigma))
    int_0^sigma e^(-xs (sigma - s)) s^m ds dsigma = theta^(m+2) m! phi_(m+1)[u, v], u = -xs
    theta, v = -x theta (`phi_pairs`; Pu, Pv their `phis`)."""
    n = vinv.shape[0]
    D = phi_pairs(u, v, Pu, Pv)
    M = [theta ** (m + 2) * math.factorial(m) * D[m + 1] for m in range(n)]
    return [sum(float(vinv[m, j]) * M[m] for m in range(n)) for j in range(n)], theta * D[0]


def _node_weights(vinv, theta, h, distinct):
    """(`lag_weights`, `pair_weights` or None) at theta of each distinct (lam, lam_s) (rate,
    source's rate or None; `_distinct`), the `phis` of each rate computed once."""
    n = vinv.shape[0]
    args, ph = {}, {}
    for r in (r for pair in distinct for r in pair if r is not None):
        if id(r) not in ph:
            args[id(r)] = -r * h * theta
            ph[id(r)] = phis(args[id(r)], n)
    return [(lag_weights(vinv, theta, ph[id(lam)]),
             None if lam_s is None else pair_weights(vinv, theta, args[id(lam_s)], args[id(lam)],
                                                     ph[id(lam_s)], ph[id(lam)]))
            for lam, lam_s in distinct]


TSIT5 = _tsit5()
TSIT5_LAGS = TSIT5._replace(lags=Lags(tuple(_hermite(float(c)) for c in TSIT5.c[1:])))


def method_for(z) -> Method:
    """TSIT5_LAGS for a state with neural states z (any non-empty leaf), else TSIT5."""
    return TSIT5_LAGS if any(np.size(a) for a in jax.tree.leaves(z)) else TSIT5


class Coupling(NamedTuple):
    """Neural components whose forcing is linear in one other component, its source: g_i =
    r_i + J_i z_s. The exponential stages integrate J_i z_s against the source's own formula
    (the lag of its Hermite forcing) exactly, and interpolate only the rest r_i, so a fast
    transient of the source (nmF's delayed force after a touchdown, e^(-t lags / dP)) is
    not asked of a cubic. sources: per leaf of z (in order) the index of its source leaf,
    or -1 (a source has none itself); slopes(t, q, z) -> J, a pytree like z (1/s, read at
    the coupled leaves), taken at the step's start and kept through it."""

    sources: tuple
    slopes: object


class Neural(NamedTuple):
    """What the exponential stages ask of the neural dynamics z' = g - lam z of both legs:
    rates, lam (a pytree like z, 1/s; a leaf object shared by components of one rate lets
    their weights be computed once), and forcing(t, Q, Z) -> (g, dg/dt along the flow)
    (pytrees like z), whose components depend on each other down chains of at most depth;
    live: a pytree like z of 1 (the component's error counts) or 0 (it is read by nothing
    that follows, such as the lags of a leg that has taken off, which the next section
    resets: its error does not limit the step), or None (every component counts);
    coupling: the components integrated with their source (`Coupling`), or None."""

    rates: object
    forcing: object
    depth: int = 1
    live: object = None
    coupling: Coupling | None = None


class Attempt(NamedTuple):
    """One trial step: y1, the scaled error norm, the stage derivatives k (for the dense
    output; with `Lags`, (k, `Hermite`)) and f(t1, y1) if the method is FSAL."""

    y1: tuple
    err: jnp.ndarray
    k: list
    f1: tuple | None


class Hermite(NamedTuple):
    """The last stage's forcing data of every neural leaf (in order): (r(0), h r'(0), r(1),
    h r'(1)), r the forcing less its coupling J z_s (`Coupling`), and J (None without one)."""

    data: list
    J: list | None


def attempt(method: Method, f, neural: Neural | None, t, y0, f0, h, rtol, atol) -> Attempt:
    """Trial step of size h from (t, y0 = (q, z)) with f0 = f(t, y0); f(t, (q, z)) ->
    (dq, dz) (with `Lags` only dq is read: (dq, None) will do); neural: the lags' rates and
    forcing (methods with `Lags` only)."""
    m = method
    if m.lags is not None:
        return _attempt_lags(m, f, neural, t, y0, f0, h, rtol, atol)
    ks = [f0]
    for i in range(1, len(m.b)):
        ks.append(f(t + m.c[i] * h, _combine(y0, h, m.a[i, :i], ks)))
    y1 = _combine(y0, h, m.b, ks)
    err = error_norm(_combine(jax.tree.map(jnp.zeros_like, y0), h, m.b_err, ks), y0, y1,
                     rtol, atol)
    return Attempt(y1, err, ks, ks[-1] if m.fsal else None)


class _Flat(NamedTuple):
    """The neural leaves' rates lam (in z's leaf order), sources (`Coupling`; all -1
    without one) and the unflattening of a list of leaves into z's structure."""

    lams: list
    sources: tuple
    tree: object


def _flat(neural: Neural, z) -> _Flat:
    tree = jax.tree.structure(z)
    lams = tree.flatten_up_to(neural.rates)
    sources = (neural.coupling.sources if neural.coupling is not None
               else (-1,) * len(lams))
    return _Flat(lams, tuple(sources), tree)


class _Weights(NamedTuple):
    """One leaf's weights for a step: per stage (`lag_weights` at its node, `pair_weights`
    or None), those of the midpoint (the error estimate's dense output), `_correction`, and
    per distinct rate (`_rates`) the correction of a source of that rate carried through
    this lag (`_correction` of their `phi_pairs`; None where the leaf's forcing reads no
    leaf of that rate, `_reads`)."""

    stages: list
    mid: tuple
    correction: jnp.ndarray
    through: list


def _rates(fl: _Flat):
    """The distinct rates of the leaves (by object), in leaf order."""
    return list({id(lam): lam for lam in fl.lams}.values())


def _index(rates, lam):
    """The position of the rate lam in rates (`_rates`), by object: inside a buffer every
    argument is a tracer of its own, so weights are matched to rates by position."""
    return [id(r) for r in rates].index(id(lam))


def _distinct(fl: _Flat):
    """(the distinct (lam, lam_s) of the leaves, by object, lam_s the source's rate or None;
    back(values) -> one value per leaf, that of its (lam, lam_s))."""
    keys = [(id(lam), None if s < 0 else id(fl.lams[s]))
            for lam, s in zip(fl.lams, fl.sources, strict=True)]
    distinct = {}
    for key, lam, s in zip(keys, fl.lams, fl.sources, strict=True):
        distinct.setdefault(key, (lam, None if s < 0 else fl.lams[s]))

    def back(values):
        by_key = dict(zip(distinct, values, strict=True))
        return [by_key[key] for key in keys]

    return list(distinct.values()), back


def _reads(fl: _Flat, forcing_of_z, zs):
    """reads[a][b]: whether a leaf of the distinct rate a (`_rates`) has a forcing that
    reads a leaf of rate b (`trees.dependence` of forcing_of_z(Z) -> the forcing's leaves at
    the neural leaves zs); where it reads none, the source's error carried through it is
    exactly zero and is not computed."""
    rates = _rates(fl)
    index = [_index(rates, lam) for lam in fl.lams]
    dep = trees.dependence(forcing_of_z, zs)
    return [[any(index[i] == b for l, d in enumerate(dep) if index[l] == a for i in d)
             for b in range(len(rates))] for a in range(len(rates))]


def _weights_at(m, distinct, rates, reads, of, h):
    """The `_Weights` of each distinct (lam, lam_s) (`_distinct`; of: the index in rates of
    each one's lam) for a step of size h (s): per stage node, at the midpoint, the
    correction and, where a forcing reads the rate (reads: `_reads`), the carried ones."""
    stages = [_node_weights(m.lags.vinv[i - 1], float(m.c[i]), h, distinct)
              for i in range(1, len(m.b))]
    mid = _node_weights(m.lags.vinv[-1], 0.5, h, distinct)
    ph = [phis(-r * h, 5) for r in rates]
    through = [[_correction(phi_pairs(-r * h, -lam * h, pr, pl)) if reads[a][b] else None
                for b, (r, pr) in enumerate(zip(rates, ph, strict=True))]
               for a, (lam, pl) in enumerate(zip(rates, ph, strict=True))]
    return [_Weights([w[j] for w in stages], mid[j], _correction(ph[k]), through[k])
            for j, k in enumerate(of)]


def _step_weights(m, fl: _Flat, h, reads):
    """The `_Weights` of every neural leaf for a step of size h: read from the method's
    table (`tabled`; h must be one of `H_GRID`, as `step_size` gives), or computed once per
    distinct rate and source rate (leaf objects, `_distinct`) into buffers
    (`trees.buffered`): XLA's CPU fusion would otherwise copy their exponentials and series
    into every consumer, every neural component of every stage and substitution
    (docs/engine.md, "Exponential lags, kept": a quarter more instructions, and sweeps about
    1.5x slower). reads: `_reads`, the pairs of rates whose carried correction is needed."""
    distinct, back = _distinct(fl)
    if m.lags.table is not None:
        return back(m.lags.table.unravel(m.lags.table.rows[_level(h)]))
    rates = _rates(fl)
    of = [_index(rates, lam) for lam, _ in distinct]

    def weights(distinct, rates, h):
        return _weights_at(m, distinct, rates, reads, of, h)

    return back(trees.buffered(weights)(fl.lams[0], distinct, rates, h))


H_PER_OCTAVE = 16
H_GRID = 2.0 ** (np.arange(-40 * H_PER_OCTAVE, 2 * H_PER_OCTAVE + 1) / H_PER_OCTAVE)
"""s: the step sizes of a tabled method (`tabled`), 2^(k/16) from 2^-40 s (about 1e-12 s)
to 4 s: neighbours 4.4 % apart."""


def _level(h, to_int=jnp.round):
    """Int[]: the index in H_GRID of its step size nearest to h (in log; to_int=jnp.floor:
    the largest at most h), clipped to the grid."""
    k = to_int(H_PER_OCTAVE * jnp.log2(h)) - np.log2(H_GRID[0]) * H_PER_OCTAVE
    return jnp.clip(k, 0, len(H_GRID) - 1).astype(int)


class LagTable(NamedTuple):
    """The exponential stages' weights (`_weights_at`) of one model's rates at every step
    size of `H_GRID`: rows Float[n P], one per step size, each the weights raveled;
    unravel(row) gives them back; reads: the `_reads` they were built for (which carried
    corrections they hold). Built once per engine call (`tabled`), so a step gathers a row
    (P numbers) where it would compute them (about 2,000 operations for nmF)."""

    rows: jnp.ndarray
    unravel: object
    reads: list


def tabled(m: Method, neural: Neural, t, y) -> Method:
    """m with its lags' weights at every step size of `H_GRID` for the rates of neural
    (`LagTable`), the neural dynamics of a state y = (q, z) at t (only their structure and
    rates are read). A step of the returned method must take a grid step size
    (`step_size`)."""
    q, z = y
    fl = _flat(neural, z)
    reads = _reads(fl, lambda Z: neural.forcing(t, q, fl.tree.unflatten(Z))[0],
                   fl.tree.flatten_up_to(z))
    distinct = _distinct(fl)[0]
    rates = _rates(fl)
    of = [_index(rates, lam) for lam, _ in distinct]

    def row(h):
        return ravel_pytree(_weights_at(m, distinct, rates, reads, of, h))[0]

    grid = jnp.asarray(H_GRID)
    unravel = ravel_pytree(_weights_at(m, distinct, rates, reads, of, grid[0]))[1]
    return m._replace(lags=m.lags._replace(table=LagTable(jax.vmap(row)(grid), unravel,
                                                          reads)))


def step_size(m: Method, h, h_max):
    """The step size (s) of a trial step that the controller sized h, at most h_max (the
    phase's time limit): min(h, h_max); for a tabled method (`tabled`) the grid's size
    (`H_GRID`) nearest to h, or the largest at most h_max (the smallest size of the grid
    where h_max is below it)."""
    if m.lags is None or m.lags.table is None:
        return jnp.minimum(h, h_max)
    k = jnp.minimum(_level(h), _level(jnp.maximum(h_max, H_GRID[0]), jnp.floor))
    return jnp.asarray(H_GRID)[k]


def _lag_values(fl: _Flat, W, z0, data, h, J, cols):
    """Per leaf l: sum over cols of h (W_j data_l,j + J_l h V_j data_s,j) (W, V from the
    leaf's (`lag_weights`, `pair_weights`) W[l], s its source), plus the initial
    state's e^(-x theta) z_l + h J_l K z_s(0) when z0 is given (else None)."""
    out = []
    for l, s in enumerate(fl.sources):
        (w, e), pair = W[l]
        v = h * sum(w[j] * data[l][j] for j in cols)
        if z0 is not None:
            v = v + e * z0[l]
        if s >= 0:
            c = h * sum(pair[0][j] * data[s][j] for j in cols)
            if z0 is not None:
                c = c + pair[1] * z0[s]
            v = v + h * J[l] * c
        out.append(v)
    return out


def _attempt_lags(m, f, neural, t, y0, f0, h, rtol, atol) -> Attempt:
    """`attempt` with the neural states z by the exponential stages m.lags, q by m's explicit
    tableau, leaf by leaf. The error of z: the forcing's defect d = r(t0 + h/2) - P(1/2) at
    the midpoint of the step's dense output (q by m's interpolation, z by the last stage's
    formula) times the effect on z1 of the quartic correction d 16 sigma^2 (1 - sigma)^2
    that removes it (r the forcing less its coupling, `Coupling`), plus the effect of its
    sources' corrections carried through the whole forcing g (dg/dz_s d_s, the same quartic
    through both lags; a chain's farther sources are left out). k is (the stage
    derivatives, `Hermite`)."""
    q0, z0 = y0
    fl = _flat(neural, z0)
    zs = fl.tree.flatten_up_to(z0)
    J = (None if neural.coupling is None
         else fl.tree.flatten_up_to(neural.coupling.slopes(t, q0, z0)))

    def forcing(ti, Q, Z):
        return [fl.tree.flatten_up_to(x) for x in neural.forcing(ti, Q, fl.tree.unflatten(Z))]

    def data(ti, Q, Z):
        """Per leaf (r, h dr/dt) at a state: the forcing less its coupling J z_s."""
        g, gd = forcing(ti, Q, Z)
        return [(gi, h * di) if s < 0 else
                (gi - J[i] * Z[s], h * (di - J[i] * (g[s] - fl.lams[s] * Z[s])))
                for i, (gi, di, s) in enumerate(zip(g, gd, fl.sources, strict=True))]

    reads = (_reads(fl, lambda Z: forcing(t, q0, Z)[0], zs) if m.lags.table is None
             else m.lags.table.reads)
    W = _step_weights(m, fl, h, reads)
    start = data(t, q0, zs)
    ks, Z = [f0], zs
    for i in range(1, len(m.b)):
        ti = t + m.c[i] * h
        Q = _combine(q0, h, m.a[i, :i], [k[0] for k in ks])
        Wi = [w.stages[i - 1] for w in W]
        known = _lag_values(fl, Wi, zs, [d + (0.0, 0.0) for d in start], h, J, (0, 1))
        for _ in range(neural.depth):
            own = [a + d for a, d in zip(start, data(ti, Q, Z), strict=True)]
            Z = [k + v for k, v in zip(known, _lag_values(fl, Wi, None, own, h, J, (2, 3)),
                                       strict=True)]
        ks.append(f(ti, (Q, fl.tree.unflatten(Z))))
    hermite = Hermite([a + d for a, d in zip(start, data(t + h, Q, Z), strict=True)], J)
    q1 = _combine(q0, h, m.b, [k[0] for k in ks])
    z_mid, P_mid = _lag_dense(m, fl, hermite, [w.mid for w in W], zs, h, 0.5)
    q_mid = _weighted(q0, h, m.dense(0.5), [k[0] for k in ks])
    g_mid, dg = jax.linearize(lambda Z: forcing(t + h / 2, q_mid, Z)[0], z_mid)
    defect = [g - P - (0.0 if s < 0 else J[l] * z_mid[s])
              for l, (g, P, s) in enumerate(zip(g_mid, P_mid, fl.sources, strict=True))]
    # each source's defect carried through the forcing: one direction per distinct rate
    # that some forcing reads (`_reads`)
    carried = [dg([d if lam is r else jnp.zeros_like(d) for d, lam in
                   zip(defect, fl.lams, strict=True)]) if any(row[b] for row in reads)
               else None for b, r in enumerate(_rates(fl))]
    err_z = [16 * h * (d * w.correction + h * sum(c[l] * wc for c, wc in
                                                  zip(carried, w.through, strict=True)
                                                  if wc is not None))
             for l, (d, w) in enumerate(zip(defect, W, strict=True))]
    if neural.live is not None:
        err_z = [w * e for e, w in zip(err_z, fl.tree.flatten_up_to(neural.live), strict=True)]
    err = (_combine(jax.tree.map(jnp.zeros_like, q0), h, m.b_err, [k[0] for k in ks]),
           fl.tree.unflatten(err_z))
    y1 = (q1, fl.tree.unflatten(Z))
    norm = error_norm(err, y0, y1, rtol, atol)
    if m.lags.table is not None:  # a step size off the table's grid has no weights: NaN
        norm = jnp.where(jnp.asarray(H_GRID)[_level(h)] == h, norm, jnp.nan)
    return Attempt(y1, norm, (ks, hermite), ks[-1])


def _correction(ph):
    """The effect on z1 of the forcing 16 sigma^2 (1 - sigma)^2 (in units of h d), from
    phi_3..phi_5 of -lam h (`phis`); with their divided differences (`phi_pairs`), its effect
    through a second lag driven by the first (in units of h^2 dg/dz_s d)."""
    return 2 * ph[3] - 12 * ph[4] + 24 * ph[5]


def _lag_dense(m, fl: _Flat, hermite: Hermite, W, zs, h, theta):
    """(z(theta), P(theta)) as lists of leaves: the last stage's formula and its forcing
    polynomial at theta, with W per leaf the (`lag_weights`, `pair_weights`) at theta."""
    vinv = m.lags.vinv[-1]
    z = _lag_values(fl, W, zs, hermite.data, h, hermite.J, range(vinv.shape[1]))
    p = [sum(float(vinv[k, j]) * theta ** k for k in range(vinv.shape[0]))
         for j in range(vinv.shape[1])]  # P(theta) = sum_j p_j data_j
    return z, [sum(pj * dj for pj, dj in zip(p, d, strict=True)) for d in hermite.data]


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


def dense(method: Method, y0, k, h, theta, neural: Neural | None = None):
    """y(t0 + theta h) from the step's dense output (theta in [0, 1]); with `Lags`, z(theta)
    is the last stage's exponential formula at theta, for the neural dynamics of the step."""
    w = method.dense(theta)
    if method.lags is None:
        return _weighted(y0, h, w, k)
    ks, hermite = k
    fl = _flat(neural, y0[1])
    distinct, back = _distinct(fl)
    W = back(_node_weights(method.lags.vinv[-1], theta, h, distinct))
    z = _lag_dense(method, fl, hermite, W, fl.tree.flatten_up_to(y0[1]), h, theta)[0]
    return _weighted(y0[0], h, w, [kj[0] for kj in ks]), fl.tree.unflatten(z)


def _weighted(y0, h, w, ks):
    """y0 + h sum_j w_j k_j over pytrees (w traced)."""
    return jax.tree.map(lambda y, *kk: y + h * sum(w[j] * kj for j, kj in enumerate(kk)),
                        y0, *ks)

"""How the Floquet multipliers of a gait move with the model's parameters: d|lambda_i|/dp for
every scalar parameter p (body, controller, muscles), exact, by forward-mode autodiff.

The gait moves with p: its fixed point S*(p) comes from `fixed_point`, whose custom JVP gives
dS*/dp by the implicit function theorem, and the Jacobian A(p) = dP/dS at (S*(p), p) is a
forward-mode Jacobian of the step map. `jax.jacfwd` of A over the vector of parameter values
gives dA/dp (second-order forward mode through the whole step: events, phase switches, muscle
states); first-order eigenvalue perturbation turns it into the multipliers' derivatives,
dlambda_i = u_i^H dA v_i / (u_i^H v_i), with the left eigenvectors u_i^H the rows of V^-1
(V the right eigenvectors, so u_i^H v_i = 1), and d|lambda_i| = Re(conj(lambda_i) dlambda_i) /
|lambda_i|.

For the models whose gaits form a family by speed (`controller.neutral_speed`: FMCH,
VirtualPivot) the derivatives are taken at the fixed mid-stance speed of the gait (the speed
is pinned while the gait moves with p): the neutral multiplier 1 of the speed family stays 1,
its derivative is zero up to the integration noise.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from btslip_jax.analysis.fixed_point import fixed_point, tolerances
from btslip_jax.constants import CAUSES, Cause
from btslip_jax.mechanics.model import parameters, replace
from btslip_jax.simulation.exported import exported_jit
from btslip_jax.simulation.step import step_map


class MultiplierSensitivity(NamedTuple):
    """The multipliers of a gait and their derivatives in the model's parameters.

    names: tuple[str] the parameters (the names `replace` takes), values: Float[n] their
    values (SI units / rad). multipliers: Complex[5] at the gait, by decreasing modulus (a
    complex pair: positive imaginary part first); the columns of the tables below follow
    this order. d_modulus: Float[n 5] d|lambda_i|/dp, per unit of the parameter.
    d_multiplier: Complex[n 5] dlambda_i/dp. elasticity: Float[n 5] p/|lambda_i| d|lambda_i|/dp
    (dimensionless: the relative change of |lambda_i| per relative change of p). neutral: the
    column of the neutral multiplier 1 of a model whose gaits form a family by speed (None
    otherwise); leading: the column of the largest multiplier that is not neutral. A
    derivative that is not finite stays NaN. family_breaking: the names of the parameters
    whose change leaves no gait at the pinned speed (the fixed point does not persist: its
    residual P(S*) - S* grows at first order in p; FMCH: phi_h0, which off pi leans the trunk
    and selects the speed); their derivatives are NaN (a model without a speed family: none).
    """

    names: tuple
    values: np.ndarray
    multipliers: np.ndarray
    d_modulus: np.ndarray
    d_multiplier: np.ndarray
    elasticity: np.ndarray
    neutral: int | None
    leading: int
    family_breaking: tuple = ()

    def table(self, rows=None, column=None) -> str:
        """A text table, one row per parameter, sorted by decreasing |elasticity| of the
        multiplier `column` (default `leading`, the largest non-neutral one); `rows`: at most
        that many rows. Columns: the parameter, its value, d|lambda_i|/dp of each multiplier
        (per unit of the parameter) and the elasticity p/|lambda| d|lambda|/dp of `column`."""
        col = self.leading if column is None else int(column)
        key = np.abs(self.elasticity[:, col])
        order = np.argsort(-np.where(np.isfinite(key), key, -1.0), kind="stable")
        order = order[:rows] if rows is not None else order
        heads = []
        for i, lam in enumerate(self.multipliers):
            tag = " (neutral)" if i == self.neutral else ""
            heads.append(f"lambda_{i + 1} = {_complex(lam)}, |lambda| = {abs(lam):.6g}{tag}")
        width = max(12, *(len(n) for n in self.names))
        cols = [f"{'parameter':<{width}}", f"{'value':>12}"]
        cols += [f"{f'd|l{i + 1}|/dp':>12}" for i in range(len(self.multipliers))]
        cols.append(f"{f'elast. l{col + 1}':>12}")
        if self.family_breaking:
            heads.append("no gait at this speed persists as these change (NaN): "
                         + ", ".join(self.family_breaking))
        lines = heads + [" ".join(cols)]
        for r in order:
            cells = [f"{self.names[r]:<{width}}", f"{self.values[r]:>12.6g}"]
            cells += [f"{d:>12.4e}" for d in self.d_modulus[r]]
            cells.append(f"{self.elasticity[r, col]:>12.4e}")
            lines.append(" ".join(cells))
        return "\n".join(lines)

    def to_dict(self) -> dict:
        """JSON-ready: lists of floats (NaN as None), complex numbers as [re, im]."""
        return {
            "names": list(self.names),
            "values": _floats(self.values),
            "multipliers": _pairs(self.multipliers),
            "d_modulus": _floats(self.d_modulus),
            "d_multiplier": _pairs(self.d_multiplier),
            "elasticity": _floats(self.elasticity),
            "neutral": self.neutral,
            "leading": self.leading,
            "family_breaking": list(self.family_breaking),
        }


def _complex(z) -> str:
    return f"{z.real:.6g}{z.imag:+.6g}j"


def _floats(a):
    return [_floats(x) for x in a] if np.ndim(a) else (float(a) if np.isfinite(a) else None)


def _pairs(a):
    a = np.asarray(a)
    return [_pairs(x) for x in a] if a.ndim else _floats(np.array([a.real, a.imag]))


def _jacobian_and_derivative(model, S, theta, names, pin):
    """(A = dP/dS at the gait, dA/dtheta: Float[5 5 n], residual max |P(S) - S| at S, the
    step's cause) with the gait S*(theta) moving with the parameters theta (by the implicit
    function theorem) and, if pin, the speed held at S[0]."""

    def A_of(theta):
        m = replace(model, **{name: theta[i] for i, name in enumerate(names)})
        # One Newton iteration: the solution is S itself (the start, checked to be a fixed
        # point by the caller through the residual returned), differentiated by the IFT.
        fp = fixed_point(m, S, pin_speed=S[0] if pin else None, max_iter=1)
        P = lambda s: (step_map(m, s)[0],) * 2  # noqa: E731
        A, S1 = jax.jacfwd(P, has_aux=True)(fp.S)
        r = S1 - fp.S  # ~0 along the gait as it moves with theta, if it persists
        return (A, r), (A, fp.residual, fp.cause)

    (dA, dr), (A, residual, cause) = jax.jacfwd(A_of, has_aux=True)(theta)
    return A, dA, dr, residual, cause


_compiled = exported_jit(_jacobian_and_derivative)


def _sorted(lam):
    """The order of the multipliers: decreasing modulus, a complex pair's positive imaginary
    part first (moduli within 1e-9 relative count as equal, so that a pair's order is not
    its last bits)."""
    mod = np.abs(lam)
    order = list(np.argsort(-mod, kind="stable"))
    tie = 1e-9 * max(1.0, float(mod.max()))
    for k in range(len(order) - 1):
        i, j = order[k], order[k + 1]
        if abs(mod[i] - mod[j]) <= tie and lam[j].imag > lam[i].imag:
            order[k], order[k + 1] = j, i
    return np.array(order)


def multiplier_sensitivity(model, gait, names=None, *, accept=None) -> MultiplierSensitivity:
    """d|lambda_i|/dp of the Floquet multipliers of `gait` (a Gait of `model`, from
    `find_gait`) for the parameters `names` (default: every name of `parameters(model)`).

    Exact up to the integration accuracy: forward-mode autodiff of dP/dS along the gait as
    it moves with each parameter (implicit function theorem, `fixed_point`), then first-order
    eigenvalue perturbation (module docstring). For a model whose gaits form a family by
    speed (FMCH, VirtualPivot) the derivatives are at the fixed mid-stance speed gait.S[0];
    the neutral multiplier 1 keeps a derivative of zero. Derivatives are per unit of each
    parameter (SI units / rad). A parameter at a kink of the model has the one-sided
    derivative that autodiff takes there: with stim_smooth = 0 (Sat a clip) the derivative in
    stim_smooth is zero (the smoothing changes the stimulation by O(stim_smooth) only near
    the corners, over a time O(stim_smooth)). A derivative that is not finite stays NaN, and
    so do the derivatives in a parameter that breaks the speed family (`family_breaking`:
    the gait at the pinned speed does not persist as it changes; FMCH: phi_h0).

    Raises ValueError for a name not in parameters(model) (listing the valid names), a gait
    that is not a fixed point of `model` (max |P(S) - S| at gait.S above `accept`, default
    that of `fixed_point`: 10 rtol of the model), a step from gait.S that
    fails, or a repeated multiplier (its derivative is not defined).

    The first call for a model kind compiles a second-order forward-mode Jacobian of the
    step (tens of seconds); later calls for any parameter values of that kind reuse it.
    """
    known = parameters(model)
    names = tuple(known) if names is None else tuple(str(n) for n in names)
    bad = [n for n in names if n not in known]
    if bad or not names:
        raise ValueError(f"multiplier_sensitivity: unknown parameters {bad} for a "
                         f"{type(model.controller).__name__} model; valid names: {list(known)}")
    if len(set(names)) != len(names):
        raise ValueError(f"multiplier_sensitivity: repeated names in {list(names)}")
    # Every parameter is differentiated (one compilation per model kind, whatever the names;
    # the extra tangents cost milliseconds), the rows of `names` kept.
    rows = [list(known).index(n) for n in names]
    values = np.array([known[n] for n in names])
    S = jnp.asarray(gait.S, float)
    pin = bool(model.controller.neutral_speed)
    A, dA, dr, residual, cause = _compiled(model, S, jnp.asarray(list(known.values())),
                                           tuple(known), pin)
    if int(cause) != Cause.none:
        raise ValueError(f"multiplier_sensitivity: the step from gait.S = {np.asarray(S)} "
                         f"fails at this model ({CAUSES[int(cause)]})")
    accept = tolerances(model)[1] if accept is None else float(accept)
    if not float(residual) <= accept:
        raise ValueError(f"multiplier_sensitivity: gait.S is not a fixed point of this model: "
                         f"residual max |P(S) - S| = {float(residual):.3g} > {accept:.3g} (was "
                         "the gait found for another model? find_gait(model, S0=gait.S))")
    A, dA = np.asarray(A), np.moveaxis(np.asarray(dA), -1, 0)[rows]  # dA: Float[n 5 5]
    dr = np.asarray(dr)[:, rows]
    lam, V = np.linalg.eig(A)
    order = _sorted(lam)
    lam, V = lam[order], V[:, order]
    gaps = np.abs(lam[:, None] - lam[None, :]) + np.diag(np.full(5, np.inf))
    if np.min(gaps) < 1e-6 * max(1.0, float(np.abs(lam).max())):
        i, j = np.unravel_index(np.argmin(gaps), gaps.shape)
        raise ValueError(f"multiplier_sensitivity: repeated multiplier {_complex(lam[i])} "
                         f"(lambda_{i + 1} and lambda_{j + 1}); its derivative is not defined")
    W = np.linalg.inv(V)  # rows: left eigenvectors, W V = I
    dlam = np.einsum("ij,pjk,ki->pi", W, dA, V)  # Complex[n 5]
    mod = np.abs(lam)
    dmod = np.real(np.conj(lam) * dlam) / mod
    with np.errstate(divide="ignore", invalid="ignore"):
        elasticity = values[:, None] * dmod / mod
    # The gait persists at the pinned speed only if P(S*) - S* stays 0 as p moves: a residual
    # rate |p| |d(P(S*) - S*)/dp| far above the noise means that p breaks the speed family
    # (FMCH's phi_h0 off pi: the trunk leans, there is no gait at this speed nearby); the
    # least-squares derivative of fixed_point is then no derivative of a gait: NaN.
    rate = np.max(np.abs(dr), axis=0) * np.where(values != 0, np.abs(values), 1.0)
    broken = ~(rate <= max(1e-6, 100 * accept))
    dlam[broken], dmod[broken], elasticity[broken] = np.nan, np.nan, np.nan
    breaking = tuple(n for n, b in zip(names, broken, strict=True) if b)
    neutral = int(np.argmin(np.abs(lam - 1.0))) if pin else None
    leading = next(i for i in range(5) if i != neutral)
    return MultiplierSensitivity(names=names, values=values, multipliers=lam, d_modulus=dmod,
                                 d_multiplier=dlam, elasticity=elasticity, neutral=neutral,
                                 leading=leading,
                                 family_breaking=breaking)

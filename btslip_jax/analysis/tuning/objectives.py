"""The tuning objectives (stability, robustness, energy) as pure functions of theta.

The gait S*(theta) is the fixed point of the step map (`fixed_point`, Newton warm-started
from the previous gait, differentiated by the implicit function theorem); each objective is
built on it. docs/tuning.md explains each objective, its smoothness and its settings.
"""

import warnings
from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from btslip_jax.analysis.fixed_point import fixed_point, tolerances
from btslip_jax.analysis.perturb import rotate_trunk
from btslip_jax.analysis.tuning.params import PARAMS, apply_params, natural_values, to_theta
from btslip_jax.constants import TUNING_OBJECTIVES, paper_grid
from btslip_jax.mechanics.controllers import NMF
from btslip_jax.mechanics.model import replace
from btslip_jax.simulation.step import step_map
from btslip_jax.simulation.walk import walk

OBJECTIVES = TUNING_OBJECTIVES
SENSE = {"stability": 1.0, "robustness": -1.0, "energy": 1.0}  # +1 minimize, -1 maximize

ROBUST_SCALE = (0.2, 0.01, 0.1, 0.05, 0.5)  # m/s, m, m/s, rad, rad/s


def push_sample(n=32, seed=0, grid=None):
    """(phi, phid): Float[n 2] cells of the paper's basin grid (or `grid` = (phi, phid))
    drawn uniformly without replacement with a fixed seed, rad and rad/s."""
    phi, phid = paper_grid() if grid is None else grid
    P, PD = np.meshgrid(phi, phid, indexing="ij")
    cells = np.stack([P.ravel(), PD.ravel()], 1)
    idx = np.random.default_rng(seed).choice(len(cells), size=n, replace=False)
    return cells[np.sort(idx)]


def spectral_radius(A, tau=None):
    """max |eig(A)|, or its soft-max tau log sum exp(|eig|/tau) for tau > 0."""
    mod = jnp.abs(jnp.linalg.eigvals(A))
    if tau:
        return tau * jax.scipy.special.logsumexp(mod / tau)
    return jnp.max(mod)


class Objective(eqx.Module):
    """An objective as a pure function of theta: `obj(theta, S_guess) -> (value, aux)`.

    Built by `make_objective`. model: the base Model; params: names (static); kind: objective
    name or callable (static); the settings of `make_objective` (docs/tuning.md).
    `value_and_grad` is the jitted jacfwd; `value` the jitted value alone.
    """

    model: object
    params: tuple = eqx.field(static=True)
    kind: str | Callable = eqx.field(static=True)
    pushes: jnp.ndarray | None
    rho_max: jnp.ndarray
    scale: jnp.ndarray
    speed_ref: jnp.ndarray
    speed_weight: jnp.ndarray
    n_steps: int = eqx.field(static=True, default=8)
    d0: float = eqx.field(static=True, default=1.5)
    s: float = eqx.field(static=True, default=0.2)
    weight: float = eqx.field(static=True, default=1e6)
    tau: float | None = eqx.field(static=True, default=None)
    tol: float = eqx.field(static=True, default=5e-10)
    accept: float = eqx.field(static=True, default=1e-7)
    max_iter: int = eqx.field(static=True, default=30)

    @property
    def sense(self):
        return SENSE.get(self.kind, 1.0) if isinstance(self.kind, str) else 1.0

    def model_at(self, theta):
        return apply_params(self.model, self.params, theta)

    def __call__(self, theta, S_guess):
        model = self.model_at(jnp.asarray(theta, float))
        fp = fixed_point(model, S_guess, tol=self.tol, accept=self.accept,
                         max_iter=self.max_iter)
        S, cause = fp.S, fp.cause.astype(float)
        aux = {"S_star": S, "residual": fp.residual, "cause": cause}
        if callable(self.kind):
            return self.kind(model, S), aux
        if self.kind in ("energy", "robustness"):
            # the gait's stride: hip energy (eq. 3.1) and speed, for the energy and the hold
            w = walk(model, S, 2, rule="survive")
            aux["energy"] = jnp.sum(w.info.hip_energy)
            aux["cause"] = jnp.maximum(cause, w.cause.astype(float))
            aux["speed"] = jnp.sum(w.info.step_length) / jnp.sum(w.info.step_time)
            aux["step_length"] = jnp.mean(w.info.step_length)
            ref = jnp.where(jnp.isnan(self.speed_ref), aux["speed"], self.speed_ref)  # unset
            hold = self.sense * self.speed_weight * (aux["speed"] - ref) ** 2  # in the loss: +
        if self.kind in ("stability", "energy"):
            A = jax.jacfwd(lambda s: step_map(model, s)[0])(S)  # differentiable in theta
            rho = spectral_radius(A, self.tau)
            aux["rho"] = rho
            aux["multipliers"] = jnp.sort(jnp.abs(jnp.linalg.eigvals(A)))[::-1]
            if self.kind == "stability":
                return rho, aux
            penalty = self.weight * jnp.maximum(rho - self.rho_max, 0.0) ** 2
            return aux["energy"] + penalty + hold, aux
        if self.kind == "robustness":
            S0 = jax.vmap(lambda p: rotate_trunk(model, S, p[0], p[1]))(self.pushes)

            def one(s0):
                w = walk(model, s0, self.n_steps, rule="survive")
                d = jnp.linalg.norm((w.S[-1] - S) / self.scale)
                alive = (w.n_steps >= self.n_steps).astype(float)
                return alive * jax.nn.sigmoid((self.d0 - d) / self.s), d

            score, d = jax.vmap(one)(S0)
            aux["distance"] = d
            aux["surrogate"] = jnp.mean(score)
            return aux["surrogate"] + hold, aux
        raise ValueError(f"unknown objective {self.kind!r}")


def make_objective(model, objective, params=("G_HAM", "G_RF"), *, n_pushes=32, seed=0,
                   pushes=None, n_steps=8, d0=1.5, s=0.2, scale=ROBUST_SCALE, weight=1e6,
                   rho_max=None, speed_weight=0.0, speed_ref=None, tau=None, tol=None, accept=None,
                   max_iter=30):
    """The Objective `objective` ("stability", "robustness", "energy" or a callable
    (model, S_star) -> scalar) of the parameters `params` of the nmF `model`.

    pushes: Float[n 2] (phi rad, phid rad/s), default `push_sample(n_pushes, seed)`. n_steps,
    d0, s, scale: the robustness surrogate. weight, rho_max: the energy objective's stability
    penalty (rho_max None: set by `tune` to its initial value; inf here). speed_weight,
    speed_ref: an optional speed hold of the energy and robustness objectives, a loss
    speed_weight (v - speed_ref)^2
    with v the gait's speed (step length / step time, m/s; nmF's speed is an outcome of the
    gains); speed_ref None: set by `tune` to the initial speed. tau: soft-max
    temperature of the spectral radius (None: exact max). tol: Newton's target on
    max |P(S) - S| (default max(1e-12, 0.05 rtol)); accept: the largest residual accepted
    where Newton stalls at the integration-noise floor (default max(tol, 10 rtol)).
    Returns (Objective, theta0) with theta0 the model's own parameters, unconstrained.
    """
    if not isinstance(model.controller, NMF):
        raise ValueError("tune supports nmF models (bj.nmf()); "
                         f"got a {type(model.controller).__name__} controller")
    if isinstance(objective, str) and objective not in OBJECTIVES:
        raise ValueError(f"objective must be one of {OBJECTIVES} or a callable, "
                         f"got {objective!r}")
    params = tuple(params)
    bad = [p for p in params if p not in PARAMS]
    if bad or not params:
        raise ValueError(f"unknown parameters {bad}; choose from {sorted(PARAMS)}")
    if "G_scale" in params and {"G_HAM", "G_RF"} & set(params):
        raise ValueError("G_scale and G_HAM/G_RF set the same gains; choose one")
    if len(set(params)) != len(params):
        raise ValueError(f"parameters repeat: {params}")
    ctrl = model.controller
    if objective in ("stability", "energy") and not (
            float(ctrl.HAM.stim_smooth) > 0 and float(ctrl.RF.stim_smooth) > 0):
        warnings.warn(f"{objective}: the multipliers' gradient is inaccurate (5-10 %) with the "
                      "paper's clipped Sat; build the model with stim_smooth > 0, e.g. "
                      "nmf(stim_smooth=1e-3) (btslip_jax.analysis.tune docstring)", stacklevel=2)
    if model.adjoint != "forward":
        model = replace(model, adjoint="forward")
    theta0 = to_theta(params, natural_values(model, params))
    # Parameters as arrays, so that models at every theta share one compiled function.
    model = apply_params(model, params, theta0)
    pushes = push_sample(n_pushes, seed) if pushes is None else np.asarray(pushes, float)
    tol, accept = tolerances(model, tol, accept)
    obj = Objective(model=model, params=params, kind=objective,
                    pushes=jnp.asarray(pushes, float),
                    rho_max=jnp.asarray(np.inf if rho_max is None else rho_max, float),
                    scale=jnp.asarray(scale, float),
                    speed_ref=jnp.asarray(np.nan if speed_ref is None else speed_ref, float),
                    speed_weight=jnp.asarray(speed_weight, float), n_steps=int(n_steps),
                    d0=float(d0),
                    s=float(s), weight=float(weight), tau=tau, tol=tol, accept=accept,
                    max_iter=int(max_iter))
    return obj, theta0

"""Gradient-based tuning of the nmF reflex parameters with optax (issue 7).

`tune(model, objective, params, optimizer, steps)` minimizes (or, for "robustness",
maximizes) an objective of the walker's parameters with forward-mode gradients and returns the
tuned Model and a history. `make_objective` exposes each objective as a pure function of an
unconstrained parameter vector theta, differentiable with `jax.jacfwd`.

Parameters (`params`, names of NMF fields), and how theta maps to them (constraints by
reparametrization, no projection):

- ``G_HAM``, ``G_RF``: the reflex gains in units of F_max, i.e. the control input
  U = (g_HAM, g_RF) of `NMF.gains()` (default (0.936, 0.624)); g = exp(theta) (> 0, the reflex
  stays excitatory).
- ``G_scale``: a common factor exp(theta) on both gains (1 at the model's own gains; their
  ratio, which sets nmF's speed, is kept). Not to be combined with G_HAM or G_RF.
- ``STIM0`` (both muscles), ``STIM0_HAM``, ``STIM0_RF``: stimulation bias, exp(theta) (> 0).
  The activation stays in [0.01, 1] through the model's own clip of STIM (eq. 2.16), so no
  bound is imposed here (where the clip is active the gradient of that muscle is zero).
- ``phi_ref_HAM``, ``phi_ref_RF``: reference hip angles of eq. 2.10, rad, theta itself.
- ``w`` (both muscles; extension): width of the force-length bell, exp(theta).

Objectives, each a pure function of theta (the fixed point is part of it):

- The gait S*(theta) is the fixed point of the step map P(S; theta), found by Newton
  (`lax.while_loop`, warm-started from the previous fixed point, which is not differentiated).
  Its derivative comes from the implicit function theorem in a custom JVP:
  dS*/dtheta = (I - A)^-1 dP/dtheta with A = dP/dS at S*. nmF has no neutral direction
  (its speed multiplier is about 1.02), so I - A is invertible; FMCH is not supported.
- ``"stability"``: the spectral radius max_i |lambda_i(A)| of A = dP/dS at S*(theta), i.e. the
  largest Floquet-multiplier modulus. All five multipliers count; nmF's speed mode (about 1.022
  at Table 3 gains, the largest) is non-neutral and is included: the objective is then the
  speed mode's modulus, and lowering it below 1 makes the gait asymptotically stable in speed.
  Exact eigenvalues (`jnp.linalg.eigvals`, whose JVP JAX provides) of A = `jax.jacfwd`
  through the step; their gradient needs second derivatives of P along the tangent
  (dS*, dtheta), by nested forward mode (`jax.jacfwd` of that `jax.jacfwd`). Those are only
  as good as the forward-mode Jacobian is smooth in the state, and with the paper's Sat
  (eq. 2.16, a clip) it is not: the trailing leg's spring goes into tension just before
  take-off, Sat's corner is crossed, and A jumps by about 1e-5 relative between states 1e-7
  apart (the step-size controller watches the state, not its tangent), so nested forward mode
  and finite differences disagree by 5-10 %. Build the model with `stim_smooth` > 0 (nmf(...,
  stim_smooth=1e-3), rounding Sat's corners by at most 7e-4 in STIM): then nested forward
  mode agrees with central differences of A to 2e-5 (rtol 1e-10). `make_objective` warns when
  the multipliers are needed and Sat is a clip.
  The max is smooth wherever the leading multiplier is simple (or a conjugate pair);
  ``tau=`` > 0 replaces it by the soft-max tau log sum exp(|lambda|/tau). Minimized.
- ``"robustness"``: a smooth surrogate of the basin area (Fig. 8). A fixed sample of pushes
  (`n_pushes`, default 32, cells of the paper's basin grid drawn uniformly with `seed` 0, as
  absolute (phi, phid)) is applied to S*(theta) by `rotate_trunk` (the basin's perturbation),
  each start is walked `n_steps` (8) steps, and the score is
  mean_i alive_i sigmoid((d0 - d_i)/s), d_i = |(S_N,i - S*)/scale| (Euclidean norm of the
  state error in units of `scale` = (0.2 m/s, 0.01 m, 0.1 m/s, 0.05 rad, 0.5 rad/s)),
  d0 = 1.5, s = 0.2. A walk that fails before N steps keeps its last good section state (the
  walk freezes it), which for a walk that falls is far from the gait, so its sigmoid is already
  near 0; alive_i (survived N steps) then sets it to exactly 0. The score is therefore smooth
  except where a sample's survival flips, and there the jump is small (the term is ~0 on both
  sides whenever the near-failing walk is still far from the gait after N steps). On the
  Table 3 quasi-static nmF gait and the coarse grid the score is 0.37 against a stable
  fraction 0.39 (50 steps, "settled"). Optionally (speed_weight > 0) minus the speed hold
  below: the basin grows with the gains' common scale (areas 6600, 9007, 11070, 12170 and
  13613 deg^2/s at 0.8, 1, 1.25, 1.5, 2 x Table 3, coarse grid), but their ratio sets the
  speed, and the surrogate is 30 times steeper along the ratio than along the scale, so an
  unheld run trades speed for pushes that happen to end near the gait. Maximized.
- ``"energy"``: hip energy per stride (eq. 3.1, `StepInfo.hip_energy` summed over the two steps
  of a stride walked from S*(theta)), J, plus `weight` max(0, rho - rho_max)^2 with rho the
  stability objective and rho_max (default: its value at the initial parameters) the
  stability constraint (a quadratic penalty, weight 1e6 J: where the constraint is active
  rho exceeds rho_max by about |grad E| / (2 weight |grad rho|), ~2e-4 on nmF).
  Optionally (speed_weight > 0) + speed_weight (v - v_ref)^2, a hold on the gait's speed v:
  nmF's speed is an outcome of the gains, and the energy per stride falls with it. Minimized.
- A callable ``objective(model, S_star) -> scalar`` is minimized as it is.

Gradients: `jax.jacfwd` over theta (a few parameters), which works with the model's default
adjoint="forward" (diffrax ForwardMode, events and the root finder included). `tune` needs that
mode and switches a model built with adjoint="reverse" back to it. Reverse mode works on walk
scalars: `jax.grad` through `walk` with `replace(model, adjoint="reverse")` (diffrax's
RecursiveCheckpointAdjoint) agrees with jacfwd (tests/test_tune.py), but it cannot be nested
under the forward-mode fixed point and multipliers used here.
"""

import math
import sys
import time
import warnings
from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from btslip_jax.analysis.basin import paper_grid
from btslip_jax.analysis.perturb import rotate_trunk
from btslip_jax.mechanics.controllers import NMF
from btslip_jax.mechanics.model import replace
from btslip_jax.simulation.step import CAUSES, step_map
from btslip_jax.simulation.walk import walk

NMF_SEED = (1.0237, 1.0901, 0.001, 1.5716, 0.0303)
"""A mid-stance state near the nmF gait (Newton converges from it for nmF and quasi-static
nmF at Table 3 gains)."""

OBJECTIVES = ("stability", "robustness", "energy")
SENSE = {"stability": 1.0, "robustness": -1.0, "energy": 1.0}  # +1 minimize, -1 maximize

# name -> (transform, fields of the controller it sets); "gain:i" is U[i] of NMF.gains(),
# "gain:scale" a common factor on U (1 at the model's gains).
PARAMS = {
    "G_HAM": ("log", "gain:0"),
    "G_RF": ("log", "gain:1"),
    "G_scale": ("log", "gain:scale"),
    "STIM0": ("log", ("HAM.STIM0", "RF.STIM0")),
    "STIM0_HAM": ("log", ("HAM.STIM0",)),
    "STIM0_RF": ("log", ("RF.STIM0",)),
    "phi_ref_HAM": ("id", ("HAM.phi_ref",)),
    "phi_ref_RF": ("id", ("RF.phi_ref",)),
    "w": ("log", ("HAM.w", "RF.w")),
}

ROBUST_SCALE = (0.2, 0.01, 0.1, 0.05, 0.5)  # m/s, m, m/s, rad, rad/s


def _get(ctrl, path):
    for part in path.split("."):
        ctrl = getattr(ctrl, part)
    return ctrl


def natural_values(model, params):
    """Current values of the named parameters (natural units: F_max units for gains, rad)."""
    ctrl = model.controller
    out = []
    for name in params:
        _, fields = PARAMS[name]
        if isinstance(fields, str):
            index = fields.split(":")[1]
            out.append(jnp.asarray(1.0) if index == "scale" else ctrl.gains()[int(index)])
        else:
            out.append(jnp.asarray(_get(ctrl, fields[0]), float))
    return jnp.stack(out)


def to_theta(params, values):
    """Natural values -> unconstrained theta."""
    values = jnp.asarray(values, float)
    return jnp.stack([jnp.log(v) if PARAMS[n][0] == "log" else v
                      for n, v in zip(params, values, strict=True)])


def from_theta(params, theta):
    """Unconstrained theta -> natural values."""
    return jnp.stack([jnp.exp(t) if PARAMS[n][0] == "log" else t
                      for n, t in zip(params, theta, strict=True)])


def apply_params(model, params, theta):
    """`model` with the named parameters set from theta (unconstrained; see the module doc)."""
    values = from_theta(params, theta)
    ctrl = model.controller
    U = ctrl.gains()
    gains = False
    for name, v in zip(params, values, strict=True):
        _, fields = PARAMS[name]
        if isinstance(fields, str):
            index = fields.split(":")[1]
            U = U * v if index == "scale" else U.at[int(index)].set(v)
            gains = True
            continue
        for f in fields:
            m, attr = f.split(".")
            ctrl = eqx.tree_at(lambda c, m=m, attr=attr: getattr(getattr(c, m), attr), ctrl, v)
    if gains:
        ctrl = ctrl.with_gains(U)
    return eqx.tree_at(lambda mo: mo.controller, model, ctrl)


# ---- the fixed point with an implicit-function-theorem JVP ---------------------------------


def _newton(model, S0, tol, accept, max_iter):
    """Newton on P(S) - S = 0 from S0, until max |P(S) - S| < tol, or until it stalls below
    `accept` (the integration-noise floor: the residual no longer halves), or max_iter.
    Returns (the best S seen, its max residual, the cause code of the last step evaluated)."""

    def f(S):
        S1, info = step_map(model, S)
        return S1 - S, (S1 - S, info.cause)

    def cond(c):
        return ~c["done"] & (c["k"] < max_iter)

    def body(c):
        S = c["S"]
        J, (r, cause) = jax.jacfwd(f, has_aux=True)(S)  # J = dP/dS - I
        res = jnp.max(jnp.abs(r))
        better = res < c["best_res"]
        stalled = (res < accept) & (res > 0.5 * c["res"])
        done = (res < tol) | stalled | (cause != 0) | ~jnp.isfinite(res)
        return {"S": jnp.where(done, S, S - jnp.linalg.solve(J, r)), "res": res,
                "best": jnp.where(better, S, c["best"]),
                "best_res": jnp.where(better, res, c["best_res"]), "cause": cause,
                "done": done, "k": c["k"] + 1}

    S0 = jnp.asarray(S0, float)
    big = jnp.asarray(1e300)
    init = {"S": S0, "res": big, "best": S0, "best_res": big, "cause": jnp.asarray(0),
            "done": jnp.asarray(False), "k": jnp.asarray(0)}
    c = jax.lax.while_loop(cond, body, init)
    return c["best"], c["best_res"], c["cause"].astype(float)


@eqx.filter_custom_jvp
def fixed_point(theta, S_guess, obj):
    """S*(theta): Float[5] fixed point of the step map of obj.model_at(theta), with its
    residual and the cause code (as a float) of the step from it. Differentiable in theta by
    the implicit function theorem; S_guess (the Newton start) is not differentiated."""
    return _newton(obj.model_at(theta), jax.lax.stop_gradient(S_guess), obj.tol, obj.accept,
                   obj.max_iter)


@fixed_point.def_jvp
def _fixed_point_jvp(primals, tangents):
    theta, S_guess, obj = primals
    dtheta = tangents[0]
    out = fixed_point(theta, S_guess, obj)
    if dtheta is None:
        return out, (None, None, None)
    S = out[0]

    n = S.shape[0]

    def P(x):  # x = (S, theta): one jacfwd (one traced copy of the step) gives A and dP/dtheta
        return step_map(obj.model_at(x[n:]), x[:n])[0]

    J = jax.jacfwd(P)(jnp.concatenate([S, theta]))
    dS = jnp.linalg.solve(jnp.eye(n) - J[:, :n], J[:, n:] @ dtheta)
    return out, (dS, None, None)


# ---- objectives ----------------------------------------------------------------------------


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
    name or callable (static); the settings of the module docstring. `value_and_grad` is the
    jitted jacfwd; `value` the jitted value alone.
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
        theta = jnp.asarray(theta, float)
        S, res, cause = fixed_point(theta, S_guess, self)
        model = self.model_at(theta)
        aux = {"S_star": S, "residual": res, "cause": cause}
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
            A = jax.jacfwd(lambda s: step_map(model, s)[0])(S)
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


# aux scalars whose gradients value_and_grad returns too (as aux["grad_NAME"])
SCALARS = {"stability": ("rho",), "energy": ("rho", "energy"), "robustness": ("surrogate",)}


@eqx.filter_jit
def _value_and_grad(obj, theta, S_guess):
    keys = SCALARS.get(obj.kind, ()) if isinstance(obj.kind, str) else ()

    def f(th):
        v, aux = obj(th, S_guess)
        return jnp.stack([v] + [aux[k] for k in keys]), (v, aux)

    g, (v, aux) = jax.jacfwd(f, has_aux=True)(theta)
    for i, k in enumerate(keys):
        aux[f"grad_{k}"] = g[i + 1]
    return v, g[0], aux


@eqx.filter_jit
def _value(obj, theta, S_guess):
    return obj(theta, S_guess)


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
    tol = max(1e-12, 0.05 * model.rtol) if tol is None else float(tol)
    accept = max(tol, 10 * model.rtol) if accept is None else float(accept)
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


def check_aux(obj, aux):
    """Raise RuntimeError if the fixed point was not found or its step fails."""
    cause, res = int(aux["cause"]), float(aux["residual"])
    if cause != 0:
        raise RuntimeError(f"tune: the gait's step fails ({CAUSES[cause]})")
    if not res < obj.accept:
        raise RuntimeError(f"tune: the fixed point was not found (residual {res:.3g})")


def value_and_grad(obj, theta, S_guess):
    """(value, d value/d theta, aux) by jax.jacfwd (jitted; one compile per objective)."""
    v, g, aux = _value_and_grad(obj, jnp.asarray(theta, float), jnp.asarray(S_guess, float))
    return float(v), np.asarray(g), jax.tree.map(np.asarray, aux)


def value(obj, theta, S_guess):
    """(value, aux) without derivatives (jitted)."""
    v, aux = _value(obj, jnp.asarray(theta, float), jnp.asarray(S_guess, float))
    return float(v), jax.tree.map(np.asarray, aux)


def tune(model, objective, params=("G_HAM", "G_RF"), optimizer=None, steps=50, *,
         callback=None, progress=True, S0=None, max_backtracks=5, **objective_kw):
    """Tune the named parameters of the nmF `model` for `objective` with an optax optimizer.

    objective: "stability" (minimized), "robustness" (maximized), "energy" (minimized) or a
    callable (model, S_star) -> scalar (minimized); see the module docstring. params: names
    from PARAMS. optimizer: an optax GradientTransformation on theta (the unconstrained
    parameters; default optax.adam(1e-2), i.e. about 1 % steps of the log gains). steps:
    optimizer updates. callback(k, theta, value, grad, aux) -> truthy stops early. progress:
    one line per iteration on stderr. S0: Newton start for the first fixed point (default
    NMF_SEED); every later one starts from the previous. max_backtracks: where an update
    loses the gait (Newton fails or the gait's step fails), theta is moved back halfway
    towards the last good point and the optimizer restarted there, up to this many times in
    a row, then the run stops. objective_kw: `make_objective`.
    Returns (tuned model, history): the model at the best parameters seen, and a dict of lists
    per evaluation (objective, loss, theta, params, grad, S_star, rho, time_s) plus names,
    best index, compile_time_s (the first evaluation), step_time_s (mean of the others),
    backtracks, and stopped (None, "callback", or the error that ended the run).
    """
    import optax

    obj, theta = make_objective(model, objective, params, **objective_kw)
    opt = optax.adam(1e-2) if optimizer is None else optimizer
    S_guess = jnp.asarray(NMF_SEED if S0 is None else S0, float)
    hist = {"params_names": list(obj.params), "objective_name": str(objective),
            "sense": obj.sense, "objective": [], "loss": [], "theta": [], "params": [],
            "grad": [], "S_star": [], "rho": [], "time_s": [], "stopped": None,
            "backtracks": []}
    state = opt.init(theta)
    best = (np.inf, theta, 0)
    good, backs, k = None, 0, 0
    while k <= steps:
        t0 = time.perf_counter()
        try:
            v, g, aux = value_and_grad(obj, theta, S_guess)
            check_aux(obj, aux)
            if not (math.isfinite(v) and np.all(np.isfinite(g))):
                raise RuntimeError(f"tune: non-finite objective {v} or gradient {g}")
        except RuntimeError as e:
            # The update left the region where the gait exists (or its step fails): step
            # back halfway towards the last good parameters and restart the optimizer there.
            if good is None or backs >= max_backtracks:
                if good is None:
                    raise
                hist["stopped"] = str(e)
                break
            backs += 1
            hist["backtracks"].append({"eval": len(hist["loss"]), "error": str(e)})
            if progress:
                print(f"tune {objective} [{k}/{steps}] {e}; backtracking", file=sys.stderr,
                      flush=True)
            theta = good + 0.5 * (theta - good)
            state = opt.init(theta)
            continue
        backs = 0
        if good is None:
            sets = {}
            if objective == "energy" and objective_kw.get("rho_max") is None:
                sets["rho_max"] = aux["rho"]
            if "speed" in aux and objective_kw.get("speed_ref") is None:
                sets["speed_ref"] = aux["speed"]
            for name, val in sets.items():
                obj = eqx.tree_at(lambda o, n=name: getattr(o, n), obj,
                                  jnp.asarray(val, float))
        good = theta
        loss, gl = obj.sense * v, obj.sense * g
        S_guess = jnp.asarray(aux["S_star"])
        if loss < best[0]:
            best = (loss, theta, len(hist["loss"]))
        if k < steps:
            updates, state = opt.update(jnp.asarray(gl), state, theta)
            theta_next = optax.apply_updates(theta, updates)
        dt = time.perf_counter() - t0
        nat = np.asarray(from_theta(obj.params, theta))
        for key, val in (("objective", v), ("loss", loss), ("theta", np.asarray(theta).tolist()),
                         ("params", dict(zip(obj.params, nat.tolist(), strict=True))),
                         ("grad", g.tolist()), ("S_star", aux["S_star"].tolist()),
                         ("rho", float(aux["rho"]) if "rho" in aux else None), ("time_s", dt)):
            hist[key].append(val)
        if progress:
            ps = " ".join(f"{n}={x:.5g}" for n, x in zip(obj.params, nat, strict=True))
            extra = f" rho={float(aux['rho']):.5f}" if "rho" in aux else ""
            print(f"tune {objective} [{k}/{steps}] {v:.6g}{extra} |g|={np.linalg.norm(g):.3g} "
                  f"{ps} ({dt:.2f} s)", file=sys.stderr, flush=True)
        if callback is not None and callback(k, theta, v, g, aux):
            hist["stopped"] = "callback"
            break
        if k < steps:
            theta = theta_next
        k += 1
    times = hist["time_s"]
    hist["compile_time_s"] = times[0] if times else None
    hist["step_time_s"] = float(np.mean(times[1:])) if len(times) > 1 else None
    hist["best"] = best[2]
    hist["rho_max"] = float(obj.rho_max)
    hist["speed_ref"] = float(obj.speed_ref)
    return obj.model_at(best[1]), hist


# ---- CLI -----------------------------------------------------------------------------------


def cmd_tune(args):
    """`btslip tune`: tune the nmF reflex gains for an objective (btslip_jax.app.cli)."""
    import optax

    from btslip_jax.mechanics.model import nmf

    if args.model != "nmf":
        raise ValueError("tune supports --model nmf only")
    model = nmf(dynamics=not args.quasi_static, stim_smooth=args.stim_smooth)
    params = args.params or (["G_scale"] if args.objective == "robustness" else ["G_HAM", "G_RF"])
    tuned, h = tune(model, args.objective, tuple(params), optax.adam(args.lr), args.steps,
                    progress=True, n_pushes=args.pushes, speed_weight=args.speed_weight)
    return {"model": args.model, "quasi_static": args.quasi_static, "objective": args.objective,
            "sense": "maximize" if h["sense"] < 0 else "minimize", "lr": args.lr,
            "steps": args.steps, "params": h["params_names"], "stim_smooth": args.stim_smooth,
            "speed_weight": args.speed_weight,
            "params_before": h["params"][0], "params_after": h["params"][h["best"]],
            "objective_before": h["objective"][0], "objective_after": h["objective"][h["best"]],
            "objective_history": h["objective"], "rho_history": h["rho"],
            "compile_time_s": h["compile_time_s"], "step_time_s": h["step_time_s"],
            "stopped": h["stopped"]}

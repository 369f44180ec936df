"""The optax loop of `tune`: forward-mode gradients of an Objective, with backtracking where
an update loses the gait."""

import math
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from btslip_jax.analysis.tuning.objectives import make_objective
from btslip_jax.analysis.tuning.params import from_theta
from btslip_jax.constants import CAUSES, Cause
from btslip_jax.simulation.progress import emit

NMF_SEED = (1.0237, 1.0901, 0.001, 1.5716, 0.0303)
"""A mid-stance state near the nmF gait (Newton converges from it for nmF and quasi-static
nmF at Table 3 gains)."""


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


def check_aux(obj, aux):
    """Raise RuntimeError if the fixed point was not found or its step fails."""
    cause, res = int(aux["cause"]), float(aux["residual"])
    if cause != Cause.none:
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
    callable (model, S_star) -> scalar (minimized); see docs/tuning.md. params: names
    from PARAMS. optimizer: an optax GradientTransformation on theta (the unconstrained
    parameters; default optax.adam(1e-2), i.e. about 1 % steps of the log gains). steps:
    optimizer updates. callback(k, theta, value, grad, aux) -> truthy stops early. progress:
    True (one line per iteration on stderr), False, or a callable given one event per
    iteration (`simulation.progress`). S0: Newton start for the first fixed point (default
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
            emit(progress, {"label": f"tune {objective}", "done": k, "total": steps,
                            "unit": "steps", "line": f"tune {objective} [{k}/{steps}] {e}; "
                            "backtracking"})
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
        ps = " ".join(f"{n}={x:.5g}" for n, x in zip(obj.params, nat, strict=True))
        extra = f" rho={float(aux['rho']):.5f}" if "rho" in aux else ""
        emit(progress, {"label": f"tune {objective}", "done": k + 1, "total": steps + 1,
                        "unit": "steps", "line": f"tune {objective} [{k}/{steps}] {v:.6g}{extra} "
                        f"|g|={np.linalg.norm(g):.3g} {ps} ({dt:.2f} s)"})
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




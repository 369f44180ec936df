"""A walking model: body, hip controller, optional step-to-step policy and solver settings."""

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from btslip_jax.mechanics.body import Body
from btslip_jax.mechanics.controllers import FMCH, NMF, AbstractController, VirtualPivot


class Model(eqx.Module):
    """Everything that defines one simulated walker.

    body: Table 2 parameters. controller: FMCH, NMF or Preflex. policy: None or a callable
    module U = policy(S) applied at each mid-stance (adaptive nmF). speed: the target mid-stance
    speed of the stability rule, m/s. The solver settings are static (changing them recompiles):
    rtol/atol of the adaptive Tsit5 step, the time limit of one phase (s), the step budget of one
    phase, and the autodiff mode ("forward": jacfwd/jvp work; "reverse": jax.grad works).
    """

    body: Body
    controller: AbstractController
    policy: eqx.Module | None = None
    speed: float = 1.0
    name: str = eqx.field(static=True, default="fmch")
    rtol: float = eqx.field(static=True, default=1e-8)
    atol: float = eqx.field(static=True, default=1e-9)
    max_phase_time: float = eqx.field(static=True, default=1.5)
    max_steps: int = eqx.field(static=True, default=4096)
    adjoint: str = eqx.field(static=True, default="forward")


_BODY_KEYS = ("m", "J", "r_h", "L0", "g", "mu", "k_N")
_SOLVER_KEYS = ("rtol", "atol", "max_phase_time", "max_steps", "adjoint", "speed")
_POSITIVE = ("m", "J", "L0", "g", "k_N", "rtol", "atol", "max_phase_time", "max_steps", "speed")


def _check_finite(name, value):
    a = np.asarray(value, dtype=float)
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite, got {value!r}")


def _split(overrides, keys):
    return {k: overrides.pop(k) for k in list(overrides) if k in keys}


def _validate(body_kw, solver_kw):
    for name, value in {**body_kw, **solver_kw}.items():
        if name == "adjoint":
            if value not in ("forward", "reverse"):
                raise ValueError(f"adjoint must be 'forward' or 'reverse', got {value!r}")
            continue
        _check_finite(name, value)
        if name in _POSITIVE and not float(np.min(value)) > 0:
            raise ValueError(f"{name} must be > 0, got {value!r}")
    if "r_h" in body_kw and not 0 <= float(body_kw["r_h"]) < 0.5:
        raise ValueError(f"r_h must be in [0, 0.5) m, got {body_kw['r_h']!r}")
    if "mu" in body_kw and not 0 <= float(body_kw["mu"]) <= 1:
        raise ValueError(f"mu must be in [0, 1], got {body_kw['mu']!r}")


def _make(name, controller, body_kw, solver_kw):
    return Model(body=Body(**body_kw), controller=controller, name=name, **solver_kw)


def fmch(**overrides) -> Model:
    """FMCH walker (paper §2.2.2, eq. 2.15) with Table 2, G = 0.26 m/rad and phi_h0 = pi
    (the paper gives neither; docs/conventions.md).

    Keyword overrides: any Body field (m, J, r_h, L0, g, mu, k_N), the FMCH fields G (m/rad)
    and phi_h0 (rad), and the Model solver fields (rtol, atol, max_phase_time, max_steps,
    adjoint, speed).
    """
    overrides = dict(overrides)
    body_kw = _split(overrides, _BODY_KEYS)
    solver_kw = _split(overrides, _SOLVER_KEYS)
    ctrl_kw = _split(overrides, ("G", "phi_h0"))
    if overrides:
        raise TypeError(f"fmch() got unknown parameters: {sorted(overrides)}")
    _validate(body_kw, solver_kw)
    for k, v in ctrl_kw.items():
        _check_finite(k, v)
    if "G" in ctrl_kw and float(ctrl_kw["G"]) < 0:
        raise ValueError(f"G must be >= 0 m/rad, got {ctrl_kw['G']!r}")
    return _make("fmch", FMCH(**ctrl_kw), body_kw, solver_kw)


_MUSCLE_KEYS = ("phi_ref", "G", "L_mtu0", "r0", "F_max", "l_opt", "v_max_rel", "STIM0", "w",
                "c", "N", "kappa", "rho", "stim_smooth", "stim_min")


_POSITIVE_NEURAL = ("T", "dP", "F_max", "l_opt", "r0", "w", "kappa", "rho")


def nmf(*, dynamics=True, lags=1, front="same", **overrides) -> Model:
    """nmF walker (paper §2.1.2, §2.2.2) with Table 3 as the default parameter set.

    Muscle overrides are named MUSCLE_FIELD, e.g. HAM_phi_ref (rad), RF_G (1/N), HAM_w,
    HAM_stim_min (Sat's lower bound); a bare muscle field (w, N, kappa, stim_min, ...) sets
    both muscles. T (activation time constant, s) and dP (feedback delay, s). lags: the delay
    as that many first-order lags of dP / lags in series (lags -> infinity: the exact delay).
    dynamics=False makes activation quasi-static (no neural states). front: the reading of
    §2.1.2 for the front leg of a double support (`FRONT_READINGS`; "same" by default). Body
    and solver overrides as in `fmch`.
    """
    overrides = dict(overrides)
    body_kw = _split(overrides, _BODY_KEYS)
    solver_kw = _split(overrides, _SOLVER_KEYS)
    neural_kw = _split(overrides, ("T", "dP"))
    both = _split(overrides, _MUSCLE_KEYS)
    per = {m: {**both} for m in ("RF", "HAM")}
    for key in list(overrides):
        head, _, field = key.partition("_")
        if head in per and field in _MUSCLE_KEYS:
            per[head][field] = overrides.pop(key)
    if overrides:
        raise TypeError(f"nmf() got unknown parameters: {sorted(overrides)}")
    _validate(body_kw, solver_kw)
    named = {**neural_kw, **{f"{m}_{f}": v for m, d in per.items() for f, v in d.items()}}
    for k, v in named.items():
        _check_finite(k, v)
        field = k.partition("_")[2] if k not in ("T", "dP") else k
        if field in _POSITIVE_NEURAL and not float(v) > 0:
            raise ValueError(f"{k} must be > 0, got {v!r}")
        if field in ("G", "stim_smooth") and float(v) < 0:
            unit = " 1/N" if field == "G" else ""
            raise ValueError(f"{k} must be >= 0{unit}, got {v!r}")
        if field == "stim_min" and not 0 <= float(v) < 1:
            raise ValueError(f"{k} must be in [0, 1), got {v!r}")
    if isinstance(lags, bool) or int(lags) != lags or lags < 1:
        raise ValueError(f"lags must be a positive integer, got {lags!r}")
    ctrl = NMF(dynamics=dynamics, lags=int(lags), front=front, **neural_kw)
    for m, fields in per.items():
        muscle = getattr(ctrl, m)
        for f, v in fields.items():
            muscle = eqx.tree_at(lambda mu, f=f: getattr(mu, f), muscle, jnp.asarray(v, float))
        ctrl = eqx.tree_at(lambda c, m=m: getattr(c, m), ctrl, muscle)
    return _make("nmf", ctrl, body_kw, solver_kw)


def vpp_walker(*, r_vpp=0.35, **overrides) -> Model:
    """Walker with virtual-pivot hip control (`VirtualPivot`; Maus et al. 2010): the GRFs point
    at a pivot r_vpp (m) above the CoM on the trunk axis. Body and solver overrides as in
    `fmch`."""
    overrides = dict(overrides)
    body_kw = _split(overrides, _BODY_KEYS)
    solver_kw = _split(overrides, _SOLVER_KEYS)
    if overrides:
        raise TypeError(f"vpp_walker() got unknown parameters: {sorted(overrides)}")
    _validate(body_kw, solver_kw)
    _check_finite("r_vpp", r_vpp)
    body = Body(**body_kw)
    return Model(body=body, controller=VirtualPivot(r=body.r_h + r_vpp), name="vpp",
                 **solver_kw)


MODELS = {"fmch": fmch, "nmf": nmf, "vpp": vpp_walker}
"""The model factories by name (the command line and the reproduction build models here)."""


def build_model(name, **overrides) -> Model:
    """The model called `name` (fmch, nmf, vpp) with keyword overrides."""
    if name not in MODELS:
        raise ValueError(f"model must be one of {tuple(MODELS)}, got {name!r}")
    return MODELS[name](**overrides)


def replace(model: Model, **changes) -> Model:
    """A copy of `model` with top-level fields changed (e.g. adjoint="reverse", rtol=1e-6)."""
    import dataclasses

    return dataclasses.replace(model, **changes)


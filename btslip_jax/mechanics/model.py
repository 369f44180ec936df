"""A walking model: body, hip controller, optional step-to-step policy and solver settings."""

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from btslip_jax.mechanics.body import Body
from btslip_jax.mechanics.checks import FieldError, check_choice, check_field
from btslip_jax.mechanics.controllers import FMCH, NMF, AbstractController, VirtualPivot
from btslip_jax.mechanics.muscle import Muscle


class Model(eqx.Module):
    """Everything that defines one simulated walker.

    body: Table 2 parameters. controller: FMCH, NMF or Preflex. policy: None or a callable
    module U = policy(S) applied at each mid-stance (adaptive nmF). speed: the target mid-stance
    speed of the stability rule, m/s. The solver settings are static (changing them recompiles):
    rtol/atol of the adaptive Tsit5 step, the time limit of one phase (s), the step budget of one
    phase, and the autodiff mode ("forward": jacfwd/jvp work; "reverse": jax.grad works).

    Checked at construction (`checks`; a ValueError names the field and its range): speed,
    rtol, atol, max_phase_time finite and > 0; max_steps an integer >= 1; adjoint one of
    `ADJOINTS`; policy None or callable. The body and the controller check their own fields
    when they are built. Traced values (inside jit, vmap, grad) are not checked.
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

    def __check_init__(self):
        for name, unit in (("speed", "m/s"), ("rtol", ""), ("atol", ""),
                           ("max_phase_time", "s")):
            check_field("Model", name, getattr(self, name), 0.0, lo_open=True, unit=unit)
        check_field("Model", "max_steps", self.max_steps, 1, integer=True)
        check_choice("Model", "adjoint", self.adjoint, ADJOINTS)
        if self.policy is not None and not callable(self.policy):
            raise FieldError("Model", "policy", "None or a callable U = policy(S)", self.policy)


ADJOINTS = ("forward", "reverse")
"""Model.adjoint: "forward" (jacfwd/jvp through the solver) or "reverse" (jax.grad)."""

_MODEL_KEYS = frozenset(f.name for f in dataclasses.fields(Model))
_BODY_KEYS = frozenset(f.name for f in dataclasses.fields(Body))
_MUSCLE_KEYS = frozenset(f.name for f in dataclasses.fields(Muscle)
                         if not f.metadata.get("static", False))
_FACTORY_EXCLUDED = frozenset({"body", "controller", "policy", "name"})


def _keys(module):
    return {f.name for f in dataclasses.fields(module)}


def _muscles(controller):
    """The controller's Muscle fields by name (NMF: RF, HAM)."""
    return {k: getattr(controller, k) for k in sorted(_keys(controller))
            if isinstance(getattr(controller, k), Muscle)}


def _scalar(value):
    """True for a real scalar leaf (a Python number or a 0-d array), not a bool."""
    return not isinstance(value, bool) and (isinstance(value, int | float) or
                                            getattr(value, "shape", None) == ())


def parameters(model) -> dict:
    """Every differentiable scalar parameter of `model` by the name `replace` takes: the Body
    fields, the controller's scalar fields (FMCH: G, phi_h0; NMF: T, dP; VirtualPivot: r;
    Preflex: t_mid, step_time) and, for a controller with muscles (NMF), each muscle field as
    MUSCLE_FIELD (HAM_G in 1/N, RF_w, ...). Values as floats, in SI units / rad, in a fixed
    order (body, controller, muscles). Static fields (vbla, lags, front, sign, ...) and the
    solver settings are not parameters."""
    out = {f.name: float(getattr(model.body, f.name)) for f in dataclasses.fields(Body)
           if not f.metadata.get("static", False)}
    ctrl = model.controller
    for f in dataclasses.fields(ctrl):
        value = getattr(ctrl, f.name)
        if not f.metadata.get("static", False) and _scalar(value):
            out[f.name] = float(value)
    for name, muscle in _muscles(ctrl).items():
        for f in dataclasses.fields(muscle):
            value = getattr(muscle, f.name)
            if not f.metadata.get("static", False) and _scalar(value):
                out[f"{name}_{f.name}"] = float(value)
    return out


def _route(model, changes, excluded=frozenset()):
    """Split `changes` by the module they belong to: (Model fields, Body fields, controller
    fields, {muscle name: muscle fields}, unknown keys). A MUSCLE_FIELD key wins over the same
    bare muscle field."""
    top, body, ctrl, both, unknown = {}, {}, {}, {}, []
    controller = changes.get("controller", model.controller)
    muscles = _muscles(controller)
    per = {m: {} for m in muscles}
    for key, value in changes.items():
        head, _, field = key.partition("_")
        if key in excluded:
            unknown.append(key)
        elif key in _MODEL_KEYS:
            top[key] = value
        elif key in _BODY_KEYS:
            body[key] = value
        elif key in _keys(controller):
            ctrl[key] = value
        elif muscles and key in _MUSCLE_KEYS:
            both[key] = value
        elif head in per and field in _MUSCLE_KEYS:
            per[head][field] = value
        else:
            unknown.append(key)
    return top, body, ctrl, {m: {**both, **d} for m, d in per.items() if both or d}, unknown


def _rebuild(module, changes, alias=None):
    """`module` with `changes`, through its constructor (so its `__check_init__` runs); an
    invalid field is reported as alias(field) where given."""
    if not changes:
        return module
    try:
        return dataclasses.replace(module, **changes)
    except FieldError as err:
        raise (err if alias is None else err.renamed(alias(err.field))) from None


def _apply(model, top, body, ctrl, muscles):
    new_body = _rebuild(top.pop("body", model.body), body)
    controller = top.pop("controller", model.controller)
    for m, fields in muscles.items():
        ctrl[m] = _rebuild(ctrl.get(m, getattr(controller, m)), fields,
                           alias=lambda f, m=m: f"{m}_{f}")
    controller = _rebuild(controller, ctrl)
    return _rebuild(model, {**top, "body": new_body, "controller": controller})


def model_meta(model) -> dict:
    """JSON-able description of a model, for checkpoints and saved results: its name, its
    solver settings, its tree structure (every static field of every module: readings such as
    vbla, lags, front, replay) and every numeric leaf."""
    leaves = jax.tree_util.tree_leaves_with_path(model)
    params = {jax.tree_util.keystr(k): np.asarray(v).tolist() for k, v in leaves}
    return {"name": model.name, "rtol": model.rtol, "atol": model.atol,
            "max_phase_time": model.max_phase_time, "max_steps": model.max_steps,
            "structure": str(jax.tree_util.tree_structure(model)), "params": params}


def replace(model, **changes):
    """A copy of `model` with fields changed, e.g. adjoint="reverse", rtol=1e-6, k_N=30.

    For a `Model` the keys are its own fields (rtol, atol, max_phase_time, max_steps,
    adjoint, speed, name, policy, body, controller), the Body fields (m, J, r_h, L0, g, mu,
    k_N, vbla), the controller's fields (FMCH: G, phi_h0; NMF: T, dP, lags, front, dynamics;
    VirtualPivot: r; Preflex: its tables, replay) and, for a controller with muscles (NMF),
    the muscle fields as MUSCLE_FIELD (HAM_G, RF_w, ...) or bare for every muscle (w,
    stim_min, ...; a MUSCLE_FIELD key wins). Any other module (a Body, a Muscle, a controller)
    takes its own fields. An unknown key is a TypeError.

    Every changed module is rebuilt through its constructor, so its `__check_init__` runs
    and an invalid value raises a ValueError naming the field (a muscle field under its
    MUSCLE_FIELD name); traced values are not checked, so replace works under jit, vmap and
    grad.
    """
    if not isinstance(model, Model):
        return dataclasses.replace(model, **changes)
    *parts, unknown = _route(model, changes)
    if unknown:
        raise TypeError(f"replace() got unknown parameters for a {type(model.controller).__name__}"
                        f" model: {sorted(unknown)}")
    return _apply(model, *parts)


def _override(factory, model, overrides, excluded=(), array_muscles=False):
    """`replace` for the factories: no whole modules (body, controller, ...) or `excluded`."""
    *parts, unknown = _route(model, overrides, excluded=_FACTORY_EXCLUDED | set(excluded))
    if unknown:
        raise TypeError(f"{factory}() got unknown parameters: {sorted(unknown)}")
    if array_muscles:  # muscle overrides as float arrays (traced, not static, under filter_jit)
        parts[3] = {m: {f: jnp.asarray(v, float) for f, v in d.items()}
                    for m, d in parts[3].items()}
    return _apply(model, *parts)


def fmch(**overrides) -> Model:
    """FMCH walker (paper §2.2.2, eq. 2.15) with Table 2, G = 0.26 m/rad and phi_h0 = pi
    (the paper gives neither; docs/conventions.md).

    Keyword overrides: any Body field (m, J, r_h, L0, g, mu, k_N; vbla, the reading of
    eq. 2.14, `VBLA_READINGS`), the FMCH fields G (m/rad) and phi_h0 (rad), and the Model
    solver fields (rtol, atol, max_phase_time, max_steps, adjoint, speed). Each module checks
    its fields (`Body`, `FMCH`, `Model`): a bad value is a ValueError naming it, an unknown
    name a TypeError.
    """
    return _override("fmch", Model(body=Body(), controller=FMCH(), name="fmch"), overrides)


def nmf(*, dynamics=True, lags=1, front="same", **overrides) -> Model:
    """nmF walker (paper §2.1.2, §2.2.2) with Table 3 as the default parameter set.

    Muscle overrides are named MUSCLE_FIELD, e.g. HAM_phi_ref (rad), RF_G (1/N), HAM_w,
    HAM_stim_min (Sat's lower bound); a bare muscle field (w, N, kappa, stim_min, ...) sets
    both muscles (they become float arrays). T (activation time constant, s) and dP (feedback
    delay, s). lags: the delay as that many first-order lags of dP / lags in series (lags ->
    infinity: the exact delay). dynamics=False makes activation quasi-static (no neural
    states). front: the reading of §2.1.2 for the front leg of a double support
    (`FRONT_READINGS`; "same" by default). Body and solver overrides as in `fmch`. Each
    module checks its fields (`Muscle`, `NMF`, ...): a bad value is a ValueError naming it
    (a muscle field as MUSCLE_FIELD), an unknown name a TypeError.
    """
    ctrl = NMF(dynamics=dynamics, lags=lags, front=front)
    return _override("nmf", Model(body=Body(), controller=ctrl, name="nmf"), overrides,
                     excluded=("RF", "HAM"), array_muscles=True)


def vpp_walker(*, r_vpp=0.35, **overrides) -> Model:
    """Walker with virtual-pivot hip control (`VirtualPivot`; Maus et al. 2010): the GRFs point
    at a pivot r_vpp (m) above the CoM on the trunk axis (VirtualPivot.r = r_h + r_vpp, which
    must be >= 0). Body and solver overrides as in `fmch`."""
    model = _override("vpp_walker", Model(body=Body(), controller=VirtualPivot(), name="vpp"),
                      overrides, excluded=("r",))
    r = _rebuild(model.controller, {"r": model.body.r_h + r_vpp},
                 alias=lambda f: "r_h + r_vpp")
    return _rebuild(model, {"controller": r})


MODELS = {"fmch": fmch, "nmf": nmf, "vpp": vpp_walker}
"""The model factories by name (the command line and the reproduction build models here)."""


def build_model(name, **overrides) -> Model:
    """The model called `name` (fmch, nmf, vpp) with keyword overrides."""
    if name not in MODELS:
        raise ValueError(f"model must be one of {tuple(MODELS)}, got {name!r}")
    return MODELS[name](**overrides)

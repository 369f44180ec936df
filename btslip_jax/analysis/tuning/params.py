"""The tunable parameters of an nmF model and their unconstrained coordinates theta.

Each name in PARAMS maps to a transform (log: value = exp(theta) > 0; id: value = theta) and
the controller fields it sets (docs/tuning.md lists them with their units).
"""

import equinox as eqx
import jax.numpy as jnp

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

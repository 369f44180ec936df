"""Perturbations of a mid-stance section state."""

import jax.numpy as jnp

from btslip_jax.mechanics import trig


def rotate_trunk(model, S_star, phi, phid):
    """The section state S* with the trunk rotated about the hip to `phi` and its rate set.

    The basin start of docs/conventions.md (Fig. 8): start at the model's mid-stance fixed
    point, rotate the trunk about the hip to phi (hip position, leg and CoM velocity kept:
    y = y_h* + r_h sin(phi), where y_h* = y* - r_h sin(phi*)), set phid.

    model: the Model (only body.r_h is read). S_star: Float[5] section state (xd m/s, y m,
    yd m/s, phi rad, phid rad/s), usually `find_gait(model).S`. phi: trunk angle, rad.
    phid: trunk rate, rad/s. Returns S: Float[5]. Pure jnp: jit-, vmap- and grad-compatible
    (vmap over phi and phid for a basin grid).
    """
    S_star = jnp.asarray(S_star, float)
    phi = jnp.asarray(phi, float)
    phid = jnp.asarray(phid, float)
    r_h = model.body.r_h
    y_hip = S_star[1] - r_h * trig.sin(S_star[3])
    return jnp.stack([S_star[0], y_hip + r_h * trig.sin(phi), S_star[2], phi, phid])

"""Preflex (paper §2.2.2): the steady nmF gait's activations replayed without feedback."""

import jax
import jax.numpy as jnp
import numpy as np

from btslip_jax.analysis.gait import find_gait
from btslip_jax.mechanics.body import BodyState
from btslip_jax.mechanics.controllers import Preflex
from btslip_jax.mechanics.legs import leg
from btslip_jax.mechanics.model import nmf, replace
from btslip_jax.simulation.walk import walk_jit


def activation_profile(model, gait, samples=200):
    """(t: Float[n] s since touchdown, A: Float[n 2] (A_RF, A_HAM)) over one stance of the
    steady gait of the nmF `model`, from a dense two-step walk (the leg that touches down in
    step 0 stays in stance until its take-off in step 1)."""
    w = walk_jit(model, jnp.asarray(gait.S), 2, dense=samples, rule="survive")
    tr = jax.tree.map(np.asarray, w.trajectory)
    info = jax.tree.map(np.asarray, w.info)
    t_td = info.t_touchdown[0]
    t_to = w.t_section[1] + info.t_takeoff[1]
    sel = (tr.t >= t_td) & (tr.t <= t_to) & (tr.contact[:, 1] > 0)

    ctrl = model.controller

    def acts(q, xf, z):
        z = ctrl.state_from_leaves(z) if ctrl.dynamics else None
        return jnp.stack(ctrl.activations(leg(model.body, BodyState(*q), xf), z))

    A = np.asarray(jax.vmap(acts)(tr.q[sel], tr.foot[sel, 1], tr.z[sel, 1]))
    t = tr.t[sel] - t_td
    order = np.argsort(t, kind="stable")
    return t[order], A[order]


def preflex(model=None, gait=None, samples=200, *, replay="time", **overrides):
    """Preflex walker: the nmF `model` (default `nmf(**overrides)`) with its hip activations
    replaced by those of its steady gait, recorded over one stance.

    replay "time" (default, the paper's feed-forward preflex): each leg replays the pattern on
    the gait's schedule, as a function of the time since the walk started, whatever its
    actual touchdowns; "touchdown": each leg's pattern restarts at its actual touchdown (an
    event-synchronised variant). See `Preflex`."""
    model = nmf(**overrides) if model is None else model
    gait = find_gait(model) if gait is None else gait
    t, A = activation_profile(model, gait, samples)
    ctrl = Preflex(nmf=model.controller, t_table=jnp.asarray(t), A_table=jnp.asarray(A),
                   t_mid=gait.clock, step_time=gait.step_time, replay=replay)
    name = "preflex" if replay == "time" else f"preflex_{replay}"
    return replace(model, controller=ctrl, name=name)

"""Many steps: `walk` chains the step map in `lax.scan` and applies the stability rule."""

from typing import NamedTuple

import jax
import jax.numpy as jnp

from btslip_jax.constants import RULES, Cause, check_rule
from btslip_jax.simulation import verdict
from btslip_jax.simulation.exported import exported_jit
from btslip_jax.simulation.step import StepInfo, check_section_state, default_clock, step
from btslip_jax.simulation.trajectory import Trajectory, sample_step


class Walk(NamedTuple):
    """A walk of `steps` steps from S0.

    S: Float[steps+1 5] section states (row 0 is S0; after a failure the last good state is
    repeated). info: StepInfo with Float[steps] fields. U: Float[steps m] gains used per step.
    n_steps: steps completed. cause: code of the failure (0 none, see CAUSES). stable: the
    stability rule's verdict. final_speed: mid-stance speed after the last completed step, m/s.
    t_section: Float[steps+1] time of each section, s. clock: the preflex clock after the
    last completed step, s (to continue the walk). trajectory: dense samples or None.
    """

    S: jnp.ndarray
    info: StepInfo
    U: jnp.ndarray
    n_steps: jnp.ndarray
    cause: jnp.ndarray
    stable: jnp.ndarray
    final_speed: jnp.ndarray
    t_section: jnp.ndarray
    clock: jnp.ndarray
    trajectory: Trajectory | None


def is_stable(speeds, n_steps, steps, rule="settled", target=1.0, band=0.05, window=10):
    """The paper's step-to-fall rule in the reading `rule` (`simulation.verdict`, one
    definition for every path): speeds: Float[n] mid-stance speeds (m/s) of consecutive
    sections; n_steps: steps completed of `steps`; target (m/s), band (relative), window
    (steps) as there.
    """
    check_rule(rule)
    tol = band * target
    trackers = verdict.fold(speeds, target, tol)
    return verdict.verdict(RULES.index(rule), trackers, n_steps >= steps, window,
                           jnp.shape(speeds)[0] - 1, target, tol)


def walk(model, S0, steps=50, *, rule="settled", pushes=None, target_speed=None, band=0.05,
         window=10, dense=0, clock=None):
    """Walk `steps` steps from the section state S0 (Float[5], SI units and rad).

    pushes: None or Float[steps] trunk rates phid (rad/s) imposed at each step's touchdown
    (NaN: no push). rule: stability reading (settled, final, every, survive). target_speed:
    m/s, default the model's. dense: samples per phase for a dense trajectory (0: none).
    Jit- and vmap-compatible (rule, steps and dense are static).
    """
    check_rule(rule)
    check_section_state(S0, "S0")
    target = model.speed if target_speed is None else target_speed
    S0 = jnp.asarray(S0, float)
    pushes = jnp.full((steps,), jnp.nan) if pushes is None else jnp.asarray(pushes, float)
    clock0 = default_clock(model) if clock is None else jnp.asarray(clock, float)

    def one_step(carry, xs):
        S, clk, alive, t, x, cause = carry
        k, push = xs
        U = model.controller.gains() if model.policy is None else model.policy(S)
        S1, info, parts = step(model, S, U, clk, push, alive, samples=dense)
        ok = alive & (info.cause == Cause.none)
        out = (S1, info, U, t + info.step_time * ok, ok)
        if dense:
            out = out + (sample_step(parts, t, x, k),)
        new = (S1, jnp.where(ok, info.clock, clk), ok, t + info.step_time * ok,
               x + info.step_length * ok, jnp.where(alive & ~ok, info.cause, cause))
        return new, out

    init = (S0, clock0, jnp.asarray(True), jnp.zeros(()), jnp.zeros(()), jnp.asarray(0))
    (S_end, clock_end, alive, _, _, cause), outs = jax.lax.scan(
        one_step, init, (jnp.arange(steps), pushes))
    S_hist = jnp.concatenate([S0[None], outs[0]])
    n_steps = jnp.sum(outs[4])
    traj = None
    if dense:
        traj = jax.tree.map(lambda a: a.reshape((a.shape[0] * a.shape[1],) + a.shape[2:]), outs[5])
    return Walk(
        S=S_hist,
        info=outs[1],
        U=outs[2],
        n_steps=n_steps,
        cause=cause,
        stable=is_stable(S_hist[:, 0], n_steps, steps, rule, target, band, window),
        final_speed=S_end[0],
        t_section=jnp.concatenate([jnp.zeros(1), outs[3]]),
        clock=clock_end,
        trajectory=traj,
    )


walk_jit = exported_jit(walk)

"""Periodic gaits: fixed points of the step map (`fixed_point`) and their figures."""

import functools
from concurrent.futures import ThreadPoolExecutor
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from btslip_jax.analysis.fixed_point import fixed_point, tolerances
from btslip_jax.constants import CAUSES, Cause
from btslip_jax.simulation.exported import exported_jit
from btslip_jax.simulation.walk import walk_jit


class Gait(NamedTuple):
    """A period-one gait (limit cycle) of a model.

    S: Float[5] mid-stance section state (xd m/s, y m, yd m/s, phi rad, phid rad/s).
    multipliers: Complex[5] Floquet multipliers, eigenvalues of dP/dS at S, by modulus.
    U: Float[m] gains at the gait. step_time s, step_length m, duty_factor (stance time of a
    leg over the stride time), com_excursion (max - min CoM height over a step, m), speed m/s,
    residual |P(S) - S|, clock: the stance leg's clock at the section (s since its
    touchdown), hip_energy: eq. 3.1 per stride, J.
    """

    S: np.ndarray
    multipliers: np.ndarray
    U: np.ndarray
    step_time: float
    step_length: float
    duty_factor: float
    com_excursion: float
    speed: float
    residual: float
    clock: float
    hip_energy: float


def initial_guess(model, speed):
    """A mid-stance state near the FMCH gait at `speed` (m/s): CoM height 1.0905 L0 / 1."""
    return jnp.array([speed, 1.0905 * model.body.L0, 0.0, np.pi / 2, 0.015])


_fixed_point = exported_jit(fixed_point)

SAMPLES = 40
"""Dense samples per phase of the walks that warm a search up and describe a gait."""


def _with_gains(model, U):
    return eqx.tree_at(lambda m: m.controller, model, model.controller.with_gains(U))


def _two_steps(model, S, U):
    """`walk_jit` of two steps from S with gains U, dense: the one compiled walk of a gait
    search (the warm-up walks it too, so a search compiles this and the Newton solve only)."""
    return walk_jit(_with_gains(model, U), S, 2, dense=SAMPLES, rule="survive")


def find_gait(model, speed=1.0, *, S0=None, U=None, free_gain=None, tol=None, max_iter=30,
              pin_speed=None, warmup=8):
    """The periodic gait of `model` near the mid-stance speed `speed` (m/s).

    A fixed point of the step map (`fixed_point`, Newton with forward-mode Jacobians). Where
    the gaits form a family by speed (`controller.neutral_speed`, FMCH; pin_speed=None decides
    by the controller, or set it), xd is pinned to `speed`; otherwise all five components are
    unknowns and the gait's speed is an outcome (nmF), `speed` only seeds it, unless a gain
    is freed: free_gain (an index into the gains U) is then solved for so that the gait walks
    at `speed` exactly (walk it with `model.controller.with_gains(gait.U)`). Without S0 the
    search starts from a generic upright state and first walks `warmup` steps towards the
    orbit (in walks of two steps, the speed pinned after each). tol: bound on max |P(S) - S|
    (default 0.05 rtol of the model, the integration noise floor). Raises RuntimeError
    naming the failure cause when a step fails or Newton does not converge.
    """
    speed = float(speed)
    if not np.isfinite(speed) or speed <= 0:
        raise ValueError(f"speed must be a positive number of m/s, got {speed!r}")
    pin = (model.controller.neutral_speed if pin_speed is None else bool(pin_speed)) or \
        free_gain is not None
    S = initial_guess(model, speed) if S0 is None else jnp.asarray(S0, float)
    U = model.controller.gains() if U is None else jnp.asarray(U, float)
    if free_gain is not None and not 0 <= int(free_gain) < U.shape[0]:
        raise ValueError(f"free_gain must index the {U.shape[0]} gains, got {free_gain!r}")
    solve = functools.partial(_fixed_point, pin_speed=speed if pin else None,
                              free_gain=free_gain, tol=tol)
    with ThreadPoolExecutor(max_workers=1) as pool:
        # The Newton solve compiles on a second thread (a call of no iterations; max_iter is
        # an input) while the warm-up walks, so that their compilations overlap.
        ahead = pool.submit(solve, model, S, U, max_iter=jnp.asarray(0))
        for _ in range(0 if S0 is not None else (warmup + 1) // 2):  # towards the orbit
            w = _two_steps(model, S, U)
            S = w.S[int(w.n_steps)]  # the last section reached
            S = S.at[0].set(speed) if pin else S
            if int(w.cause) != Cause.none:
                break
        ahead.result()
    fp = solve(model, S, U, max_iter=jnp.asarray(max_iter))
    if int(fp.cause) != Cause.none:
        raise RuntimeError(f"find_gait: the step from S = {np.asarray(fp.S)} fails "
                           f"({CAUSES[int(fp.cause)]})")
    if not float(fp.residual) < tolerances(model, tol)[0]:
        raise RuntimeError(f"find_gait did not converge: residual {float(fp.residual):.3g} "
                           f"after {int(fp.iterations)} Newton iterations")
    return describe_gait(model, fp.S, fp.U, float(fp.residual), np.asarray(fp.J))


def describe_gait(model, S, U, residual, J):
    """Gait figures at a fixed point S (Float[5]) with gains U and J = dP/dS there."""
    mult = np.linalg.eigvals(J)
    mult = mult[np.argsort(-np.abs(mult))]
    w = _two_steps(model, S, U)
    info = jax.tree.map(np.asarray, w.info)
    T, t_td, t_to = info.step_time[0], info.t_touchdown[0], info.t_takeoff[0]
    y = np.asarray(w.trajectory.q[: 3 * SAMPLES, 1])
    return Gait(
        S=np.asarray(S),
        multipliers=mult,
        U=np.asarray(U),
        step_time=float(T),
        step_length=float(info.step_length[0]),
        duty_factor=float((T - t_td + t_to) / (2 * T)),
        com_excursion=float(y.max() - y.min()),
        speed=float(info.step_length[0] / T),
        residual=float(residual),
        clock=float(info.clock[0]),
        hip_energy=float(info.hip_energy[0] + info.hip_energy[1]),
    )

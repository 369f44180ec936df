"""Periodic gaits: fixed points of the step map by Newton with a forward-mode Jacobian."""

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from btslip_jax.simulation.step import CAUSES, step_map
from btslip_jax.simulation.walk import walk_jit


class Gait(NamedTuple):
    """A period-one gait (limit cycle) of a model.

    S: Float[5] mid-stance section state (xd m/s, y m, yd m/s, phi rad, phid rad/s).
    multipliers: Complex[5] Floquet multipliers, eigenvalues of dP/dS at S, by modulus.
    U: Float[m] gains at the gait. step_time s, step_length m, duty_factor (stance time of a
    leg over the stride time), com_excursion (max - min CoM height over a step, m), speed m/s,
    residual |P(S) - S|, clock: time since the stance leg's touchdown at the section, s,
    hip_energy: eq. 3.1 per stride, J.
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


@eqx.filter_jit
def _residual_and_jacobian(model, S, U):
    def f(S):
        S1, info = step_map(model, S, U)
        return S1, (S1 - S, info.cause)

    J, (r, cause) = jax.jacfwd(f, has_aux=True)(S)
    return r, J, cause


def initial_guess(model, speed):
    """A mid-stance state near the FMCH gait at `speed` (m/s): CoM height 1.0905 L0 / 1."""
    return jnp.array([speed, 1.0905 * model.body.L0, 0.0, np.pi / 2, 0.015])


def neutral_speed(model):
    """True when the model's speed direction is neutral (FMCH: a family of gaits by speed)."""
    return model.controller.neutral_speed


def find_gait(model, speed=1.0, *, S0=None, U=None, tol=None, max_iter=30, pin_speed=None,
              warmup=8):
    """The periodic gait of `model` near the mid-stance speed `speed` (m/s).

    Newton on P(S) - S = 0 with dP/dS from `jax.jacfwd`. Where the map has a neutral speed
    direction (FMCH; pin_speed=None decides by the controller, or set it), xd is pinned to
    `speed` and the other four components solved in least squares (Gauss-Newton); otherwise
    all five are unknowns and the gait's speed is an outcome (nmF), `speed` only seeds it.
    Without S0 the search starts from a generic upright state and first walks `warmup` steps
    towards the orbit. tol: bound on max |P(S) - S| (default 0.05 rtol of the model, the
    integration noise floor).
    Raises RuntimeError naming the failure cause when a step fails or Newton does not converge.
    """
    speed = float(speed)
    if not np.isfinite(speed) or speed <= 0:
        raise ValueError(f"speed must be a positive number of m/s, got {speed!r}")
    tol = max(1e-12, 0.05 * model.rtol) if tol is None else tol
    pin = neutral_speed(model) if pin_speed is None else bool(pin_speed)
    S = initial_guess(model, speed) if S0 is None else jnp.asarray(S0, float)
    if pin:
        S = S.at[0].set(speed)
    U = model.controller.gains() if U is None else jnp.asarray(U, float)
    free = np.arange(1, 5) if pin else np.arange(5)
    for _ in range(0 if S0 is not None else warmup):  # walk towards the orbit before Newton
        r, _, cause = _residual_and_jacobian(model, S, U)
        if int(cause) != 0:
            break
        S = S + r
        if pin:
            S = S.at[0].set(speed)
    for _ in range(max_iter):
        r, J, cause = _residual_and_jacobian(model, S, U)
        if int(cause) != 0:
            raise RuntimeError(
                f"find_gait: the step from S = {np.asarray(S)} fails ({CAUSES[int(cause)]})")
        res = float(jnp.max(jnp.abs(r)))
        if res < tol:
            break
        A = (np.asarray(J) - np.eye(5))[:, free]
        dx = np.linalg.lstsq(A, -np.asarray(r), rcond=None)[0]
        S = S.at[free].add(jnp.asarray(dx))
    else:
        raise RuntimeError(f"find_gait did not converge: residual {res:.3g} after {max_iter}")
    return describe_gait(model, S, U, res, np.asarray(J))


def describe_gait(model, S, U, residual, J):
    """Gait figures at a fixed point S (Float[5]) with the Jacobian J = dP/dS there."""
    mult = np.linalg.eigvals(J)
    mult = mult[np.argsort(-np.abs(mult))]
    w = walk_jit(model, S, 2, dense=40, rule="survive")
    info = jax.tree.map(np.asarray, w.info)
    T, t_td, t_to = info.step_time[0], info.t_touchdown[0], info.t_takeoff[0]
    y = np.asarray(w.trajectory.q[: 3 * 40, 1])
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

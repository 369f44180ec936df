"""Poincare linearization of the step-to-step map by forward-mode autodiff (eqs. 2.17-2.20)."""

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from btslip_jax.simulation.step import step_map


class Linearization(NamedTuple):
    """Delta S_{k+1} = A Delta S_k + B Delta U_k at the gait (S*, U*).

    A: Float[5 5] = dP/dS, B: Float[5 m] = dP/dU, multipliers: Complex[5] eigenvalues of A by
    decreasing modulus (Floquet multipliers).
    """

    A: np.ndarray
    B: np.ndarray
    multipliers: np.ndarray


@eqx.filter_jit
def jacobians(model, S, U):
    """(dP/dS: Float[5 5], dP/dU: Float[5 m]) by jax.jacfwd through the whole step (events,
    phase switches and muscle states included)."""
    return jax.jacfwd(lambda s, u: step_map(model, s, u)[0], argnums=(0, 1))(S, U)


def linearize(model, gait) -> Linearization:
    """A_s and B_s of the paper (eq. 2.20) at `gait` (a Gait from find_gait)."""
    A, B = jacobians(model, jnp.asarray(gait.S), jnp.asarray(gait.U))
    A, B = np.asarray(A), np.asarray(B)
    mult = np.linalg.eigvals(A)
    return Linearization(A=A, B=B, multipliers=mult[np.argsort(-np.abs(mult))])

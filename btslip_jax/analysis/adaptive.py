"""Adaptive nmF (paper §2.2.3): reflex gains set once per step at mid-stance by a discrete LQR."""

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from btslip_jax.analysis.gait import find_gait
from btslip_jax.analysis.linearize import linearize
from btslip_jax.analysis.lqr import dlqr_checked
from btslip_jax.mechanics.checks import check_field
from btslip_jax.mechanics.model import nmf, replace

GAIN_RANGE = (0.1, 3.0)
"""Admissible gains as multiples of U*: each gain is clipped to [0.1 U*, 3 U*] (positive, so
the reflex stays excitatory; bounded, so one bad step cannot saturate the muscles)."""


class LQRPolicy(eqx.Module):
    """U_k = clip(U* - K (S_k - S*), lo, hi) (eq. 2.22), evaluated at each mid-stance.

    K: Float[m 5]; S_star: Float[5]; U_star, lo, hi: Float[m] (1/N for nmF gains). Every
    array must be finite (checked at construction, `mechanics.checks`; traced values are not).
    """

    K: jnp.ndarray
    S_star: jnp.ndarray
    U_star: jnp.ndarray
    lo: jnp.ndarray
    hi: jnp.ndarray

    def __check_init__(self):
        for name in ("K", "S_star", "U_star", "lo", "hi"):
            check_field("LQRPolicy", name, getattr(self, name))

    def __call__(self, S):
        return jnp.clip(self.U_star - self.K @ (S - self.S_star), self.lo, self.hi)


def with_lqr(model, gait=None, Q=None, R=None, gain_range=GAIN_RANGE):
    """`model` with an LQR policy designed on its linearized step map at `gait`.

    Q: Float[5 5] (default I), R: Float[m m] (default I), the weights of eq. 2.21.
    Returns (adaptive model, gait, Linearization, K).
    """
    gait = find_gait(model) if gait is None else gait
    lin = linearize(model, gait)
    K, _ = dlqr_checked(lin.A, lin.B, Q, R)
    U = jnp.asarray(gait.U)
    policy = LQRPolicy(K=jnp.asarray(K), S_star=jnp.asarray(gait.S), U_star=U,
                       lo=gain_range[0] * U, hi=gain_range[1] * U)
    return replace(model, policy=policy, name=f"adaptive_{model.name}"), gait, lin, np.asarray(K)


def adaptive_nmf(Q=None, R=None, *, model=None, gait=None, **overrides):
    """Adaptive nmF: nmF (`model`, default `nmf(**overrides)`) with gains from an LQR with
    weights Q, R (default identity; scalars mean multiples of I) designed at its gait."""
    model = nmf(**overrides) if model is None else model
    Q = None if Q is None else np.atleast_2d(Q) * (np.eye(5) if np.ndim(Q) == 0 else 1)
    m = model.controller.gains().shape[0]
    R = None if R is None else np.atleast_2d(R) * (np.eye(m) if np.ndim(R) == 0 else 1)
    return with_lqr(model, gait, Q, R)[0]

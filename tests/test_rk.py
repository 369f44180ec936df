"""The engine's Runge-Kutta steps (btslip_jax.simulation.rk): Tsit5 equals diffrax's step, the dense
output matches diffrax's, and the method for neural states (the exponential lags:
tests/test_nmf_solver.py)."""

import diffrax as dfx
import jax.numpy as jnp
import numpy as np

from btslip_jax.simulation import rk


def f(t, y):
    q, z = y
    return (jnp.stack([q[1], -jnp.sin(q[0]) + 0.1 * jnp.cos(t)]), z)


def test_tsit5_step_equals_diffrax():
    y0 = (jnp.array([0.3, -0.2]), jnp.zeros((0,)))
    h = 0.05
    a = rk.attempt(rk.TSIT5, f, None, 0.0, y0, f(0.0, y0), h, 1e-6, 1e-8)
    term = dfx.ODETerm(lambda t, q, args: f(t, (q, None))[0])
    solver = dfx.Tsit5()
    state = solver.init(term, 0.0, h, y0[0], None)
    q1, err, dense, _, _ = solver.step(term, 0.0, h, y0[0], None, state, made_jump=False)
    np.testing.assert_allclose(a.y1[0], q1, rtol=1e-14)
    scale = 1e-8 + 1e-6 * jnp.maximum(jnp.abs(y0[0]), jnp.abs(q1))
    # the error estimate is a difference of nearly equal sums (cancellation): 1e-6 relative
    np.testing.assert_allclose(a.err, jnp.sqrt(jnp.mean((err / scale) ** 2)), rtol=1e-6)
    interp = solver.interpolation_cls(t0=0.0, t1=h, **dense)
    for theta in (0.0, 0.37, 1.0):
        np.testing.assert_allclose(rk.dense(rk.TSIT5, y0, a.k, h, theta)[0],
                                   interp.evaluate(theta * h), rtol=1e-13, atol=1e-15)


def test_method_for_picks_the_lags_for_neural_states():
    assert rk.method_for((jnp.ones(2), jnp.ones(2))) is rk.TSIT5_LAGS  # neural states z
    assert rk.method_for((jnp.zeros(0), jnp.zeros(0))) is rk.TSIT5

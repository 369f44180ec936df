"""The engine's Runge-Kutta steps (btslip_jax.simulation.rk): Tsit5 equals diffrax's step, the dense
output is exact at both ends, and the IMEX step converges on a stiff lag."""

import diffrax as dfx
import jax
import jax.numpy as jnp
import numpy as np

from btslip_jax.simulation import rk


def f(t, y):
    q, z = y
    return (jnp.stack([q[1], -jnp.sin(q[0]) + 0.1 * jnp.cos(t)]), z)


def no_solve(t, q, z, dt):
    return z


def test_tsit5_step_equals_diffrax():
    y0 = (jnp.array([0.3, -0.2]), jnp.zeros((0,)))
    h = 0.05
    a = rk.attempt(rk.TSIT5, f, no_solve, 0.0, y0, f(0.0, y0), h, 1e-6, 1e-8)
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


def test_kencarp5_dense_ends():
    y0 = (jnp.array([0.3, -0.2]), jnp.array([0.1]))

    def g(t, y):
        return (f(t, y)[0], (y[0][:1] - y[1]) / 1e-3)

    def solve(t, q, z, dt):
        return (z + dt / 1e-3 * q[:1]) / (1 + dt / 1e-3)

    a = rk.attempt(rk.KENCARP5, g, solve, 0.0, y0, g(0.0, y0), 0.02, 1e-6, 1e-8)
    for got, want in zip(jax.tree.leaves(rk.dense(rk.KENCARP5, y0, a.k, 0.02, 0.0)),
                         jax.tree.leaves(y0), strict=True):
        np.testing.assert_allclose(got, want, atol=1e-15)
    for got, want in zip(jax.tree.leaves(rk.dense(rk.KENCARP5, y0, a.k, 0.02, 1.0)),
                         jax.tree.leaves(a.y1), strict=True):
        np.testing.assert_allclose(got, want, rtol=1e-12)


def test_imex_stiff_lag_converges():
    """q' = -q (explicit), eps z' = q - z (implicit, eps = 1 ms) from q = 1, z = 0:
    z = (e^-t - e^(-t/eps)) / (1 - eps). With steps of 10 and 5 ms (h / eps = 10, 5: stiff) the
    error at t = 0.2 s falls with h and stays far below that of the lag's size."""
    eps = 1e-3

    def g(t, y):
        return (-y[0], (y[0] - y[1]) / eps)

    def solve(t, q, z, dt):
        return (z + dt / eps * q) / (1 + dt / eps)

    def run(h):
        y = (jnp.ones(1), jnp.zeros(1))
        for i in range(int(round(0.2 / h))):
            y = rk.attempt(rk.KENCARP5, g, solve, i * h, y, g(i * h, y), h, 1e-6, 1e-8).y1
        return float(y[1][0])

    exact = (np.exp(-0.2) - np.exp(-0.2 / eps)) / (1 - eps)
    e10, e5 = abs(run(0.01) - exact), abs(run(0.005) - exact)
    assert e5 < e10 < 1e-5
    assert rk.method_for((jnp.ones(2), jnp.ones(2))) is rk.KENCARP5  # neural states z
    assert rk.method_for((jnp.zeros(0), jnp.zeros(0))) is rk.TSIT5

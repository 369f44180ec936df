"""btslip_jax.mechanics.trig against numpy's (the C library's) sin, cos and arctan2: values to
a few units in the last place, the special values, and the derivatives (JAX's, of the
polynomials) against the analytic ones and central differences, to second order."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from btslip_jax.mechanics import trig

RNG = np.random.default_rng(7)
# the bounds leave a margin over what was measured (1 ulp of 1 absolute, 2 ulps relative), so
# that another CPU's rounding (FMA contraction, vector width) does not fail them
TWO_ULPS_OF_ONE = 2 * np.spacing(1.0)


def ulps(a, b):
    """|a - b| in units of the last place of b (of 1e-300 at least)."""
    return np.abs(a - b) / np.spacing(np.maximum(np.abs(b), 1e-300))


@pytest.mark.parametrize("width", [10.0, 1e3, 1e5])
def test_sincos_matches_the_c_library(width):
    x = np.concatenate([RNG.uniform(-width, width, 100_000),
                        np.pi / 4 * np.arange(-40, 41),  # the quadrants' edges
                        [0.0, -0.0, 1e-300, -1e-12, 1e-8]])
    s, c = map(np.asarray, jax.jit(trig.sincos)(x))
    # absolute error within 2 ulps of 1 everywhere; relative error within 3 ulps away from the
    # zeros (where the argument's own rounding, not the algorithm, sets the relative error)
    assert np.max(np.abs(s - np.sin(x))) <= TWO_ULPS_OF_ONE
    assert np.max(np.abs(c - np.cos(x))) <= TWO_ULPS_OF_ONE
    away = lambda v: np.abs(v) > 1e-3  # noqa: E731
    assert np.max(ulps(s, np.sin(x))[away(np.sin(x))]) <= 3
    assert np.max(ulps(c, np.cos(x))[away(np.cos(x))]) <= 3
    assert np.max(np.abs(np.asarray(trig.sin(x)) - np.sin(x))) <= TWO_ULPS_OF_ONE
    assert np.max(np.abs(np.asarray(trig.cos(x)) - np.cos(x))) <= TWO_ULPS_OF_ONE


def test_sincos_special_values():
    s, c = map(np.asarray, trig.sincos(np.array([0.0, -0.0, np.inf, -np.inf, np.nan])))
    assert s[0] == 0 and c[0] == 1 and s[1] == 0 and c[1] == 1
    assert np.all(np.isnan(s[2:])) and np.all(np.isnan(c[2:]))


def test_atan2_matches_the_c_library():
    n = 200_000
    y = RNG.normal(size=n) * 10.0 ** RNG.uniform(-8, 8, n)
    x = RNG.normal(size=n) * 10.0 ** RNG.uniform(-8, 8, n)
    a = np.asarray(jax.jit(trig.atan2)(y, x))
    assert np.max(ulps(a, np.arctan2(y, x))) <= 3
    # every signed zero and infinity of the C library's table, and NaN
    v = np.array([0.0, -0.0, 1.0, -1.0, np.inf, -np.inf])
    Y, X = (g.ravel() for g in np.meshgrid(v, v))
    np.testing.assert_array_equal(np.asarray(trig.atan2(Y, X)), np.arctan2(Y, X))
    assert np.isnan(trig.atan2(np.nan, 1.0)) and np.isnan(trig.atan2(1.0, np.nan))


def test_derivatives_to_second_order():
    """JAX differentiates the polynomials: within 2e-15 of the exact first derivatives
    (measured: 8e-16 absolute for sin and cos, 1.7e-15 relative for atan2) and 2e-13 of the
    second (measured 5.5e-14)."""
    x = jnp.asarray(RNG.uniform(-4, 4, 2000))
    ds = jax.vmap(jax.grad(trig.sin))(x)
    dc = jax.vmap(jax.grad(trig.cos))(x)
    np.testing.assert_allclose(ds, np.cos(x), rtol=0, atol=2e-15)
    np.testing.assert_allclose(dc, -np.sin(x), rtol=0, atol=2e-15)
    d2 = jax.vmap(jax.jacfwd(jax.jacrev(trig.sin)))(x)
    np.testing.assert_allclose(d2, -np.sin(x), rtol=0, atol=2e-13)
    y, xx = RNG.normal(size=(2, 4000))
    far = np.hypot(y, xx) > 0.5  # where the central difference's truncation error is small
    y, xx = y[far], xx[far]
    gy, gx = jax.vmap(jax.grad(trig.atan2, argnums=(0, 1)))(y, xx)
    r2 = xx * xx + y * y
    np.testing.assert_allclose(gy, xx / r2, rtol=1e-14)
    np.testing.assert_allclose(gx, -y / r2, rtol=1e-14)
    # and against central differences of the functions themselves (step 1e-5: truncation
    # error below 1e-9 at |(x, y)| > 0.5, rounding ~1e-11)
    h = 1e-5
    fd = (np.asarray(trig.atan2(y + h, xx)) - np.asarray(trig.atan2(y - h, xx))) / (2 * h)
    np.testing.assert_allclose(gy, fd, rtol=1e-8, atol=1e-9)
    fd = (np.asarray(trig.sin(x + h)) - np.asarray(trig.sin(x - h))) / (2 * h)
    np.testing.assert_allclose(ds, fd, rtol=0, atol=1e-9)


def test_softplus_matches_logaddexp_and_its_derivatives():
    """softplus against numpy's log(1 + e^x) (logaddexp) on |x| < 700 and near 0 (measured 4
    ulps; bound 8), its first and second derivatives against the logistic function e and
    e (1 - e) (measured 8e-16 relative, 1e-15 absolute), and the kink-free point x = 0."""
    x = np.concatenate([RNG.uniform(-2, 2, 50_000), RNG.uniform(-700, 700, 50_000),
                        [0.0, -0.0, 1e-300, -1e-300, 1e-12, -1e-12, 36.0, -36.0]])
    got = np.asarray(trig.softplus(x))
    assert np.max(ulps(got, np.logaddexp(0.0, x))) <= 8
    e = 1.0 / (1.0 + np.exp(-x))
    d = np.asarray(jax.vmap(jax.grad(trig.softplus))(jnp.asarray(x)))
    d2 = np.asarray(jax.vmap(jax.grad(jax.grad(trig.softplus)))(jnp.asarray(x)))
    assert np.max(np.abs(d - e) / e) <= 2e-15
    assert np.max(np.abs(d2 - e * (1 - e))) <= 3e-15
    assert float(jax.grad(trig.softplus)(0.0)) == pytest.approx(0.5, abs=1e-15)
    assert float(trig.softplus(np.inf)) == np.inf and float(trig.softplus(-np.inf)) == 0.0

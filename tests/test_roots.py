"""Event location (btslip_jax.simulation.roots) against scipy's brentq, and its implicit derivative
against finite differences."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from scipy.optimize import brentq

from btslip_jax.simulation.roots import (
    Illinois,
    chebyshev_points,
    interpolant_root,
)


def test_illinois_root_finder_matches_brentq():
    for a in (0.3, 1.0, 4.0):
        def f(x, a=a):
            return jnp.cos(x) - a * x

        sol = optx.root_find(lambda x, _: f(x), Illinois(rtol=1e-13, atol=1e-13),
                             jnp.asarray(1.0), options={"lower": 0.0, "upper": 1.5})
        ref = brentq(lambda x, a=a: math.cos(x) - a * x, 0.0, 1.5, xtol=1e-15)
        assert abs(float(sol.value) - ref) < 1e-12


def test_root_at_the_start_of_the_bracket():
    """A root just after the lower end (where Newton from the upper end went astray)."""
    def f(x):
        return jnp.tanh(200.0 * (x - 1e-4)) - 0.5

    sol = optx.root_find(lambda x, _: f(x), Illinois(rtol=1e-13, atol=1e-13),
                         jnp.asarray(1.0), options={"lower": 0.0, "upper": 1.0})
    ref = brentq(lambda x: math.tanh(200.0 * (x - 1e-4)) - 0.5, 0.0, 1.0, xtol=1e-15)
    assert abs(float(sol.value) - ref) < 1e-12


def test_implicit_derivative_matches_finite_differences():
    def root(a):
        return optx.root_find(lambda x, a: jnp.cos(x) - a * x, Illinois(rtol=1e-14, atol=1e-14),
                              jnp.asarray(1.0), args=a,
                              options={"lower": 0.0, "upper": 1.5}).value

    a, h = 1.0, 1e-5
    fd = (float(root(a + h)) - float(root(a - h))) / (2 * h)
    assert abs(float(jax.grad(root)(a)) - fd) < 1e-7
    assert abs(float(jax.jacfwd(root)(a)) - fd) < 1e-7


def test_illinois_vmapped():
    c = jnp.linspace(0.1, 0.9, 7)

    def one(c):
        return optx.root_find(lambda x, c: x**3 - c, Illinois(rtol=1e-14, atol=1e-14),
                              jnp.asarray(1.0), args=c, options={"lower": 0.0, "upper": 1.0}).value

    np.testing.assert_allclose(jax.vmap(one)(c), np.cbrt(np.asarray(c)), atol=1e-13)


def test_no_stagnation_on_a_tiny_end_value():
    """f at the root is 1e-300, not 0: the secant point rounds onto the bracket's end at every
    update, and without the tolerance step the bracket stayed 0.1 wide until optimistix's
    256 iterations ran out (seen as a spurious 'solver' failure of an nmF take-off, where the
    trailing leg's GRF at its root was 2e-36)."""
    def f(x, _):
        return 18.0 * (0.2 - x) + 1e-300

    sol = optx.root_find(f, Illinois(rtol=1e-12, atol=1e-12), jnp.asarray(0.3), throw=False,
                         options={"lower": 0.1, "upper": 0.3})
    assert sol.result == optx.RESULTS.successful
    assert int(sol.stats["num_steps"]) < 10
    assert abs(float(sol.value) - 0.2) < 1e-12


def test_interpolant_root():
    """The root of the 9-point interpolant of a smooth function is its root to the
    interpolation error (for exp on [0, 1] about 5e-11, the Chebyshev bound; on a solver step
    the condition is far smoother); the first sign change wins where there are several."""
    x, w = chebyshev_points(9)
    fx = np.exp(x) - 1.5
    assert abs(float(interpolant_root(jnp.asarray(fx), jnp.asarray(x), jnp.asarray(w)))
               - math.log(1.5)) < 1e-10
    fx = np.exp(0.05 * x) - np.exp(0.05 * 0.3)  # a step 20 times shorter: to rounding
    assert abs(float(interpolant_root(jnp.asarray(fx), jnp.asarray(x), jnp.asarray(w)))
               - 0.3) < 1e-14
    g = (x - 0.2) * (x - 0.5) * (x - 0.8)  # three roots in the step
    assert abs(float(interpolant_root(jnp.asarray(g), jnp.asarray(x), jnp.asarray(w)))
               - 0.2) < 1e-14

"""The fixed-point solver: its implicit-function derivative against central differences of
re-solved fixed points, and a gait at a prescribed speed with a freed gain (nmF)."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from conftest import traced

import btslip_jax as bj

S_FMCH = jnp.array([1.0, 1.0905786, 0.0, np.pi / 2, 0.0183976])
solve = eqx.filter_jit(bj.fixed_point)


def fmch_at(p):
    """FMCH with p = (G m/rad, mu): G reaches the step through the gains U, mu through the
    model (both derivative paths of the solver)."""
    m = traced(bj.fmch())
    return eqx.tree_at(lambda m: (m.controller.G, m.body.mu), m, (p[0], p[1]))


def test_implicit_derivative_matches_central_differences():
    p0 = jnp.array([0.26, 0.34])  # Table 2 mu

    def S_star(p):
        return solve(fmch_at(p), S_FMCH, pin_speed=1.0, tol=1e-12).S

    J = np.asarray(eqx.filter_jit(jax.jacfwd(S_star))(p0))
    h = np.array([1e-4, 1e-4])
    fd = np.stack([(np.asarray(S_star(p0.at[i].add(h[i])))
                    - np.asarray(S_star(p0.at[i].add(-h[i])))) / (2 * h[i]) for i in range(2)], 1)
    assert np.all(J[0] == 0)  # the pinned speed does not move
    assert np.max(np.abs(J[1:])) > 1e-3  # the gait does move with G and mu
    np.testing.assert_allclose(J, fd, rtol=1e-4, atol=1e-6)


def test_free_gain_walks_at_the_prescribed_speed(nmf_model, nmf_gait):
    g = bj.find_gait(nmf_model, 1.0, S0=nmf_gait.S, free_gain=0)
    assert g.S[0] == 1.0 and g.residual < 1e-8
    assert abs(g.U[0] - nmf_gait.U[0]) > 1e-3 and g.U[1] == nmf_gait.U[1]  # only g_HAM moved
    walker = eqx.tree_at(lambda m: m.controller, nmf_model, nmf_model.controller.with_gains(g.U))
    S1, info = bj.step_map(walker, jnp.asarray(g.S))
    np.testing.assert_allclose(np.asarray(S1), g.S, atol=1e-8)
    assert int(info.cause) == 0

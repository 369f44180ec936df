"""A_s, B_s by jacfwd against central finite differences; LQR closed loop (issue 4)."""

import jax
import jax.numpy as jnp
import numpy as np

import btslip_jax as bj
from btslip_jax.analysis.adaptive import with_lqr
from btslip_jax.analysis.linearize import linearize
from btslip_jax.simulation.step import step_map


def _fd(f, x, h):
    cols = [(np.asarray(f(x.at[i].add(h))) - np.asarray(f(x.at[i].add(-h)))) / (2 * h)
            for i in range(x.shape[0])]
    return np.stack(cols, 1)


def test_jacobians_match_finite_differences(nmf_model, nmf_gait):
    lin = linearize(nmf_model, nmf_gait)
    S, U = jnp.asarray(nmf_gait.S), jnp.asarray(nmf_gait.U)
    P = jax.jit(lambda s, u: step_map(nmf_model, s, u)[0])  # one compilation for both
    # h = 1e-5 (state) and 1e-5 (gains, ~1e-5 relative): checked 1e-4..1e-7, this is the
    # best trade-off of truncation and integration noise at rtol 1e-8
    A_fd, B_fd = _fd(lambda s: P(s, U), S, 1e-5), _fd(lambda u: P(S, u), U, 1e-5)
    assert np.linalg.norm(lin.A - A_fd) / np.linalg.norm(lin.A) < 1e-5
    assert np.linalg.norm(lin.B - B_fd) / np.linalg.norm(lin.B) < 1e-5
    np.testing.assert_allclose(np.sort(np.abs(lin.multipliers)),
                               np.sort(np.abs(nmf_gait.multipliers)), rtol=1e-8)


def test_lqr_closed_loop_contracts(nmf_model, nmf_gait):
    adaptive, g, lin, K = with_lqr(nmf_model, nmf_gait)
    rho_open = np.max(np.abs(np.linalg.eigvals(lin.A)))
    rho_closed = np.max(np.abs(np.linalg.eigvals(lin.A - lin.B @ K)))
    assert rho_closed < rho_open and rho_closed < 1
    # at the gait the policy returns U*, off it the clipped LQR law
    pol = adaptive.policy
    np.testing.assert_allclose(np.asarray(pol(jnp.asarray(g.S))), g.U)
    dS = jnp.asarray([0.0, 0.0, 0.0, -0.02, -0.1])
    np.testing.assert_allclose(np.asarray(pol(jnp.asarray(g.S) + dS)),
                               np.clip(g.U - K @ np.asarray(dS), 0.1 * g.U, 3 * g.U))


def test_adaptive_nmf_weights(nmf_model, nmf_gait):
    """adaptive_nmf: scalar weights mean multiples of I; the default is Q = R = I."""
    a = bj.adaptive_nmf(100.0, 1.0, model=nmf_model, gait=nmf_gait)
    K100 = with_lqr(nmf_model, nmf_gait, 100 * np.eye(5), np.eye(2))[3]
    K1 = with_lqr(nmf_model, nmf_gait)[3]
    np.testing.assert_allclose(np.asarray(a.policy.K), K100, rtol=1e-12)
    np.testing.assert_allclose(np.asarray(bj.adaptive_nmf(model=nmf_model, gait=nmf_gait)
                                          .policy.K), K1, rtol=1e-12)
    assert np.max(np.abs(K100 - K1)) > 0.1 * np.max(np.abs(K1))  # the weights matter
    assert a.name == "adaptive_nmf"

"""The FMCH gait at 1 m/s, its Floquet multipliers, and the derivatives of the step map.

Finite differences use a tight model (rtol 1e-11) so that integration noise (~rtol / h) stays
far below the differences measured. Step sizes were scanned over 1e-4..1e-7 at the gait:
 - multipliers from FD eigenvalues vs find_gait's: h = 1e-5: 2.5e-8, 1e-6: 4e-8, 1e-7: 2e-7
   (1e-4: 5e-6, truncation), so h = 1e-5;
 - ||J_fd - J_jacfwd|| / ||J_jacfwd||: h = 1e-4: 7e-6, 1e-5: 7e-8, 1e-6: 5e-9, 1e-7: 4e-8
   (noise), so h = 1e-6.
"""

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import traced
from reference import walk_ref

import btslip_jax as bj
from btslip_jax.analysis.gait import find_gait
from btslip_jax.simulation.walk import walk_jit

H_MULTIPLIERS = 1e-5
H_JACOBIAN = 1e-6
N_BATCH = 100


@pytest.fixture(scope="module")
def gait():
    return find_gait(bj.fmch(), 1.0)


@pytest.fixture(scope="module")
def tight():
    return traced(bj.fmch(rtol=1e-11, atol=1e-12))


@pytest.fixture(scope="module")
def fd_jacobian(step_jit):
    def jac(model, S, h):
        """Central finite-difference dP/dS (Float[5 5]) at S with state step h."""
        S = np.asarray(S, float)
        J = np.empty((5, 5))
        for i in range(5):
            e = np.zeros(5)
            e[i] = h
            plus, info_p = step_jit(model, jnp.asarray(S + e))
            minus, info_m = step_jit(model, jnp.asarray(S - e))
            assert int(info_p.cause) == 0 and int(info_m.cause) == 0
            J[:, i] = (np.asarray(plus) - np.asarray(minus)) / (2 * h)
        return J

    return jac


def test_gait_upright_at_speed(gait):
    assert gait.S[0] == 1.0  # the speed direction is pinned for FMCH
    assert abs(gait.S[3] - math.pi / 2) < math.radians(1.0)
    assert gait.residual < 1e-9


def test_gait_is_fixed_point_of_reference(gait):
    # the independent scipy map returns to the same section state (default model: rtol 1e-8)
    ref = walk_ref(gait.S, 1, "fmch")
    assert ref["cause"] == "none"
    np.testing.assert_allclose(ref["S"][1], gait.S, rtol=0, atol=1e-7)


def test_gait_multipliers(gait):
    mult = np.asarray(gait.multipliers)
    assert mult.shape == (5,)
    near_one = np.abs(mult - 1.0) < 1e-6
    assert near_one.sum() == 1, mult  # the neutral speed direction
    assert np.all(np.abs(mult[~near_one]) < 1.0), mult
    # an independent implementation reported "multipliers about 0.67, 0.96 and one at 1"
    moduli = np.sort(np.abs(mult[~near_one]))
    np.testing.assert_allclose(moduli, [0.67, 0.67, 0.96, 0.96], atol=0.03)


def test_multipliers_match_finite_differences(gait, tight, fd_jacobian):
    J_fd = fd_jacobian(tight, gait.S, H_MULTIPLIERS)
    fd = np.sort_complex(np.linalg.eigvals(J_fd))
    ours = np.sort_complex(np.asarray(gait.multipliers))
    np.testing.assert_allclose(ours, fd, rtol=0, atol=1e-6)


@pytest.fixture(scope="module")
def batch(gait):
    """N_BATCH seeded random perturbations of the gait, plus starts with the CoM below its
    limit (0.5 L0) and the swing foot below ground, which fail within the step (the reference
    reports trunk, flight, trunk) and exercise the failed-lane path."""
    rng = np.random.default_rng(2019)
    scale = np.array([0.02, 0.005, 0.02, math.radians(2.0), 0.2])  # xd, y, yd, phi, phid
    random = gait.S + scale * rng.standard_normal((N_BATCH, 5))
    low = np.array([[1.0, 0.45, 0.0, math.pi / 2, 0.0], [0.8, 0.4, -0.1, 1.4, 0.3],
                    [1.2, 0.3, 0.2, 1.7, -0.5]])
    return np.concatenate([random, low])


def test_vmap_equals_one_by_one(batch, tight, step_jit):
    vmapped = eqx.filter_jit(eqx.filter_vmap(bj.step_map, in_axes=(None, 0)))
    S_v, info_v = jax.tree.map(np.asarray, vmapped(tight, jnp.asarray(batch)))
    singles = [jax.tree.map(np.asarray, step_jit(tight, jnp.asarray(s))) for s in batch]
    S_1 = np.stack([s for s, _ in singles])
    info_1 = jax.tree.map(lambda *a: np.stack(a), *[i for _, i in singles])

    np.testing.assert_array_equal(info_v.cause, info_1.cause)
    assert np.all(info_v.cause[N_BATCH:] != 0)
    # Not bitwise: XLA's batched kernels round differently from the scalar ones (the result
    # of a lane depends on the batch width and on its position in the batch, not on the
    # other lanes' values), and adaptive steps and event Newton (tolerance 1e-12) carry that
    # up to ~0.2 rtol: observed up to 1.7e-12 in S at rtol 1e-11 (with perturbations
    # 2.5 times these), hence 1e-11.
    np.testing.assert_allclose(S_v, S_1, rtol=0, atol=1e-11)
    for f in ("step_time", "step_length", "t_touchdown", "t_takeoff", "clock"):
        np.testing.assert_allclose(getattr(info_v, f), getattr(info_1, f), rtol=0, atol=1e-11,
                                   err_msg=f)
    # hip energy integrates |phid_h tau|, whose kinks make it the most step-sequence
    # sensitive output: observed up to 4e-8 relative between the two
    np.testing.assert_allclose(info_v.hip_energy, info_1.hip_energy, rtol=1e-6, atol=0)
    # a failed step returns S unchanged (step_map's contract)
    failed = info_v.cause != 0
    np.testing.assert_array_equal(S_v[failed], batch[failed])


@pytest.fixture(scope="module")
def jacfwd_jit():
    return eqx.filter_jit(jax.jacfwd(lambda model, S: bj.step_map(model, S)[0], argnums=1))


@pytest.mark.parametrize("where", ["gait", "trunk_tilted"])
def test_jacfwd_matches_finite_differences(where, gait, tight, jacfwd_jit, fd_jacobian):
    S = gait.S if where == "gait" else np.array([1.0, 1.0905, 0.0, math.radians(85.0), 0.2])
    J_ad = np.asarray(jacfwd_jit(tight, jnp.asarray(S)))
    J_fd = fd_jacobian(tight, S, H_JACOBIAN)  # central differences, h = 1e-6 (see top)
    err = np.linalg.norm(J_ad - J_fd) / np.linalg.norm(J_ad)
    assert err < 1e-5, err


def test_walk_from_gait_stable(gait):
    model = bj.fmch()
    w = walk_jit(model, jnp.asarray(gait.S), 50, rule="settled")
    assert int(w.cause) == 0 and int(w.n_steps) == 50
    assert bool(w.stable)
    S = np.asarray(w.S)
    # the first step recomputes find_gait's residual |P(S) - S| independently of Newton
    assert np.max(np.abs(S[1] - S[0])) < 1e-9
    # 'settled' by hand: over the last 10 steps no speed change above 5 % of 1 m/s
    assert np.all(np.abs(np.diff(S[-11:, 0])) <= 0.05)
    # from its fixed point the walker stays on the gait (only the neutral speed may drift)
    assert np.max(np.abs(S - gait.S)) < 1e-6

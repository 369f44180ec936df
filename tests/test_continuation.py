"""Gait families: continuation against fresh gait searches, special points against brute-force
scans, fans against single branches, and the inputs refused.

The FMCH model runs at rtol 1e-10 so that two independent solutions agree far below the
asserted 1e-9 (they agree to ~1e-12 here): the margin keeps the tests off the last bits.
"""

import numpy as np
import pytest

import btslip_jax as bj
from btslip_jax.analysis.bifurcation import lane_at

RTOL = 1e-10


@pytest.fixture(scope="module")
def fmch():
    return bj.fmch(rtol=RTOL, atol=RTOL / 10)


@pytest.fixture(scope="module")
def gait(fmch):
    return bj.find_gait(fmch, 1.0)


@pytest.fixture(scope="module")
def slow_branch(fmch, gait):
    """The FMCH speed branch from 1 m/s downwards: it folds at the slowest gait (~0.752 m/s)
    and comes back on an unstable part until the touchdown reaches the section."""
    return bj.continuation(fmch, gait, "speed", 0.5)


def test_bad_input_is_refused_before_any_solve(fmch, gait):
    with pytest.raises(ValueError, match="unknown parameter 'k'.*valid: speed, m, J"):
        bj.continuation(fmch, gait, "k", 30.0)
    with pytest.raises(ValueError, match=r"outside the valid range of mu.*\[0, 1\]"):
        bj.continuation(fmch, gait, "mu", 1.5)
    with pytest.raises(ValueError, match="speed must be > 0|a speed > 0"):
        bj.continuation(fmch, gait, "speed", -1.0)
    with pytest.raises(ValueError, match="free a gain"):
        bj.continuation(bj.nmf(), gait, "speed", 1.2)
    with pytest.raises(ValueError, match="family by speed"):
        bj.continuation(fmch, gait, "mu", 0.3, free_gain=0)
    with pytest.raises(ValueError, match="is the start's"):
        bj.continuation(fmch, gait, "speed", float(gait.S[0]))
    with pytest.raises(ValueError, match="h_min <= h <= h_max"):
        bj.continuation(fmch, gait, "speed", 1.2, h=1.0)
    with pytest.raises(TypeError, match="unknown settings"):
        bj.continuation(fmch, gait, "speed", 1.2, steps=3)


def test_a_start_that_is_not_a_gait_is_refused(fmch, gait):
    S = gait.S.copy()
    S[4] += 0.05  # phid off the orbit: the step map moves it
    with pytest.raises(ValueError, match=r"not a gait of this model: residual max \|P\(S\) - S\|"):
        bj.continuation(fmch, S, "speed", 1.2)


def test_speed_branch_equals_fresh_gait_searches(fmch, slow_branch):
    b = slow_branch
    assert b.stop != "to"  # the family ends before 0.5 m/s
    kinds = [s.kind for s in b.special]
    assert kinds == ["fold", "unit_multiplier"]  # the slowest gait, then stability is lost
    fold, unit = b.special
    assert fold.p < unit.p < 0.76 and fold.index < unit.index
    assert b.stable[:unit.index + 1].all() and not b.stable[unit.index + 1:].any()
    # five points where the speed has one gait only (below 0.7544 m/s the family's two
    # parts, either side of its slowest gait, are both stable: a search could find either)
    single = np.flatnonzero((np.arange(len(b)) < fold.index) & (b.p > 0.76))
    for k in single[np.linspace(0, len(single) - 1, 5).astype(int)]:
        fresh = bj.find_gait(fmch, float(b.p[k]))  # from the generic start, warm-up walks
        np.testing.assert_allclose(fresh.S, b.S[k], rtol=0, atol=1e-9)
        np.testing.assert_allclose(np.sort_complex(fresh.multipliers),
                                   np.sort_complex(b.multipliers[k]), rtol=0, atol=1e-7)
        assert abs(fresh.speed - b.speed[k]) < 1e-9
    # the unfolding parameter beta stays 0 on a neutral model's branch
    assert np.max(np.abs(b.zeta[:, 4])) < 1e-10
    # every point keeps the neutral multiplier 1; at the unit multiplier a second one is 1,
    # at the fold (the family's slowest gait) none is
    assert np.all(np.min(np.abs(b.multipliers - 1), axis=1) < 1e-6)
    assert np.sort(np.abs(unit.multipliers - 1))[1] < 1e-4
    assert np.sort(np.abs(fold.multipliers - 1))[1] > 1e-2


def test_fold_agrees_with_a_brute_force_scan(fmch, slow_branch):
    """The fold located by Illinois on the tangent against the slowest of 401 points
    corrected along the bracketing arc (no test function used), refined by a parabola."""
    b = slow_branch
    fold = next(s for s in b.special if s.kind == "fold")
    p = np.array([r["zeta"][5] * b.settings["scale"] for r in _arc_scan(b, fold, 401)])
    i = int(np.clip(np.argmin(p), 1, len(p) - 2))
    a, bb, c = p[i - 1:i + 2]
    p_min = bb - (c - a) ** 2 / (8 * (a - 2 * bb + c))  # the parabola's vertex value
    assert abs(fold.p - p_min) < 1e-6
    assert abs(fold.p - p.min()) < 1e-6


def _arc_scan(branch, special, n):
    """n points corrected along the chord of the branch interval that brackets `special`
    (each a converged correction, a dict of `Correction`'s fields)."""
    k = special.index
    lanes = lane_at(branch, special.zeta)
    z0, z1 = branch.zeta[k], branch.zeta[k + 1]
    t = (z1 - z0) / np.linalg.norm(z1 - z0)
    out = [lanes.on_arc(z0, t, s) for s in np.linspace(0.0, t @ (z1 - z0), n)]
    assert all(r["converged"] for r in out)
    return out


def test_stops_at_to_exactly_and_saves(fmch, gait, tmp_path):
    b = bj.continuation(fmch, gait, "speed", 0.95)
    assert b.stop == "to" and b.p[-1] == pytest.approx(0.95, abs=1e-12)
    assert np.all(np.diff(b.p) < 0) and b.stable.all() and not b.special
    path = bj.save_branch(b, tmp_path / "branch")
    c = bj.load_branch(path)
    for field in ("p", "S", "U", "speed", "multipliers", "stable", "zeta"):
        np.testing.assert_array_equal(getattr(c, field), getattr(b, field))
    assert c.stop == b.stop and c.settings == b.settings
    assert bj.parameters(c.model) == bj.parameters(b.model) and c.model.rtol == RTOL


@pytest.mark.slow
def test_fan_lanes_equal_single_branches(fmch):
    """16 G values in one batched call (16 lanes: XLA on CPU has miscompiled a pattern of
    this package's at 16 lanes and more, see `System.inputs`): each lane follows its own
    branch, point for point the branch that a single call gives."""
    values = np.linspace(0.16, 0.36, 16)
    starts = [bj.find_gait(bj.replace(fmch, G=float(g)), 1.0) for g in values]
    fan = bj.continuation_fan(fmch, starts, "speed", 1.02, "G", values, locate=False)
    assert [b.stop for b in fan] == ["to"] * 16
    for g, start, lane in list(zip(values, starts, fan, strict=True))[::5]:
        one = bj.continuation(bj.replace(fmch, G=float(g)), start, "speed", 1.02, locate=False)
        assert len(one) == len(lane)
        np.testing.assert_allclose(lane.S, one.S, rtol=0, atol=1e-10)
        assert bj.parameters(lane.model)["G"] == g
    # the lanes differ: G moves the gait
    assert np.max(np.abs(fan[0].S[-1] - fan[-1].S[-1])) > 1e-3


def test_inputs_of_16_lanes_are_each_lanes_own():
    """The raw inputs of the augmented system, vmapped over 16 lanes, lane by lane."""
    import equinox as eqx
    import jax.numpy as jnp

    from btslip_jax.analysis.augmented import System, stack

    rng = np.random.default_rng(0)
    for param, neutral, free_gain in (("speed", True, None), ("G", True, None),
                                      ("mu", False, None), ("mu", False, 0)):
        systems = [System(bj.fmch(), jnp.asarray(1.0 + 0.01 * i), jnp.eye(5)[0],
                          jnp.asarray(np.r_[np.ones(5), 0.05]), param, free_gain, neutral)
                   for i in range(16)]
        Z = rng.normal(size=(16, 6))
        batched = eqx.filter_jit(eqx.filter_vmap(lambda s, z: s.inputs(s.scale * z)))(
            stack(systems), jnp.asarray(Z))
        for i, s in enumerate(systems):
            np.testing.assert_array_equal(np.asarray(batched[i]),
                                          np.asarray(s.inputs(s.scale * jnp.asarray(Z[i]))))


@pytest.mark.slow
def test_fold_location_derivative_matches_central_differences(fmch, slow_branch):
    """d(slowest gait's speed)/dG by the implicit function theorem on [F; psi] = 0 against
    central differences of the fold re-located at G +- h."""
    fold = slow_branch.special[0]
    G = bj.parameters(fmch)["G"]
    d = bj.special_sensitivity(slow_branch, fold, "G")
    h = 1e-4 * G
    lo = bj.relocate(slow_branch, fold, G=G - h)
    hi = bj.relocate(slow_branch, fold, G=G + h)
    assert lo.kind == hi.kind == "fold"
    fd = (hi.p - lo.p) / (2 * h)
    assert abs(fd) > 1e-3  # the fold moves with G
    assert abs(d["dp"] - fd) <= 1e-5 * abs(fd)
    # S at a fold is linear in the arclength where p is quadratic: locate it to 1e-10 along
    # the arc and difference over a wider h (1e-3 G), so that its location error (~1e-10)
    # stays 1e-4 of the difference; the tolerance is 1e-4 relative for that reason
    h = 1e-3 * G
    lo = bj.relocate(slow_branch, fold, sigma_tol=1e-10, G=G - h)
    hi = bj.relocate(slow_branch, fold, sigma_tol=1e-10, G=G + h)
    fd_S = (hi.S - lo.S) / (2 * h)
    np.testing.assert_allclose(d["dS"], fd_S, rtol=0, atol=1e-4 * np.max(np.abs(fd_S)))


@pytest.fixture(scope="module")
def nmf():
    return bj.nmf(rtol=RTOL, atol=RTOL / 10)


@pytest.fixture(scope="module")
def ham_branch(nmf):
    """nmF in the HAM reflex gain, speed free, from Table 3 (speed multiplier 1.021) upwards:
    two Neimark-Sacker points of a pair while the speed mode is above 1, a fold (the speed
    mode through 1), then back on a part that turns stable at a third Neimark-Sacker point,
    until the stance leg unloads (flight)."""
    return bj.continuation(nmf, bj.find_gait(nmf), "HAM_G", 6e-4)


@pytest.mark.slow
def test_nmf_gain_branch_equals_fresh_gait_searches(nmf, ham_branch):
    b = ham_branch
    folds = [s for s in b.special if s.kind == "fold"]
    assert len(folds) == 1 and b.special[-1].kind == "neimark_sacker"
    fold, ns = folds[0], b.special[-1]
    assert ns.index > fold.index and ns.p < fold.p
    assert np.sort(np.abs(fold.multipliers - 1))[0] < 1e-5  # the speed mode at 1
    pair = ns.multipliers[np.abs(ns.multipliers.imag) > 1e-3]
    assert np.any(np.abs(np.abs(pair) - 1) < 1e-6)  # a complex pair on the unit circle
    # unstable from Table 3 (1.021) to that point, stable after it
    assert not b.stable[:ns.index + 1].any() and b.stable[ns.index + 1:].all()
    # five points of the part that leaves Table 3, away from the fold (near it the gait on
    # the fold's other side is close, and a search could find either)
    near = np.flatnonzero(b.p[:fold.index] <= b.p[0] + 0.7 * (fold.p - b.p[0]))
    for k in near[np.linspace(0, len(near) - 1, 5).astype(int)]:
        model = bj.replace(nmf, HAM_G=float(b.p[k]))
        fresh = bj.find_gait(model, float(b.S[k, 0]))
        np.testing.assert_allclose(fresh.S, b.S[k], rtol=0, atol=1e-9)
        np.testing.assert_allclose(np.sort_complex(fresh.multipliers),
                                   np.sort_complex(b.multipliers[k]), rtol=0, atol=1e-7)


@pytest.mark.slow
def test_ns_point_agrees_with_a_brute_force_scan(ham_branch):
    """The Neimark-Sacker point against the crossing of the pair's modulus through 1,
    interpolated on 201 points corrected along its bracketing arc."""
    b = ham_branch
    ns = next(s for s in b.special if s.kind == "neimark_sacker")
    p, mod = [], []
    for r in _arc_scan(b, ns, 201):
        lam = np.linalg.eigvals(r["A"])
        p.append(r["zeta"][5] * b.settings["scale"])
        mod.append(np.abs(lam[np.abs(lam.imag) > 1e-3]).max())
    p, mod = np.array(p), np.array(mod) - 1
    j = np.flatnonzero(np.sign(mod[:-1]) != np.sign(mod[1:]))[0]
    p_scan = p[j] - mod[j] * (p[j + 1] - p[j]) / (mod[j + 1] - mod[j])
    assert abs(ns.p - p_scan) < 1e-6 * abs(ns.p) + 1e-12


@pytest.mark.slow
def test_period_doubling_and_the_two_step_map(fmch, gait):
    """FMCH in G at 1 m/s: a period doubling (a multiplier through -1) near G = 0.722; the
    two-step map switched onto there has asymmetric steps, and for this neutral model no
    gait at the pinned speed: the unfolding parameter (the drift along the speed family per
    two steps) grows from 0 with the steps' asymmetry until the branch stops ("beta")."""
    b = bj.continuation(fmch, gait, "G", 0.8)
    pd = [s for s in b.special if s.kind == "period_doubling"]
    assert len(pd) == 1 and 0.70 < pd[0].p < 0.74
    assert np.min(np.abs(pd[0].multipliers + 1)) < 1e-6
    assert b.stable[b.p < pd[0].p - 1e-3].all() and not b.stable[b.p > pd[0].p + 1e-3].any()
    assert bj.switch_branch(b, pd[0], 0.9, max_points=40).stop == "beta"
    two = bj.switch_branch(b, pd[0], 0.9, max_points=8, beta_max=1e-2)  # follow the drift
    assert two.settings["period"] == 2 and len(two) == 8
    beta = np.abs(two.zeta[:, 4])
    k = len(two) - 1
    model = bj.replace(fmch, G=float(two.p[k]))
    S1, _ = bj.step_map(model, two.S[k])
    S2, _ = bj.step_map(model, np.asarray(S1))
    asym = np.max(np.abs(np.asarray(S1) - two.S[k]))
    assert asym > 1e-3  # the two steps differ
    drift = np.linalg.norm(np.asarray(S2) - two.S[k])
    assert drift == pytest.approx(beta[k], rel=1e-2)  # P^2(S) - S = -beta w, |w| = 1
    assert beta[k] > 1e3 * beta[0]  # it grows with the asymmetry

"""Basin stability, its interval, adaptive refinement, boundary measures and the parameter
grid (issue 23). The engine cases walk FMCH 12 steps in chunks of `engine.SMALL` (32): the
narrow program alone, which the other files' margins compile too (one compilation for the
session, through the persistent cache)."""

import math

import numpy as np
import pytest
from scipy.stats import binom

import btslip_jax as bj
from btslip_jax.analysis.boundary import (
    basin_entropy,
    boundary_cells,
    fit_exponent,
    refine_grid,
    uncertain_fraction,
)
from btslip_jax.analysis.perturb import rotate_trunk
from btslip_jax.analysis.stability import samples_for_width, wilson_interval
from btslip_jax.constants import DEG
from btslip_jax.simulation.engine import SMALL

S_STAR = np.array([1.0, 1.0905786, 0.0, np.pi / 2, 0.0183976])  # find_gait(bj.fmch())


class _Gait:
    S, speed = S_STAR, 1.0


MODEL = bj.fmch(rtol=1e-6, atol=1e-8)
RUN = dict(steps=12, chunk_size=SMALL)
BOX = {"phi": (75 * DEG, 105 * DEG), "phid": (-120 * DEG, 80 * DEG)}
FALL = np.asarray(rotate_trunk(MODEL, S_STAR, 60 * DEG, -200 * DEG))


@pytest.fixture(scope="module")
def small():
    return bj.basin_stability(MODEL, _Gait, BOX, 64, seed=3, **RUN)


def test_against_a_direct_count(small):
    u = np.random.default_rng(3).random((64, 2))
    phi = BOX["phi"][0] + u[:, 0] * (BOX["phi"][1] - BOX["phi"][0])
    phid = BOX["phid"][0] + u[:, 1] * (BOX["phid"][1] - BOX["phid"][0])
    S0 = np.array([np.asarray(rotate_trunk(MODEL, S_STAR, a, b)) for a, b in zip(phi, phid,
                                                                                 strict=True)])
    np.testing.assert_allclose(small.starts, S0, rtol=0, atol=1e-14)
    cells, _ = bj.walk_cells(MODEL, S0, target_speed=1.0, **RUN)
    np.testing.assert_array_equal(small.stable, cells.stable)
    assert 0 < small.stable.sum() < 64  # both outcomes
    S = cells.stable.mean()
    assert small.fraction == S and small.n == 64 and small.seed == 3
    assert small.stderr == pytest.approx(math.sqrt(S * (1 - S) / 64))
    assert small.interval == pytest.approx(wilson_interval(cells.stable.sum(), 64))


def test_reproducible_by_seed_and_resumable(small, tmp_path):
    again = bj.basin_stability(MODEL, _Gait, BOX, 64, seed=3, checkpoint=tmp_path, **RUN)
    np.testing.assert_array_equal(again.samples, small.samples)
    np.testing.assert_array_equal(again.stable, small.stable)
    resumed = bj.basin_stability(MODEL, _Gait, BOX, 64, seed=3, checkpoint=tmp_path, **RUN)
    assert resumed.meta["sweep"]["resumed_chunks"] == resumed.meta["sweep"]["chunks"] == 2
    np.testing.assert_array_equal(resumed.stable, small.stable)
    np.testing.assert_array_equal(resumed.cause, small.cause)
    with pytest.raises(ValueError, match="differ"):  # another seed, same directory
        bj.basin_stability(MODEL, _Gait, BOX, 64, seed=4, checkpoint=tmp_path, **RUN)
    other = bj.basin_stability(MODEL, _Gait, BOX, 16, seed=4, **RUN)
    assert not np.array_equal(other.samples, small.samples[:16])
    prefix = bj.basin_stability(MODEL, _Gait, BOX, 16, seed=3, **RUN)  # a prefix of n = 64
    np.testing.assert_array_equal(prefix.samples, small.samples[:16])


def test_known_fractions_through_the_engine():
    """A sampler putting the draws below 1/2 at the gait and the rest at a fall: the fraction
    is that share; a box of falls only has S = 0 and an interval from 0."""
    half = bj.basin_stability(
        MODEL, _Gait, {"u": (0.0, 1.0)}, 40, seed=1,
        sampler=lambda u: np.where(u[:, :1] < 0.5, S_STAR, FALL), **RUN)
    assert half.fraction == np.mean(half.samples[:, 0] < 0.5)
    assert half.interval[0] < 0.5 < half.interval[1]
    out = bj.basin_stability(MODEL, _Gait, {"phi": (60 * DEG, 61 * DEG),
                                            "phid": (-200 * DEG, -195 * DEG)}, 16, **RUN)
    assert out.fraction == 0.0 and out.interval[0] == 0.0 and 0 < out.interval[1] < 0.25


@pytest.mark.parametrize("p", [0.05, 0.3, 0.5])
def test_wilson_coverage(p):
    """Bernoulli draws of a known p: the 95 % interval covers p in 93-97 % of 4000 runs."""
    k = np.random.default_rng(0).binomial(200, p, 4000)
    lo, hi = wilson_interval(k, 200)
    assert 0.93 < np.mean((lo <= p) & (p <= hi)) < 0.97


def test_samples_for_width():
    for p, w in ((0.5, 0.02), (0.1, 0.05), (0.0, 0.1)):
        n = samples_for_width(w, p)
        lo, hi = wilson_interval(p * np.array([n, n - 1]), np.array([n, n - 1]))
        assert hi[0] - lo[0] <= w < hi[1] - lo[1]
    assert samples_for_width(0.02, method="normal") == math.ceil(4 * 1.96**2 * 0.25 / 0.02**2)


@pytest.mark.parametrize("kwargs", [
    dict(box={}), dict(box={"phi": (1.0, 0.5)}), dict(box={"phi": (1.0, 1.0)}),
    dict(box={"phi": (0.0, math.nan)}), dict(box=np.zeros((3, 2))),
    dict(box={"knee": (0, 1)}), dict(n=0), dict(n=2.5), dict(rule="bogus")])
def test_bad_input(kwargs):
    args = {"box": BOX, "n": 4, "rule": "settled", **kwargs}
    with pytest.raises(ValueError, match="must"):
        bj.basin_stability(MODEL, _Gait, args["box"], args["n"], rule=args["rule"], **RUN)


@pytest.mark.parametrize("width", [-0.1, 0.0, math.nan, 1.5])
def test_bad_width(width):
    with pytest.raises(ValueError, match="width"):
        samples_for_width(width)
    with pytest.raises(ValueError, match="method"):
        samples_for_width(0.1, method="exact")


def test_refinement_against_the_full_grid():
    """21 x 21 cells of BOX from a 6 x 6 lattice: every walked cell equals the full grid's,
    and few filled cells differ."""
    r = bj.refine_basin(MODEL, _Gait, BOX["phi"], BOX["phid"], coarse=(6, 6), target=(21, 21),
                        **RUN)
    full = bj.basin(MODEL, r.phi, r.phid, gait=_Gait, progress=False, **RUN)
    assert r.walks == sum(r.levels) < full.stable.size and r.levels[0] == 36
    np.testing.assert_array_equal(r.stable[r.walked], full.stable[r.walked])
    np.testing.assert_array_equal(r.cause[r.walked], full.cause[r.walked])
    assert np.mean(r.stable != full.stable) < 0.03
    assert r.area == pytest.approx(r.stable.sum() * 1.5 * 10)  # cells of 1.5 deg x 10 deg/s
    assert r.boundary.any() and not r.boundary.all()


def test_refine_grid_synthetic():
    """A disk on 257 x 301 cells from a 9 x 9 lattice: the whole grid exactly, each cell
    classified once, a small share of them."""
    I, J = np.indices((257, 301))
    truth = np.hypot(I - 120.3, J - 170.7) < 80
    calls = []

    def classify(ii, jj):
        calls.append(len(ii))
        return truth[ii, jj], np.where(truth[ii, jj], 0, 1)

    stable, walked, cause, levels = refine_grid(classify, truth.shape, coarse=(9, 9))
    np.testing.assert_array_equal(stable, truth)
    assert tuple(calls) == levels and sum(levels) == walked.sum() < 0.15 * truth.size
    np.testing.assert_array_equal(cause[walked], np.where(truth, 0, 1)[walked])
    assert (cause[~walked] == -1).all() and walked[boundary_cells(truth)].all()


def test_refine_grid_follows_a_missed_feature():
    """A half-plane with a peninsula 3 cells wide, thinner than the 16-cell lattice and the
    inference see: the verification rounds follow it from where it leaves the boundary, and
    give the grid exactly."""
    I, J = np.indices((129, 129))
    truth = (J > 40 + 0.3 * I) | ((abs(I - 70.5) < 1.5) & (J > 20))

    def classify(ii, jj):
        return truth[ii, jj], np.zeros(len(ii), int)

    stable, walked, _, levels = refine_grid(classify, truth.shape, coarse=(9, 9))
    np.testing.assert_array_equal(stable, truth)
    assert len(levels) > 5  # lattice spacings 16, 8, 4, 2, 1, then verification rounds
    assert walked[boundary_cells(truth)].all() and walked.mean() < 0.05


def test_grid_equals_separate_calls():
    values = ((0.24, 0.28), (np.pi, np.pi + 0.05))
    events = []
    grid = bj.basin_stability_grid(MODEL, lambda m: _Gait, ("G", "phi_h0"), values, BOX, 24,
                                   seed=5, progress=events.append, **RUN)
    assert grid.fraction.shape == (2, 2)
    points = [e for e in events if e.get("unit") == "points"]
    assert [(e["done"], e["total"]) for e in points] == [(1, 4), (2, 4), (3, 4), (4, 4)]
    assert f"S = {grid.fraction[1, 1]:.3f}" in points[-1]["line"]
    for i, G in enumerate(values[0]):
        for j, h0 in enumerate(values[1]):
            one = bj.basin_stability(bj.replace(MODEL, G=G, phi_h0=h0), _Gait, BOX, 24, seed=5,
                                     **RUN)
            np.testing.assert_array_equal(grid.points[i][j].stable, one.stable)
            assert grid.fraction[i, j] == one.fraction
            assert (grid.lo[i, j], grid.hi[i, j]) == one.interval
    assert all(p["compile_s"] < 5 for p in grid.meta["points"][1:])  # one compilation


def test_basin_entropy_synthetic():
    ln2 = math.log(2)
    L = np.zeros((100, 100), int)
    L[:, 50:] = 1  # a straight boundary through the middle of a column of 20-cell boxes
    e = basin_entropy(L, 20)
    assert (e.S_bb, e.S_b, e.boundary_boxes) == (pytest.approx(ln2), pytest.approx(ln2 / 5), 5)
    assert basin_entropy(L, 10).S_b == 0.0  # along the boxes' edges: no boundary box
    checker = np.indices((40, 40)).sum(0) % 2
    assert basin_entropy(checker, 4).S_bb == pytest.approx(ln2)
    thirds = np.repeat(np.arange(3), 10)[None, :].repeat(30, 0)
    assert basin_entropy(thirds, 30).S_bb == pytest.approx(math.log(3))  # > log 2
    coin = np.random.default_rng(0).integers(0, 2, (300, 300))  # i.i.d. cells, boxes of 25
    k = np.arange(26)
    h = -np.where((k > 0) & (k < 25), k / 25 * np.log(np.maximum(k, 1) / 25) +
                  (1 - k / 25) * np.log(np.maximum(25 - k, 1) / 25), 0)
    expect = np.sum(binom.pmf(k, 25, 0.5) * h)
    assert basin_entropy(coin, 5).S_b == pytest.approx(expect, abs=0.005)


def test_uncertainty_exponent_synthetic():
    rng = np.random.default_rng(0)
    x = rng.random((40000, 2))
    u = rng.standard_normal(x.shape)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    eps = np.array([1e-3, 3e-3, 1e-2, 3e-2, 1e-1])
    smooth = uncertain_fraction(lambda p: p[:, 0] < 0.37, x, eps, u)
    np.testing.assert_allclose(smooth, 4 / np.pi * eps, rtol=0.25)  # 2 eps E|u_0|
    assert fit_exponent(eps, smooth) == pytest.approx(1.0, abs=0.05)
    noise = uncertain_fraction(lambda p: (np.sin(1e5 * p[:, 0] * p[:, 1]) > 0), x, eps, u)
    assert abs(fit_exponent(eps, noise)) < 0.05  # a "fat fractal" everywhere: alpha = 0
    assert fit_exponent(eps, 3 * eps**0.7) == pytest.approx(0.7)
    assert math.isnan(fit_exponent(eps, np.zeros(5)))


def test_uncertainty_exponent_walks():
    r = bj.uncertainty_exponent(MODEL, _Gait, BOX, 16, (0.01, 0.1), seed=2, **RUN)
    assert r.walks == 16 * 5 and r.f.shape == (2,) and np.all((0 <= r.f) & (r.f <= 1))
    with pytest.raises(ValueError, match="eps"):
        bj.uncertainty_exponent(MODEL, _Gait, BOX, 16, (-0.01,), **RUN)

"""Basins: cells equal one-by-one walks, resume from checkpoints (2 devices: test_engine)."""

import numpy as np
import pytest
from margins import with_margin

import btslip_jax as bj
from btslip_jax.analysis.basin import GRIDS, basin, sweep_states
from btslip_jax.analysis.perturb import rotate_trunk
from btslip_jax.simulation.walk import walk_jit

# the FMCH gait at 1 m/s (find_gait(bj.fmch()); checked in test_gait.py)
S_STAR = np.array([1.0, 1.0905786, 0.0, np.pi / 2, 0.0183976])


class _Gait:
    S, speed = S_STAR, 1.0


MODEL = bj.fmch(rtol=1e-6, atol=1e-8)


@pytest.fixture(scope="module")
def coarse(tmp_path_factory):
    phi, phid = GRIDS["coarse"]()
    ck = tmp_path_factory.mktemp("ck")
    return basin(MODEL, phi, phid, 50, gait=_Gait, checkpoint=str(ck), progress=False), ck


def test_cells_equal_single_walks(coarse):
    """50 random cells, those with a margin (tests/margins.py) compared exactly."""
    b, _ = coarse
    rng = np.random.default_rng(0)
    cells = rng.choice(b.stable.size, 50, replace=False)
    assert 0 < b.stable.sum() < b.stable.size  # the grid has both outcomes
    ij = [np.unravel_index(c, b.stable.shape) for c in cells]
    S0 = np.array([np.asarray(rotate_trunk(MODEL, S_STAR, b.phi[i], b.phid[j])) for i, j in ij])
    keep = with_margin(MODEL, S0, 1.0)
    assert keep.sum() >= 45, keep.sum()
    for (i, j), s0 in zip(np.asarray(ij)[keep], S0[keep], strict=True):
        w = walk_jit(MODEL, s0, 50, target_speed=1.0)
        assert bool(w.stable) == bool(b.stable[i, j])
        assert int(w.n_steps) == int(b.steps[i, j])
        assert int(w.cause) == int(b.cause[i, j])
        # XLA's arithmetic differs by ulps between batch widths; adaptive steps at rtol 1e-6
        # amplify that over 50 steps to ~1e-7, so speeds agree to the solver tolerance
        np.testing.assert_allclose(float(w.final_speed), b.final_speed[i, j], rtol=1e-5)
    cell = 4 * (0.3 / np.pi * 180)
    np.testing.assert_allclose(b.area, b.stable.sum() * cell, rtol=1e-9)


def test_resume_identical_and_mismatch_refused(coarse):
    b, ck = coarse
    again = basin(MODEL, b.phi, b.phid, 50, gait=_Gait, checkpoint=str(ck), progress=False)
    assert all(s["resumed_chunks"] == s["chunks"] for s in again.meta["sweep"])
    np.testing.assert_array_equal(again.stable, b.stable)
    np.testing.assert_array_equal(again.final_speed, b.final_speed)
    with pytest.raises(ValueError, match="differ"):
        basin(MODEL, b.phi[:-1], b.phid, 50, gait=_Gait, checkpoint=str(ck), progress=False)
    # the same numbers under another static reading (VBLA from the hip's velocity): refused
    with pytest.raises(ValueError, match="differ"):
        basin(bj.replace(MODEL, vbla="hip"), b.phi, b.phid, 50, gait=_Gait,
              checkpoint=str(ck), progress=False)


def test_walk_cells_checkpoint_refuses_another_model(tmp_path):
    """walk_cells fingerprints the model itself (no meta given): a checkpoint resumes under
    the same model and is refused under another tolerance, step budget or parameter value."""
    S0 = np.repeat(S_STAR[None], 4, axis=0)
    first = bj.walk_cells(MODEL, S0, steps=3, target_speed=1.0, checkpoint=tmp_path)[1]
    again = bj.walk_cells(MODEL, S0, steps=3, target_speed=1.0, checkpoint=tmp_path)[1]
    assert first["resumed_chunks"] == 0 and again["resumed_chunks"] == again["chunks"] == 1
    for change in ({"rtol": 1e-7}, {"max_steps": 100}, {"k_N": 41.0}):
        with pytest.raises(ValueError, match="model"):
            bj.walk_cells(bj.replace(MODEL, **change), S0, steps=3, target_speed=1.0,
                          checkpoint=tmp_path)


def test_states_overload_validates():
    with pytest.raises(ValueError, match="S0"):
        sweep_states(MODEL, np.zeros((3, 4)))


def test_save_load_roundtrip(coarse, tmp_path):
    b = coarse[0]
    c = bj.load_basin(bj.save_basin(b, tmp_path / "fmch_coarse"))
    for f in ("phi", "phid", "stable", "steps", "cause", "final_speed"):
        np.testing.assert_array_equal(getattr(c, f), getattr(b, f))
    assert (c.area, c.fraction) == (b.area, b.fraction) and b.area > 0
    assert c.meta["rule"] == b.meta["rule"] and c.meta["gait_S"] == b.meta["gait_S"]

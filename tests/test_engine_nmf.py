"""nmF's engine against the diffrax walk at rtol 1e-10, cell by cell, on random starts in the
paper's box (phi 60..120 deg, phid -200..150 deg/s, the rest from the gait): Table 3's nmF
(20 starts by default, 200 under -m slow) and slower lags (T = 10 ms, dP = 20 ms as 4 lags,
-m slow). The engine's verdicts, steps and causes are those of a walk solved to a much
tighter tolerance, wherever a start has a margin (tests/margins.py)."""

import jax.numpy as jnp
import numpy as np
import pytest
from margins import with_margin

import btslip_jax as bj
from btslip_jax.simulation.engine import walk_cells
from btslip_jax.simulation.walk import walk_jit


def _random_box_starts(model, gait, n, seed):
    """n starts in the paper's box: phi 60..120 deg, phid -200..150 deg/s, from the gait."""
    rng = np.random.default_rng(seed)
    phi, phid = np.radians(rng.uniform(60, 120, n)), np.radians(rng.uniform(-200, 150, n))
    return np.array([np.asarray(bj.rotate_trunk(model, gait.S, a, b))
                     for a, b in zip(phi, phid, strict=True)])


def _compare_with_tight_walks(model, gait, n, seed, min_kept):
    """The engine (rtol 1e-6, atol 1e-8) against walk_jit at rtol 1e-10 on the starts with a
    margin (tests/margins.py): same steps, cause and verdict."""
    S0 = _random_box_starts(model, gait, n, seed)
    target = float(gait.speed)
    cells = walk_cells(model, S0, target_speed=target)[0]
    keep = np.flatnonzero(with_margin(model, S0, target))
    assert len(keep) >= min_kept, len(keep)
    tight = bj.replace(model, rtol=1e-10, atol=1e-12)
    for c in keep:
        w = walk_jit(tight, jnp.asarray(S0[c]), 50, target_speed=target)
        assert (int(w.n_steps), int(w.cause), bool(w.stable)) == \
            (int(cells.steps[c]), int(cells.cause[c]), bool(cells.stable[c])), c
    return cells


def test_engine_equals_tight_walks_20_cells(nmf_gait):
    _compare_with_tight_walks(bj.nmf(rtol=1e-6, atol=1e-8), nmf_gait, 20, seed=1, min_kept=18)


@pytest.mark.slow
def test_engine_equals_tight_walks_200_cells(nmf_gait):
    _compare_with_tight_walks(bj.nmf(rtol=1e-6, atol=1e-8), nmf_gait, 200, seed=0,
                              min_kept=190)


@pytest.mark.slow
def test_engine_equals_tight_walks_slow_lags(nmf_gait):
    """T = 10 ms, dP = 20 ms as 4 lags: 50 random starts about Table 3's gait (this model
    has no gait near it: find_gait's step from there has no mid-stance), its speed as the
    target."""
    model = bj.nmf(rtol=1e-6, atol=1e-8, T=0.01, dP=0.02, lags=4)
    _compare_with_tight_walks(model, nmf_gait, 50, seed=2, min_kept=45)

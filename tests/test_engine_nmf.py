"""nmF's engine (tests/test_engine.py: FMCH) against the diffrax walk, cell by cell: on a
grid about the gait, from a start past a failure margin, and at rtol 1e-10 on random starts
in the paper's box (phi 60..120 deg, phid -200..150 deg/s, the rest from the gait): Table 3's nmF
(20 starts by default, 200 under -m slow) and slower lags (T = 10 ms, dP = 20 ms as 4 lags,
-m slow). The engine's verdicts, steps and causes are those of a walk solved to a much
tighter tolerance, wherever a start has a margin (tests/margins.py). And the failure causes
of nmF and adaptive nmF (experiments/solver_causes.py, -m slow): all physical."""

import os

import jax.numpy as jnp
import numpy as np
import pytest
from margins import with_margin
from test_engine import (
    PHYSICAL,
    assert_same_walks,
    compare_with_walks,
    grid_starts,
    random_starts,
)

import btslip_jax as bj
from btslip_jax.analysis.basin import GRIDS
from btslip_jax.constants import CAUSES
from btslip_jax.simulation.engine import SMALL, walk_cells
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


def test_engine_equals_walks_nmf(nmf_gait):
    """Includes phi 110 deg, phid 80 deg/s, which ended by 'solver' in walk on an AMD EPYC
    (the Illinois stagnation fixed in simulation/roots.py) and by 'trunk' in the engine."""
    model = bj.nmf(rtol=1e-6, atol=1e-8)
    S0 = grid_starts(model, nmf_gait.S, (np.radians([70.0, 85.0, 95.0, 110.0]),
                                          np.radians([-100.0, 0.0, 80.0])))
    cells = walk_cells(model, S0, target_speed=nmf_gait.speed)[0]
    compare_with_walks(model, S0, cells, range(len(S0)), nmf_gait.speed, 1e-4, min_kept=10)


def test_take_offs_beyond_the_load_slots_wait(nmf_gait):
    """One load slot (`Config.load_slots`: of the event slots, those whose samples read the
    forces, nmF's take-offs) for 16 lanes, and event slots to spare (8: a lane's event comes
    every ~12 trial steps, so the waits are take-offs that coincide): a take-off beyond the
    load slot waits and repeats its trial step, the other events are located without the
    forces. The walks are those of the narrow program (`engine.SMALL` cells: every slot
    samples every phase's condition), on the cells with a margin (the batch widths
    differ)."""
    model = bj.nmf(rtol=1e-6, atol=1e-8)
    target = float(nmf_gait.speed)
    S0 = _random_box_starts(model, nmf_gait, 40, seed=3)
    every = walk_cells(model, S0, target_speed=target, chunk_size=SMALL)[0]
    split = walk_cells(model, S0, target_speed=target, lanes=16, event_slots=8,
                       load_slots=1)[0]
    assert split.waits.sum() > 0
    keep = with_margin(model, S0, target)
    assert keep.sum() >= 36, keep.sum()
    assert_same_walks(every, split, keep)


def test_start_past_a_failure_fails_at_once():
    """A section state whose stance leg is already longer than L0 is a flight at step 0 on
    both paths. The diffrax path had watched the margin for its downward crossing only: from
    this start (one of 3000 random nmF starts, experiments/solver_causes.py) the leg shortens
    before touchdown, and the walk went on to fall a step later (290 of the 3000 differed)."""
    from btslip_jax.mechanics.legs import leg
    from btslip_jax.simulation.dynamics import section_to_state
    from btslip_jax.simulation.phases import margins

    model = bj.nmf(rtol=1e-6, atol=1e-8)
    S0 = np.array([1.0660818231820137, 1.104191476822916, 0.019609824246976458,
                   1.4036322135373858, 1.0499324278417417])
    q = section_to_state(model.body, jnp.asarray(S0))
    assert float(margins(model.body, q, leg(model.body, q, 0.0))[3]) < -0.005
    flight = CAUSES.index("flight")
    cells = walk_cells(model, S0[None], target_speed=1.0)[0]
    w = walk_jit(model, jnp.asarray(S0), 50, target_speed=1.0)
    assert (int(cells.steps[0]), int(cells.cause[0])) == (0, flight)
    assert (int(w.n_steps), int(w.cause)) == (0, flight)


def _solver_experiment():
    """experiments/solver_causes.py as a module (its workloads and both paths)."""
    import importlib.util

    path = os.path.join(os.path.dirname(__file__), "..", "experiments", "solver_causes.py")
    spec = importlib.util.spec_from_file_location("solver_causes", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.slow
def test_no_solver_failures_adaptive(nmf_gait):
    """A short variant of experiments/solver_causes.py (the full one, nmF and adaptive nmF:
    the slow test below; nmF's engine against walk: the tests above): adaptive nmF (LQR,
    Q = I, R = I, at the nmF gait, rtol 1e-6 / atol 1e-8) on the coarse grid and 100 random
    starts (engine) and 8 random starts (diffrax walk, vmapped): every failure has a physical
    cause."""
    exp = _solver_experiment()
    model = bj.replace(bj.with_lqr(bj.nmf(), nmf_gait)[0], rtol=1e-6, atol=1e-8)
    grid = grid_starts(model, nmf_gait.S, GRIDS["coarse"]())
    rand = random_starts(100, seed=4, S_star=nmf_gait.S)
    cause = exp.by_engine(model, np.concatenate([grid, rand]), nmf_gait.speed)[1]
    assert set(cause.tolist()) <= PHYSICAL | {0}, np.bincount(cause)
    assert 0 < (cause == 0).sum() < len(cause)  # both outcomes
    cause = exp.by_walk(model, rand[:8], nmf_gait.speed)[1]
    assert set(cause.tolist()) <= PHYSICAL | {0}, np.bincount(cause)


@pytest.mark.slow
def test_no_solver_failures_nmf_and_adaptive_full():
    """experiments/solver_causes.py in full for nmF and adaptive nmF: the paper grid at rtol
    1e-6 and 1e-8 and 3000 random starts, on both paths: no 'solver' or 'timeout' cause."""
    exp = _solver_experiment()
    for name in ("nmf", "adaptive"):
        model, gait = exp.gait_model(name)
        for wl, (S0, rtol, atol) in exp.workloads(model, gait).items():
            m = bj.replace(model, rtol=rtol, atol=atol)
            for path in (exp.by_engine, exp.by_walk):
                cause = path(m, S0, gait.speed)[1]
                assert set(cause.tolist()) <= PHYSICAL | {0}, (name, wl, path.__name__,
                                                                np.bincount(cause))

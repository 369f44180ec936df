"""The batched engine (btslip_jax.simulation.engine) against one-by-one walks, across lane
and device counts, and its solver failures on the paper grid."""

import json
import os
import subprocess
import sys

import jax.numpy as jnp
import numpy as np
import pytest
from margins import with_margin

import btslip_jax as bj
from btslip_jax.analysis.basin import GRIDS, paper_grid
from btslip_jax.analysis.perturb import rotate_trunk
from btslip_jax.constants import CAUSES
from btslip_jax.simulation.engine import SMALL, chunk_for, walk_cells
from btslip_jax.simulation.walk import RULES, is_stable, walk_jit

S_FMCH = np.array([1.0, 1.0905786, 0.0, np.pi / 2, 0.0183976])  # find_gait(fmch()).S
MODEL = bj.fmch(rtol=1e-6, atol=1e-8)
PHYSICAL = {CAUSES.index(c) for c in ("low_com", "trunk", "flight", "no_midstance")}


def grid_starts(model, S_star, grid):
    phi, phid = grid
    P, PD = np.meshgrid(phi, phid, indexing="ij")
    return np.array([np.asarray(rotate_trunk(model, S_star, a, b))
                     for a, b in zip(P.ravel(), PD.ravel(), strict=True)])


def random_starts(n, seed, S_star=S_FMCH, spread=(0.15, 0.02, 0.1, 0.35, 1.5)):
    """Starts perturbed in all five section components around S_star (SI units, rad)."""
    rng = np.random.default_rng(seed)
    return S_star + rng.uniform(-1, 1, (n, 5)) * np.asarray(spread)


@pytest.fixture(scope="module")
def coarse_cells():
    S0 = grid_starts(MODEL, S_FMCH, GRIDS["coarse"]())
    return S0, walk_cells(MODEL, S0, target_speed=1.0)[0]


@pytest.fixture(scope="module")
def coarse_margin(coarse_cells):
    """The coarse cells whose outcome has the margin of tests/margins.py."""
    ok = with_margin(MODEL, coarse_cells[0], 1.0)
    assert ok.mean() > 0.95, ok.sum()
    return ok


def compare_with_walks(model, S0, cells, idx, target, rtol, min_kept):
    """Every cell in idx whose outcome has a margin (tests/margins.py; at least min_kept of
    them): the engine's verdict, steps and cause equal the one-by-one walk's, and the final
    speed agrees to the solver tolerance (the two integrators take different steps, at the
    same tolerance)."""
    idx = np.asarray(idx)
    idx = idx[with_margin(model, S0[idx], target)]
    assert len(idx) >= min_kept, idx
    for c in idx:
        w = walk_jit(model, jnp.asarray(S0[c]), 50, target_speed=target)
        assert (int(w.n_steps), int(w.cause), bool(w.stable)) == \
            (int(cells.steps[c]), int(cells.cause[c]), bool(cells.stable[c])), c
        np.testing.assert_allclose(cells.S[c][0], float(w.final_speed), rtol=rtol)


@pytest.mark.slow
def test_engine_equals_walks_200_random_cells():
    S0 = random_starts(200, seed=3)
    cells = walk_cells(MODEL, S0, target_speed=1.0)[0]
    compare_with_walks(MODEL, S0, cells, range(200), 1.0, 1e-4, min_kept=190)


def assert_same_walks(a, b, keep):
    """Identical verdicts, steps and causes on the cells `keep` (Bool[N]: the cells with a
    margin, tests/margins.py); their last section states agree to ten times the solver's
    tolerance (rtol 1e-6, atol 1e-8). XLA's arithmetic differs in the last bits between batch
    widths and between CPUs (AVX-512 or not), so the adaptive steps of two runs may part, and
    each run's state is then only within the solver's error of the other's: seen 4.9e-7
    relative, 3.7e-8 absolute after 50 steps on an AVX-512 CPU (2e-11 where the steps
    coincide). Two different cells' states differ by far more."""
    keep = np.asarray(keep)
    for key in ("steps", "cause", "stable"):
        np.testing.assert_array_equal(np.asarray(getattr(a, key))[keep],
                                      np.asarray(getattr(b, key))[keep])
    np.testing.assert_allclose(np.asarray(a.S)[keep], np.asarray(b.S)[keep], rtol=1e-5,
                               atol=1e-7)


def test_result_independent_of_lanes_and_slots(coarse_cells, coarse_margin):
    """Few lanes and one event slot (lanes wait for slots, refill one by one), a tail of half
    the lanes: the same walks, as every lane's walk depends on its own start state only (on
    the cells with a margin: the batch width changes the last bits). (The cells of `basin`
    equal one-by-one walks: tests/test_basin.py.)"""
    S0, cells = coarse_cells
    narrow = walk_cells(MODEL, S0, target_speed=1.0, lanes=8, event_slots=1, refill_slots=1,
                        tail_lanes=4)[0]
    assert narrow.waits.sum() > 0
    assert_same_walks(cells, narrow, coarse_margin)


def test_waits_for_a_slot_are_not_solver_steps(coarse_cells, coarse_margin):
    """One event slot for 64 lanes: about 7 events arrive per iteration and one is located,
    so lanes wait hundreds of iterations for the slot, repeating the same trial step. A wait
    is not a solver step: with a budget of 300 steps per phase (about 30 times a phase's
    usual count of trial steps), the walks are those of the default run; when waits counted
    against the budget, the lanes that waited longest failed with cause 'solver'."""
    S0, cells = coarse_cells
    budget = bj.fmch(rtol=1e-6, atol=1e-8, max_steps=300)
    scarce = walk_cells(budget, S0, target_speed=1.0, lanes=64, event_slots=1)[0]
    assert scarce.waits.max() > 300
    assert CAUSES.index("solver") not in set(np.asarray(scarce.cause).tolist())
    assert_same_walks(cells, scarce, coarse_margin)


def test_rules_equal_walk(coarse_cells, coarse_margin):
    """Every stability reading: the engine's verdict is walk's rule on walk's speeds (cells
    with a margin)."""
    S0, cells = coarse_cells
    idx = np.concatenate([np.flatnonzero((cells.steps == 50) & coarse_margin)[:8], [0]])
    walks = [walk_jit(MODEL, jnp.asarray(S0[c]), 50, target_speed=1.0) for c in idx]
    verdicts = set()
    for rule in RULES:
        other = walk_cells(MODEL, S0[idx], target_speed=1.0, rule=rule)[0]
        for w, v in zip(walks, other.stable, strict=True):
            assert bool(is_stable(w.S[:, 0], w.n_steps, 50, rule, 1.0)) == bool(v), rule
            verdicts.add((rule, bool(v)))
    assert len(verdicts) > len(RULES)  # not one verdict for every cell


def test_no_solver_failures_paper_grid_and_random_starts():
    """Every failure has a physical cause, none 'solver' or 'timeout': the paper grid at
    rtol 1e-6 and 1e-8, and 3000 starts perturbed in all five components. (In chunks of the
    coarse grid's size: the tolerances are traced, so one compilation serves the module.)"""
    phi, phid = GRIDS["coarse"]()
    chunk = chunk_for(len(phi) * len(phid))
    for rtol in (1e-6, 1e-8):
        model = bj.fmch(rtol=rtol, atol=rtol / 100)
        cells = walk_cells(model, grid_starts(model, S_FMCH, paper_grid()), target_speed=1.0,
                           chunk_size=chunk)[0]
        failed = cells.cause != 0
        assert set(cells.cause[failed].tolist()) <= PHYSICAL, np.bincount(cells.cause)
        assert np.all(cells.steps[failed] < 50)
    cells = walk_cells(MODEL, random_starts(3000, seed=1), target_speed=1.0, chunk_size=chunk)[0]
    failed = cells.cause != 0
    assert failed.sum() > 100 and (~failed).sum() > 100
    assert set(cells.cause[failed].tolist()) <= PHYSICAL, np.bincount(cells.cause)


def test_solver_settings_are_read():
    """The engine reads the model's solver settings as traced values (`lane.Solver`): a
    tighter rtol takes more trial steps, a phase time limit shorter than any phase ends every
    walk by 'timeout', and a budget of 2 solver steps per phase by 'solver' (starts near the
    gait, which walk all their steps)."""
    S0 = random_starts(8, seed=4, spread=(0.01, 0.002, 0.01, 0.03, 0.1))
    base = walk_cells(MODEL, S0, target_speed=1.0)[0]
    assert np.all(base.steps == 50)
    tight = walk_cells(bj.replace(MODEL, rtol=1e-9, atol=1e-11), S0, target_speed=1.0)[0]
    assert tight.trials.sum() > 2 * base.trials.sum(), (tight.trials, base.trials)
    for change, cause in (({"max_phase_time": 0.01}, "timeout"), ({"max_steps": 2}, "solver")):
        cells = walk_cells(bj.replace(MODEL, **change), S0, target_speed=1.0)[0]
        assert np.all(cells.cause == CAUSES.index(cause)), (change, cells.cause)
        assert np.all(cells.steps == 0)


def test_a_phase_starts_at_its_last_first_step():
    """`Lane.h0` keeps, per phase, the size that the controller proposes after the phase's
    first accepted step (h times its factor), and `start_size` starts a phase there once it
    is known, else at the carried h."""
    from btslip_jax.simulation import device_loop, lane

    _, proto = device_loop._proto(MODEL, jnp.asarray(S_FMCH))
    ln = proto._replace(phase=jnp.asarray(1), t=jnp.asarray(0.2), t_phase=jnp.asarray(0.2),
                        h=jnp.asarray(4e-3), h0=(jnp.asarray(7e-3), jnp.asarray(0.0),
                                                 jnp.asarray(5e-3)))
    tr = lane.Trial(None, jnp.asarray(2e-3), None, jnp.asarray(1.5), None, None, None, None)
    h0 = [float(h) for h in lane.first_sizes(ln, tr, jnp.asarray(True))]
    assert h0 == pytest.approx([7e-3, 2e-3 * 1.5, 5e-3], rel=1e-15)
    for later in (lane.first_sizes(ln, tr, jnp.asarray(False)),  # rejected
                  lane.first_sizes(ln._replace(t=jnp.asarray(0.21)), tr, jnp.asarray(True))):
        assert [float(h) for h in later] == [7e-3, 0.0, 5e-3]
    assert float(lane.start_size(ln)) == 4e-3  # phase 1 not known yet: the carried h
    for p, h in ((0, 7e-3), (2, 5e-3)):
        assert float(lane.start_size(ln._replace(phase=jnp.asarray(p)))) == h


def test_a_rejected_step_over_its_event_aims_past_it():
    """`aim_past_event`: a rejected trial step that crossed its phase's ending condition
    (g0 > 0 >= g1) ends the next one AIM_PAST past the secant estimate of the crossing, if
    that is more than the controller's factor and below SAFETY; otherwise the factor."""
    from btslip_jax.simulation import lane, rk

    def aim(factor, g0, g1):
        return float(lane.aim_past_event(jnp.asarray(factor), jnp.asarray(g0), jnp.asarray(g1)))

    past = 0.5 * (1 + lane.AIM_PAST)
    assert aim(0.2, 1.0, -1.0) == pytest.approx(past, rel=1e-15)
    assert aim(0.2, 3.0, -3.0) == pytest.approx(past, rel=1e-15)
    assert aim(0.7, 1.0, -1.0) == 0.7  # the controller asks for more
    assert aim(0.2, 1.0, -0.04) == 0.2  # the estimate is beyond SAFETY: h must still shrink
    assert 1 / 1.04 * (1 + lane.AIM_PAST) > rk.SAFETY
    assert aim(0.2, 1.0, 0.5) == 0.2  # not crossed
    assert aim(0.2, -1.0, -2.0) == 0.2


def test_packed_lanes_round_trip_and_are_row_major():
    """A batch of lanes packs into Float[W L], a field per row (`device_loop._packing`):
    each column is that lane's `ravel_pytree` (ints, bools, a leaf of two, a leaf that no
    lane changes) and unpacks exactly; and a loop that carries packed lanes keeps them
    row-major (layout {1,0}). Packed as a vmap of `ravel_pytree`, XLA laid them out
    lane-major ({0,1}), every field's read strided across the lanes (docs/engine.md)."""
    import jax
    from jax.flatten_util import ravel_pytree

    from btslip_jax.simulation.device_loop import _lanewise, _packing

    def lane(c):
        return {"x": c * 0.5, "n": (3 * c).astype(int), "ok": c > 2.0,
                "v": jnp.stack([c, -c]), "k": jnp.asarray(7.0)}

    c = jnp.arange(5.0)
    p = _packing(lane(c[0]))
    packed = jax.vmap(lambda c: p.pack(lane(c)), out_axes=1)(c)
    expect = np.stack([np.asarray(ravel_pytree(lane(ci))[0]) for ci in c], axis=1)
    np.testing.assert_array_equal(packed, expect)
    back = _lanewise(p.unpack, packed, out_axes=0)
    for key, value in jax.vmap(lane)(c).items():
        np.testing.assert_array_equal(back[key], value)
        assert back[key].dtype == value.dtype, key

    def step(v):
        ln = p.unpack(v)
        return p.pack({**ln, "x": ln["x"] * ln["v"][0] + ln["k"], "n": ln["n"] + 1})

    lanes = jax.vmap(lambda c: p.pack(lane(c)), out_axes=1)(jnp.arange(64.0))
    loop = jax.jit(lambda v: jax.lax.fori_loop(0, 3, lambda i, v: _lanewise(step, v), v))
    text = loop.lower(lanes).compile().as_text()
    assert f"f64[{lanes.shape[0]},64]{{1,0}}" in text
    assert "{0,1}" not in text


def test_bad_input():
    with pytest.raises(ValueError, match="S0"):
        walk_cells(MODEL, np.zeros((3, 4)))
    with pytest.raises(ValueError, match="S0"):
        walk_cells(MODEL, np.full((2, 5), np.nan))
    with pytest.raises(ValueError, match="rule"):
        walk_cells(MODEL, S_FMCH[None], rule="sometimes")
    with pytest.raises(ValueError, match="lanes"):
        walk_cells(MODEL, S_FMCH[None], lanes=0)
    with pytest.raises(ValueError, match="tail_lanes"):
        walk_cells(MODEL, S_FMCH[None], tail_lanes=0)


def test_tail_width():
    """The tail loop's lanes (`device_loop.tail_width`): lanes / 8 without neural states,
    lanes / 4 with the lags' stages (nmF), a Config's own width, at most the lanes (then no
    tail loop)."""
    from btslip_jax.simulation.device_loop import tail_width
    from btslip_jax.simulation.lane import Config
    from btslip_jax.simulation.rk import TSIT5, TSIT5_LAGS

    assert tail_width(Config(), TSIT5) == 32
    assert tail_width(Config(), TSIT5_LAGS) == 64
    assert tail_width(Config(lanes=4), TSIT5) == 1
    assert tail_width(Config(tail_lanes=48), TSIT5_LAGS) == 48
    assert tail_width(Config(lanes=16, tail_lanes=300), TSIT5) == 16


# The session's compilation cache (tests/conftest.py): on one device the small sweep's program
# is the one this module's margins compiled.
SCRIPT = """
import json, os, sys, numpy as np
import jax
import btslip_jax as bj
bj.use_all_cores(int(sys.argv[2]))
if os.environ.get("BTSLIP_TEST_JAX_CACHE"):
    jax.config.update("jax_compilation_cache_dir", os.environ["BTSLIP_TEST_JAX_CACHE"])
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
from btslip_jax.simulation.engine import walk_cells
S0 = np.array(json.loads(sys.argv[1]))
c = walk_cells(bj.fmch(rtol=1e-6, atol=1e-8), S0, target_speed=1.0)[0]
print(json.dumps({"devices": jax.device_count(), "steps": c.steps.tolist(),
                  "cause": c.cause.tolist(), "stable": c.stable.tolist(),
                  "S": c.S.tolist()}))
"""


class Cells:
    def __init__(self, **kw):
        self.__dict__.update(kw)


def test_two_devices_equal_one():
    """A small sweep (32 cells: 16 per device) on two devices walks as on one."""
    S0 = random_starts(SMALL, seed=2)
    keep = with_margin(MODEL, S0, 1.0)  # first: it compiles the program the subprocesses reuse
    assert keep.sum() >= 28, keep.sum()
    runs = []
    for n in (1, 2):
        env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
        r = subprocess.run([sys.executable, "-c", SCRIPT, json.dumps(S0.tolist()), str(n)],
                           env=env, capture_output=True, text=True, timeout=600, check=True)
        runs.append(json.loads(r.stdout.strip().splitlines()[-1]))
    assert [r["devices"] for r in runs] == [1, 2]
    one, two = (Cells(**{k: np.asarray(r[k]) for k in ("steps", "cause", "stable", "S")})
                for r in runs)
    assert_same_walks(one, two, keep)
    assert len(set(one.steps[keep])) > 1

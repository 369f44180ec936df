"""The phase machine (`simulation/phases.py`) and the stability rule (`simulation/verdict.py`)
on their own: the rule against a direct reading of its definition on random speed sequences,
the entry causes on constructed states. Both paths' agreement: tests/test_engine.py."""

import jax.numpy as jnp
import numpy as np
import pytest

import btslip_jax as bj
from btslip_jax.constants import RULES, Cause
from btslip_jax.simulation.dynamics import (
    Phase,
    section_to_state,
    start_of_step,
    swing_foot_x,
    takeoff_load,
    touchdown_gap,
)
from btslip_jax.simulation.phases import (
    DOUBLE,
    LOAD_PHASES,
    PHASES,
    SINGLE_A,
    SINGLE_B,
    contact,
    crossed,
    entry_cause,
    primary,
    touches_down_at_once,
)
from btslip_jax.simulation.walk import is_stable

TARGET, TOL = 1.0, 0.05


def reference(speeds, survived, rule, window):
    """The rules as docs/conventions.md words them, on a numpy array of speeds."""
    if not survived:
        return False
    if rule == "survive":
        return True
    if rule == "final":
        return abs(speeds[-1] - TARGET) <= TOL
    if rule == "every":
        return bool(np.all(np.abs(speeds - TARGET) <= TOL))
    return bool(np.all(np.abs(np.diff(speeds[-(window + 1):])) <= TOL))


def test_rule_matches_its_definition():
    """Random walks of speeds whose changes and deviations stay 10 % of tol away from tol
    (no verdict on the last bit), every reading, several windows: each verdict agrees."""
    rng = np.random.default_rng(0)
    seen = {rule: set() for rule in RULES}
    for _ in range(300):
        n = int(rng.integers(2, 30))
        steps = rng.choice([-0.02, 0.0, 0.02, 0.08, -0.08], size=n - 1, p=[.3, .3, .3, .05, .05])
        start = TARGET + rng.choice([-0.03, 0.0, 0.03, 0.2])
        speeds = start + np.concatenate([[0], np.cumsum(steps)])
        survived = bool(rng.random() < 0.8)
        window = int(rng.integers(1, 15))
        for rule in RULES:
            want = reference(speeds, survived, rule, window)
            got = bool(is_stable(speeds, n - 1 if survived else n - 2, n - 1, rule, TARGET,
                                 TOL / TARGET, window))
            assert got == want, (rule, speeds, survived, window)
            seen[rule].add(want)
    assert all(v == {True, False} for v in seen.values())  # both verdicts of every reading


def test_contact_and_crossing_tables():
    assert [tuple(float(c) for c in contact(p)) for p in (SINGLE_A, DOUBLE, SINGLE_B)] == \
        [(1.0, 0.0), (1.0, 1.0), (0.0, 1.0)]
    assert bool(crossed(0.1, 0.0)) and bool(crossed(0.1, -0.1))
    assert not bool(crossed(0.0, -0.1)) and not bool(crossed(-0.1, 0.1))


@pytest.mark.parametrize("gap, want", [(-0.05, Cause.none), (0.0, Cause.no_midstance),
                                       (0.05, Cause.no_midstance)])
def test_takeoff_past_the_new_foot(gap, want):
    """Entering phase 2 with the hip at or past the new stance foot (x_h - x_b >= 0) ends the
    walk with no_midstance; a foot still ahead of the hip does not."""
    model = bj.fmch()
    q = section_to_state(model.body, jnp.asarray([1.0, 1.05, 0.0, np.pi / 2, 0.0]))
    x_h = float(model.body.hip(q)[0])
    zero = jnp.zeros(())
    ph = Phase(model.controller, (zero - 0.3, jnp.asarray(x_h - gap * model.body.L0)),
               contact(SINGLE_B), (zero, zero))
    assert int(entry_cause(SINGLE_B, model.body, q, ph)) == want


def test_step_beyond_a_margin_and_immediate_touchdown():
    """A new step whose CoM is below L0/2 fails on entry with low_com (and its swing foot,
    below ground, touches down at once); FMCH's gait section does neither."""
    model = bj.fmch()
    body = model.body
    low = section_to_state(body, jnp.asarray([1.0, 0.45 * body.L0, 0.0, np.pi / 2, 0.0]))
    zero = jnp.zeros(())
    ph = Phase(model.controller, (zero, swing_foot_x(body, low)), contact(SINGLE_A),
               (zero, zero))
    assert int(entry_cause(SINGLE_A, body, low, ph)) == Cause.low_com
    high = section_to_state(body, jnp.asarray([1.0, 1.0905786, 0.0, np.pi / 2, 0.0184]))
    ph = ph._replace(foot=(zero, swing_foot_x(body, high)))
    assert int(entry_cause(SINGLE_A, body, high, ph)) == Cause.none
    assert bool(touches_down_at_once(body, low)) and not bool(touches_down_at_once(body, high))


def test_primary_of_some_phases():
    """`primary` with `among` computes the conditions of those phases only (the others NaN,
    not computed); the take-off load is the one condition that reads the forces, so nmF's
    neural states: changing them moves it and no other phase's condition."""
    model = bj.nmf()
    body = model.body
    S = jnp.asarray([1.0, 1.05, 0.0, np.pi / 2, 0.0])
    q, z = start_of_step(body, model.controller, S)
    t = jnp.zeros(())
    ph = Phase(model.controller, (t - 0.3, t + 0.3), contact(DOUBLE), (t - 0.3, t))
    assert LOAD_PHASES == (DOUBLE,)
    every = np.array([float(primary(jnp.asarray(p), body, (q, z), t, ph)) for p in PHASES])
    close = dict(rtol=1e-12, atol=1e-15)  # one switch against eager calls: last bits
    np.testing.assert_allclose(every[[SINGLE_A, DOUBLE]], [float(touchdown_gap(body, q)), float(
        takeoff_load(body, (q, z), t, ph))], **close)
    for among in ((SINGLE_A, SINGLE_B), LOAD_PHASES):
        got = np.array([float(primary(jnp.asarray(p), body, (q, z), t, ph, among))
                        for p in PHASES])
        inside = np.isin(PHASES, among)
        np.testing.assert_allclose(got[inside], every[inside], **close)
        assert np.all(np.isnan(got[~inside]))
    active = (z[0]._replace(A_HAM=z[0].A_HAM + 0.3), z[1])
    moved = np.array([float(primary(jnp.asarray(p), body, (q, active), t, ph))
                      for p in PHASES])
    reads = np.abs(moved - every) > 1e-3
    assert reads.tolist() == [p in LOAD_PHASES for p in PHASES]

"""The nmF gait (issue 3): stable non-speed modes, upright trunk, 50 steps; preflex walks."""

import jax.numpy as jnp
import numpy as np

from btslip_jax.analysis.preflex import preflex
from btslip_jax.simulation.walk import walk_jit


def test_nmf_gait_stable_upright(nmf_model, nmf_gait):
    g = nmf_gait
    mods = np.abs(g.multipliers)
    assert g.residual < 1e-8
    # one real multiplier (the speed direction, nmF has no neutral mode) may sit near 1
    assert abs(mods[0] - 1) < 0.05 and abs(g.multipliers[0].imag) < 1e-9
    assert np.all(mods[1:] < 1)
    assert 0.9 < g.speed < 1.15
    w = walk_jit(nmf_model, jnp.asarray(g.S), 50, dense=10, target_speed=g.speed)
    assert bool(w.stable) and int(w.n_steps) == 50
    mean_phi = float(np.degrees(np.mean(np.asarray(w.trajectory.q[:, 2]))))
    assert abs(mean_phi - 90) < 10


def test_preflex_walks_unperturbed(nmf_model, nmf_gait):
    p = preflex(nmf_model, nmf_gait)
    w = walk_jit(p, jnp.asarray(nmf_gait.S), 50, target_speed=nmf_gait.speed)
    assert int(w.n_steps) == 50 and bool(w.stable)
    # the replayed activations reproduce the nmF step closely at the gait
    np.testing.assert_allclose(np.asarray(w.S[1]), nmf_gait.S, atol=2e-3)

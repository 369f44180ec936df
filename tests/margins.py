"""Test starts with a margin: walks whose outcome is a property of the start, not of the
CPU's last bits.

Two integrators (or one integrator at two batch widths) differ in the last bits of their
arithmetic, and so do two CPUs running the same program (XLA generates other code for AVX2
and AVX-512). A walk that starts within about 1e-9 of a change of verdict (a trunk that just
reaches its limit, a take-off just after the hip passes the foot) then ends differently on
different machines, and a test that compares two paths there would pass or fail by machine.
Likewise a start whose outcome is within the solvers' error of a change (seen: a walk that
falls at step 5 with the engine at rtol 1e-6, at step 4 with diffrax at rtol 1e-6 and with
both at rtol 1e-7 and tighter) ends differently with two integrators at one tolerance.
The rule of the test suite: a start is compared exactly (verdict, steps and cause) only if the
engine gives it the same outcome at S0 +- `EPS` in each of its five components and at a
`TIGHTER`-th of the model's rtol and atol; every test that filters also asserts that most of
its starts pass the filter, so it cannot become empty.
"""

import numpy as np

from btslip_jax import replace
from btslip_jax.simulation.engine import SMALL, walk_cells

EPS = 1e-7
"""The margin: an absolute perturbation of each section component (m/s, m, m/s, rad, rad/s),
about 1e8 times the rounding of the states and 10 times the tolerance of the solvers' event
location."""

TIGHTER = 10
"""The margin in tolerance: the same outcome with rtol and atol divided by this."""


def with_margin(model, S0, target, steps=50, eps=EPS):
    """Bool[N]: rows of S0 (Float[N 5]) whose (steps, cause, stable) from the engine are the
    same at the 10 starts S0 +- eps e_i and, from S0, at a TIGHTER-th of the model's rtol
    and atol. Walked in chunks of `engine.SMALL` cells: the narrow program that the tests'
    small sweeps compile too (one compilation per model kind, where a chunk of 256 or more
    would be another; the tolerances are traced)."""
    S0 = np.asarray(S0, float)
    n = len(S0)
    offsets = np.concatenate([np.eye(5), -np.eye(5)]) * eps
    near = (S0[:, None, :] + offsets[None]).reshape(-1, 5)
    tight = replace(model, rtol=model.rtol / TIGHTER, atol=model.atol / TIGHTER)
    outs = []
    for m, starts in ((model, np.concatenate([S0, near])), (tight, S0)):
        cells = walk_cells(m, starts, steps=steps, target_speed=target, chunk_size=SMALL,
                           progress=False)[0]
        outs.append(np.stack([np.asarray(cells.steps), np.asarray(cells.cause),
                              np.asarray(cells.stable)], 1))
    (at, around), at_tight = np.split(outs[0], [n]), outs[1]
    others = np.concatenate([around.reshape(n, 10, 3), at_tight[:, None]], axis=1)
    return np.all(others == at[:, None], axis=(1, 2))

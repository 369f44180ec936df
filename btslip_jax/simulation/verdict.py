"""The paper's stability rule, written once: trackers updated at each mid-stance section and
the verdict of a reading (`constants.RULES`; docs/conventions.md) from them. `walk` folds the
trackers over a walk's speeds, the engine's lanes carry them from section to section.

Readings, for a walk of `steps` steps at target speed v* with tolerance tol = band v*:
settled: no failure, and over the last `window` steps no step-to-step speed change above tol;
final: no failure and the last speed within tol of v*; every: no failure and every speed
(the start's included) within tol of v*; survive: no failure.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp


class Trackers(NamedTuple):
    """v: the last mid-stance speed (m/s); run: consecutive step-to-step speed changes up to
    it within tol; inband: every speed so far within tol of the target."""

    v: jnp.ndarray
    run: jnp.ndarray
    inband: jnp.ndarray


def start(v0, target, tol) -> Trackers:
    """Trackers at the walk's first section, speed v0 (m/s)."""
    return Trackers(jnp.asarray(v0, float), jnp.zeros((), int), jnp.abs(v0 - target) <= tol)


def track(tr: Trackers, v, target, tol) -> Trackers:
    """Trackers after a section with speed v (m/s)."""
    small = jnp.abs(v - tr.v) <= tol
    return Trackers(v, jnp.where(small, tr.run + 1, 0), tr.inband & (jnp.abs(v - target) <= tol))


def verdict(rule, tr: Trackers, survived, window, changes, target, tol):
    """The verdict of reading `rule` (a traced index into RULES) for a walk with trackers tr
    that survived (or not) and recorded `changes` step-to-step speed changes."""
    verdicts = jnp.stack([tr.run >= jnp.minimum(window, changes),  # settled
                          jnp.abs(tr.v - target) <= tol,  # final
                          tr.inband,  # every
                          jnp.asarray(True)])  # survive
    return survived & verdicts[rule]


@jax.jit
def fold(speeds, target, tol) -> Trackers:
    """Trackers after the speeds: Float[n] of consecutive sections (m/s) (compiled once per
    n)."""
    speeds = jnp.asarray(speeds, float)
    return jax.lax.scan(lambda tr, v: (track(tr, v, target, tol), None),
                        start(speeds[0], target, tol), speeds[1:])[0]

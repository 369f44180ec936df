"""Preflex (paper §2.2.2): the steady nmF gait's activations replayed without feedback."""

import equinox as eqx
import jax.numpy as jnp

from btslip_jax.mechanics.controllers.base import AbstractReflexFree
from btslip_jax.mechanics.controllers.nmf import NMF
from btslip_jax.mechanics.legs import Leg

REPLAYS = ("time", "touchdown")


class Preflex(AbstractReflexFree):
    """nmF's muscles driven by recorded activations: feed-forward, no leg-force feedback.

    t_table: Float[n] time since touchdown, s; A_table: Float[n 2] (A_RF, A_HAM) at those
    times over one stance of the steady gait (held at the last value after it). t_mid: the
    stance leg's time since touchdown at the gait's mid-stance section, s; step_time: the
    gait's step time, s.

    replay "time" (the paper's preflex): each leg replays the pattern on the gait's own
    schedule, a pure function of the time since the walk started (touchdowns one step time
    apart, whenever the legs really land). replay "touchdown": each leg's pattern restarts at
    its actual touchdown (an event-synchronised replay: feedback through the touchdown times).
    """

    nmf: NMF
    t_table: jnp.ndarray
    A_table: jnp.ndarray
    t_mid: float
    step_time: float
    replay: str = eqx.field(static=True, default="time")

    def __check_init__(self):
        if self.replay not in REPLAYS:
            raise ValueError(f"replay must be one of {REPLAYS}, got {self.replay!r}")

    def torque(self, lg: Leg, z, t_stance):
        A_rf = jnp.interp(t_stance, self.t_table, self.A_table[:, 0])
        A_ham = jnp.interp(t_stance, self.t_table, self.A_table[:, 1])
        return self.nmf.muscle_torque(lg, A_rf, A_ham)

    def gains(self):
        return jnp.zeros((0,))

    def with_gains(self, U):
        return self

    def section_clock(self):
        return self.t_mid

    def next_clock(self, clock, step_time, since_touchdown):
        if self.replay == "touchdown":
            return since_touchdown
        return clock + step_time - self.step_time  # the other leg's schedule, a step later

    def touchdown_clock(self, t_touchdown, clock):
        if self.replay == "touchdown":
            return t_touchdown
        return self.step_time - clock  # the scheduled touchdown, a step after leg a's

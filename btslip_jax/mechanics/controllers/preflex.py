"""Preflex (paper §2.2.2): the steady nmF gait's activations replayed without feedback."""

import equinox as eqx
import jax.numpy as jnp

from btslip_jax.mechanics.checks import FieldError, check_choice, check_field, concrete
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

    Checked at construction (`checks`; traced values excepted): t_table and A_table finite,
    t_table non-decreasing, A_table of shape (len(t_table), 2); t_mid >= 0 s; step_time > 0 s;
    replay one of `REPLAYS`.
    """

    nmf: NMF
    t_table: jnp.ndarray
    A_table: jnp.ndarray
    t_mid: float
    step_time: float
    replay: str = eqx.field(static=True, default="time")

    def __check_init__(self):
        check_field("Preflex", "t_table", self.t_table, unit="s")
        check_field("Preflex", "A_table", self.A_table)
        t, A = concrete(self.t_table), concrete(self.A_table)
        if t is not None and (t.ndim != 1 or (t.size > 1 and (t[1:] < t[:-1]).any())):
            raise FieldError("Preflex", "t_table", "a non-decreasing Float[n] (s)", t)
        if t is not None and A is not None and A.shape != (t.size, 2):
            raise FieldError("Preflex", "A_table", f"of shape ({t.size}, 2) (t_table's n)",
                             A.shape)
        check_field("Preflex", "t_mid", self.t_mid, 0.0, unit="s")
        check_field("Preflex", "step_time", self.step_time, 0.0, lo_open=True, unit="s")
        check_choice("Preflex", "replay", self.replay, REPLAYS)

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

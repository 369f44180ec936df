"""The hip controller interface: everything the simulator asks of a controller.

A controller maps one stance leg's kinematics (`Leg`), that leg's neural state and its stance
clock to the hip torque tau (N m) the leg exerts on the trunk (positive raises phi). Every
method is elementwise in the leg, and must be written in jax.numpy (the simulator traces,
vmaps and differentiates it). Neural states, where a controller has them, are per leg: a
pytree whose leaves have the shape of the leg force; a controller without them returns
`NO_STATE` (an empty array: diffrax rejects empty pytrees).

To write a controller, subclass `AbstractController` and implement its abstract methods, or
start from the partial bases: `AbstractReflexFree` (no neural states) and
`AbstractUnclocked` (the clock is the time since the leg's touchdown). `VPP` is the template.
"""

import abc
from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from btslip_jax.mechanics.legs import Leg

NO_STATE = np.zeros((0,))
"""The neural state of a controller that has none."""


class AbstractController(eqx.Module):
    """What the simulator asks of a hip controller.

    neutral_speed: True if the walker's gaits form a family by speed (a Floquet multiplier
    of 1, as with FMCH): `find_gait` then pins the speed instead of solving for it.
    """

    neutral_speed: ClassVar[bool] = False

    @abc.abstractmethod
    def torque(self, lg: Leg, z, t_stance):
        """Hip torque tau (N m) of a stance leg with neural state z, t_stance (s) after its
        touchdown (as defined by the clock methods below)."""

    @abc.abstractmethod
    def neural_rest(self, F_s):
        """The leg's neural state at its quasi-steady value for a leg force F_s (N); the
        simulator sets it at every mid-stance section (0 for the swing leg)."""

    @abc.abstractmethod
    def neural_rates(self):
        """The constant rates lam (1/s; a pytree like the neural state) of its dynamics
        dz/dt = g - lam z (`neural_forcing`)."""

    @abc.abstractmethod
    def neural_forcing(self, lg: Leg, z, contact):
        """The forcing g of dz/dt = g - lam z of one leg (contact: 1 in stance, 0 in swing).
        It may depend on the leg through its force F_s only, and on each component of z
        through the components before it (in leaf order) only: the batched engine's
        exponential step integrates each component as a lag of its forcing."""

    def neural_depth(self):
        """The longest chain of neural components whose forcings depend on each other (in
        leaf order; 1: each forcing depends on the leg alone): the batched engine solves a
        stage's lags by that many substitutions. By default every component of a leg, which
        is always enough."""
        return len(jax.tree.leaves(self.neural_rates()))

    def neural_sources(self):
        """Per component of the leg's neural state (a pytree like it): the leaf index of the
        one component that its forcing is linear in, to be integrated with it exactly by
        the batched engine's exponential step (`rk.Coupling`), or -1. A source has none
        itself. By default none."""
        return jax.tree.map(lambda _: -1, self.neural_rates())

    def neural_coupling(self, lg: Leg, z, contact):
        """J = d g_i / d z_s (z_i's unit per z_s's, per second) of each component i of one leg
        with a source s (`neural_sources`), at the leg's state; read at those components
        only. By default zeros."""
        return jax.tree.map(jnp.zeros_like, z)

    def neural_rhs(self, lg: Leg, z, contact):
        """dz/dt = g - lam z of one leg."""
        return jax.tree.map(lambda g, lam, zi: g - lam * zi,
                            self.neural_forcing(lg, z, contact), self.neural_rates(), z)

    @abc.abstractmethod
    def gains(self):
        """The control input U: Float[m] that a step-to-step policy (adaptive nmF) sets."""

    @abc.abstractmethod
    def with_gains(self, U):
        """This controller with the control input U."""

    @abc.abstractmethod
    def section_clock(self):
        """The stance leg's clock (s since its touchdown) at the first section of a walk."""

    @abc.abstractmethod
    def next_clock(self, clock, step_time, since_touchdown):
        """The new stance leg's clock at the next section, from this step's clock, its
        duration (s) and the time since the new leg's actual touchdown (s)."""

    @abc.abstractmethod
    def touchdown_clock(self, t_touchdown, clock):
        """The touchdown time (s on the step's clock, whose 0 is the section) that the swing
        leg's stance clock counts from, given its actual touchdown time and the step's clock."""


class AbstractReflexFree(AbstractController):
    """A controller without neural states."""

    def neural_rest(self, F_s):
        return NO_STATE

    def neural_rates(self):
        return NO_STATE

    def neural_forcing(self, lg: Leg, z, contact):
        return z


class AbstractUnclocked(AbstractController):
    """A controller whose stance clock is the time since the leg's actual touchdown."""

    def section_clock(self):
        return 0.0

    def next_clock(self, clock, step_time, since_touchdown):
        return since_touchdown

    def touchdown_clock(self, t_touchdown, clock):
        return t_touchdown

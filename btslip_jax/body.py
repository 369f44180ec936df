"""The BTSLIP body: a rigid trunk on two massless spring legs (paper §2.1.1, Table 2)."""

import equinox as eqx
import jax.numpy as jnp


class Body(eqx.Module):
    """Mechanical parameters of the BTSLIP walker (paper Table 2); SI units.

    Every field is a differentiable leaf.
    """

    m: float = 80.0  # trunk mass, kg
    J: float = 4.6  # trunk moment of inertia about the CoM, kg m^2
    r_h: float = 0.1  # hip to CoM distance, m
    L0: float = 1.0  # leg rest length, m
    g: float = 9.81  # gravitational acceleration, m/s^2
    mu: float = 0.34  # VBLA weighting (eq. 2.14), dimensionless
    k_N: float = 40.0  # normalized leg stiffness k L0 / (m g), dimensionless

    @property
    def k(self):
        """Leg stiffness k = k_N m g / L0, N/m."""
        return self.k_N * self.m * self.g / self.L0

    def hip(self, q):
        """Hip position (eq. 2.1) from q = (x, y, phi, xd, yd, phid): (x_h, y_h), m."""
        return q[0] - self.r_h * jnp.cos(q[2]), q[1] - self.r_h * jnp.sin(q[2])

    def hip_velocity(self, q):
        """Hip velocity (time derivative of eq. 2.1), m/s."""
        return (
            q[3] + self.r_h * jnp.sin(q[2]) * q[5],
            q[4] - self.r_h * jnp.cos(q[2]) * q[5],
        )

    def attack_angle(self, q):
        """VBLA angle of attack alpha (eq. 2.14, raw vectors as MODEL.md pins), rad.

        O = (1 - mu) (xd, yd) + mu (0, -g) is the hip->foot direction; alpha = atan2(-O_y, O_x).
        """
        ox = (1.0 - self.mu) * q[3]
        oy = (1.0 - self.mu) * q[4] - self.mu * self.g
        return jnp.arctan2(-oy, ox)

    def energy(self, q, spring_lengths):
        """Total mechanical energy: kinetic + gravitational + leg springs, J.

        spring_lengths: Float[n] lengths of the loaded (stance) legs, m.
        """
        kin = 0.5 * self.m * (q[3] ** 2 + q[4] ** 2) + 0.5 * self.J * q[5] ** 2
        springs = 0.5 * self.k * jnp.sum((self.L0 - spring_lengths) ** 2)
        return kin + self.m * self.g * q[1] + springs

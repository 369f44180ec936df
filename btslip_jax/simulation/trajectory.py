"""Dense trajectories of a walk: time, body state, GRFs and hip torques for plots."""

from typing import NamedTuple

import jax
import jax.numpy as jnp

from btslip_jax.simulation import trees
from btslip_jax.simulation.dynamics import forces


class Trajectory(NamedTuple):
    """Samples of a walk in the world frame; legs by physical leg (0 starts as stance).

    t: Float[n] s; q: Float[n 6] (x, y, phi, xd, yd, phid); grf: Float[n 2 2] per leg (x, y),
    N; tau: Float[n 2] hip torque on the trunk, N m; phi_h: Float[n 2] hip angle, rad;
    power: Float[n 2] hip power phid_h tau, W; contact: Float[n 2]; foot: Float[n 2] foot x, m;
    z: Float[n 2 k] neural states per leg (the fields of the controller's neural state in
    order, k = 0 for FMCH); step: Int[n] step index.
    """

    t: jnp.ndarray
    q: jnp.ndarray
    grf: jnp.ndarray
    tau: jnp.ndarray
    phi_h: jnp.ndarray
    power: jnp.ndarray
    contact: jnp.ndarray
    foot: jnp.ndarray
    z: jnp.ndarray
    step: jnp.ndarray


def _neural_array(z, n):
    """Float[n k]: the k fields of n samples of one leg's neural state (k = 0: none)."""
    leaves = [a for a in jax.tree.leaves(z) if a.size]
    return jnp.stack(leaves, -1) if leaves else jnp.zeros((n, 0))


def sample_phase(body, sol, t0, t_end, y_end, ph, n):
    """n samples of one phase, t0 to t_end (s, on the step's clock), from its dense diffrax
    solution `sol` (a phase of zero length repeats its end state y_end = (q, z, e)). Returns
    (t, q, grf, tau, phi_h, power, contact, foot, z) in the step's frame, legs a, b."""
    ts = jnp.linspace(t0, t_end, n)
    moved = t_end > t0
    ys = jax.vmap(lambda t: trees.where(moved, sol.evaluate(t), y_end))(ts)

    def at(t, y):
        q, z, _ = y
        legs, tau, f = forces(body, q, z, t, ph)
        return (jnp.stack(tau), jnp.stack([jnp.stack(fi) for fi in f]),
                jnp.stack([lg.phi_h for lg in legs]),
                jnp.stack([lg.phid_h * ti for lg, ti in zip(legs, tau, strict=True)]))

    tau, grf, phi_h, power = jax.vmap(at)(ts, ys)
    q, z = ys[0], ys[1]
    z_arr = jnp.stack([_neural_array(zi, n) for zi in z], 1)
    return (ts, q.stack(), grf, tau, phi_h, power,
            jnp.broadcast_to(jnp.stack(ph.contact), (n, 2)),
            jnp.broadcast_to(jnp.stack(ph.foot), (n, 2)), z_arr)


def sample_step(parts, t_offset, x_offset, k):
    """The samples of step k (`sample_phase`'s arrays of its three phases, stacked on a
    leading axis) as a world-frame Trajectory: time from the walk's start, x from its first
    foot, legs by physical leg."""
    t, q, grf, tau, phi_h, power, contact, foot, z = (
        a.reshape((a.shape[0] * a.shape[1],) + a.shape[2:]) for a in parts)
    swap = (k % 2) == 1  # local leg 0 is physical leg k % 2

    def phys(a):
        return jnp.where(swap, a[:, ::-1], a)

    q = q.at[:, 0].add(x_offset)
    return Trajectory(
        t=t + t_offset,
        q=q,
        grf=phys(grf),
        tau=phys(tau),
        phi_h=phys(phi_h),
        power=phys(power),
        contact=phys(contact),
        foot=phys(foot + x_offset),
        z=phys(z),
        step=jnp.full(t.shape, k),
    )

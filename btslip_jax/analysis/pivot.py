"""Virtual pivot point (paper §4, Fig. 9): where the ground reaction forces of a stride meet.

The VPP is read off a simulated stride as the least-squares intersection of the lines of action
of the total ground reaction force (GRF), expressed in the trunk frame:

- origin at the CoM; axes rotated by -(phi - pi/2) from the world axes, so that the trunk's long
  axis (hip -> CoM, direction (cos phi, sin phi) in the world) is the frame's +y' axis and +x'
  points forward (out of the trunk's front). With the trunk upright (phi = pi/2) the frame is the
  world frame shifted to the CoM. The hip sits at (0, -r_h).
- each sample's line passes through the point where the total GRF acts on the ground: the stance
  foot in single support, the centre of pressure x_cop = sum(F_y,i x_f,i) / sum(F_y,i) in double
  support (the two legs' forces act at points on y = 0, so their sum acts along a line through
  x_cop), with the total GRF's direction.

All lengths are in m, forces in N, angles in rad. Pure numpy after the simulation.
"""

from typing import NamedTuple

import numpy as np

from btslip_jax.simulation.walk import walk_jit


class PivotFit(NamedTuple):
    """The VPP of one stride and the force lines it was fitted to (n samples kept).

    point: Float[2] least-squares intersection in the trunk frame (x' forward, y' along the
    trunk axis), m. height: point[1], the VPP's height above the CoM along the trunk axis, m
    (the height above the hip is height + r_h). spread: weighted RMS perpendicular distance of the
    force lines to the point, m. max_dist: largest perpendicular distance of a kept line, m.
    origins: Float[n 2] the lines' points of application (foot or CoP) in the trunk frame, m.
    directions: Float[n 2] unit directions of the total GRF in the trunk frame.
    grf: Float[n 2] total GRF in the trunk frame, N. grf_world: Float[n 2] total GRF in the
    world frame, N. distances: Float[n] signed perpendicular distances of the point to each line
    (positive: the point lies to the left of the force direction), m. weights: Float[n] the
    least-squares weights (sum to 1). t: Float[n] sample times from the stride's start, s.
    double: Bool[n] true in double support. weighted: whether weights include |GRF|.
    Per stance leg (a diagnostic, and what Fig. 9 draws): leg_point Float[2] and leg_spread (m),
    the same fit to each leg's own force line through its own foot (in single support these
    are the total's lines; in double support each leg's line replaces the CoP line);
    leg_origins Float[m 2] feet, m; leg_grf Float[m 2] N, trunk frame; leg_t Float[m] s;
    leg Int[m] physical leg; leg_double Bool[m] true in double support.
    """

    point: np.ndarray
    height: float
    spread: float
    max_dist: float
    origins: np.ndarray
    directions: np.ndarray
    grf: np.ndarray
    grf_world: np.ndarray
    distances: np.ndarray
    weights: np.ndarray
    t: np.ndarray
    double: np.ndarray
    weighted: bool
    leg_point: np.ndarray
    leg_spread: float
    leg_origins: np.ndarray
    leg_grf: np.ndarray
    leg_t: np.ndarray
    leg: np.ndarray
    leg_double: np.ndarray


def intersect(origins, directions, weights=None):
    """Least-squares intersection of n planar lines p_i + s u_i.

    origins: Float[n 2] a point of each line; directions: Float[n 2] (need not be unit);
    weights: Float[n] nonnegative (None: equal). Minimizes sum_i w_i d_i(c)^2 with d_i the
    perpendicular distance of c to line i, in closed form: with P_i = I - u_i u_i^T,
    (sum w_i P_i) c = sum w_i P_i p_i, a 2x2 solve (singular only when all lines are parallel).
    Returns (point Float[2], spread = sqrt(sum w d^2 / sum w), max |d|, signed d Float[n]),
    lengths in the units of `origins`.
    """
    p = np.asarray(origins, float)
    u = np.asarray(directions, float)
    u = u / np.linalg.norm(u, axis=1, keepdims=True)
    w = np.ones(len(p)) if weights is None else np.asarray(weights, float)
    if p.ndim != 2 or p.shape[1] != 2 or u.shape != p.shape or w.shape != (len(p),):
        raise ValueError(f"need origins, directions Float[n 2] and weights Float[n], got "
                         f"{p.shape}, {u.shape}, {w.shape}")
    P = np.eye(2) - u[:, :, None] * u[:, None, :]
    A = np.einsum("i,ijk->jk", w, P)
    b = np.einsum("i,ijk,ik->j", w, P, p)
    if np.linalg.cond(A) > 1e12:
        raise ValueError("the lines are (nearly) parallel: no intersection point")
    c = np.linalg.solve(A, b)
    normal = np.stack([-u[:, 1], u[:, 0]], 1)  # u rotated by +90 deg
    d = np.einsum("ij,ij->i", c - p, normal)
    spread = float(np.sqrt(np.sum(w * d**2) / np.sum(w)))
    return c, spread, float(np.max(np.abs(d))), d


def to_trunk_frame(vec, phi):
    """World vectors Float[n 2] into the trunk frame: rotation by -(phi - pi/2), phi Float[n]."""
    a = np.pi / 2 - np.asarray(phi, float)
    c, s = np.cos(a), np.sin(a)
    v = np.asarray(vec, float)
    return np.stack([c * v[:, 0] - s * v[:, 1], s * v[:, 0] + c * v[:, 1]], 1)


def _time_weights(t):
    """Trapezoid quadrature weights Float[n] for samples at (sorted) times t, s; repeated times
    at phase boundaries share their interval, so the weights sum to t[-1] - t[0]."""
    t = np.asarray(t, float)
    w = np.zeros_like(t)
    dt = np.diff(t)
    w[:-1] += dt / 2
    w[1:] += dt / 2
    return w


def force_lines(model, trajectory, min_force=0.05):
    """Total-GRF lines of a dense Trajectory in the trunk frame.

    Samples whose total |GRF| is below min_force m g are dropped (their direction is ill
    defined). Returns a dict of numpy arrays (n kept samples): origins, directions, grf (trunk
    frame), grf_world, t, dt (quadrature weights, s), double (Bool[n]); and per stance leg
    (m leg-samples with |GRF_leg| >= min_force m g): leg_origins (its foot), leg_grf (trunk
    frame), leg_t, leg_dt, leg (Int[m] physical leg), leg_double.
    """
    tr = trajectory
    q = np.asarray(tr.q)
    t = np.asarray(tr.t)
    contact = np.asarray(tr.contact) > 0.5
    grf = np.asarray(tr.grf) * contact[:, :, None]  # Float[n legs 2]
    foot = np.where(contact, np.asarray(tr.foot), 0.0)
    total = grf.sum(1)
    body = model.body
    keep = np.linalg.norm(total, axis=1) >= min_force * body.m * body.g
    Fy = grf[:, :, 1]
    sum_fy = Fy.sum(1)
    safe = np.where(np.abs(sum_fy) > 0, sum_fy, 1.0)
    single_foot = np.where(contact[:, 0], foot[:, 0], foot[:, 1])
    x_cop = np.where(contact.sum(1) == 2, (Fy * foot).sum(1) / safe, single_foot)
    keep &= contact.any(1) & (sum_fy > 0)
    ground = np.stack([x_cop - q[:, 0], -q[:, 1]], 1)[keep]  # application point - CoM
    phi = q[keep, 2]
    F = to_trunk_frame(total[keep], phi)
    # each stance leg's own force from its own foot (both legs of a double-support sample)
    leg_keep = contact & (np.linalg.norm(grf, axis=2) >= min_force * body.m * body.g)
    i, j = np.nonzero(leg_keep)
    leg_ground = np.stack([foot[i, j] - q[i, 0], -q[i, 1]], 1)
    return dict(
        origins=to_trunk_frame(ground, phi),
        directions=F / np.linalg.norm(F, axis=1, keepdims=True),
        grf=F,
        grf_world=total[keep],
        t=(t - t[0])[keep],
        dt=_time_weights(t)[keep],
        double=(contact.sum(1) == 2)[keep],
        leg_origins=to_trunk_frame(leg_ground, q[i, 2]),
        leg_grf=to_trunk_frame(grf[i, j], q[i, 2]),
        leg_t=(t - t[0])[i],
        leg_dt=_time_weights(t)[i],
        leg=j,
        leg_double=contact.sum(1)[i] == 2,
    )


def vpp(model, gait, samples=60, *, weighted=True, min_force=0.05):
    """The VPP of one stride (two steps) of `model` from the gait's mid-stance state.

    gait: a Gait (its S is used) or a section state Float[5]. samples: dense samples per phase
    (each step has three phases: single support to touchdown, double support, single support to
    mid-stance), so up to 6 samples x `samples` lines before dropping those with total |GRF| <
    min_force m g. Each sample is weighted by its share of the stride's time (trapezoid rule;
    the phases are sampled at different rates), times |GRF| (N) when `weighted`, so that the fit
    approximates a time integral over the stride. Raises RuntimeError if the stride fails.
    """
    S = np.asarray(getattr(gait, "S", gait), float)
    w = walk_jit(model, S, 2, dense=int(samples), rule="survive")
    if int(w.n_steps) < 2:
        raise RuntimeError(f"vpp: the stride from S = {S} fails (cause {int(w.cause)})")
    lines = force_lines(model, w.trajectory, min_force)
    wts = lines["dt"] * (np.linalg.norm(lines["grf"], axis=1) if weighted else 1.0)
    wts = wts / wts.sum()
    point, spread, max_dist, d = intersect(lines["origins"], lines["directions"], wts)
    lw = lines["leg_dt"] * (np.linalg.norm(lines["leg_grf"], axis=1) if weighted else 1.0)
    leg_point, leg_spread, _, _ = intersect(lines["leg_origins"], lines["leg_grf"], lw / lw.sum())
    return PivotFit(
        point=point,
        height=float(point[1]),
        spread=spread,
        max_dist=max_dist,
        origins=lines["origins"],
        directions=lines["directions"],
        grf=lines["grf"],
        grf_world=lines["grf_world"],
        distances=d,
        weights=wts,
        t=lines["t"],
        double=lines["double"],
        weighted=bool(weighted),
        leg_point=leg_point,
        leg_spread=leg_spread,
        leg_origins=lines["leg_origins"],
        leg_grf=lines["leg_grf"],
        leg_t=lines["leg_t"],
        leg=lines["leg"],
        leg_double=lines["leg_double"],
    )

"""Push recovery (paper §3.2-3.3, Figs. 5-7): a trunk-rate push at a touchdown, per-stride metrics.

Strides start at touchdowns (paper Fig. 4): starting from the mid-stance fixed point, the
touchdown of step 2j starts stride j + 1, so the push "at the touchdown that starts the 4th
stride" (docs/conventions.md) is applied at the touchdown of step 6.
"""

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from btslip_jax.analysis.gait import find_gait
from btslip_jax.constants import DEG, Cause
from btslip_jax.simulation.step import CAUSES
from btslip_jax.simulation.walk import walk_jit

SECTION_SCALE = np.array([0.05, 0.01, 0.05, 1.0 * DEG, 10.0 * DEG])
"""Per-component scale of the distance of a section state to the gait's S*: the paper's 5 %
speed band at 1 m/s for xd and yd (m/s), 1 cm for the height y, and the trunk band of the
push metric for phi (1 deg) and phid (10 deg/s). A section is on the limit cycle when every
scaled component |S_k - S*| / SECTION_SCALE is at most 1."""

class PushResult(NamedTuple):
    """Per-stride figures of a push experiment (arrays over the strides that were walked).

    phi_range: trunk angle max - min, deg; peak_phid: max |phid|, deg/s; gains: Float[n m]
    gains at the stride's first step; energy: hip energy (eq. 3.1), J; peak_power: max of
    |P_1| + |P_2|, W. recovered: whether the motion returned into the unperturbed band
    (trunk angle and rate within the steady stride's range widened by band_phi deg and
    band_phid deg/s) and stayed there; settle_time: s from the push to that return (NaN if
    never); fell and fall_time (s from the push; NaN if it walked on); cause of the fall;
    trajectory: the dense Trajectory for plots; t_push: s; stride_start: Float[strides] s.
    Per section (mid-stance of each step walked, row 0 the start): t_section s and
    deviation Float[n 5], |S_k - S*| / SECTION_SCALE; speed Float[n], the mid-stance speed xd,
    m/s; k_push: the step whose touchdown was pushed (its section is row k_push).
    """

    phi_range: np.ndarray
    peak_phid: np.ndarray
    gains: np.ndarray
    energy: np.ndarray
    peak_power: np.ndarray
    recovered: bool
    settle_time: float
    fell: bool
    fall_time: float
    cause: str
    t_push: float
    trajectory: object
    stride_start: np.ndarray
    t_section: np.ndarray
    deviation: np.ndarray
    speed: np.ndarray
    k_push: int


def push(model, gait=None, *, phid=-50 * DEG, stride=4, strides=42, samples=30,
         band_phi=1.0, band_phid=10.0):
    """Push experiment: from the steady gait, phid set to `phid` (rad/s) at the touchdown
    that starts stride `stride`; `strides` strides walked (default 42: 78 steps after the
    push at stride 4). Returns a PushResult."""
    if stride < 2:
        raise ValueError(f"stride must be >= 2 (one steady stride sets the band), got {stride}")
    gait = find_gait(model) if gait is None else gait
    steps = 2 * strides
    pushes = np.full(steps, np.nan)
    k_push = 2 * (stride - 1)
    pushes[k_push] = phid
    w = walk_jit(model, jnp.asarray(gait.S), steps, pushes=jnp.asarray(pushes), dense=samples,
                 rule="survive")
    tr = jax.tree.map(np.asarray, w.trajectory)
    info = jax.tree.map(np.asarray, w.info)
    n_ok = int(w.n_steps)
    t_td = np.asarray(w.t_section)[:-1] + info.t_touchdown  # touchdown time of each step
    keep = tr.step < n_ok + 1
    t, phi, rate = tr.t[keep], tr.q[keep, 2] / DEG, tr.q[keep, 5] / DEG
    power = np.abs(tr.power[keep]).sum(axis=1)
    starts = t_td[0:steps:2]
    ends = np.append(starts[1:], t[-1])
    n_str = min(len(starts), (n_ok + 1) // 2)
    rows = []
    for j in range(n_str):
        sel = (t >= starts[j]) & (t < ends[j])
        if sel.sum() < 2:
            break
        rows.append((np.ptp(phi[sel]), np.abs(rate[sel]).max(),
                     np.trapezoid(power[sel], t[sel]), power[sel].max()))
    rows = np.array(rows).reshape(-1, 4)
    U = np.asarray(w.U)[0:steps:2][: len(rows)]

    t_push = float(t_td[k_push])
    steady = (t >= starts[1]) & (t < starts[2])  # the second stride, before the push
    lo_p, hi_p = phi[steady].min() - band_phi, phi[steady].max() + band_phi
    lo_r, hi_r = rate[steady].min() - band_phid, rate[steady].max() + band_phid
    after = t >= t_push
    out = after & ((phi < lo_p) | (phi > hi_p) | (rate < lo_r) | (rate > hi_r))
    fell = int(w.cause) != Cause.none
    S = np.asarray(w.S)[: n_ok + 1]
    recovered = (not fell) and bool(out.any()) and t[out].max() < t[-1] - 2 * gait.step_time
    settle = float(t[out].max() - t_push) if recovered else math.nan
    return PushResult(
        phi_range=rows[:, 0], peak_phid=rows[:, 1], gains=U, energy=rows[:, 2],
        peak_power=rows[:, 3], recovered=recovered, settle_time=settle, fell=fell,
        fall_time=float(t[-1] - t_push) if fell else math.nan, cause=CAUSES[int(w.cause)],
        t_push=t_push, trajectory=tr, stride_start=starts[: len(rows)],
        t_section=np.asarray(w.t_section)[: n_ok + 1],
        deviation=np.abs(S - np.asarray(gait.S)) / SECTION_SCALE, speed=S[:, 0], k_push=k_push)

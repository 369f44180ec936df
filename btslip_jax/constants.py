"""Named constants shared by every layer: units, stability readings, failure causes and the
basin grids (docs/conventions.md)."""

import math

import numpy as np

DEG = math.pi / 180.0
"""Radians per degree (the command line reads and prints trunk angles in degrees)."""

RULES = ("settled", "final", "every", "survive")
"""The readings of the paper's stability rule (`simulation.walk.is_stable`)."""

CAUSES = ("none", "low_com", "trunk", "flight", "timeout", "solver", "no_midstance")
"""Failure causes by code: 0 none; 1 CoM below L0/2; 2 trunk angle outside (0.1, pi - 0.1);
3 the only stance leg unloads in single support; 4 a phase did not reach its event in time;
5 the solver failed; 6 the trailing leg takes off only after the hip has passed the leading
foot, so the step has no single-support mid-stance (the section does not exist)."""


def paper_grid():
    """The paper's basin grid (Fig. 8): phi 60..120 deg by 1 deg (61), phid -200..150 deg/s by
    0.1 rad/s (62). Returns (phi: Float[61], phid: Float[62]) in rad and rad/s."""
    return np.arange(60, 121) * DEG, -200 * DEG + 0.1 * np.arange(62)


def coarse_grid():
    """Every 4th phi and 3rd phid of the paper's grid: 16 x 21 cells."""
    return np.arange(60, 121, 4) * DEG, -200 * DEG + 0.3 * np.arange(21)


def fine_grid():
    """601 x 611 cells over the paper's range (0.1 deg by about 0.57 deg/s)."""
    return np.linspace(60, 120, 601) * DEG, np.linspace(-200, 150, 611) * DEG


TUNING_OBJECTIVES = ("stability", "robustness", "energy")
"""The objectives of reflex tuning (`tune`; docs/tuning.md)."""

GRIDS = {"paper": paper_grid, "coarse": coarse_grid, "fine": fine_grid}
"""Basin grids by name: functions returning (phi, phid) in rad and rad/s."""

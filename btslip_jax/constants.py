"""Named constants shared by every layer: units, stability readings, failure causes and the
basin grids (docs/conventions.md)."""

import enum
import math

import numpy as np

DEG = math.pi / 180.0
"""Radians per degree (the command line reads and prints trunk angles in degrees)."""

RULES = ("settled", "final", "every", "survive")
"""The readings of the paper's stability rule (`simulation.walk.is_stable`)."""


class Cause(enum.IntEnum):
    """Why a walk ended, by code (a walk that did not fail has `none`). Every path reports
    these names; the integer codes are what arrays of causes hold."""

    none = 0
    low_com = 1  # the CoM fell below L0 / 2
    trunk = 2  # the trunk angle left (0.1, pi - 0.1) rad
    flight = 3  # the only stance leg unloaded in single support
    timeout = 4  # a phase did not reach its event within the model's max_phase_time
    solver = 5  # the solver failed (non-finite error, or max_steps in a phase)
    no_midstance = 6  # the trailing leg took off only after the hip had passed the leading
    # foot: the step has no single-support mid-stance (the section does not exist)


CAUSES = tuple(c.name for c in Cause)
"""The causes' names by code (`Cause`)."""


def check_rule(rule):
    """ValueError unless rule is one of RULES (the one check of every path)."""
    if rule not in RULES:
        raise ValueError(f"rule must be one of {RULES}, got {rule!r}")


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

"""Shared, session-scoped models and gaits (each gait costs a jacfwd compilation)."""

import numpy as np
import pytest

import btslip_jax as bj
from btslip_jax.gait import find_gait

NMF_S0 = np.array([1.0237, 1.0901, 0.0010, 1.5716, 0.0303])  # seed near the nmF gait


@pytest.fixture(scope="session")
def nmf_model():
    return bj.nmf()


@pytest.fixture(scope="session")
def nmf_gait(nmf_model):
    return find_gait(nmf_model, S0=NMF_S0)

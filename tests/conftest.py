"""Shared, session-scoped models and gaits (each gait costs a jacfwd compilation)."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import btslip_jax as bj
from btslip_jax.analysis.gait import find_gait

NMF_S0 = np.array([1.0237, 1.0901, 0.0010, 1.5716, 0.0303])  # seed near the nmF gait


@pytest.fixture(scope="session")
def nmf_model():
    return bj.nmf()


@pytest.fixture(scope="session")
def nmf_gait(nmf_model):
    return find_gait(nmf_model, S0=NMF_S0)


def traced(model):
    """The same model with every parameter leaf an array instead of a Python float.

    filter_jit treats Python floats as static, so every parameter value would compile anew;
    as arrays, models that differ only in parameter values share one compilation across the
    test files.
    """
    return jax.tree.map(jnp.asarray, model)


@pytest.fixture(scope="session")
def step_jit():
    return eqx.filter_jit(bj.step_map)

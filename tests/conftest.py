"""Shared, session-scoped models and gaits (each gait costs a jacfwd compilation), and one
persistent compilation cache for the session's workers."""

import os
import shutil
import tempfile

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import btslip_jax as bj
from btslip_jax.analysis.gait import find_gait

NMF_S0 = np.array([1.0237, 1.0901, 0.0010, 1.5716, 0.0303])  # seed near the nmF gait

CACHE_ENV = "BTSLIP_TEST_JAX_CACHE"


def pytest_configure(config):
    """JAX's persistent compilation cache in a folder new to this session, shared by its
    xdist workers (they inherit the variable from the controller, which makes the folder):
    a program that two test files compile, on two workers or on either side of a
    `jax.clear_caches`, is compiled once. Nothing outlives the session, so no entry comes from
    another machine or another version of the code."""
    if CACHE_ENV not in os.environ:  # the controller, or a run without xdist
        os.environ[CACHE_ENV] = config._btslip_jax_cache = tempfile.mkdtemp(prefix="btslip-jax-")
    jax.config.update("jax_compilation_cache_dir", os.environ[CACHE_ENV])
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)


def pytest_unconfigure(config):
    if hasattr(config, "_btslip_jax_cache"):
        shutil.rmtree(config._btslip_jax_cache, ignore_errors=True)
        del os.environ[CACHE_ENV]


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

"""Shared test fixtures.

Tests run in float32 (JAX's default) unless they take the ``x64`` fixture, which switches JAX to
float64 for that test only: the float64 NumPy references are compared in that mode.
"""

import os
import tempfile

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402


def pytest_configure(config):
    """One persistent compilation cache for the whole test run, in a fresh temporary folder: the
    two xdist workers (they inherit the variable, set before they start) and the subprocesses
    the CLI and notebook tests start then compile a program that another test already compiled
    once, not once each. ``WAVEJAX_TEST_JAX_CACHE=off`` turns it off; a
    ``JAX_COMPILATION_CACHE_DIR`` already set is used as it is."""
    if os.environ.get("WAVEJAX_TEST_JAX_CACHE") == "off":
        return
    if not os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        os.environ["JAX_COMPILATION_CACHE_DIR"] = tempfile.mkdtemp(prefix="wavejax-jax-cache-")
    jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])


@pytest.fixture
def x64():
    with jax.enable_x64(True):
        yield


@pytest.fixture
def rng():
    return np.random.default_rng(0)

"""Shared test fixtures.

Tests run in float32 (JAX's default) unless they take the ``x64`` fixture, which switches JAX to
float64 for that test only: the float64 NumPy references are compared in that mode.
"""

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402


@pytest.fixture
def x64():
    with jax.enable_x64(True):
        yield


@pytest.fixture
def rng():
    return np.random.default_rng(0)

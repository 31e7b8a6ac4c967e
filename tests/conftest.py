"""Shared test fixtures.

Tests run in float32 (JAX's default) unless they take the ``x64`` fixture, which switches JAX to
float64 for that test only: the float64 NumPy references are compared in that mode.
"""

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")

# The suite is mostly XLA:CPU compiles: it runs under XLA's older fusion emitters, which compile
# faster (wavejax/xla_setup.py; docs/architecture.md has the figures; for users they are opt-in),
# and tests/test_xla_emitters.py checks that the default emitters give the same results. The
# flag reaches the xdist workers, notebook kernels and CLI subprocesses through the environment.
# WAVEJAX_XLA_DEFAULTS=1 runs the suite under XLA's defaults.
from wavejax import xla_setup  # noqa: E402  (imports no JAX)

xla_setup.prefer_older_cpu_emitters()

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

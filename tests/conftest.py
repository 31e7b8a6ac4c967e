"""Shared test fixtures.

Tests run in float32 (JAX's default) unless they take the ``x64`` fixture, which switches JAX to
float64 for that test only: the float64 NumPy references are compared in that mode.
"""

import os
import subprocess
import sys

os.environ.setdefault("JAX_PLATFORMS", "cpu")

# The suite is mostly XLA:CPU compiles. XLA's older (non-MLIR) fusion emitters compile this
# project's programs about a third faster (docs/testing.md has the figures); the tests run under
# them, and tests/test_xla_emitters.py checks that the default emitters give the same results.
# A flag XLA does not know aborts the process, so it is probed once, in a subprocess, and the
# answer is passed on (to the xdist workers, notebook kernels and CLI subprocesses) by the
# environment. WAVEJAX_TEST_DEFAULT_EMITTERS=1 runs the suite as a user's program runs.
FAST_COMPILE_FLAG = "--xla_cpu_use_fusion_emitters=false"


def _probe_fast_compile_flag() -> str:
    if os.environ.get("WAVEJAX_TEST_DEFAULT_EMITTERS") == "1":
        return ""
    known = os.environ.get("WAVEJAX_TEST_FAST_COMPILE")
    if known is None:
        env = dict(os.environ, XLA_FLAGS=FAST_COMPILE_FLAG, JAX_PLATFORMS="cpu")
        proc = subprocess.run([sys.executable, "-c", "import jax; jax.devices()"], env=env,
                              capture_output=True, timeout=300)
        known = "1" if proc.returncode == 0 else "0"
        os.environ["WAVEJAX_TEST_FAST_COMPILE"] = known
    return FAST_COMPILE_FLAG if known == "1" else ""


TEST_XLA_FLAGS = _probe_fast_compile_flag()
if TEST_XLA_FLAGS and TEST_XLA_FLAGS not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " " + TEST_XLA_FLAGS).strip()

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

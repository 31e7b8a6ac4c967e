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


# Scheduling: xdist hands out whole files (``--dist loadfile``, pyproject.toml) and by default
# starts with the files that hold the most tests, which left the few slowest files (the
# notebooks, the emitter comparison, the sharded run) for the end: one worker busy for minutes
# while the other had nothing left. The slowest files go first instead (longest first, so the
# two workers finish together); the rest keep their order. Seconds each took in a full run on
# the 2-core CI machine (session 22): test_fleet.py 490, notebooks 286, fleet_long 244,
# boat_scenarios 226, shard 190, exact_root 141, env 141, tune 139, gerstner_kernel 119,
# scenario_routes 96, xla_emitters 91, waves_core 59, forces 45, bench_peers 44, mjx_applier 38;
# lod_kernel (session 23) took about 250 alone.
_SLOWEST_FIRST = (
    "test_fleet.py",
    "test_notebooks.py",
    "test_lod_kernel.py",
    "test_fleet_long.py",
    "test_boat_scenarios.py",
    "test_shard.py",
    "test_exact_root.py",
    "test_env.py",
    "test_tune.py",
    "test_gerstner_kernel.py",
    "test_scenario_routes.py",
    "test_xla_emitters.py",
    "test_waves_core.py",
    "test_forces.py",
    "test_bench_peers.py",
    "test_mjx_applier.py",
)


def pytest_configure(config):
    if getattr(config.option, "loadscopereorder", None) is not None:
        config.option.loadscopereorder = False  # xdist's most-tests-first order (see above)


def pytest_collection_modifyitems(items):
    rank = {name: i for i, name in enumerate(_SLOWEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: files stay whole

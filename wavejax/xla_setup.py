"""XLA:CPU settings that the command line (on request) and the test suite apply before JAX starts.

XLA:CPU's older (non-MLIR) fusion emitters, ``--xla_cpu_use_fusion_emitters=false``, compile
this project's programs faster, and ran its fleet steps faster on a CPU (the LOD step at 4,096
boats 1.9×), but a standalone finite-difference ``waves.sample`` 7× slower
(``docs/benchmarks.md``, "XLA:CPU's older fusion emitters"). So they are opt-in:
``wavejax run --older-cpu-emitters``, ``bench/run.py --older-cpu-emitters`` and the test suite
(``tests/conftest.py``) add the flag to ``XLA_FLAGS``, unless:

- ``WAVEJAX_XLA_DEFAULTS=1`` is set (XLA's defaults, untouched),
- ``XLA_FLAGS`` already names ``xla_cpu_use_fusion_emitters`` (the user's choice wins),
- JAX has already started a backend in this process (flags are read once, at the start), or
- this XLA does not know the flag. XLA aborts the process on an unknown flag, so the flag is
  first tried in a subprocess (about a second); the answer is kept in the environment
  (``WAVEJAX_XLA_FLAG_KNOWN``) for child processes.

The library itself never changes XLA's flags: in a program of your own, set ``XLA_FLAGS``
before JAX starts, or call :func:`prefer_older_cpu_emitters` first, and measure your program.
"""

from __future__ import annotations

import os
import subprocess
import sys

OLDER_CPU_EMITTERS = "--xla_cpu_use_fusion_emitters=false"
_KNOWN_ENV = "WAVEJAX_XLA_FLAG_KNOWN"


def _backends_started() -> bool:
    if "jax" not in sys.modules:
        return False
    try:
        from jax._src import xla_bridge
    except ImportError:  # a JAX that moved it: assume the worst
        return True
    return bool(getattr(xla_bridge, "_backends", {1: None}))


def flag_known(flag: str = OLDER_CPU_EMITTERS) -> bool:
    """Whether this process's XLA accepts ``flag`` (tried in a subprocess, answer cached in the
    environment)."""
    key = f"{flag}="
    cached = os.environ.get(_KNOWN_ENV, "")
    if key + "1" in cached.split(";"):
        return True
    if key + "0" in cached.split(";"):
        return False
    env = dict(os.environ, XLA_FLAGS=flag, JAX_PLATFORMS="cpu")
    try:
        proc = subprocess.run(
            [sys.executable, "-c", "import jax; jax.devices()"],
            env=env,
            capture_output=True,
            timeout=300,
        )
        ok = proc.returncode == 0
    except (OSError, subprocess.SubprocessError):
        ok = False
    os.environ[_KNOWN_ENV] = ";".join(filter(None, [cached, key + ("1" if ok else "0")]))
    return ok


def prefer_older_cpu_emitters() -> bool:
    """Add :data:`OLDER_CPU_EMITTERS` to ``XLA_FLAGS`` where the rules of the module docstring
    allow; returns whether the flag is now in effect for backends started from here on."""
    flags = os.environ.get("XLA_FLAGS", "")
    if OLDER_CPU_EMITTERS in flags.split():
        return not _backends_started()
    if (
        os.environ.get("WAVEJAX_XLA_DEFAULTS") == "1"
        or "xla_cpu_use_fusion_emitters" in flags
        or _backends_started()
        or not flag_known()
    ):
        return False
    os.environ["XLA_FLAGS"] = (flags + " " + OLDER_CPU_EMITTERS).strip()
    return True

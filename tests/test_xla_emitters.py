"""The suite runs under XLA:CPU's older fusion emitters (``tests/conftest.py``: they compile a
third faster). A user's program runs under the default ones. This runs the same programs in a
subprocess under the default emitters and compares: the work unit's fleet over 40 steps and the
sampler in its finite-difference and exact modes.
"""

import os
import subprocess
import sys

import numpy as np

from wavejax import xla_setup
from wavejax.xla_setup import OLDER_CPU_EMITTERS as FAST

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

CODE = r"""
import os, sys
import jax, jax.numpy as jnp, numpy as np
sys.path.insert(0, os.path.join(sys.argv[1], "bench"))
import run as R
from wavejax import fleet, waves
config, params, state, _ = R.build_fleet("work_unit", 16)
final, out = jax.jit(lambda p, s: fleet.rollout(config, p, s, 40, outputs=("position",)))(
    params, state)
layers, xz, t, dt = R.accuracy_setup(4096, jnp.float32)
res = {"position": np.asarray(out["position"]), "velocity": np.asarray(final.body.velocity),
       "angular_velocity": np.asarray(final.body.angular_velocity)}
for name, kw in {"fd": dict(height_mode=0, height_iterations=3, normal_mode=0),
                 "exact": dict(height_mode=1, normal_mode=1, exact_iterations=2)}.items():
    s = jax.jit(lambda ly, p, tt, kw=kw: waves.sample(ly, p, tt, waves.SamplingConfig(**kw),
                                                       dt))(layers, xz, t)
    for field in ("height", "normal", "vertical_velocity"):
        res[f"{name}_{field}"] = np.asarray(getattr(s, field))
res["xla_flags"] = np.asarray(os.environ.get("XLA_FLAGS", ""))
np.savez(sys.argv[2], **res)
"""


def _run(tmp_path, name: str, flags: str) -> dict:
    out = str(tmp_path / f"{name}.npz")
    env = dict(
        os.environ,
        XLA_FLAGS=flags,
        JAX_PLATFORMS="cpu",
        PYTHONPATH=ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""),
    )
    env.pop("JAX_ENABLE_X64", None)
    proc = subprocess.run(
        [sys.executable, "-c", CODE, ROOT, out],
        env=env,
        capture_output=True,
        text=True,
        timeout=1200,
    )
    assert proc.returncode == 0, proc.stderr[-4000:]
    with np.load(out) as f:
        return {k: f[k] for k in f.files}


def test_default_emitters_give_the_suites_results(tmp_path):
    # The second run has the older emitters' flag whatever this process has (under
    # WAVEJAX_XLA_DEFAULTS=1 the suite's own flags would make the two runs one program).
    if not xla_setup.flag_known(FAST):
        # An XLA without the flag: the suite itself runs under the defaults (the rules' test
        # below), and there is nothing to compare.
        assert FAST not in os.environ.get("XLA_FLAGS", "").split()
        return
    default_flags = os.environ.get("XLA_FLAGS", "").replace(FAST, "").strip()
    suite_flags = f"{default_flags} {FAST}".strip()
    a, b = _run(tmp_path, "default", default_flags), _run(tmp_path, "suite", suite_flags)
    assert FAST not in str(a["xla_flags"]) and FAST in str(b["xla_flags"])
    assert np.all(np.isfinite(a["position"])) and a["position"].shape == (40, 16, 3)
    # The boats move (a fixed state would compare equal whatever the emitters did).
    assert np.max(np.abs(a["position"][-1] - a["position"][0])) > 0.5
    for k in a:
        if k == "xla_flags":
            continue
        # float32 rounding of two compilers (fused multiply-adds, evaluation order), which may
        # grow over 40 steps for the fleet; one query for the sampler. Measured on this
        # project's CPU machine (jax 0.10.2): at most 3.6e-7 in any entry.
        tol = 1e-4 if k in ("position", "velocity", "angular_velocity") else 1e-5
        np.testing.assert_allclose(a[k], b[k], rtol=tol, atol=tol, err_msg=k)


def test_prefer_older_cpu_emitters_rules(monkeypatch):
    """The flag is added only where wavejax/xla_setup.py's rules allow it."""
    monkeypatch.setattr(xla_setup, "_backends_started", lambda: False)
    monkeypatch.setattr(xla_setup, "flag_known", lambda flag=FAST: True)
    monkeypatch.delenv("WAVEJAX_XLA_DEFAULTS", raising=False)
    monkeypatch.setenv("XLA_FLAGS", "--xla_force_host_platform_device_count=2")
    assert xla_setup.prefer_older_cpu_emitters()
    assert os.environ["XLA_FLAGS"] == "--xla_force_host_platform_device_count=2 " + FAST
    assert xla_setup.prefer_older_cpu_emitters()  # already there: not added twice
    assert os.environ["XLA_FLAGS"].count(FAST) == 1
    monkeypatch.setenv("XLA_FLAGS", "--xla_cpu_use_fusion_emitters=true")  # the user's choice
    assert not xla_setup.prefer_older_cpu_emitters()
    assert os.environ["XLA_FLAGS"] == "--xla_cpu_use_fusion_emitters=true"
    monkeypatch.setenv("XLA_FLAGS", "")
    monkeypatch.setenv("WAVEJAX_XLA_DEFAULTS", "1")
    assert not xla_setup.prefer_older_cpu_emitters() and os.environ["XLA_FLAGS"] == ""
    monkeypatch.delenv("WAVEJAX_XLA_DEFAULTS")
    monkeypatch.setattr(xla_setup, "_backends_started", lambda: True)  # too late to change
    assert not xla_setup.prefer_older_cpu_emitters() and os.environ["XLA_FLAGS"] == ""
    monkeypatch.setattr(xla_setup, "_backends_started", lambda: False)
    monkeypatch.setattr(xla_setup, "flag_known", lambda flag=FAST: False)  # an XLA without it
    assert not xla_setup.prefer_older_cpu_emitters() and os.environ["XLA_FLAGS"] == ""


def test_flag_known_tells_a_flag_xla_aborts_on(monkeypatch):
    """An unknown flag makes XLA abort the process: the probe says no (and remembers)."""
    monkeypatch.delenv("WAVEJAX_XLA_FLAG_KNOWN", raising=False)
    bogus = "--xla_wavejax_no_such_flag=1"
    assert not xla_setup.flag_known(bogus)
    assert bogus + "=0" in os.environ["WAVEJAX_XLA_FLAG_KNOWN"]
    assert not xla_setup.flag_known(bogus)  # from the cache


def test_cli_run_older_cpu_emitters_is_opt_in(monkeypatch, tmp_path):
    """``wavejax run`` leaves XLA's flags alone unless given ``--older-cpu-emitters`` (the flag
    is set before the scenario is read, so a missing file still shows it)."""
    from wavejax import cli

    monkeypatch.setattr(xla_setup, "_backends_started", lambda: False)
    monkeypatch.setattr(xla_setup, "flag_known", lambda flag=FAST: True)
    monkeypatch.delenv("WAVEJAX_XLA_DEFAULTS", raising=False)
    missing = str(tmp_path / "missing.yaml")
    monkeypatch.setenv("XLA_FLAGS", "")
    assert cli.main(["run", missing, "--no-progress"]) == 2
    assert os.environ["XLA_FLAGS"] == ""
    assert cli.main(["run", missing, "--no-progress", "--older-cpu-emitters"]) == 2
    assert os.environ["XLA_FLAGS"] == FAST

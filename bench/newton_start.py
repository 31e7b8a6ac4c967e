"""The exact mode's accuracy against the fixed-point rounds before its first Newton step.

    python bench/newton_start.py [--points M]

``waves._NEWTON_START_ROUNDS`` (2) fixed-point rounds start Newton's iteration. For 2, 1 and 0
rounds and 1 or 2 Newton steps, prints the height, normal and ∂h/∂t errors of the float32
sampler (analytic normals, layers as an argument) against the float64 exact surface, on the
points of ``bench/run.py --accuracy`` (r ≤ 300 m, t ∈ [0, 100] s, the work unit's sea).
"""

from __future__ import annotations

import argparse
import os
import sys

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import run as R  # noqa: E402

from wavejax import waves  # noqa: E402


def main(argv=None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--points", type=int, default=131072)
    a = ap.parse_args(argv)
    layers, xz, t, _ = R.accuracy_setup(a.points, jnp.float32)
    xz, t = np.asarray(xz), np.asarray(t)
    h_ref, n_ref, v_ref = R.exact_surface(layers, xz.astype(float), t.astype(float))
    default, rows = waves._NEWTON_START_ROUNDS, []
    try:
        for start in (2, 1, 0):
            waves._NEWTON_START_ROUNDS = start  # read when traced
            for steps in (1, 2):
                cfg = waves.SamplingConfig(height_mode=waves.HEIGHT_EXACT, exact_iterations=steps,
                                           normal_mode=waves.NORMAL_ANALYTIC)
                s = jax.jit(lambda ly, p, tt, cfg=cfg: waves.sample(ly, p, tt, cfg, 0.02))(
                    layers, xz, t)
                nn = np.asarray(s.normal, float)
                cosang = np.sum(nn * n_ref, -1) / np.linalg.norm(nn, axis=-1)
                row = {"rounds_before_newton": start, "newton_steps": steps,
                       "height_err_max_m": float(np.max(np.abs(np.asarray(s.height) - h_ref))),
                       "normal_err_max_deg": float(np.max(np.degrees(np.arccos(
                           np.clip(cosang, -1, 1))))),
                       "vvel_err_max_mps": float(np.max(np.abs(
                           np.asarray(s.vertical_velocity) - v_ref)))}
                rows.append(row)
                print(f"{start} rounds, {steps} Newton: height {row['height_err_max_m']:.3g} m, "
                      f"normal {row['normal_err_max_deg']:.3g}°, "
                      f"dh/dt {row['vvel_err_max_mps']:.3g} m/s", flush=True)
    finally:
        waves._NEWTON_START_ROUNDS = default
    return rows


if __name__ == "__main__":
    main()

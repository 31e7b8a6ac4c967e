"""The exact mode's accuracy against the fixed-point rounds before its first step.

    python bench/newton_start.py [--points M]

On a directional sea the exact mode takes ``waves._CHEBYSHEV_START_ROUNDS`` (1) fixed-point
rounds, then Chebyshev steps (third order); where a radial layer is active,
``waves._NEWTON_START_ROUNDS`` (2), then Newton steps. This sweeps the directional start (2, 1
and 0 rounds) for 1 and 2 steps, and, for comparison, session 9's form (Newton steps from 2, 1 or
0 rounds, ``bench/ab_exact_step.step_form``). It prints the height, normal and
∂h/∂t errors of the float32 sampler (analytic normals, layers as an argument) against the
float64 exact surface, on the points of ``bench/run.py --accuracy`` (r ≤ 300 m,
t ∈ [0, 100] s, the work unit's sea, which is directional).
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
from ab_exact_step import step_form  # noqa: E402

from wavejax import waves  # noqa: E402


def main(argv=None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--points", type=int, default=131072)
    a = ap.parse_args(argv)
    layers, xz, t, _ = R.accuracy_setup(a.points, jnp.float32)
    xz, t = np.asarray(xz), np.asarray(t)
    h_ref, n_ref, v_ref = R.exact_surface(layers, xz.astype(float), t.astype(float))
    rows = []
    for form in ("chebyshev", "newton"):
        for start in (2, 1, 0):
            for steps in (1, 2):
                cfg = waves.SamplingConfig(
                    height_mode=waves.HEIGHT_EXACT,
                    exact_iterations=steps,
                    normal_mode=waves.NORMAL_ANALYTIC,
                )
                with step_form(form, start):
                    s = jax.jit(lambda ly, p, tt, cfg=cfg: waves.sample(ly, p, tt, cfg, 0.02))(
                        layers, xz, t
                    )
                nn = np.asarray(s.normal, float)
                cosang = np.sum(nn * n_ref, -1) / np.linalg.norm(nn, axis=-1)
                row = {
                    "step": form,
                    "rounds_before_first_step": start,
                    "steps": steps,
                    "height_err_max_m": float(np.max(np.abs(np.asarray(s.height) - h_ref))),
                    "normal_err_max_deg": float(
                        np.max(np.degrees(np.arccos(np.clip(cosang, -1, 1))))
                    ),
                    "vvel_err_max_mps": float(
                        np.max(np.abs(np.asarray(s.vertical_velocity) - v_ref))
                    ),
                }
                rows.append(row)
                print(
                    f"{form:9s} {start} rounds, {steps} steps: height "
                    f"{row['height_err_max_m']:.3g} m, normal {row['normal_err_max_deg']:.3g}°, "
                    f"dh/dt {row['vvel_err_max_mps']:.3g} m/s",
                    flush=True,
                )
    return rows


if __name__ == "__main__":
    main()

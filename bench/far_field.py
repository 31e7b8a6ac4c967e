"""The float32 sampler's height error far from the origin (docs/waves.md, "Far from the origin").

    python bench/far_field.py [--points 20000] [--radii 10000 100000 400000] [--no-record]

Points uniform in discs of the given radii (m) about the origin, times in [0, 100] s, the
reference layers with a drifting offset (as ``tests/test_waves.py``'s far-field test); jitted
``waves.height`` in float32 against the same float32 numbers (points, times and layers) sampled
in float64 (``jax.enable_x64``), for 0 and 4 fixed-point rounds. Prints the max and the 99.9th
percentile of |h32 − h64| (m); rows go to ``bench/results/far_field.jsonl``.
"""

from __future__ import annotations

import argparse
import os
import sys

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import harness  # noqa: E402

from wavejax import waves  # noqa: E402


def float32_layers():
    prof = waves.make_profile(
        waves.REFERENCE_LAYERS, position_offset=(123.4, -56.7), offset_velocity=(0.7, -0.3)
    )
    return jax.tree_util.tree_map(np.asarray, waves.effective_layers(prof))


def as_float64(lay):
    """The same float32 numbers as float64 arrays (call under ``jax.enable_x64``)."""
    return jax.tree_util.tree_map(
        lambda x: (
            jnp.asarray(x, jnp.float64) if np.issubdtype(x.dtype, np.floating) else jnp.asarray(x)
        ),
        lay,
    )


def main(argv=None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=20_000)
    ap.add_argument("--radii", type=float, nargs="+", default=[10_000.0, 100_000.0, 400_000.0])
    ap.add_argument("--no-record", action="store_true")
    a = ap.parse_args(argv)
    rng = np.random.default_rng(0)
    lay32 = float32_layers()
    rows = []
    print(f"{'radius_m':>10s} {'rounds':>6s} {'max_err_m':>10s} {'p999_err_m':>10s}")
    for radius in a.radii:
        r = radius * np.sqrt(rng.uniform(0, 1, a.points))
        th = rng.uniform(0, 2 * np.pi, a.points)
        xz = np.stack([r * np.sin(th), r * np.cos(th)], -1).astype(np.float32)
        t = rng.uniform(0.0, 100.0, a.points).astype(np.float32)
        for rounds in (0, 4):
            cfg = waves.SamplingConfig(height_iterations=rounds)
            h32 = np.asarray(
                jax.jit(lambda ly, p, tt, cfg=cfg: waves.height(ly, p, tt, cfg))(lay32, xz, t),
                np.float64,
            )
            with jax.enable_x64(True):
                h64 = np.asarray(
                    waves.height(
                        as_float64(lay32), xz.astype(np.float64), t.astype(np.float64), cfg
                    )
                )
            err = np.abs(h32 - h64)
            row = {
                "bench": "far_field",
                "radius_m": radius,
                "rounds": rounds,
                "points": a.points,
                "max_err_m": float(err.max()),
                "p999_err_m": float(np.quantile(err, 0.999)),
                **harness.environment(),
            }
            rows.append(row)
            print(
                f"{radius:10.0f} {rounds:6d} {row['max_err_m']:10.2e} {row['p999_err_m']:10.2e}",
                flush=True,
            )
            if not a.no_record:
                harness.record("far_field", row)
    return rows


if __name__ == "__main__":
    main()

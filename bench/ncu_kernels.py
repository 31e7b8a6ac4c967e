"""The sampler's two GPU kernels, launched once each for Nsight Compute (issue 8's equal accuracy).

    ncu -k regex:_kernel --section LaunchStats --section Occupancy --section WarpStateStats \
        python bench/ncu_kernels.py [--points M]

Compiles ``waves.sample`` with ``gpu_kernel: auto`` for the bar's finite differences
(``fd(δ=0.005)/iter5``) and the extrapolated exact mode (``analytic/exact1x``), warms each up,
then calls each once more, so that a profiler started with ``--launch-skip``/``--launch-count``
(or a kernel-name filter) sees one launch of each at ``M`` points. Prints the two wall times of
that last call; the profiler's report is the point (registers a thread, occupancy, stalls).
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from ab_gpu_kernel import MODES  # noqa: E402

from wavejax import waves  # noqa: E402


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=1 << 23)
    ap.add_argument("--modes", nargs="*", default=["fd(δ=0.005)/iter5", "analytic/exact1x"])
    a = ap.parse_args(argv)
    lay = waves.effective_layers(waves.reference_profile())
    rng = np.random.default_rng(1)
    xz = jnp.asarray(rng.uniform(-300, 300, (a.points, 2)), jnp.float32)
    t = jnp.asarray(37.3, jnp.float32)
    fns = {}
    for name in a.modes:
        cfg = waves.SamplingConfig(**MODES[name], gpu_kernel="auto")
        f = jax.jit(lambda ly, p, tt, cfg=cfg: waves.sample(ly, p, tt, cfg, 0.02))
        jax.block_until_ready(f(lay, xz, t))  # compile and warm up
        fns[name] = f
    for name, f in fns.items():
        t0 = time.perf_counter()
        jax.block_until_ready(f(lay, xz, t))
        print(f"{name}: {1e3 * (time.perf_counter() - t0):.3f} ms (one call, wall)", flush=True)


if __name__ == "__main__":
    main()

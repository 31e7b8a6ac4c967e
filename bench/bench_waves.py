"""Height queries per second of ``wavejax.waves.height`` on this machine (issue 2).

For 0, 2 and 4 fixed-point rounds (and the ``exact`` Newton mode) at 10^3 … 10^6 points, float32,
reference profile, jitted: steady-state queries per second (compile excluded, warm-up discarded,
median of ≥ 5) and the compile time. A table on screen and one JSON line per measurement in
``bench/results/waves.jsonl``.

    python bench/bench_waves.py [--sizes 1000 10000 100000 1000000] [--repeats 5]
"""

from __future__ import annotations

import argparse
import os
import sys

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, os.path.dirname(__file__))
import harness  # noqa: E402

from wavejax import waves  # noqa: E402


def main(argv=None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[1_000, 10_000, 100_000, 1_000_000])
    ap.add_argument("--iterations", type=int, nargs="+", default=[0, 2, 4])
    ap.add_argument("--no-exact", action="store_true", help="leave out the exact mode")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--no-record", action="store_true")
    a = ap.parse_args(argv)

    def f32(x):
        return (
            jnp.asarray(x, jnp.float32) if jnp.issubdtype(jnp.asarray(x).dtype, jnp.floating) else x
        )

    layers = jax.tree_util.tree_map(f32, waves.effective_layers(waves.reference_profile()))
    modes = [(f"iterate {i}", waves.SamplingConfig(height_iterations=i)) for i in a.iterations]
    if not a.no_exact:
        modes.append(("exact", waves.SamplingConfig(height_mode=waves.HEIGHT_EXACT)))
    rng = np.random.default_rng(0)
    rows = []
    for n in a.sizes:
        xz = jnp.asarray(rng.uniform(-500, 500, (n, 2)), jnp.float32)
        t = jnp.float32(12.5)
        for name, cfg in modes:
            compiled, compile_s = harness.compile_fn(
                lambda ly, p, tt, cfg=cfg: waves.height(ly, p, tt, cfg), layers, xz, t
            )
            tm = harness.time_compiled(compiled, layers, xz, t, repeats=a.repeats)
            row = {
                "bench": "waves_height",
                "mode": name,
                "points": n,
                "dtype": "float32",
                **tm,
                "queries_per_s": n / tm["median_s"],
                "compile_s": compile_s,
                "loadavg": list(os.getloadavg()),
            }
            rows.append(row)
            if not a.no_record:
                harness.record("waves", row)
            print(
                f"{name:>10}  {n:>9,d} points  {n / tm['median_s']:.3e} queries/s  "
                f"compile {compile_s:.2f} s",
                flush=True,
            )
    print()
    harness.print_table(rows, ["mode", "points", "queries_per_s", "median_s", "compile_s"])
    print(f"device: {jax.devices()[0].device_kind}, load average {os.getloadavg()[0]:.1f}")
    return rows


if __name__ == "__main__":
    main()

"""``fleet.rollout`` (a scan of k steps) against ``fleet.rollout_upto`` (``wavejax run``'s chunk:
a while loop with the step count as an argument), in one process.

    python bench/ab_rollout_upto.py [--variant work_unit] [--sizes 1000 1000000] [--steps 100]
                                    [--repeats 5]

For each fleet size: both programs compiled for ``--steps`` steps with the CLI's outputs, then
timed (median and best of ``--repeats`` calls after a warm-up, ``block_until_ready``). On a GPU a
while loop whose trip count is not known at compile time could cost a host round trip a step;
this measures whether it does. Prints boat-steps per second of each and their ratio.
"""

from __future__ import annotations

import argparse
import os
import sys

import jax
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import harness  # noqa: E402
from run import build_fleet  # noqa: E402

from wavejax import cli, fleet  # noqa: E402


def main(argv=None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--variant", default="work_unit")
    ap.add_argument("--sizes", type=int, nargs="+", default=[1000])
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--repeats", type=int, default=5)
    a = ap.parse_args(argv)
    keys = cli.TRAJECTORY_KEYS + ("time",)
    k = a.steps
    rows = []
    for n in a.sizes:
        config, params, state, _ = build_fleet(a.variant, n)
        # the count is an argument, as in wavejax run (a constant would give XLA the trip count)
        forms = {
            "scan": lambda p, s, m, c=config: fleet.rollout(c, p, s, k, outputs=keys),
            "upto": lambda p, s, m, c=config: fleet.rollout_upto(c, p, s, k, m, outputs=keys),
        }
        count = np.int32(k)
        for name, fn in forms.items():
            compiled, comp_s = harness.compile_fn(fn, params, state, count)
            tm = harness.time_compiled(compiled, params, state, count, repeats=a.repeats)
            row = {"form": name, "boats": n, "steps": k, "compile_s": comp_s, **tm}
            row["boat_steps_per_s"] = n * k / tm["median_s"]
            rows.append(row)
            print(
                f"{jax.devices()[0].device_kind} {a.variant} N={n} {name}: "
                f"{row['boat_steps_per_s']:.4g} boat-steps/s (median of {tm['repeats']}, best "
                f"{n * k / tm['min_s']:.4g}), compile {comp_s:.1f} s",
                flush=True,
            )
        s, u = rows[-2], rows[-1]
        print(f"  upto / scan at N={n}: {u['boat_steps_per_s'] / s['boat_steps_per_s']:.3f}")
    return rows


if __name__ == "__main__":
    main()

"""The sampler's fixed cost a call on the CPU, and why it weighs on two threads.

    python bench/cpu_fixed_cost.py [--sizes 1024 32768 262144] [--repeats 15] [--rounds 3]
                                   [--no-probe] [--no-record]

Part 1: ``waves.sample`` of the equal-accuracy pair (``analytic/exact1`` and
``fd(δ=0.005)/iter5``) at each size, one time for all points (as in a fleet step), the layers an
argument; the best of ``--rounds`` × ``--repeats`` calls. A straight line through the two largest
sizes splits a call into a cost a point and a fixed cost; the table gives both and the ratio
with and without the fixed part.

Part 2 (the probe): XLA:CPU itself. One ``sin`` stage on an array, and 4 and 8 of them each
stored by a ``lax.cond`` (as ``waves._keep`` stores a pass), so every stage is a fusion of its
own: the time a stage at each size shows whether XLA:CPU runs a fusion of that size on more
than one thread (compare ``XLA_FLAGS=--xla_cpu_multi_thread_eigen=false taskset -c 1``).

Rows go to ``bench/results/fixed_cost_<platform>.jsonl``.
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

MODES = {
    "analytic/exact1": dict(height_mode=1, normal_mode=1, exact_iterations=1),
    "fd(δ=0.005)/iter5": dict(
        height_mode=0, height_iterations=5, normal_mode=0, normal_sample_offset=0.005
    ),
}


def best_call_s(compiled, args, repeats: int, rounds: int) -> float:
    """The fastest of ``rounds`` × ``repeats`` calls (s), after a warm-up."""
    for _ in range(3):
        jax.block_until_ready(compiled(*args))
    best = np.inf
    for _ in range(rounds):
        best = min(best, harness.time_compiled(compiled, *args, repeats=repeats, warmup=0)["min_s"])
    return float(best)


def sampler_rows(sizes, repeats: int, rounds: int) -> list[dict]:
    lay = waves.effective_layers(waves.reference_profile())
    t = jnp.asarray(37.3, jnp.float32)
    rng = np.random.default_rng(1)
    rows = []
    for n in sizes:
        xz = jnp.asarray(rng.uniform(-300, 300, (n, 2)), jnp.float32)
        for name, kw in MODES.items():
            cfg = waves.SamplingConfig(**kw)
            compiled, _ = harness.compile_fn(
                lambda ly, p, tt, cfg=cfg: waves.sample(ly, p, tt, cfg, 0.02), lay, xz, t
            )
            s = best_call_s(compiled, (lay, xz, t), repeats, rounds)
            rows.append(
                {
                    "bench": "fixed_cost",
                    "part": "sampler",
                    "mode": name,
                    "points": n,
                    "call_s": s,
                    "ns_per_point": 1e9 * s / n,
                }
            )
            print(
                f"{name:18s} {n:8d} points  {1e6 * s:9.1f} us a call  "
                f"{1e9 * s / n:7.2f} ns a point",
                flush=True,
            )
    return rows


def fit(rows: list[dict]) -> dict:
    """Per mode: the line through its two largest sizes (s a point, fixed s a call)."""
    out = {}
    for name in MODES:
        pts = sorted((r["points"], r["call_s"]) for r in rows if r["mode"] == name)
        if len(pts) < 2:
            continue
        (n0, s0), (n1, s1) = pts[-2], pts[-1]
        per = (s1 - s0) / (n1 - n0)
        out[name] = {"per_point_s": per, "fixed_s": s0 - per * n0, "at": n0, "call_s": s0}
    return out


def probe_rows(sizes, repeats: int, rounds: int) -> list[dict]:
    def stages(x, k):
        if k == 0:
            return jnp.sin(x) * 2.0 + 1.0
        keep = x[0] > -1e30  # true, known only at run time: the cond stays
        for _ in range(k):
            x = jax.lax.cond(keep, lambda v: jnp.sin(v) * 1.0001 + 0.5, lambda v: v, x)
        return x

    rows = []
    for n in sizes:
        x = jnp.ones((n,), jnp.float32)
        per = {}
        for k in (0, 4, 8):
            compiled, _ = harness.compile_fn(lambda v, k=k: stages(v, k), x)
            per[k] = best_call_s(compiled, (x,), 10 * repeats, rounds)
        stage = (per[8] - per[4]) / 4
        rows.append(
            {
                "bench": "fixed_cost",
                "part": "probe",
                "points": n,
                "one_s": per[0],
                "four_s": per[4],
                "eight_s": per[8],
                "stage_s": stage,
            }
        )
        print(
            f"probe {n:8d} elements: one fusion {1e6 * per[0]:8.1f} us, 4 stored "
            f"{1e6 * per[4]:8.1f}, 8 stored {1e6 * per[8]:8.1f}: {1e6 * stage:7.1f} us a stage",
            flush=True,
        )
    return rows


def main(argv=None) -> list[dict]:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--sizes", type=int, nargs="+", default=[1024, 32768, 262144])
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--no-probe", action="store_true")
    ap.add_argument("--no-record", action="store_true")
    a = ap.parse_args(argv)
    env = harness.environment()
    print(
        f"device {env['device_kind']}, jax {env['jax']}, XLA_FLAGS={env['xla_flags']!r}, "
        f"load average {env.get('loadavg')}"
    )
    rows = sampler_rows(a.sizes, a.repeats, a.rounds)
    harness.print_table(rows, ["mode", "points", "call_s", "ns_per_point"])
    lines = fit(rows)
    ex, fd = lines.get("analytic/exact1"), lines.get("fd(δ=0.005)/iter5")
    for name, ln in lines.items():
        print(
            f"{name:18s} {1e9 * ln['per_point_s']:7.2f} ns a point + {1e6 * ln['fixed_s']:7.1f} "
            f"us a call (fixed {100 * ln['fixed_s'] / ln['call_s']:4.1f} % at {ln['at']} points)"
        )
    if ex and fd:
        n = ex["at"]
        print(
            f"fd / exact1 at {n} points: {fd['call_s'] / ex['call_s']:.2f}x as measured, "
            f"{fd['per_point_s'] / ex['per_point_s']:.2f}x without the fixed costs"
        )
        rows.append({"bench": "fixed_cost", "part": "fit", "points": n, "lines": lines})
    if not a.no_probe:
        rows += probe_rows(a.sizes, a.repeats, a.rounds)
    if not a.no_record:
        for r in rows:
            harness.record(f"fixed_cost_{jax.devices()[0].platform}", r)
    return rows


if __name__ == "__main__":
    main()

"""Seconds per gradient step of ``wavejax tune`` for 1, 64 and 1,024 candidate boats (CPU).

The problem is the worked example's (``configs/tune/example.yaml``: top speed, turning circle,
resting draft; three free keys) with every lane cut to ``--steps`` steps (default 500), so one
gradient step simulates and differentiates 3 lanes x steps x candidates boat-steps. The
candidates ride on the fleet axis. Protocol (bench/harness.py): the gradient program is compiled
apart (``jit(...).lower(...).compile()``, its seconds reported), one warm-up call, then the median
of ``--repeats`` timed calls, each ending with ``block_until_ready``. Also reported: XLA's
temporary-memory estimate of the compiled program, and (``--memory``) that estimate for a
1,000-step rollout's gradient with and without the checkpointed scan (compile only).

    python bench/bench_tune.py                    # 1, 64, 1024 candidates, 500 steps
    python bench/bench_tune.py --sizes 1 64 --repeats 3 --memory

Rows are appended to ``bench/results/tune.jsonl``.
"""

from __future__ import annotations

import argparse
import os
import sys

os.environ.setdefault("JAX_PLATFORMS", "cpu")
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from bench import harness  # noqa: E402
from wavejax import boats, tune  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
FREE = {
    "thrust_force": {"min": 2000, "max": 20000},
    "rudder_torque": {"min": 0.5, "max": 8.0},
    "buoyancy_force": {"min": 10.0, "max": 40.0},
}


def targets(steps: int, dt: float) -> list[tune.Target]:
    d = steps * dt
    return [
        tune.Target("top_speed", 14.0, options={"duration": d, "window": 2.0}),
        tune.Target("turning_radius", 16.0, options={"duration": d, "window": 4.0}),
        tune.Target("resting_draft", 0.4, options={"duration": d, "window": 2.0}),
    ]


def grad_program(problem: tune.Problem):
    structure = problem.structure

    def fn(u, data):
        return jax.value_and_grad(tune.objective, argnums=1, has_aux=True)(structure, u, data)

    return fn


def temp_bytes(compiled) -> int | None:
    try:
        ma = compiled.memory_analysis()
        return int(ma.temp_size_in_bytes)
    except Exception:  # noqa: BLE001 - not every backend reports it
        return None


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[1, 64, 1024])
    ap.add_argument("--steps", type=int, default=500)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--dtype", default="float32", choices=["float32", "float64"])
    ap.add_argument(
        "--memory",
        action="store_true",
        help="also compare a 1,000-step gradient's memory with/without checkpointing",
    )
    ap.add_argument("--memory-candidates", type=int, default=1024)
    args = ap.parse_args(argv)
    if args.dtype == "float64":
        jax.config.update("jax_enable_x64", True)
    fdt = jnp.float64 if args.dtype == "float64" else jnp.float32
    dt = 0.02
    st = boats.load_boat(os.path.join(ROOT, "configs", "boats", "npc.yaml"))
    rows = []
    for n in args.sizes:
        pb = tune.build_problem(
            st, FREE, targets(args.steps, dt), num_candidates=n, dt=dt, dtype=fdt
        )
        compiled, compile_s = harness.compile_fn(grad_program(pb), pb.u0, pb.data)
        t = harness.time_compiled(compiled, pb.u0, pb.data, repeats=args.repeats)
        lanes = len(pb.structure.lanes)
        bsteps = lanes * pb.structure.num_steps * n
        row = {
            "bench": "tune_grad_step",
            "candidates": n,
            "steps": args.steps,
            "lanes": lanes,
            "chunk": pb.structure.chunk,
            "dtype": args.dtype,
            "compile_s": compile_s,
            "s_per_grad_step": t["median_s"],
            "min_s": t["min_s"],
            "repeats": t["repeats"],
            "boat_steps_per_grad_step": bsteps,
            "us_per_boat_step": 1e6 * t["median_s"] / bsteps,
            "temp_bytes": temp_bytes(compiled),
            "peak_device_bytes": harness.peak_memory_bytes(),
            "load_avg_1m": os.getloadavg()[0],
            "step_fn": "tune.tune_step" if tune.LEAN_STEP else "fleet.step",
        }
        rows.append(row)
        harness.record("tune", row)
        print(
            f"{n} candidates: {t['median_s']:.3f} s per gradient step (compile {compile_s:.1f} s)",
            flush=True,
        )
    harness.print_table(
        rows,
        [
            "candidates",
            "steps",
            "lanes",
            "compile_s",
            "s_per_grad_step",
            "us_per_boat_step",
            "temp_bytes",
        ],
    )
    if args.memory:
        mem = []
        n = args.memory_candidates
        for chunk in (None, -1):
            pb = tune.build_problem(
                st, FREE, targets(1000, dt), num_candidates=n, dt=dt, dtype=fdt, chunk=chunk
            )
            compiled, compile_s = harness.compile_fn(grad_program(pb), pb.u0, pb.data)
            row = {
                "bench": "tune_grad_memory",
                "candidates": n,
                "steps": 1000,
                "checkpointed": chunk is None,
                "chunk": pb.structure.chunk,
                "dtype": args.dtype,
                "compile_s": compile_s,
                "temp_bytes": temp_bytes(compiled),
            }
            mem.append(row)
            harness.record("tune", row)
            print(
                f"1000-step gradient, {n} candidates, checkpointed={chunk is None}: "
                f"{row['temp_bytes']} temp bytes",
                flush=True,
            )
        harness.print_table(
            mem, ["candidates", "steps", "checkpointed", "chunk", "temp_bytes", "compile_s"]
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())

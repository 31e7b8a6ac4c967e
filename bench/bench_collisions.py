"""Benchmark of the collision step (``collisions.resolve``) at 1,000 / 10,000 / 100,000 boats.

Protocol: the fleet is a uniform random scatter of default hulls (2 × 1 × 4 m) at a fixed density
(one boat per ``--area`` m², random yaw and velocity) with 16 static obstacles; one call is one
collision step (``max_collision_iterations`` passes, each a broad phase plus the narrow phase and
the obstacle pass). Compilation is timed apart (``jit(...).lower(...).compile()``), every run is
``block_until_ready``-ed, a warm-up run is discarded and the median of ``--repeats`` runs is
reported, with the process CPU time of the same runs (``cpu ms``: on a shared machine the wall
time depends on the load, printed too; XLA:CPU uses the cores it gets, so cpu ms can exceed the
wall time). Results are printed as a table and appended as JSON lines to
``bench/results/collisions.jsonl``.

    JAX_PLATFORMS=cpu python bench/bench_collisions.py [--sizes 1000 10000 100000]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from wavejax import collisions as C
from wavejax import math as wm
from wavejax import shapes as S
from wavejax import struct
from wavejax.body import BodyState

RESULTS = Path(__file__).parent / "results" / "collisions.jsonl"


def make_fleet(n: int, area_per_boat: float, seed: int = 0):
    rng = np.random.default_rng(seed)
    side = float(np.sqrt(n * area_per_boat))
    pos = np.c_[rng.uniform(0, side, n), rng.normal(0, 0.2, n), rng.uniform(0, side, n)]
    yaw = rng.uniform(0, 2 * np.pi, n)
    rot = np.stack([np.cos(yaw / 2), np.zeros(n), np.sin(yaw / 2), np.zeros(n)], -1)
    vel = np.c_[rng.normal(0, 3, n), np.zeros(n), rng.normal(0, 3, n)]
    bodies = struct.to_arrays(
        BodyState(position=pos, rotation=rot, velocity=vel, angular_velocity=np.zeros((n, 3))),
        jnp.float32,
    )
    half = jnp.broadcast_to(jnp.asarray([1.0, 0.5, 2.0], jnp.float32), (n, 3))
    mass = jnp.asarray(rng.uniform(500, 2000, n), jnp.float32)
    items = []
    for _ in range(8):
        items.append(
            {
                "shape": "sphere",
                "center": [rng.uniform(0, side), 0, rng.uniform(0, side)],
                "radius": rng.uniform(3, 10),
            }
        )
    for _ in range(4):
        q = np.asarray(wm.quat_from_yaw(jnp.asarray(rng.uniform(0, 6.28))), np.float64)
        items.append(
            {
                "shape": "box",
                "center": [rng.uniform(0, side), 0, rng.uniform(0, side)],
                "half_extents": [rng.uniform(2, 20), 3.0, rng.uniform(2, 20)],
                "rotation": q,
            }
        )
    for _ in range(4):
        a = np.array([rng.uniform(0, side), 0, rng.uniform(0, side)])
        items.append(
            {
                "shape": "capsule",
                "a": a,
                "b": a + [rng.uniform(-20, 20), 0, rng.uniform(-20, 20)],
                "radius": rng.uniform(1, 4),
            }
        )
    return bodies, half, mass, S.make_shapes(items), side


def bench_one(n, grid, params, area, repeats):
    bodies, half, mass, obs, side = make_fleet(n, area)
    com = jnp.zeros((n, 3), jnp.float32)
    fn = jax.jit(C.resolve, static_argnums=6)
    t0 = time.perf_counter()
    compiled = fn.lower(bodies, half, mass, com, obs, params, grid).compile()
    compile_s = time.perf_counter() - t0
    out = compiled(bodies, half, mass, com, obs, params)  # warm-up (discarded)
    jax.block_until_ready(out)
    times, cpu = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        out = compiled(bodies, half, mass, com, obs, params)
        jax.block_until_ready(out)
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    stats = jax.tree_util.tree_map(int, out[1])
    return dict(
        compile_s=compile_s,
        times_s=times,
        median_s=statistics.median(times),
        cpu_times_s=cpu,
        median_cpu_s=statistics.median(cpu),
        load_average=os.getloadavg()[0],
        side_m=side,
        contacts=stats.contacts,
        overflow=stats.overflow,
        oversize=stats.oversize,
    )


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[1000, 10000, 100000])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--area", type=float, default=400.0, help="m² of sea per boat")
    ap.add_argument("--iterations", type=int, default=4)
    ap.add_argument("--cell-size", type=float, default=5.0)
    ap.add_argument("--cell-capacity", type=int, default=8)
    ap.add_argument("--max-neighbors", type=int, default=8)
    ap.add_argument(
        "--all-pairs-max",
        type=int,
        default=1000,
        help="also time the all-pairs broad phase up to this fleet size",
    )
    ap.add_argument("--out", type=Path, default=RESULTS)
    args = ap.parse_args()

    params = struct.to_arrays(
        C.CollisionParams(max_collision_iterations=args.iterations), jnp.float32
    )
    dev = jax.devices()[0]
    rows = []
    for n in args.sizes:
        for method in ("grid", "all_pairs"):
            if method == "all_pairs" and n > args.all_pairs_max:
                continue
            grid = C.BroadPhaseConfig(
                cell_size=args.cell_size,
                cell_capacity=args.cell_capacity,
                max_neighbors=args.max_neighbors,
                method=method,
            )
            r = bench_one(n, grid, params, args.area, args.repeats)
            rec = dict(
                bench="collisions",
                time=time.strftime("%Y-%m-%dT%H:%M:%S"),
                device=dev.platform,
                device_kind=dev.device_kind,
                cpu_count=os.cpu_count(),
                host=platform.node(),
                jax=jax.__version__,
                dtype="float32",
                boats=n,
                method=method,
                iterations=args.iterations,
                cell_size=args.cell_size,
                cell_capacity=args.cell_capacity,
                max_neighbors=args.max_neighbors,
                area_per_boat=args.area,
                obstacles=16,
                repeats=args.repeats,
                **r,
            )
            rows.append(rec)
            args.out.parent.mkdir(parents=True, exist_ok=True)
            with open(args.out, "a") as f:
                f.write(json.dumps(rec) + "\n")
            print(f"  done {n} {method}: median {r['median_s'] * 1e3:.1f} ms", flush=True)

    print(
        f"\ncollision step on {dev.platform} ({dev.device_kind}), float32, "
        f"{args.iterations} passes, cell {args.cell_size} m, capacity {args.cell_capacity}, "
        f"neighbours {args.max_neighbors}, {args.area:g} m²/boat, median of {args.repeats}"
    )
    print(
        f"{'boats':>8} {'method':>9} {'compile s':>10} {'median ms':>10} {'µs/boat':>8} "
        f"{'cpu ms':>9} {'contacts':>9} {'overflow':>9} {'load':>5}"
    )
    for r in rows:
        print(
            f"{r['boats']:>8} {r['method']:>9} {r['compile_s']:>10.2f} "
            f"{r['median_s'] * 1e3:>10.1f} {r['median_s'] / r['boats'] * 1e6:>8.2f} "
            f"{r['median_cpu_s'] * 1e3:>9.1f} {r['contacts']:>9} {r['overflow']:>9} "
            f"{r['load_average']:>5.1f}"
        )


if __name__ == "__main__":
    main()

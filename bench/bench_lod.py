"""The LOD speed-up (issue 6, SPEC §11): a fleet with 90 % of its boats in the cheap tiers against
the same fleet all in full physics.

    python bench/bench_lod.py [--boats 100000] [--steps 10] [--repeats 5] [--capacity 0.11]
                              [--profile] [--no-record]

The fleet: the work unit's boat and sea (``bench/work_unit.yaml``: 8 probes, 3 fixed-point
rounds, finite-difference normals and water velocity, the whole wave-push pipeline, NPC drivers
on a route), N boats; 10 % spawned within 80 m of the LOD reference boat (boat 0, at the origin),
90 % in a disk of radius 1 km 2 km away (beyond the second LOD distance: the single-point tier).
LOD distances [100, 250] m, hysteresis 10 m, tiers set from the spawn distances.

Configurations, each the same boats and the same initial state:

- ``full``: no LOD, every boat runs dynamics, WaterForces and the manual applier;
- ``lod_masked``: LOD on, ``lod_capacity`` 0 (every boat computes full physics and the cheap
  path; a select keeps one): the masked first version, shown for reference (``--masked``);
- ``lod``: LOD on with ``lod_capacity`` = ``--capacity`` · N (the full-physics boats are compacted
  into that static buffer, WaterForces runs on the buffer only; boats beyond it would be counted in
  ``lod_overflow``, which must stay 0 here).

Protocol (``bench/harness.py``): a K-step ``rollout`` is jitted and compiled apart (the compile
time), one warm-up call is discarded, then the median of ``--repeats`` (≥ 5) calls, each ended by
``block_until_ready``, all from the same initial state; ``boat-steps/s = N · K / median``. The
process CPU time per call is recorded too (on a shared machine the wall time is partly the
scheduler's share). Memory per boat: XLA's ``memory_analysis`` (arguments + outputs + temporaries
− aliases) over N, and the state's own bytes per boat.

``--profile`` also traces the LOD step (``jax.profiler``) and splits its time by the step's named
scopes (drivers, physics, cheap_tiers, ...): where the LOD step's time goes.

One JSON line per configuration goes to ``bench/results/lod_<device>.jsonl``, with the speed-up.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
for _p in (str(HERE.parent), str(HERE)):
    if _p not in sys.path:
        sys.path.insert(0, _p)

WORK_UNIT = HERE / "work_unit.yaml"
NEAR_FRACTION = 0.10
NEAR_RADIUS = 80.0
FAR_CENTER = (2000.0, 0.0, 0.0)
FAR_RADIUS = 1000.0
LOD = {"reference": 0, "distances": [100.0, 250.0], "hysteresis": 10.0}
OUTPUTS = ("lod_overflow", "lod_tier")


def build(n: int, capacity: int, seed: int = 0, triangle_capacity: int = 0):
    """``(config, params, state)`` of the LOD fleet with ``n`` boats (LOD on, ``capacity``,
    ``triangle_capacity``).

    The scenario is loaded with one boat and its per-boat parameters tiled to N (every boat is the
    same type)."""
    import json

    import harness
    import numpy as np

    from wavejax import fleet, lod
    from wavejax.io import config as cfgio
    from wavejax.io import scenario

    data = json.loads(json.dumps(cfgio.read_yaml(str(WORK_UNIT))))
    data["lod"] = dict(LOD, capacity=int(capacity), triangle_capacity=int(triangle_capacity))
    config, params, state1, _ = scenario.load_data(data, str(WORK_UNIT), boats_override=1)
    rng = np.random.default_rng(seed)

    def disk(count, center, radius):
        r = radius * np.sqrt(rng.uniform(0, 1, count))
        th = rng.uniform(0, 2 * np.pi, count)
        c = np.asarray(center, float)
        return np.stack([c[0] + r * np.cos(th), np.full(count, c[1]), c[2] + r * np.sin(th)], -1)

    near = max(1, int(round(NEAR_FRACTION * n)))
    pos = np.concatenate(
        [disk(near, (0, 0, 0), NEAR_RADIUS), disk(n - near, FAR_CENTER, FAR_RADIUS)]
    )
    pos[0] = 0.0
    yaw = rng.uniform(-np.pi, np.pi, n)
    fdt = state1.body.position.dtype

    params, bodies = harness.tile_fleet(params, pos, yaw, fdt)
    d = np.linalg.norm(pos - pos[0], axis=-1)
    d1, d2 = LOD["distances"]
    tiers = np.where(
        d > d2, lod.SINGLE_POINT, np.where(d > d1, lod.TRIANGLE_SAMPLE, lod.FULL_PHYSICS)
    )
    state = fleet.init_state(
        config, params, bodies, state1.sea.reference, ring_size=state1.forces.ring_size, tiers=tiers
    )
    return config, params, state


def tree_bytes(tree) -> int:
    import jax

    return int(sum(getattr(x, "nbytes", 0) for x in jax.tree_util.tree_leaves(tree)))


def measure(name: str, config, params, state, steps: int, repeats: int) -> dict:
    import harness
    import numpy as np

    from wavejax import fleet

    n = int(state.tier.shape[0])

    def run(p, s):
        return fleet.rollout(config, p, s, steps, outputs=OUTPUTS)

    compiled, compile_s = harness.compile_fn(run, params, state)
    c0 = time.process_time()
    timing = harness.time_compiled(compiled, params, state, repeats=repeats, warmup=1)
    cpu = (time.process_time() - c0) / (timing["repeats"] + 1)
    final, outs = compiled(params, state)
    tiers = np.asarray(outs["lod_tier"])
    row = {
        "bench": "lod",
        "config": name,
        "n": n,
        "steps": steps,
        "lod": bool(config.lod),
        "lod_capacity": int(config.lod_capacity),
        "lod_triangle_capacity": int(config.lod_triangle_capacity),
        **timing,
        "cpu_s_per_call": cpu,
        "cores_busy": cpu / timing["median_s"],
        "boat_steps_per_s": n * steps / timing["median_s"],
        "boat_steps_per_cpu_s": n * steps / cpu,
        "compile_s": compile_s,
        "full_fraction": float(np.mean(tiers == 0)),
        "lod_overflow_max": int(np.max(np.asarray(outs["lod_overflow"]))),
        "finite": bool(np.all(np.isfinite(np.asarray(final.body.position)))),
        "state_bytes_per_boat": tree_bytes(state) / n,
    }
    try:
        ma = compiled.memory_analysis()
        xla = (
            ma.argument_size_in_bytes
            + ma.output_size_in_bytes
            + ma.temp_size_in_bytes
            - ma.alias_size_in_bytes
        )
        row["xla_bytes_per_boat"] = xla / n
        row["xla_temp_bytes"] = int(ma.temp_size_in_bytes)
    except Exception:  # noqa: BLE001 - not every backend reports it
        pass
    return row


def scope_profile(config, params, state, steps: int, trace_dir: str) -> list[dict]:
    """Where the fused LOD step's time goes: :func:`harness.trace_breakdown` of two rollout
    calls, by the named scopes of ``wavejax.fleet.step`` (commands, sea, drivers, lod, physics,
    applier, cheap_tiers, props). The shares are what to read."""
    import harness
    import jax

    from wavejax import fleet

    def run(p, s):
        return fleet.rollout(config, p, s, steps, outputs=OUTPUTS)

    compiled = jax.jit(run).lower(params, state).compile()
    tb = harness.trace_breakdown(compiled, (params, state), 2, trace_dir)
    all_us = tb["device_us"] or 1
    return [
        {"scope": k, "ms_per_step": v / 1e3 / (2 * steps), "share": v / all_us}
        for k, v in tb["scopes"].most_common()
    ]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--boats", type=int, default=100_000)
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument(
        "--capacity",
        type=float,
        default=0.11,
        help="lod_capacity as a fraction of N (10 %% of the boats are full physics)",
    )
    ap.add_argument(
        "--triangle-capacity",
        type=float,
        default=0.11,
        help="lod_triangle_capacity as a fraction of N (0: every boat computes the "
        "triangle target)",
    )
    ap.add_argument("--masked", action="store_true", help="also time lod_capacity 0")
    ap.add_argument(
        "--profile",
        action="store_true",
        help="also trace the LOD step and split its time by named scope",
    )
    ap.add_argument("--no-record", action="store_true")
    args = ap.parse_args(argv)
    os.environ.setdefault("JAX_PLATFORMS", "cpu")
    if args.repeats < 5:
        ap.error("--repeats must be at least 5 (the median of five or more)")

    import harness
    import jax

    n = args.boats
    cap = int(math.ceil(args.capacity * n))
    t0 = time.perf_counter()
    tri_cap = int(math.ceil(args.triangle_capacity * n))
    config, params, state = build(n, cap, triangle_capacity=tri_cap)
    jax.block_until_ready(state)
    build_s = time.perf_counter() - t0
    device = jax.devices()[0].platform
    load = [round(x, 2) for x in os.getloadavg()]
    print(f"built {n} boats in {build_s:.1f} s; load average {load}", flush=True)

    configs = [
        ("full", config.replace(lod=False, lod_capacity=0, lod_triangle_capacity=0)),
        ("lod", config),
    ]
    if args.masked:
        configs.insert(1, ("lod_masked", config.replace(lod_capacity=0, lod_triangle_capacity=0)))
    rows = []
    for name, cfg in configs:
        row = measure(name, cfg, params, state, args.steps, args.repeats)
        row["loadavg"] = [round(x, 2) for x in os.getloadavg()]
        rows.append(row)
        print(f"  {name}: {row['median_s']:.3f} s per {args.steps}-step call", flush=True)
    base = rows[0]
    for r in rows:
        r["speedup_vs_full"] = base["median_s"] / r["median_s"]
        r["cpu_speedup_vs_full"] = base["cpu_s_per_call"] / r["cpu_s_per_call"]
    harness.print_table(
        rows,
        [
            "config",
            "n",
            "lod_capacity",
            "lod_triangle_capacity",
            "full_fraction",
            "median_s",
            "boat_steps_per_s",
            "boat_steps_per_cpu_s",
            "speedup_vs_full",
            "cpu_speedup_vs_full",
            "compile_s",
            "xla_bytes_per_boat",
            "state_bytes_per_boat",
            "lod_overflow_max",
        ],
    )
    if not args.no_record:
        for r in rows:
            harness.record(f"lod_{device}", dict(r, build_s=build_s))
    if args.profile:
        import tempfile

        prows = scope_profile(
            configs[-1][1], params, state, args.steps, tempfile.mkdtemp(prefix="lod_")
        )
        harness.print_table(prows, ["scope", "ms_per_step", "share"])
        if not args.no_record:
            harness.record(
                f"lod_{device}",
                {
                    "bench": "lod_profile",
                    "config": "lod",
                    "n": n,
                    "steps": args.steps,
                    "lod_capacity": cap,
                    "loadavg": [round(x, 2) for x in os.getloadavg()],
                    "ms_per_step_by_scope": {p["scope"]: p["ms_per_step"] for p in prows},
                    "share_by_scope": {p["scope"]: round(p["share"], 4) for p in prows},
                },
            )
    ok = rows[-1]["lod_overflow_max"] == 0 and all(r["finite"] for r in rows)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())

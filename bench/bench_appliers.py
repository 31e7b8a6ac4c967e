"""Boat-steps per second of the full fleet step with each applier, with and without collisions.

The fleet is ``configs/scenarios/npc_fleet.yaml`` (NPC boats on three routes around a sphere, an
oriented box and a capsule, on the reference sea, a player boat with an input track) rescaled to
``--sizes`` boats with ``--boats``-style rescaling, with its LOD section removed so that every boat
is a full-physics boat in both appliers (the MJX applier steps every boat anyway), and with
``applier`` and ``collisions`` set per row:

- ``manual``: the semi-implicit Euler integrator; with collisions, overlap depenetration against
  the obstacles and the other boats (grid broad phase);
- ``dynamic``: MuJoCo MJX (``wavejax.mjx_applier``, default options: one MuJoCo step per fleet
  step, 10 Newton iterations); with collisions the three obstacles are MJX geoms (boat–obstacle
  contacts only: MJX boats do not collide with each other).

One call is a jitted ``fleet.rollout`` of ``--steps`` steps. Protocol (bench/harness.py):
compilation timed apart (``jit(...).lower(...).compile()``), ``block_until_ready``, one warm-up
call discarded, median of ``--repeats`` calls; boat-steps/s = boats × steps / median. The
process CPU time per call and the load average are recorded too (the development machine is
shared: the wall time depends on the load). Rows are printed as a table and appended as JSON
lines to ``bench/results/appliers.jsonl``.

XLA flags: ``--xla_cpu_multi_thread_eigen=false`` is added (LIBRARY-NOTES: vmapped ``mjx.step``
hung at random at N ≥ 4,096 on this CPU without it); it applies to every row alike. Here the
MJX rows at 10,000 boats still deadlocked on two cores with it (every XLA worker idle, the host
waiting in ``block_until_ready``); they were run pinned to one core (``taskset -c 0``), which the
rows record as ``cores_used``.

    JAX_PLATFORMS=cpu python bench/bench_appliers.py [--sizes 1000 10000] [--steps 10]
"""

from __future__ import annotations

import os
import sys

os.environ.setdefault("JAX_PLATFORMS", "cpu")
if "xla_cpu_multi_thread_eigen" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (
        os.environ.get("XLA_FLAGS", "") + " --xla_cpu_multi_thread_eigen=false"
    ).strip()

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402

import yaml  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
sys.path.insert(0, os.path.dirname(HERE))

import harness  # noqa: E402

from wavejax import fleet  # noqa: E402
from wavejax.io import scenario  # noqa: E402

CONFIGS = os.path.join(os.path.dirname(HERE), "configs")
BASE = os.path.join(CONFIGS, "scenarios", "npc_fleet.yaml")
COLUMNS = [
    "applier",
    "collisions",
    "boats",
    "steps",
    "load_s",
    "compile_s",
    "median_s",
    "boat_steps_per_s",
    "cpu_s",
    "load_avg",
]


def scenario_file(applier: str, collisions: bool, folder: str) -> str:
    """npc_fleet.yaml with absolute paths, no LOD, and the applier / collisions of the row."""
    with open(BASE) as fh:
        data = yaml.safe_load(fh)
    data["sea"]["profile"] = os.path.join(CONFIGS, data["sea"]["profile"])
    data["boat_types"] = {k: os.path.join(CONFIGS, v) for k, v in data["boat_types"].items()}
    data.pop("lod", None)
    data["applier"] = applier
    data["collisions"] = bool(collisions)
    path = os.path.join(folder, f"fleet_{applier}_{int(collisions)}.yaml")
    with open(path, "w") as fh:
        yaml.safe_dump(data, fh)
    return path


def rollout_positions(config, params, state, steps):
    return fleet.rollout(config, params, state, steps, None, ("position",))


def bench_one(
    applier: str, collisions: bool, boats: int, steps: int, repeats: int, folder: str
) -> dict:
    path = scenario_file(applier, collisions, folder)
    t0 = time.perf_counter()
    config, params, state, info = scenario.load(path, boats_override=boats)
    load_s = time.perf_counter() - t0
    compiled, compile_s = harness.compile_fn(
        rollout_positions, config, params, state, steps, static_argnums=(0, 3)
    )
    c0 = time.process_time()
    timing = harness.time_compiled(compiled, params, state, repeats=repeats, warmup=1)
    cpu_s = (time.process_time() - c0) / (repeats + 1)
    n = int(info["num_boats"])
    row = dict(
        bench="appliers",
        applier=applier,
        collisions=bool(collisions),
        boats=n,
        steps=steps,
        dtype="float32",
        load_s=load_s,
        compile_s=compile_s,
        **timing,
        boat_steps_per_s=n * steps / timing["median_s"],
        cpu_s=cpu_s,
        load_avg=os.getloadavg()[0],
        cores_used=len(os.sched_getaffinity(0)),
        obstacles=3,
        lod=False,
    )
    if config.mjx is not None:
        row["mjx_options"] = dataclasses.asdict(config.mjx.options)
        row["mjx_contact_slots"] = config.mjx.ncon
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[1000, 10000])
    ap.add_argument(
        "--appliers", nargs="+", default=["manual", "dynamic"], choices=["manual", "dynamic"]
    )
    ap.add_argument("--collisions", nargs="+", default=["off", "on"], choices=["off", "on"])
    ap.add_argument("--steps", type=int, default=10, help="fleet steps per timed call")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--dry", action="store_true", help="do not append to the results file")
    args = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as folder:
        for n in args.sizes:
            for applier in args.appliers:
                for coll in args.collisions:
                    row = bench_one(applier, coll == "on", n, args.steps, args.repeats, folder)
                    if not args.dry:
                        harness.record("appliers", row)
                    rows.append(row)
                    print(
                        f"  {applier:8s} collisions {coll:3s} {row['boats']:6d} boats: "
                        f"{row['boat_steps_per_s']:.3g} boat-steps/s (compile "
                        f"{row['compile_s']:.0f} s, load avg {row['load_avg']:.1f})",
                        flush=True,
                    )
    env = harness.environment()
    print(
        f"\nfull fleet step, {env['platform']} ({env['device_kind']}, {env['cpu_count']} "
        f"cores), float32, {args.steps} steps per call, median of {args.repeats}, "
        f"XLA_FLAGS={env['xla_flags']!r}"
    )
    harness.print_table(rows, COLUMNS)


if __name__ == "__main__":
    main()

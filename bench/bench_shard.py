"""Scaling of the sharded fleet (issue 11): boat-steps per second on 1, 2, 4 and 8 devices.

    python bench/bench_shard.py [--device cpu|gpu] [--devices 1 2 4 8] [--sizes N ...]
                                [--variants work_unit collisions] [--steps K] [--repeats R]

Protocol (STYLE.md example 12, ``bench/harness.py``): the fleet of each variant and size is the
one ``bench/run.py`` builds (the work unit, tiled to N boats; ``collisions`` keeps the work unit's
density). For each device count D it is placed on a 1-D mesh of the first D devices
(``wavejax.shard.shard_fleet``; padded with inert boats when D does not divide N, and only the
real boats are counted), a rollout of K steps (``shard.sharded_rollout``) is compiled apart
(``lower(...).compile()``, the compile time), one warm-up call is discarded and the median of
``--repeats`` calls, each ended by ``block_until_ready``, gives ``boat-steps/s = N · K /
median``; three more calls give the process CPU time per boat-step (``cpu_us_per_boat_step``).
``unsharded`` is the plain ``fleet.rollout`` on device 0, the baseline of D = 1.

Strong scaling at a fixed N: ``speedup = rate(D) / rate(D0)`` and ``efficiency = speedup · D0 /
D``, D0 the smallest device count measured at that size (1 unless it did not fit). A row is
printed per measurement and appended as a JSON line to ``bench/results/shard_<device>.jsonl``.

On CPU the devices are forced (``--xla_force_host_platform_device_count``, set here before JAX
starts): they share the machine's cores, so the CPU figures measure the cost of partitioning
(the collectives and the replicated parts of the program), not a speed-up. Defaults: GPU sizes
1e6 and 8e6 boats; CPU sizes 1024 and 4096, 8 forced devices.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
for _p in (str(ROOT), str(HERE)):
    if _p not in sys.path:
        sys.path.insert(0, _p)

GPU_SIZES = (1_000_000, 8_000_000)
CPU_SIZES = (1024, 4096)
DEVICE_COUNTS = (1, 2, 4, 8)
OUTPUTS = ("lod_overflow", "collision_overflow")


def _setup_platform(device: str | None, cpu_devices: int) -> None:
    """Platform and forced CPU devices, before jax is imported."""
    if device == "cpu":
        os.environ["JAX_PLATFORMS"] = "cpu"
    elif device == "gpu":
        os.environ.setdefault("JAX_PLATFORMS", "cuda")
    if device == "cpu" or (device is None and os.environ.get("JAX_PLATFORMS") == "cpu"):
        flag = f"--xla_force_host_platform_device_count={cpu_devices}"
        flags = [
            f
            for f in os.environ.get("XLA_FLAGS", "").split()
            if not f.startswith("--xla_force_host_platform_device_count")
        ]
        os.environ["XLA_FLAGS"] = " ".join(flags + [flag])


def measure(config, params, state, n: int, devices: int, steps: int, repeats: int) -> dict:
    """Place, compile and time one (fleet, D); ``devices = 0``: the unsharded baseline."""
    import harness
    import jax
    import jax.numpy as jnp
    import numpy as np

    from wavejax import fleet, shard

    t0 = time.perf_counter()
    if devices == 0:
        p, s = params, state

        def run(p, s):
            return fleet.rollout(config, p, s, steps, outputs=OUTPUTS)
    else:
        mesh = shard.fleet_mesh(devices)
        p, s = shard.shard_fleet(config, params, state, mesh, pad=True)

        def run(p, s):
            return shard.sharded_rollout(config, p, s, steps, outputs=OUTPUTS, mesh=mesh)

    jax.block_until_ready((p, s))
    place_s = time.perf_counter() - t0
    compiled, compile_s = harness.compile_fn(run, p, s)
    timing = harness.time_compiled(compiled, p, s, repeats=repeats, warmup=1)
    # Process CPU time of the same calls: on CPU it tells extra work (replicated parts of the
    # partitioned program) from waiting (devices that share cores wait for one another).
    c0 = time.process_time()
    for _ in range(3):
        jax.block_until_ready(compiled(p, s))
    cpu_s = (time.process_time() - c0) / 3
    final, outs = compiled(p, s)
    finite = bool(jnp.all(jnp.isfinite(final.body.position)))
    row = {
        "bench": "shard",
        "n": n,
        "devices": devices,
        "mode": "unsharded" if devices == 0 else "sharded",
        "padded_n": shard.num_boats(s),
        "steps": steps,
        **timing,
        "boat_steps_per_s": n * steps / timing["median_s"],
        "cpu_s": cpu_s,
        "cpu_us_per_boat_step": 1e6 * cpu_s / (n * steps),
        "compile_s": compile_s,
        "place_s": place_s,
        "finite": finite,
        "collision_overflow_max": int(np.max(np.asarray(outs["collision_overflow"]))),
        "dtype": str(state.body.position.dtype),
    }
    del compiled, final, outs, p, s
    return row


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument(
        "--device",
        choices=("cpu", "gpu"),
        default=None,
        help="JAX platform (default: whatever JAX picks)",
    )
    ap.add_argument(
        "--devices",
        type=int,
        nargs="+",
        default=list(DEVICE_COUNTS),
        help="device counts to measure (those beyond the machine's are skipped)",
    )
    ap.add_argument("--cpu-devices", type=int, default=8, help="forced CPU devices (--device cpu)")
    ap.add_argument(
        "--sizes",
        type=int,
        nargs="+",
        default=None,
        help=f"fleet sizes (default CPU {list(CPU_SIZES)}, GPU {list(GPU_SIZES)})",
    )
    ap.add_argument(
        "--variants",
        nargs="+",
        default=["work_unit", "collisions"],
        help="bench/run.py variants (default: work_unit collisions)",
    )
    ap.add_argument(
        "--steps",
        type=int,
        default=0,
        help="steps per timed call (default: bench/run.py's clip(2e6 / N, 2, 100))",
    )
    ap.add_argument("--repeats", type=int, default=5, help="timed calls per figure (≥ 5)")
    ap.add_argument(
        "--no-baseline", action="store_true", help="skip the unsharded fleet.rollout baseline"
    )
    ap.add_argument("--tag", default="", help="suffix of the results file name")
    args = ap.parse_args(argv)

    _setup_platform(args.device, args.cpu_devices)
    import harness
    import jax
    from run import auto_steps, build_fleet, env_row

    platform = jax.devices()[0].platform
    gpu = platform != "cpu"
    device = ("gpu" if gpu else platform) + args.tag
    sizes = args.sizes or list(GPU_SIZES if gpu else CPU_SIZES)
    counts = [d for d in args.devices if d <= jax.device_count()]
    skipped = [d for d in args.devices if d > jax.device_count()]
    env = harness.environment()
    print(
        f"device {env['device_kind']} ({env['platform']} x{env['device_count']}), jax "
        f"{env['jax']}, XLA_FLAGS={env['xla_flags']!r}, load average {env_row().get('loadavg')}"
    )
    if skipped:
        print(f"skipping device counts {skipped}: only {jax.device_count()} devices")
    if args.repeats < 5:
        print(f"note: --repeats {args.repeats} is below the protocol's 5")
    name = f"shard_{device}"
    cols = [
        "variant",
        "n",
        "mode",
        "devices",
        "steps",
        "boat_steps_per_s",
        "median_s",
        "speedup",
        "efficiency",
        "cpu_us_per_boat_step",
        "compile_s",
    ]
    rows = []
    for variant in args.variants:
        for n in sorted(sizes):
            steps = args.steps or auto_steps(n)
            try:
                config, params, state, _ = build_fleet(variant, n)
            except Exception as exc:  # noqa: BLE001 - report and go on with the next size
                print(f"{variant} N={n}: build failed: {type(exc).__name__}: {exc}")
                continue
            base = None
            for d in ([] if args.no_baseline else [0]) + counts:
                try:
                    row = measure(config, params, state, n, d, steps, args.repeats)
                except Exception as exc:  # noqa: BLE001 - e.g. out of memory on one device
                    msg = f"{type(exc).__name__}: {str(exc)[:300]}"
                    print(f"{variant} N={n} D={d}: failed: {msg}")
                    harness.record(
                        name,
                        {
                            "bench": "shard",
                            "variant": variant,
                            "n": n,
                            "devices": d,
                            "error": msg,
                            **env_row(),
                        },
                    )
                    continue
                row["variant"] = variant
                if d > 0:
                    if base is None:
                        base = (d, row["boat_steps_per_s"])
                    row["speedup"] = row["boat_steps_per_s"] / base[1]
                    row["efficiency"] = row["speedup"] * base[0] / d
                    row["baseline_devices"] = base[0]
                row.update(env_row())
                harness.record(name, row)
                rows.append(row)
                harness.print_table([row], cols)
            del config, params, state
    if rows:
        print()
        harness.print_table(rows, cols)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

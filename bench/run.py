"""The benchmark suite (issue 8): boat-steps per second of the work unit and its variants.

    python bench/run.py [--device cpu|gpu] [--sizes 100 1000 4096 ...] [--variants ...]
                        [--steps K] [--repeats R] [--dtype float32|float64]
                        [--peers] [--accuracy] [--plot]

Protocol (STYLE.md example 12, ``bench/harness.py``): for each variant and fleet size the fleet is
built on the host, a rollout of K steps is jitted and compiled apart (``lower(...).compile()``,
timed as the compile time), one warm-up call is discarded, then the median of ``--repeats`` (≥ 5)
calls, each ended by ``block_until_ready``, gives ``boat-steps/s = N · K / median``. Each
measurement is a table row on screen and one JSON line in ``bench/results/run_<device>.jsonl``
(device kind, versions, dtype, XLA flags, the load average). Every call starts from the same
initial state, so the timed work does not drift from call to call.

Variants (all derived from ``bench/work_unit.yaml``, the work unit):

- ``work_unit``: the file as it is (3 fixed-point rounds, finite-difference normals and water
  velocity: 4 height queries per probe, 8 probes; the whole wave-push pipeline; NPC drivers);
- ``analytic``: ``normal_mode: analytic`` (one particle search per probe, exact normal and
  ∂h/∂t of the iterated height by forward-mode AD);
- ``exact``: ``height_mode: exact`` (Newton to convergence) with analytic normals;
- ``lod``: 10 % of the boats spawned within 80 m of the LOD reference boat (boat 0, at the
  origin), 90 % in a disk 2 km away (radius 1 km, all beyond the second LOD distance), LOD
  distances [100, 250] m, hysteresis 10 m, ``lod.capacity`` and ``lod.triangle_capacity`` =
  12 % of N (the full-physics boats and the triangle-sampling boats are compacted into those
  buffers, so the cheap tiers are actually cheap); ``WAVEJAX_BENCH_TRIANGLE_FRACTION`` sets the
  triangle buffer's fraction instead (an A/B knob: this spawn puts no boat in tier 1, so the
  buffer's cost is that of its capacity; rows record ``lod_triangle_capacity``);
- ``collisions``: ``collisions: true`` (box–box depenetration between boats, grid broad phase),
  with the spawn radius scaled as ``300 m · sqrt(N / 4096)`` so the density stays that of the
  4,096-boat work unit (at a fixed 300 m disk, 10^5 boats would overlap everywhere);
- ``mjx``: ``applier: dynamic`` (MuJoCo MJX integrates), only when ``wavejax.mjx_applier``
  exists.

Fleets are built by loading the scenario with one boat (``wavejax.io.scenario.load_data``) and
tiling its per-boat parameters to N boats with positions drawn as the loader would (uniform in
the spawn disk, uniform yaw, seed 0): the loader's per-boat Python loop is too slow beyond ~10^4
boats. Every boat is the same type, so the tiled fleet is the loaded one.

Peers (``--peers``, work unit only): the NumPy peer (``bench/numpy_peer.py``) and MuJoCo's own
engine (``bench/mujoco_peer.py``), with the ratios wavejax / NumPy and wavejax / MuJoCo.

Accuracy (``--accuracy``): the height, normal and vertical-velocity error of each sampling mode
against the exact surface (float64 Newton on the host), the sampler's cost per point, and the
whole-step throughput of the cheapest finite-difference and analytic modes that meet the
targets (height error ≤ 2e-3 m, normal error ≤ 0.2°). ``bench/results/accuracy_<device>.jsonl``.

Memory per boat: on GPU ``device.memory_stats()['peak_bytes_in_use']`` (process-wide, so read
with sizes ascending) and XLA's own ``compiled.memory_analysis()`` everywhere; on CPU the figure
is an estimate: the bytes of params + state + outputs, plus XLA's temporary buffers.

``--plot`` draws boat-steps/s against fleet size from the JSON lines into ``docs/img/``.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import math
import os
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
for _p in (str(ROOT), str(HERE)):
    if _p not in sys.path:
        sys.path.insert(0, _p)

WORK_UNIT = HERE / "work_unit.yaml"
VARIANTS = ("work_unit", "analytic", "exact", "lod", "collisions", "mjx")
CPU_SIZES = (100, 1000, 4096, 10000, 100000)
GPU_SIZES = (1000, 4096, 65536, 1000000, 10000000)
LOD_NEAR_RADIUS = 80.0
LOD_FAR_CENTER = (2000.0, 0.0, 0.0)
LOD_FAR_RADIUS = 1000.0
LOD_CAPACITY_FRACTION = 0.12
TARGETS = {
    "cpu_boat_steps_per_s_4096": 4.0e5,
    "cpu_vs_numpy": 3.0,
    "compile_s": 20.0,
    "height_error_m": 2e-3,
    "normal_error_deg": 0.2,
    "mode_speedup": 5.0,
    "gpu_boat_steps_per_s_1e6": 3.0e8,
    "lod_speedup_1e5": 4.0,
}


def _setup_platform(device: str | None, dtype: str) -> None:
    """Set the JAX platform and precision before jax is imported."""
    if device == "cpu":
        os.environ["JAX_PLATFORMS"] = "cpu"
    elif device == "gpu":
        os.environ.setdefault("JAX_PLATFORMS", "cuda")
    if dtype == "float64":
        os.environ["JAX_ENABLE_X64"] = "1"
    # A compilation cache private to this invocation (and its children): the one-boat loader
    # programs that every fleet build repeats compile once, while every timed rollout (a new
    # shape or variant each) still compiles in full, so compile_s stays honest.
    if "JAX_COMPILATION_CACHE_DIR" not in os.environ:
        import tempfile

        os.environ["JAX_COMPILATION_CACHE_DIR"] = tempfile.mkdtemp(prefix="wavejax_bench_cache_")


# ----------------------------------------------------------------------------- fleets


def mjx_available() -> bool:
    return importlib.util.find_spec("wavejax.mjx_applier") is not None


def _triangle_fraction() -> float:
    return float(os.environ.get("WAVEJAX_BENCH_TRIANGLE_FRACTION", LOD_CAPACITY_FRACTION))


def variant_data(variant: str, n: int) -> dict:
    """The scenario mapping of a variant (the work unit file, edited)."""
    from wavejax.io import config as cfgio

    data = cfgio.read_yaml(str(WORK_UNIT))
    data = json.loads(json.dumps(data))  # a deep copy
    sea = data.setdefault("sea", {})
    if variant == "analytic":
        sea["normal_mode"] = "analytic"
    elif variant == "exact":
        sea["height_mode"] = "exact"
        sea["normal_mode"] = "analytic"
    elif variant == "lod":
        data["lod"] = {
            "reference": 0,
            "distances": [100, 250],
            "hysteresis": 10,
            "capacity": max(1, int(math.ceil(LOD_CAPACITY_FRACTION * n))),
            "triangle_capacity": max(1, int(math.ceil(_triangle_fraction() * n))),
        }
    elif variant == "collisions":
        data["collisions"] = True
    elif variant == "mjx":
        data["applier"] = "dynamic"
    elif variant != "work_unit":
        raise ValueError(f"unknown variant {variant!r} (known: {', '.join(VARIANTS)})")
    return data


def spawn(variant: str, n: int, seed: int = 0):
    """Initial positions ``[n, 3]`` and yaws ``[n]`` (NumPy float64) for a variant."""
    import numpy as np

    rng = np.random.default_rng(seed)

    def disk(count, center, radius):
        r = radius * np.sqrt(rng.uniform(0, 1, count))
        th = rng.uniform(0, 2 * np.pi, count)
        c = np.asarray(center, float)
        return np.stack([c[0] + r * np.cos(th), np.full(count, c[1]), c[2] + r * np.sin(th)], -1)

    if variant == "lod":
        near = max(1, int(round(0.1 * n)))
        pos = np.concatenate(
            [disk(near, (0, 0, 0), LOD_NEAR_RADIUS), disk(n - near, LOD_FAR_CENTER, LOD_FAR_RADIUS)]
        )
        pos[0] = 0.0  # the LOD reference boat at the origin
    elif variant == "collisions":
        pos = disk(n, (0, 0, 0), 300.0 * math.sqrt(n / 4096.0))
    else:
        pos = disk(n, (0, 0, 0), 300.0)
    yaw = rng.uniform(-np.pi, np.pi, n)
    return pos, yaw


def build_fleet(
    variant: str,
    n: int,
    dtype=None,
    seed: int = 0,
    ring_size: int | None = None,
    gpu_kernel: str = "",
):
    """``(config, params, state, info)`` of a variant with ``n`` boats (see the module docstring).
    ``ring_size``: the wave-push ring buffer's slots (default: the fleet's, as the loader sizes
    it), for experiments; ``gpu_kernel`` replaces the work unit's ``sea.gpu_kernel``."""
    import harness
    import jax.numpy as jnp
    import numpy as np

    from wavejax import fleet, lod
    from wavejax.io import scenario

    fdt = dtype or jnp.zeros(()).dtype
    data = variant_data(variant, n)
    config, params, state1, info = scenario.load_data(
        data, str(WORK_UNIT), boats_override=1, dtype=fdt
    )
    if gpu_kernel:
        config = config.replace(sampling=config.sampling.replace(gpu_kernel=gpu_kernel))
    pos, yaw = spawn(variant, n, seed)

    params, bodies = harness.tile_fleet(params, pos, yaw, fdt)
    tiers = None
    if config.lod:
        d = np.linalg.norm(pos - pos[config.lod_reference], axis=-1)
        d1, d2 = np.asarray(params.stats.lod.lod_distances, float).reshape(-1)[:2]
        tiers = np.where(
            d > d2, lod.SINGLE_POINT, np.where(d > d1, lod.TRIANGLE_SAMPLE, lod.FULL_PHYSICS)
        )
    mjx_state = None
    if config.applier == fleet.APPLIER_DYNAMIC:
        from wavejax import boats, mjx_applier

        st = boats.load_boat(str(HERE / "work_unit_boat.yaml"))
        mjx_cfg, mjx_state = mjx_applier.build(
            [st], np.zeros(n, np.int32), bodies, [], params.collision, float(config.dt)
        )
        config = config.replace(mjx=mjx_cfg)
    state = fleet.init_state(
        config,
        params,
        bodies,
        state1.sea.reference,
        ring_size=ring_size or state1.forces.ring_size,
        mjx_state=mjx_state,
        tiers=tiers,
    )
    info = dict(info, num_boats=n, variant=variant)
    return config, params, state, info


def tree_bytes(tree) -> int:
    import jax

    return int(sum(getattr(x, "nbytes", 0) for x in jax.tree_util.tree_leaves(tree)))


# ----------------------------------------------------------------------------- one measurement

OUTPUTS = ("lod_overflow", "collision_overflow")


def auto_steps(n: int) -> int:
    return int(min(100, max(2, 2_000_000 // max(n, 1))))


def parse_kernel_block(shape: str, flag: str = "--kernel-block") -> tuple[int, int]:
    """``(points, warps)`` a program from ``"BLOCKxWARPS"``, both powers of two (Triton's)."""
    try:
        block, warps = (int(v) for v in shape.split("x"))
    except ValueError:
        raise SystemExit(f"{flag}: {shape!r} is not BLOCKxWARPS (e.g. 128x4)") from None
    if block < 1 or block & (block - 1) or warps < 1 or warps & (warps - 1):
        raise SystemExit(f"{flag}: {shape!r}: both numbers must be powers of two")
    return block, warps


def set_kernel_block(shape: str) -> None:
    """Both GPU kernels' points and warps a program from ``"BLOCKxWARPS"`` (an A/B knob)."""
    from wavejax import gerstner_kernel as gk

    gk.BLOCK, gk.NUM_WARPS = gk.EXACT_BLOCK, gk.EXACT_NUM_WARPS = parse_kernel_block(shape)


def kernel_block() -> str:
    from wavejax import gerstner_kernel as gk

    return f"fd {gk.BLOCK}x{gk.NUM_WARPS}, exact {gk.EXACT_BLOCK}x{gk.EXACT_NUM_WARPS}"


def measure(variant: str, n: int, steps: int, repeats: int, dtype, gpu_kernel: str = "") -> dict:
    """Build, compile and time one (variant, N); returns the JSON row. ``gpu_kernel`` replaces
    the work unit's ``sea.gpu_kernel`` (``waves.SamplingConfig.gpu_kernel``) where given."""
    import harness
    import jax
    import jax.numpy as jnp
    import numpy as np

    from wavejax import fleet

    t0 = time.perf_counter()
    config, params, state, info = build_fleet(variant, n, dtype, gpu_kernel=gpu_kernel)
    jax.block_until_ready(state)
    build_s = time.perf_counter() - t0

    def run(params, state):
        return fleet.rollout(config, params, state, steps, outputs=OUTPUTS)

    compiled, compile_s = harness.compile_fn(run, params, state)
    compile_cpu_s = harness.LAST_COMPILE_CPU_S
    timing = timed(compiled, (params, state), repeats)
    final, outs = compiled(params, state)
    finite = bool(jnp.all(jnp.isfinite(final.body.position)))
    row = {
        "bench": "fleet",
        "variant": variant,
        "n": n,
        "steps": steps,
        "dtype": str(jnp.zeros((), dtype).dtype),
        **timing,
        "boat_steps_per_s": n * steps / timing["median_s"],
        "boat_steps_per_cpu_s": n * steps / timing["cpu_s_per_call"],
        "compile_s": compile_s,
        "compile_cpu_s": compile_cpu_s,
        "build_s": build_s,
        "finite": finite,
        "gpu_kernel": config.sampling.gpu_kernel,
        "kernel_block": kernel_block(),
        "lod_overflow_max": int(np.max(np.asarray(outs["lod_overflow"]))),
        "collision_overflow_max": int(np.max(np.asarray(outs["collision_overflow"]))),
        "lod_capacity": int(config.lod_capacity),
        "lod_triangle_capacity": int(config.lod_triangle_capacity),
    }
    if config.lod:
        tiers = np.asarray(final.tier)
        row["full_fraction"] = float(np.mean(tiers == 0))
    row.update(memory_row(compiled, params, state, outs, n))
    del compiled, final, outs, state, params
    return row


def timed(fn, args, repeats: int) -> dict:
    """``harness.time_compiled`` plus the process CPU time per call (all threads): on a shared
    machine the wall time measures the scheduler's share as much as the program, the CPU time
    the work (``cpu_s / median_s`` is how many cores the call kept busy)."""
    import harness

    c0 = time.process_time()
    timing = harness.time_compiled(fn, *args, repeats=repeats, warmup=1)
    cpu = (time.process_time() - c0) / (timing["repeats"] + 1)
    return dict(timing, cpu_s_per_call=cpu, cores_busy=cpu / timing["median_s"])


def memory_row(compiled, params, state, outs, n: int) -> dict:
    import harness

    out: dict = {}
    try:
        ma = compiled.memory_analysis()
        xla = int(
            ma.argument_size_in_bytes
            + ma.output_size_in_bytes
            + ma.temp_size_in_bytes
            - ma.alias_size_in_bytes
        )
        out["xla_bytes"] = xla
        out["xla_temp_bytes"] = int(ma.temp_size_in_bytes)
    except Exception:  # noqa: BLE001 - not every backend reports it
        xla = None
    est = tree_bytes(params) + 2 * tree_bytes(state) + tree_bytes(outs)
    out["state_bytes_per_boat"] = tree_bytes(state) / n
    peak = harness.peak_memory_bytes()
    if peak is not None:
        out["peak_bytes"] = peak
        out["bytes_per_boat"] = peak / n
        out["memory_source"] = "device memory_stats peak_bytes_in_use (process-wide)"
    else:
        total = est + (out.get("xla_temp_bytes") or 0)
        out["bytes_per_boat"] = total / n
        out["memory_source"] = (
            "estimate: params + state in and out + outputs bytes, plus XLA "
            "temp buffers (CPU reports no device peak)"
        )
    return out


def env_row() -> dict:
    import numpy as np

    row = {"numpy": np.__version__}
    try:
        la = os.getloadavg()
        row["loadavg"] = [round(x, 2) for x in la]
    except OSError:
        pass
    if importlib.util.find_spec("mujoco") is not None:
        import mujoco

        row["mujoco"] = mujoco.__version__
    return row


# ----------------------------------------------------------------------------- peers


def run_peers(n: int, steps: int, repeats: int, dtype, which: tuple[str, ...]) -> list[dict]:
    import numpy as np

    rows = []
    if "numpy" in which:
        import numpy_peer

        config, params, state, _ = build_fleet("work_unit", n, dtype)
        p, s = numpy_peer.from_wavejax(
            config, params, state, np.float64 if "64" in str(dtype) else np.float32
        )
        k = max(2, min(steps, 200_000 // n + 1))
        r = numpy_peer.bench(p, s, k, repeats)
        r["boat_steps_per_cpu_s"] = n * k / r["cpu_s_per_call"]
        rows.append({"bench": "peer", "peer": "numpy", "n": n, "steps": k, **r})
    if "mujoco" in which and importlib.util.find_spec("mujoco") is not None:
        import mujoco_peer

        k = max(2, min(steps, 400_000 // n + 1))
        r = mujoco_peer.bench(n, k, repeats)
        r["boat_steps_per_cpu_s"] = r["simulated_boxes"] * k / r["cpu_s_per_call"]
        rows.append({"bench": "peer", "peer": "mujoco", "n": n, **r})
    return rows


# ----------------------------------------------------------------------------- accuracy


def exact_surface(layers, xz, t, tol=1e-12, iters=60):
    """The exact surface at world points ``xz [M, 2]``, times ``t [M]``: float64 NumPy Newton on
    ``X(p, t) = xz`` (directional layers). Returns ``(height, normal [M, 3], dh/dt)``."""
    import numpy as np

    k = np.asarray(layers.k, float)
    w = np.asarray(layers.omega, float)
    a = np.asarray(layers.amplitude, float)
    qa = np.asarray(layers.qa, float)
    d = np.asarray(layers.direction, float)  # [8, 2]
    off = np.asarray(layers.offset, float) + np.asarray(layers.offset_velocity, float) * t[:, None]
    x = np.asarray(xz, float) - off
    p = x.copy()
    for _ in range(iters):
        phi = k * (p @ d.T) - w * t[:, None]  # [M, 8]
        c, s = np.cos(phi), np.sin(phi)
        X = p + (qa * c) @ d
        jac = np.eye(2)[None] - np.einsum("ml,li,lj->mij", qa * k * s, d, d)
        res = X - x
        step = np.linalg.solve(jac, res[..., None])[..., 0]
        p = p - step
        if np.max(np.abs(step)) < tol:
            break
    phi = k * (p @ d.T) - w * t[:, None]
    c, s = np.cos(phi), np.sin(phi)
    h = (a * s).sum(-1)
    jac = np.eye(2)[None] - np.einsum("ml,li,lj->mij", qa * k * s, d, d)
    gy = (a * k * c) @ d  # ∇_p Y
    grad = np.linalg.solve(np.transpose(jac, (0, 2, 1)), gy[..., None])[..., 0]  # ∇h = J^-T ∇Y
    nrm = np.stack([-grad[:, 0], np.ones(len(h)), -grad[:, 1]], -1)
    nrm /= np.linalg.norm(nrm, axis=-1, keepdims=True)
    dxdt = (qa * w * s) @ d  # ∂X/∂t at a fixed rest point
    dydt = -(a * w * c).sum(-1)
    # at the fixed world point X(p(t), t) = xz − offset(t): J dp/dt = −(∂X/∂t + offset velocity)
    vel_off = np.asarray(layers.offset_velocity, float)
    dpdt = -np.linalg.solve(jac, (dxdt + vel_off)[..., None])[..., 0]
    dhdt = dydt + (gy * dpdt).sum(-1)
    return h, nrm, dhdt


def accuracy_modes():
    """(name, SamplingConfig kwargs) of the modes swept by ``--accuracy``: finite differences at
    several offsets δ and the analytic mode, each with 2–8 fixed-point rounds or exact heights.
    (In float64 the forward difference's truncation error alone is 10.7° at δ = 0.5 m and 0.22°
    at δ = 0.01 m on the reference sea, so only δ ≤ 0.005 m can reach 0.2°.)"""
    modes = []
    # ("exact", n): 1 fixed-point round then n Chebyshev steps on this directional sea
    # (SamplingConfig.exact_iterations; None is its default, 6, named plain "exact"), the values
    # at the root evaluated there.
    heights = [("iterate", k) for k in (2, 3, 4, 5, 6, 8)] + [("exact", None)]
    for nm, deltas in (("fd", (0.5, 0.01, 0.005, 0.002)), ("analytic", (None,))):
        for delta in deltas:
            extra = (
                [("iterate", 1), ("exact", 1), ("exact", 2), ("exact", 3)]
                if nm == "analytic"
                else []
            )
            for hm, iters in extra + heights:
                kw = {
                    "height_mode": 1 if hm == "exact" else 0,
                    "height_iterations": iters if hm == "iterate" else 3,
                    "normal_mode": 1 if nm == "analytic" else 0,
                }
                if hm == "exact" and iters is not None:
                    kw["exact_iterations"] = iters
                if delta is not None:
                    kw["normal_sample_offset"] = delta
                label = f"iter{iters}" if hm == "iterate" else f"exact{iters or ''}"
                modes.append((f"{nm}{'' if delta is None else f'(δ={delta:g})'}/{label}", kw))
    # exactNx: the root's values extrapolated from the last step's sums (SamplingConfig.exact_root)
    for iters in (1, 2):
        modes.append(
            (
                f"analytic/exact{iters}x",
                {
                    "height_mode": 1,
                    "height_iterations": 3,
                    "normal_mode": 1,
                    "exact_iterations": iters,
                    "exact_root": "extrapolate",
                },
            )
        )
    return modes


def accuracy_setup(m: int, dtype=None):
    """The sweep's sea and points: the work unit's layers, ``m`` query points (r ≤ 300 m) and
    times (t ∈ [0, 100] s) in ``dtype`` (default float), and the work unit's ``dt``."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from wavejax import waves
    from wavejax.io import config as cfgio
    from wavejax.io import scenario

    fdt = dtype or jnp.zeros(()).dtype
    data = variant_data("work_unit", 1)
    dt = float(data.get("dt", 0.02))
    prof = cfgio.load_profile(scenario.resolve_path(str(WORK_UNIT), data["sea"]["profile"]))
    layers = waves.effective_layers(
        jax.tree_util.tree_map(
            lambda x: (
                jnp.asarray(x, fdt)
                if jnp.issubdtype(jnp.asarray(x).dtype, jnp.floating)
                else jnp.asarray(x)
            ),
            prof,
        )
    )
    rng = np.random.default_rng(1)
    r = 300.0 * np.sqrt(rng.uniform(0, 1, m))
    th = rng.uniform(0, 2 * np.pi, m)
    xz = np.stack([r * np.cos(th), r * np.sin(th)], -1)
    t = rng.uniform(0, 100.0, m)
    return layers, jnp.asarray(xz, fdt), jnp.asarray(t, fdt), dt


def run_accuracy(args, device: str) -> list[dict]:
    import harness
    import numpy as np

    from wavejax import waves

    m = args.accuracy_points or 8 * args.accuracy_boats  # the probes of the fleet
    layers, xz_j, t_j, dt = accuracy_setup(m)
    # the reference at the points and times as the float arithmetic represents them
    h_ref, n_ref, v_ref = exact_surface(layers, np.asarray(xz_j, float), np.asarray(t_j, float))
    rows = []
    for name, kw in accuracy_modes():
        if args.modes and name not in args.modes and name != "fd(δ=0.5)/iter3":
            continue
        cfg = waves.SamplingConfig(**kw)
        # The layers are an argument, as in the fleet step (where they come from the profile
        # each step): closed over, they are constants XLA folds, and waves._keep with them.
        compiled, comp_s = harness.compile_fn(
            lambda lay, p, tt, cfg=cfg: waves.sample(lay, p, tt, cfg, dt), layers, xz_j, t_j
        )
        s = compiled(layers, xz_j, t_j)
        h = np.asarray(s.height, float)
        nn = np.asarray(s.normal, float)
        vv = np.asarray(s.vertical_velocity, float)
        cosang = np.clip(np.sum(nn * n_ref, -1) / np.linalg.norm(nn, axis=-1), -1, 1)
        ang = np.degrees(np.arccos(cosang))
        tm = timed(compiled, (layers, xz_j, t_j), args.repeats)
        row = {
            "bench": "accuracy",
            "layers": "argument",
            "mode": name,
            **kw,
            "points": m,
            "height_err_max_m": float(np.max(np.abs(h - h_ref))),
            "height_err_rms_m": float(np.sqrt(np.mean((h - h_ref) ** 2))),
            "normal_err_max_deg": float(np.max(ang)),
            "normal_err_rms_deg": float(np.sqrt(np.mean(ang**2))),
            "vvel_err_max_mps": float(np.max(np.abs(vv - v_ref))),
            "sample_median_s": tm["median_s"],
            "samples_per_s": m / tm["median_s"],
            "samples_per_cpu_s": m / tm["cpu_s_per_call"],
            "compile_s": comp_s,
        }
        row["meets_targets"] = bool(
            row["height_err_max_m"] <= TARGETS["height_error_m"]
            and row["normal_err_max_deg"] <= TARGETS["normal_error_deg"]
        )
        rows.append(row)
        harness.record(f"accuracy_{device}", dict(row, **env_row()))
    harness.print_table(
        rows,
        [
            "mode",
            "height_err_max_m",
            "normal_err_max_deg",
            "vvel_err_max_mps",
            "samples_per_s",
            "samples_per_cpu_s",
            "meets_targets",
        ],
    )
    # whole-step throughput: the work unit's mode, the cheapest FD and analytic modes that meet
    # the targets
    ok = [r for r in rows if r["meets_targets"]]
    pick = {"work_unit": next(r for r in rows if r["mode"] == "fd(δ=0.5)/iter3")}
    fd_ok = [r for r in ok if r["normal_mode"] == 0]
    an_ok = [r for r in ok if r["normal_mode"] == 1]
    # On a GPU the host's CPU time says nothing about the device's work: pick by wall time there.
    speed = "samples_per_cpu_s" if device.startswith("cpu") else "samples_per_s"
    if fd_ok:
        pick["fd_at_target"] = max(fd_ok, key=lambda r: r[speed])
    if an_ok:
        pick["fastest_at_target"] = max(an_ok, key=lambda r: r[speed])
    steps = args.steps or auto_steps(args.accuracy_boats)
    full = []
    for role, r in pick.items():
        row = measure_sampling(r, args.accuracy_boats, steps, args.repeats)
        row.update(role=role, mode=r["mode"])
        full.append(row)
        harness.record(f"accuracy_{device}", dict(row, **env_row()))
    harness.print_table(
        full, ["role", "mode", "n", "boat_steps_per_s", "boat_steps_per_cpu_s", "compile_s"]
    )
    by = {r["role"]: r for r in full}
    if "fastest_at_target" in by:
        fa, pf = by["fastest_at_target"], pick["fastest_at_target"]
        for ref in ("work_unit", "fd_at_target"):
            if ref in by:
                b, pr = by[ref], pick[ref]
                print(
                    f"fastest mode at target ({fa['mode']}) / {ref} ({b['mode']}): whole step "
                    f"{fa['boat_steps_per_s'] / b['boat_steps_per_s']:.2f}x wall, "
                    f"{fa['boat_steps_per_cpu_s'] / b['boat_steps_per_cpu_s']:.2f}x per "
                    f"CPU-second; sampler {pf['samples_per_s'] / pr['samples_per_s']:.2f}x "
                    f"wall, {pf['samples_per_cpu_s'] / pr['samples_per_cpu_s']:.2f}x per "
                    "CPU-second"
                )
    return rows + full


def measure_sampling(mode_row: dict, n: int, steps: int, repeats: int) -> dict:
    """The work unit's whole step with the sampling mode of an accuracy row."""
    import harness
    import jax

    from wavejax import fleet, waves

    config, params, state, _ = build_fleet("work_unit", n)
    kw = {
        k: mode_row[k]
        for k in (
            "height_mode",
            "height_iterations",
            "exact_iterations",
            "normal_mode",
            "normal_sample_offset",
        )
        if k in mode_row
    }
    config = config.replace(sampling=waves.SamplingConfig(**kw))

    def run(params, state):
        return fleet.rollout(config, params, state, steps, outputs=())

    compiled, compile_s = harness.compile_fn(run, params, state)
    tm = timed(compiled, (params, state), repeats)
    jax.block_until_ready(compiled(params, state))
    return {
        "bench": "accuracy_step",
        "n": n,
        "steps": steps,
        **tm,
        "boat_steps_per_s": n * steps / tm["median_s"],
        "boat_steps_per_cpu_s": n * steps / tm["cpu_s_per_call"],
        "compile_s": compile_s,
        **kw,
    }


# ----------------------------------------------------------------------------- plot


def plot(
    results_dir: Path, out_dir: Path, since: str = "", devices: tuple[str, ...] = ()
) -> list[Path]:
    """``boat_steps_<device>.png`` per ``run_<device>.jsonl`` (only ``devices`` if given), from
    its rows timestamped ``since`` or later (ISO text; the last row per series and N wins). The
    GPU rows with the sampler's kernel (``gpu_kernel: auto``) are their own series."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for f in sorted(results_dir.glob("run_*.jsonl")):
        rows = [json.loads(line) for line in f.read_text().splitlines() if line.strip()]
        rows = [r for r in rows if str(r.get("timestamp", "")) >= since]
        if not rows:
            continue
        device = f.stem[len("run_") :]
        if devices and device not in devices:
            continue
        # wall and per-CPU-second figures side by side: on a shared host the first measures the
        # scheduler's share as much as the program, the second the work (see docs/benchmarks.md)
        series: dict[str, dict[int, tuple]] = {}
        kinds, loads = set(), []
        for r in rows:
            if r.get("bench") == "fleet" and "error" not in r:
                key = f"wavejax {r['variant']}"
                if device != "cpu" and r.get("gpu_kernel") == "auto":
                    key += ", sampler kernel"  # rows without the key: before the kernel, or off
            elif r.get("bench") == "peer":
                key = f"{r['peer']} peer"
            else:
                continue
            kind = r.get("device_kind", "")
            if device != "cpu" and kind:
                key += f" ({kind})"  # cards differ: one series per card, never mixed
            kinds.add(kind)
            if r.get("loadavg"):
                loads.append(r["loadavg"][0])
            series.setdefault(key, {})[int(r["n"])] = (  # last wins
                float(r["boat_steps_per_s"]),
                float(r.get("boat_steps_per_cpu_s") or "nan"),
            )
        # On a GPU the host's CPU time mostly waits on the device: only the wall-clock panel.
        whats = ("wall clock", "per CPU-second (all threads)")[: 1 if device != "cpu" else 2]
        fig, axes = plt.subplots(
            1, len(whats), figsize=(6 * len(whats), 4.8), sharey=True, squeeze=False
        )
        axes = axes[0]
        for j, (ax, what) in enumerate(zip(axes, whats, strict=True)):
            for key, pts in sorted(series.items()):
                ns = sorted(pts)
                ax.plot(
                    ns,
                    [pts[n][j] for n in ns],
                    marker="o",
                    label=key,
                    linestyle="--" if "peer" in key else "-",
                )
            ax.set_xscale("log")
            ax.set_yscale("log")
            ax.set_xlabel("fleet size N (boats)")
            ax.set_title(f"boat-steps/s, {what}")
            ax.grid(True, which="both", alpha=0.3)
        axes[0].set_ylabel("boat-steps per second")
        axes[-1].legend(fontsize=8)
        load = f", load average {min(loads):.1f}-{max(loads):.1f}" if loads else ""
        fig.suptitle(f"{device}: {', '.join(sorted(k for k in kinds if k))}{load}")
        fig.tight_layout()
        path = out_dir / f"boat_steps_{device}.png"
        fig.savefig(path, dpi=120)
        plt.close(fig)
        written.append(path)
    return written


# ----------------------------------------------------------------------------- main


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
        "--sizes",
        type=int,
        nargs="+",
        default=None,
        help=f"fleet sizes (default CPU {list(CPU_SIZES)}, GPU {list(GPU_SIZES)})",
    )
    ap.add_argument(
        "--variants",
        nargs="+",
        default=None,
        help=f"from {', '.join(VARIANTS)} (default: all available)",
    )
    ap.add_argument(
        "--steps", type=int, default=0, help="steps per timed call (default: clip(2e6 / N, 2, 100))"
    )
    ap.add_argument("--repeats", type=int, default=5, help="timed calls per figure (≥ 5)")
    ap.add_argument("--dtype", choices=("float32", "float64"), default="float32")
    ap.add_argument(
        "--peers",
        nargs="*",
        default=None,
        choices=("numpy", "mujoco"),
        help="also time the peers (default both) at each size",
    )
    ap.add_argument(
        "--peer-max", type=int, default=100000, help="largest fleet the peers are run at"
    )
    ap.add_argument("--accuracy", action="store_true", help="the sampling-mode accuracy sweep")
    ap.add_argument(
        "--accuracy-points",
        type=int,
        default=0,
        help="query points of the sweep (default 8 × --accuracy-boats)",
    )
    ap.add_argument("--accuracy-boats", type=int, default=4096)
    ap.add_argument(
        "--modes",
        nargs="+",
        default=None,
        help="only these sweep modes (names as printed, e.g. analytic/iter4)",
    )
    ap.add_argument(
        "--plot",
        action="store_true",
        help="draw docs/img/boat_steps_<device>.png from bench/results/run_*.jsonl",
    )
    ap.add_argument(
        "--plot-since",
        default="",
        help="plot only the rows timestamped at or after this (e.g. 2026-12-23T16)",
    )
    ap.add_argument(
        "--plot-devices",
        nargs="*",
        default=[],
        help="plot only these results (cpu, gpu); default every run_*.jsonl",
    )
    ap.add_argument("--no-run", action="store_true", help="skip the fleet timings")
    ap.add_argument("--tag", default="", help="suffix of the results file name")
    ap.add_argument(
        "--isolate",
        choices=("auto", "on", "off"),
        default="auto",
        help="one subprocess per (variant, N): a clean device peak-memory figure and "
        "a run that survives an out-of-memory size (auto: on for GPU)",
    )
    ap.add_argument(
        "--older-cpu-emitters",
        action="store_true",
        help="XLA:CPU's older fusion emitters, as `wavejax run --older-cpu-emitters` "
        "(default: XLA's defaults, as in a program of one's own)",
    )
    ap.add_argument(
        "--gpu-kernel",
        choices=("auto", "off"),
        default="",
        help="the finite-difference sampler's GPU kernel (waves.SamplingConfig."
        "gpu_kernel); default: the work unit's (auto)",
    )
    ap.add_argument(
        "--kernel-block",
        default="",
        help="the GPU kernels' points and warps a program, e.g. 128x4 (both "
        "kernels; default: wavejax.gerstner_kernel's)",
    )
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)

    if args.plot and args.no_run and not args.accuracy:
        for p in plot(
            HERE / "results", ROOT / "docs" / "img", args.plot_since, tuple(args.plot_devices)
        ):
            print("wrote", p)
        return 0

    if args.older_cpu_emitters:
        # as `wavejax run --older-cpu-emitters` (wavejax/xla_setup.py); rows' xla_flags say
        from wavejax import xla_setup

        if not xla_setup.prefer_older_cpu_emitters():
            print("note: --older-cpu-emitters not applied (see wavejax/xla_setup.py)")
    _setup_platform(args.device, args.dtype)
    import harness
    import jax
    import jax.numpy as jnp

    dtype = jnp.float64 if args.dtype == "float64" else jnp.float32
    if args.kernel_block:
        set_kernel_block(args.kernel_block)
    platform = jax.devices()[0].platform
    device = ("gpu" if platform in ("gpu", "cuda", "rocm") else platform) + args.tag
    gpu = platform != "cpu"
    sizes = args.sizes or list(GPU_SIZES if gpu else CPU_SIZES)
    variants = args.variants or [v for v in VARIANTS if v != "mjx" or mjx_available()]
    for v in variants:
        if v not in VARIANTS:
            ap.error(f"unknown variant {v!r} (known: {', '.join(VARIANTS)})")
    if "mjx" in variants and not mjx_available():
        print("skipping variant mjx: wavejax.mjx_applier is not available")
        variants = [v for v in variants if v != "mjx"]
    if args.repeats < 5:
        print(f"note: --repeats {args.repeats} is below the protocol's 5")
    env = harness.environment()
    print(
        f"device {env['device_kind']} ({env['platform']} x{env['device_count']}), jax "
        f"{env['jax']}, {args.dtype}, XLA_FLAGS={env['xla_flags']!r}, load average "
        f"{env_row().get('loadavg')}"
    )

    if args.child:  # one measurement for a parent process: print the row, record nothing
        row = measure(
            args.variants[0],
            args.sizes[0],
            args.steps or auto_steps(args.sizes[0]),
            args.repeats,
            dtype,
            args.gpu_kernel,
        )
        print(CHILD_TAG + json.dumps(row))
        return 0
    isolate = args.isolate == "on" or (args.isolate == "auto" and gpu)

    rows = []
    if not args.no_run:
        name = f"run_{device}"
        peers = None if args.peers is None else tuple(args.peers or ("numpy", "mujoco"))
        cols = [
            "variant",
            "n",
            "steps",
            "boat_steps_per_s",
            "boat_steps_per_cpu_s",
            "cores_busy",
            "median_s",
            "compile_s",
            "bytes_per_boat",
            "finite",
        ]
        for variant in variants:
            for n in sorted(sizes):
                steps = args.steps or auto_steps(n)
                try:
                    if isolate:
                        row = measure_in_child(args, variant, n, steps)
                    else:
                        row = measure(variant, n, steps, args.repeats, dtype, args.gpu_kernel)
                except Exception as exc:  # noqa: BLE001 - report and go on with the next size
                    print(f"{variant} N={n}: failed: {type(exc).__name__}: {exc}")
                    harness.record(
                        name,
                        {
                            "bench": "fleet",
                            "variant": variant,
                            "n": n,
                            "error": f"{type(exc).__name__}: {exc}",
                            **env_row(),
                        },
                    )
                    continue
                row.update(env_row())
                harness.record(name, row)
                rows.append(row)
                harness.print_table([row], cols)
                if peers and variant == "work_unit" and n <= args.peer_max and not gpu:
                    for pr in run_peers(n, steps, args.repeats, dtype, peers):
                        pr.update(env_row(), dtype=args.dtype)
                        harness.record(name, pr)
                        rows.append(pr)
                        ratio = row["boat_steps_per_s"] / pr["boat_steps_per_s"]
                        cratio = row["boat_steps_per_cpu_s"] / pr["boat_steps_per_cpu_s"]
                        print(
                            f"   {pr['peer']} peer N={n}: {pr['boat_steps_per_s']:.3e} "
                            f"boat-steps/s; wavejax / {pr['peer']} = {ratio:.2f}x wall, "
                            f"{cratio:.2f}x per CPU-second"
                        )
        summary(rows)
    if args.accuracy:
        run_accuracy(args, device)
    if args.plot:
        for p in plot(
            HERE / "results", ROOT / "docs" / "img", args.plot_since, tuple(args.plot_devices)
        ):
            print("wrote", p)
    return 0


CHILD_TAG = "BENCH_ROW_JSON: "


def measure_in_child(args, variant: str, n: int, steps: int) -> dict:
    """:func:`measure` in a fresh Python process (same platform, dtype and environment)."""
    import subprocess

    cmd = [
        sys.executable,
        str(Path(__file__).resolve()),
        "--child",
        "--variants",
        variant,
        "--sizes",
        str(n),
        "--steps",
        str(steps),
        "--repeats",
        str(args.repeats),
        "--dtype",
        args.dtype,
    ]
    if args.device:
        cmd += ["--device", args.device]
    if args.gpu_kernel:
        cmd += ["--gpu-kernel", args.gpu_kernel]
    if args.kernel_block:
        cmd += ["--kernel-block", args.kernel_block]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    for line in proc.stdout.splitlines():
        if line.startswith(CHILD_TAG):
            return json.loads(line[len(CHILD_TAG) :])
    tail = (proc.stderr or proc.stdout).strip().splitlines()[-3:]
    raise RuntimeError(f"child exited {proc.returncode}: {' | '.join(tail)}")


def summary(rows: list[dict]) -> None:
    """The table of all sizes, the peers' ratios and the issue-8 targets that these rows test."""
    fleet_rows = [r for r in rows if r.get("bench") == "fleet"]
    if not fleet_rows:
        return
    import harness

    print("\nsummary")
    harness.print_table(
        fleet_rows,
        [
            "variant",
            "n",
            "steps",
            "boat_steps_per_s",
            "boat_steps_per_cpu_s",
            "compile_s",
            "bytes_per_boat",
            "loadavg",
        ],
    )
    by = {(r["variant"], r["n"]): r for r in fleet_rows}
    peers = [r for r in rows if r.get("bench") == "peer"]
    if peers:
        ratio_rows = []
        for pr in peers:
            wj = by.get(("work_unit", pr["n"]))
            if wj:
                ratio_rows.append(
                    {
                        "peer": pr["peer"],
                        "n": pr["n"],
                        "peer_boat_steps_per_s": pr["boat_steps_per_s"],
                        "wavejax_boat_steps_per_s": wj["boat_steps_per_s"],
                        "ratio": wj["boat_steps_per_s"] / pr["boat_steps_per_s"],
                        "ratio_per_cpu_s": (
                            wj.get("boat_steps_per_cpu_s", float("nan"))
                            / pr.get("boat_steps_per_cpu_s", float("nan"))
                        ),
                    }
                )
        harness.print_table(
            ratio_rows,
            [
                "peer",
                "n",
                "peer_boat_steps_per_s",
                "wavejax_boat_steps_per_s",
                "ratio",
                "ratio_per_cpu_s",
            ],
        )
    for n in sorted({r["n"] for r in fleet_rows}):
        if ("lod", n) in by and ("work_unit", n) in by:
            ratio = by[("lod", n)]["boat_steps_per_s"] / by[("work_unit", n)]["boat_steps_per_s"]
            print(f"LOD 90 % cheap / all full at N={n}: {ratio:.2f}x")
    worst = max(r["compile_s"] for r in fleet_rows)
    print(f"longest compile: {worst:.1f} s (target ≤ {TARGETS['compile_s']:.0f} s)")


if __name__ == "__main__":
    sys.exit(main())

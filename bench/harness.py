"""The benchmark protocol shared by every script in bench/ (STYLE.md example 12).

Compile time is measured apart from run time (``jit(f).lower(*args).compile()``), every timed call
ends with ``block_until_ready``, warm-up calls are discarded, and the figure is the median of at
least five timed repeats. Each measurement is printed as a table row and appended as one JSON line
to ``bench/results/<name>.jsonl`` together with the device kind, versions, dtype and XLA flags.
"""

from __future__ import annotations

import json
import os
import platform
import statistics
import time
from typing import Any, Callable

import jax

# WAVEJAX_BENCH_RESULTS redirects the JSON lines (the GPU suite writes them straight to $OUT, so
# that what a run measured comes back even when the run is stopped at its time limit).
RESULTS = os.environ.get("WAVEJAX_BENCH_RESULTS") or os.path.join(os.path.dirname(__file__),
                                                                  "results")


def environment() -> dict[str, Any]:
    dev = jax.devices()[0]
    return {
        "device_kind": dev.device_kind,
        "platform": dev.platform,
        "device_count": jax.device_count(),
        "jax": jax.__version__,
        "python": platform.python_version(),
        "cpu_count": os.cpu_count(),
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "x64": bool(jax.config.jax_enable_x64),
        # the host is shared on the development machine: every figure carries the load it ran at
        "loadavg": _loadavg(),
    }


def _loadavg() -> list[float] | None:
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:
        return None


# Process CPU seconds (all threads) of the last compile_fn call: on a shared host the wall time
# of a compile measures the scheduler's share as much as the compiler.
LAST_COMPILE_CPU_S = float("nan")


def compile_fn(fn: Callable, *args, static_argnums=(), donate_argnums=()):
    """Return ``(compiled, seconds)`` for ``jit(fn)`` on these arguments."""
    global LAST_COMPILE_CPU_S
    c0 = time.process_time()
    t0 = time.perf_counter()
    compiled = jax.jit(fn, static_argnums=static_argnums,
                       donate_argnums=donate_argnums).lower(*args).compile()
    wall = time.perf_counter() - t0
    LAST_COMPILE_CPU_S = time.process_time() - c0
    return compiled, wall


def time_compiled(compiled, *args, repeats: int = 5, warmup: int = 1) -> dict[str, float]:
    """Median / min wall seconds of ``compiled(*args)`` over ``repeats`` after ``warmup`` calls."""
    for _ in range(warmup):
        jax.block_until_ready(compiled(*args))
    times = []
    for _ in range(max(repeats, 1)):
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(*args))
        times.append(time.perf_counter() - t0)
    return {"median_s": statistics.median(times), "min_s": min(times), "repeats": len(times)}


def peak_memory_bytes() -> int | None:
    """Peak device memory in use, where the backend reports it (GPU); ``None`` on CPU."""
    try:
        stats = jax.devices()[0].memory_stats()
    except Exception:  # noqa: BLE001 - backends without stats raise various errors
        return None
    if not stats:
        return None
    return int(stats.get("peak_bytes_in_use", stats.get("bytes_in_use", 0)))


def record(name: str, row: dict[str, Any]) -> None:
    os.makedirs(RESULTS, exist_ok=True)
    row = dict(environment(), **row, timestamp=time.strftime("%Y-%m-%dT%H:%M:%S"))
    with open(os.path.join(RESULTS, f"{name}.jsonl"), "a") as fh:
        fh.write(json.dumps(row) + "\n")


def print_table(rows: list[dict[str, Any]], columns: list[str]) -> None:
    def fmt(v):
        if isinstance(v, float):
            return f"{v:.3g}" if abs(v) < 1e4 else f"{v:.3e}"
        return str(v)

    cells = [[fmt(r.get(c, "")) for c in columns] for r in rows]
    widths = [max(len(c), *(len(x[i]) for x in cells)) if cells else len(c)
              for i, c in enumerate(columns)]
    print("  ".join(c.rjust(w) for c, w in zip(columns, widths, strict=True)))
    for x in cells:
        print("  ".join(v.rjust(w) for v, w in zip(x, widths, strict=True)))


def tile_fleet(params, pos, yaw, dtype):
    """A one-boat fleet's per-boat driver params tiled to ``N = len(pos)`` boats, and the N
    bodies at rest at ``pos [N, 3]`` with yaw ``yaw [N]`` (rad). Returns ``(params, bodies)``.

    Building N boats this way costs no per-boat host work (the scenario loader is run for one)."""
    import jax.numpy as jnp
    import numpy as np

    from wavejax import math as wm
    from wavejax.body import BodyState

    n = len(pos)

    def tile(x):
        return jnp.asarray(np.repeat(np.asarray(x)[:1], n, axis=0))

    params = params.replace(driver=tile(params.driver), route=jax.tree_util.tree_map(
        tile, params.route), route_index=tile(params.route_index),
        chase_slot=tile(params.chase_slot), tracks=jax.tree_util.tree_map(tile, params.tracks))
    bodies = BodyState(position=jnp.asarray(pos, dtype),
                       rotation=wm.quat_from_yaw(jnp.asarray(yaw, dtype)),
                       velocity=jnp.zeros((n, 3), dtype), angular_velocity=jnp.zeros((n, 3), dtype))
    return params, bodies

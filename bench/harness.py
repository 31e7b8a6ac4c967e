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
RESULTS = os.environ.get("WAVEJAX_BENCH_RESULTS") or os.path.join(
    os.path.dirname(__file__), "results"
)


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
    compiled = (
        jax.jit(fn, static_argnums=static_argnums, donate_argnums=donate_argnums)
        .lower(*args)
        .compile()
    )
    wall = time.perf_counter() - t0
    LAST_COMPILE_CPU_S = time.process_time() - c0
    return compiled, wall


def xla_cost(compiled, n: int) -> dict[str, float]:
    """XLA's own cost analysis of ``compiled``, per boat: flops, transcendentals and bytes
    accessed. A ``lax.scan`` counts its body once, so for a rollout this is one step's cost plus
    the program's once-only work (the initial forces: small). Bytes accessed sum every kernel's
    operands and results, a static estimate of the memory traffic a step makes when its
    intermediates do not stay in cache."""
    try:
        ca = compiled.cost_analysis()
    except Exception:  # some backends have none
        return {}
    ca = (ca[0] if ca else {}) if isinstance(ca, (list, tuple)) else (ca or {})
    keys = {
        "flops": "xla_flops_per_boat",
        "transcendentals": "xla_transcendentals_per_boat",
        "bytes accessed": "xla_bytes_per_boat",
    }
    return {out: float(ca[k]) / n for k, out in keys.items() if k in ca}


def format_cost(cost: dict[str, float]) -> str:
    """``xla_cost``'s figures on one line: ``flops 9.7e+04, transcendentals 54, bytes 1.7e+04``."""
    return ", ".join(
        f"{k.removeprefix('xla_').removesuffix('_per_boat')} {v:.4g}" for k, v in cost.items()
    )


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
    widths = [
        max(len(c), *(len(x[i]) for x in cells)) if cells else len(c) for i, c in enumerate(columns)
    ]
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

    params = params.replace(
        driver=tile(params.driver),
        route=jax.tree_util.tree_map(tile, params.route),
        route_index=tile(params.route_index),
        chase_slot=tile(params.chase_slot),
        tracks=jax.tree_util.tree_map(tile, params.tracks),
    )
    bodies = BodyState(
        position=jnp.asarray(pos, dtype),
        rotation=wm.quat_from_yaw(jnp.asarray(yaw, dtype)),
        velocity=jnp.zeros((n, 3), dtype),
        angular_velocity=jnp.zeros((n, 3), dtype),
    )
    return params, bodies


def trace_breakdown(compiled, args, calls: int, trace_dir: str):
    """Where a compiled program's time goes: a ``jax.profiler`` trace of ``calls`` calls of
    ``compiled(*args)`` (after one untraced warm-up), each leaf event's time summed by op and by
    the ``jax.named_scope`` of ``wavejax.fleet.step`` its HLO metadata names (a fusion takes the
    scope most of its ops come from).

    On a GPU only the device's own events (its kernels and copies) count; on CPU the thunks of
    the host threads (wall time on each thread, so on a loaded machine they include waits).
    Returns ``{"scopes": Counter(scope -> µs), "ops": Counter(op -> µs), "op_counts":
    Counter(op -> events), "op_scope": {op: scope}, "events": n, "device_us": sum,
    "wall_s": the traced calls' wall}``.
    """
    import glob

    jax.block_until_ready(compiled(*args))
    t0 = time.perf_counter()
    with jax.profiler.trace(trace_dir, create_perfetto_trace=True):
        for _ in range(calls):
            jax.block_until_ready(compiled(*args))
    wall = time.perf_counter() - t0
    path = sorted(glob.glob(os.path.join(trace_dir, "**", "*.trace.json.gz"), recursive=True))[-1]
    out = breakdown_from(compiled.as_text(), path)
    out["wall_s"] = wall
    return out


def op_scope_of(op_name: str) -> str | None:
    """The stage an HLO ``op_name`` belongs to: the first two ``jax.named_scope`` levels inside
    the step (``physics/probe_sampling``), from ``…/closed_call/…`` (jax ≤ 0.10) or
    ``…/eval_jaxpr/…`` (jax 0.11); ``vmap(x)`` and ``jit(x)`` count as ``x``, and the primitive
    (the last part) is dropped."""
    import re

    m = re.search(r"(?:closed_call|eval_jaxpr)/(.*)", op_name)
    if not m:
        return None
    parts = []
    for part in m.group(1).split("/")[:-1]:
        while True:
            w = re.fullmatch(r"(?:vmap|jit|jvp|transpose)\((.*)\)", part)
            if not w:
                break
            part = w.group(1)
        if (
            re.fullmatch(r"\w+", part)
            and part not in ("cond", "while", "body", "scan")
            and not part.startswith("branch_")
        ):
            parts.append(part)
        if len(parts) == 2:
            break
    return "/".join(parts) if parts else None


def conditionals_of(hlo_text: str) -> list[str]:
    """The ``op_name``s of the ``conditional`` instructions left in an optimised HLO text (one
    per ``lax.cond`` that XLA kept: on a GPU each copies its predicate to the host and waits for
    it before the branch is launched, unless command buffers take conditionals)."""
    import re

    out = []
    for line in hlo_text.splitlines():
        if " = " in line and re.search(r"[\s)] ?conditional\(", line):
            m = re.search(r'op_name="([^"]*)"', line)
            out.append(m.group(1) if m else line.strip()[:80])
    return out


def fusions_of_both_branches(hlo_text: str) -> list[str]:
    """The fusions of an optimised HLO text that hold operations of both branches of one
    ``lax.cond`` (by their ``op_name``s, ``…/branch_0_fun/…`` and ``…/branch_1_fun/…`` under the
    same prefix): where XLA turned a conditional into a select, so that every element pays for
    both branches (``waves._dispatch``'s radial path, say)."""
    import re

    out = []
    for comp in re.split(r"\n(?=\S)", hlo_text):
        if not comp.startswith("%fused"):
            continue
        seen = set()
        for op in re.findall(r'op_name="([^"]*)"', comp):
            m = re.search(r"^(.*?)/branch_(\d+)_fun/", op)
            if m:
                seen.add((m.group(1), m.group(2)))
        if any((p, "0") in seen and (p, "1") in seen for p, _ in seen):
            out.append(comp.split(" ", 1)[0].lstrip("%"))
    return out


def breakdown_from(hlo_text: str, trace_path: str) -> dict:
    """:func:`trace_breakdown`'s tables from an optimised HLO text and a ``*.trace.json.gz`` of
    it (also offline, from the files ``bench/trace_ops.py --save`` keeps)."""
    import collections
    import gzip
    import re

    txt = hlo_text
    name_re = re.compile(r'op_name="([^"]+)"')
    comp_scope = {}
    for m in re.finditer(r"\n%?([\w.\-]+) [^\n]*\{\n(.*?)\n\}", txt, re.S):
        ops = collections.Counter(sc for sc in map(op_scope_of, name_re.findall(m.group(2))) if sc)
        if ops:
            comp_scope[m.group(1)] = ops.most_common(1)[0][0]
    inst_scope = {}
    for m in re.finditer(r"%([\w.\-]+) = [^\n]*", txt):
        line = m.group(0)
        c = re.search(r"calls=%([\w.\-]+)", line)
        sc = name_re.search(line)
        sc = op_scope_of(sc.group(1)) if sc else None
        if c and c.group(1) in comp_scope:
            inst_scope[m.group(1)] = comp_scope[c.group(1)]
        elif sc:
            inst_scope[m.group(1)] = sc
    with gzip.open(trace_path) as fh:
        trace = json.load(fh)
    events = trace["traceEvents"] if isinstance(trace, dict) else trace
    pname = {
        e.get("pid"): str(e.get("args", {}).get("name", ""))
        for e in events
        if e.get("ph") == "M" and e.get("name") == "process_name"
    }
    gpu_pids = {p for p, nm in pname.items() if "GPU" in nm or "gpu" in nm}
    scopes, ops, counts = collections.Counter(), collections.Counter(), collections.Counter()
    op_scope = {}
    n_events = 0
    for e in events:
        name = e.get("name", "")
        if e.get("ph") != "X":
            continue
        if gpu_pids:
            if e.get("pid") not in gpu_pids:
                continue
            op = str(e.get("args", {}).get("hlo_op", "") or name)
        else:
            # Leaf thunks only: the executor, Python frames and control-flow containers (cond,
            # while) hold other thunks and would count them twice.
            if name.startswith(("ThunkExecutor", "$", "Pjit", "end:", "cond", "while", "Common")):
                continue
            op = name
        dur = e.get("dur", 0)
        n_events += 1
        ops[op] += dur
        counts[op] += 1
        op_scope[op] = inst_scope.get(op, inst_scope.get(name, "other"))
        scopes[op_scope[op]] += dur
    return {
        "scopes": scopes,
        "ops": ops,
        "op_counts": counts,
        "op_scope": op_scope,
        "events": n_events,
        "device_us": sum(ops.values()),
    }

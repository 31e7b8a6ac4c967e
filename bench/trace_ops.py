"""Where a variant's fused rollout spends its time, op by op and scope by scope (issue 8).

    python bench/trace_ops.py [--variant work_unit] [--boats 1000000] [--steps 10]
                              [--calls 2] [--top 25] [--device cpu|gpu] [--repeats R]
    python bench/trace_ops.py --from HLO.txt.gz TRACE.json.gz --steps 10 --calls 2

(``--from``: the same tables from the files ``--save`` kept, read offline, nothing run; with
``--bytes``, also each kernel's bytes and bandwidth, its fused arithmetic, and the time by
kind of kernel.)

The fleet of ``bench/run.py``'s variant is built, a ``--steps`` rollout compiled, and
``--calls`` calls traced with ``jax.profiler`` (:func:`harness.trace_breakdown`). Printed: the
time per step by the named scopes of ``wavejax.fleet.step``, the ``--top`` ops (GPU: kernels and
copies by their HLO op; CPU: thunks) with their share and events per step, the events per step
and, on a GPU, how busy the device was (kernel time over wall time: well below 1 means the step
waits on launches rather than on arithmetic or memory). One JSON line goes to
``bench/results/trace_<device>.jsonl``.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
for _p in (str(HERE.parent), str(HERE)):
    if _p not in sys.path:
        sys.path.insert(0, _p)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--variant", default="work_unit")
    ap.add_argument("--boats", type=int, default=1_000_000)
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--calls", type=int, default=2)
    ap.add_argument("--top", type=int, default=25)
    ap.add_argument("--device", choices=("cpu", "gpu"), default=None)
    ap.add_argument(
        "--repeats",
        type=int,
        default=0,
        help="also time the rollout first (median of this many calls, ≥ 5)",
    )
    ap.add_argument("--no-record", action="store_true")
    ap.add_argument(
        "--keep",
        choices=("on", "off", "barrier"),
        default="on",
        help="off: waves._keep stores nothing; barrier: it is an "
        "optimization_barrier instead of a lax.cond (experiments: _keep "
        "exists for XLA:CPU's fusion; does the GPU need it?)",
    )
    ap.add_argument(
        "--ring",
        type=int,
        default=None,
        help="the wave-push ring buffer's slots (default: the fleet's longest "
        "smoothing, as the loader sizes it; 16 was the fixed size before)",
    )
    ap.add_argument("--trace", choices=("on", "off"), default="on")
    ap.add_argument(
        "--save",
        default=None,
        help="folder to write the optimised HLO and the raw trace to (gzipped)",
    )
    ap.add_argument(
        "--from",
        dest="from_files",
        nargs=2,
        metavar=("HLO", "TRACE"),
        default=None,
        help="print the tables of a saved HLO (.txt.gz) and trace (.json.gz) and exit",
    )
    ap.add_argument(
        "--bytes",
        action="store_true",
        help="with --from: the bytes each kernel's operands and results hold (from "
        "the HLO: an upper bound on its memory traffic; in-place updates count "
        "their whole buffer), its bandwidth, its fused arithmetic per output "
        "element, and the time by kind of kernel",
    )
    args = ap.parse_args(argv)
    if args.from_files:
        return print_saved(*args.from_files, args.steps * args.calls, args.top, args.bytes)
    if args.trace == "off" and not args.repeats:
        ap.error("--trace off measures nothing without --repeats")

    import run as bench_run

    bench_run._setup_platform(args.device, "float32")
    import harness
    import jax

    from wavejax import fleet, waves

    if args.keep == "off":
        waves._keep = lambda c, *xs: xs if len(xs) > 1 else xs[0]
    elif args.keep == "barrier":

        def _barrier(c, *xs):
            out = jax.lax.optimization_barrier(xs)
            return out if len(xs) > 1 else out[0]

        waves._keep = _barrier

    t0 = time.perf_counter()
    config, params, state, _ = bench_run.build_fleet(args.variant, args.boats, ring_size=args.ring)
    jax.block_until_ready(state)
    print(
        f"built {args.boats} boats ({args.variant}) in {time.perf_counter() - t0:.1f} s", flush=True
    )

    def run(p, s):
        return fleet.rollout(config, p, s, args.steps, outputs=bench_run.OUTPUTS)

    compiled, compile_s = harness.compile_fn(run, params, state)
    cost = harness.xla_cost(compiled, args.boats)
    if cost:
        print(f"XLA cost analysis per boat-step: {harness.format_cost(cost)}", flush=True)
    both = harness.fusions_of_both_branches(compiled.as_text())
    print(f"fusions holding both branches of a lax.cond: {len(both)} {both[:6]}", flush=True)
    cost["fusions_of_both_branches"] = len(both)
    timing = {}
    if args.repeats:
        timing = harness.time_compiled(compiled, params, state, repeats=max(5, args.repeats))
        timing["boat_steps_per_s"] = args.boats * args.steps / timing["median_s"]
        print(
            f"untraced: {timing['boat_steps_per_s']:.4g} boat-steps/s "
            f"(median of {timing['repeats']} calls of {args.steps} steps)",
            flush=True,
        )
    device = jax.devices()[0]
    row = {
        "variant": args.variant,
        "keep": args.keep,
        "n": args.boats,
        "steps": args.steps,
        "ring": int(state.forces.ring_size),
        "compile_s": compile_s,
        **cost,
        **timing,
    }
    if args.trace == "off":
        if not args.no_record:
            harness.record(f"trace_{device.platform}", {"bench": "timing", **row})
        return 0
    trace_dir = tempfile.mkdtemp(prefix="wavejax_trace_")
    tb = harness.trace_breakdown(compiled, (params, state), args.calls, trace_dir)
    if args.save:
        tag = f"{args.variant}_{args.boats}" + ("" if args.keep == "on" else f"_keep{args.keep}")
        save_artifacts(compiled, trace_dir, Path(args.save), tag)
    per_step = args.calls * args.steps
    dev_us = tb["device_us"] or 1.0
    wall_ms = 1e3 * tb["wall_s"] / per_step
    print(
        f"{device.device_kind}: {wall_ms:.3f} ms per step wall (traced), "
        f"{dev_us / 1e3 / per_step:.3f} ms of events per step, "
        f"{tb['events'] / per_step:.0f} events per step, compile {compile_s:.1f} s"
    )
    scopes, ops = tables(tb, per_step, args.top)
    if not args.no_record:
        harness.record(
            f"trace_{device.platform}",
            {
                "bench": "trace",
                **row,
                "wall_ms_per_step": wall_ms,
                "event_ms_per_step": dev_us / 1e3 / per_step,
                "events_per_step": tb["events"] / per_step,
                "scopes_ms_per_step": {r["scope"]: r["ms_per_step"] for r in scopes},
                "top_ops": ops,
            },
        )
    return 0


def tables(tb: dict, per_step: int, top: int) -> tuple[list[dict], list[dict]]:
    """Print and return the per-scope and the ``top`` per-op rows of a trace breakdown."""
    import harness

    dev_us = tb["device_us"] or 1.0
    scopes = [
        {"scope": k, "ms_per_step": v / 1e3 / per_step, "share": v / dev_us}
        for k, v in tb["scopes"].most_common()
    ]
    ops = [
        {
            "op": k,
            "scope": tb["op_scope"].get(k, "other"),
            "ms_per_step": v / 1e3 / per_step,
            "share": v / dev_us,
            "events_per_step": tb["op_counts"][k] / per_step,
        }
        for k, v in tb["ops"].most_common(top)
    ]
    harness.print_table(scopes, ["scope", "ms_per_step", "share"])
    harness.print_table(ops, ["op", "scope", "ms_per_step", "share", "events_per_step"])
    return scopes, ops


def print_saved(
    hlo_path: str, trace_path: str, per_step: int, top: int, with_bytes: bool = False
) -> int:
    """The tables of a saved HLO and trace (``per_step``: the steps the trace covers)."""
    import gzip

    import harness

    opener = gzip.open if hlo_path.endswith(".gz") else open
    with opener(hlo_path, "rt") as fh:
        hlo = fh.read()
    tb = harness.breakdown_from(hlo, trace_path)
    print(
        f"{tb['device_us'] / 1e3 / per_step:.3f} ms of events per step, "
        f"{tb['events'] / per_step:.0f} events per step ({per_step} steps traced)"
    )
    tables(tb, per_step, top)
    if with_bytes:
        bytes_tables(hlo, tb, per_step, top)
    return 0


_ARITHMETIC = (
    "add",
    "subtract",
    "multiply",
    "divide",
    "round-nearest-even",
    "round-nearest-afz",
    "floor",
    "ceil",
    "sqrt",
    "rsqrt",
    "exponential",
    "log",
    "sine",
    "cosine",
    "tanh",
    "abs",
    "negate",
    "maximum",
    "minimum",
    "select",
    "compare",
    "and",
    "or",
    "xor",
    "not",
    "shift-left",
    "shift-right-logical",
    "convert",
    "atan2",
    "power",
)


def kernel_bytes(hlo: str) -> dict[str, int]:
    """Per instruction of ``hlo`` that moves data (in the step's loop or once per call): the
    bytes of its operands and results (:func:`hlo_traffic.kernels`)."""
    import hlo_traffic

    return {r["name"]: r["in"] + r["out"] for r in hlo_traffic.kernels(hlo, entry=True)}


def fusion_arithmetic(hlo: str) -> dict[str, tuple[int, int]]:
    """Per fusion of ``hlo``: ``(arithmetic instructions in its fused computation, elements of
    its largest output)``. For an elementwise fusion the product is its instruction count per
    launch (an estimate: XLA:GPU may contract a multiply and an add into one FMA)."""
    import math
    import re

    import hlo_traffic

    comps = hlo_traffic.computations(hlo)
    out = {}
    for comp in comps.values():
        for line in comp["lines"]:
            m = hlo_traffic._INSTR.match(line)
            if not m or m.group(3) != "fusion":
                continue
            called = re.search(r"calls=%?([\w.\-]+)", line)
            body = comps.get(called.group(1), {"lines": []}) if called else {"lines": []}
            n_ops = sum(
                1
                for b in body["lines"]
                if (i := hlo_traffic._INSTR.match(b)) and i.group(3) in _ARITHMETIC
            )
            dims = [
                math.prod(int(d) for d in g.split(",") if d)
                for g in re.findall(r"\[([0-9,]*)\]", m.group(2))
            ]
            out[m.group(1)] = (n_ops, max(dims, default=0))
    return out


def kernel_kind(op: str) -> str:
    """A kernel's kind from its name: what its root does (XLA names fusions after it)."""
    for kind in (
        "scatter",
        "gather",
        "dynamic_update_slice",
        "concatenate",
        "reduce",
        "transpose",
        "copy",
        "slice",
    ):
        if kind in op:
            return kind
    return "other"


def bytes_tables(hlo: str, tb: dict, per_step: int, top: int) -> None:
    """Print the ``top`` kernels with their bytes and bandwidth, then the time by kind."""
    import collections

    import harness

    nbytes = kernel_bytes(hlo)
    arith = fusion_arithmetic(hlo)
    rows = []
    for op, us in tb["ops"].most_common():
        ms = us / 1e3 / per_step
        launches = tb["op_counts"][op] / per_step
        b = nbytes.get(op)
        mb = None if b is None else b * launches / 1e6  # per step
        n_ops, elems = arith.get(op, (0, 0))
        rows.append(
            {
                "op": op,
                "scope": tb["op_scope"].get(op, "other"),
                "ms_per_step": ms,
                "MB_per_step": mb,
                "launches_per_step": launches,
                "TB_per_s": None if not mb or not ms else mb / ms / 1e3,
                "ops_per_elem": n_ops or None,
                "Tops_per_s": (
                    n_ops * elems * launches / (ms * 1e-3) / 1e12 if n_ops and ms else None
                ),
            }
        )
    harness.print_table(
        rows[:top],
        ["op", "scope", "ms_per_step", "MB_per_step", "TB_per_s", "ops_per_elem", "Tops_per_s"],
    )
    kinds = collections.defaultdict(lambda: [0.0, 0.0, 0])
    for r in rows:
        k = kinds[kernel_kind(r["op"])]
        k[0] += r["ms_per_step"]
        k[1] += r["MB_per_step"] or 0.0
        k[2] += r["launches_per_step"]
    by_kind = [
        {"kind": k, "ms_per_step": v[0], "MB_per_step": v[1], "launches_per_step": v[2]}
        for k, v in sorted(kinds.items(), key=lambda kv: -kv[1][0])
    ]
    harness.print_table(by_kind, ["kind", "ms_per_step", "MB_per_step", "launches_per_step"])
    total_mb = sum(r["MB_per_step"] or 0.0 for r in rows)
    total_ms = sum(r["ms_per_step"] for r in rows)
    print(
        f"all kernels: {total_ms:.3f} ms and at most {total_mb:.0f} MB per step "
        f"({total_mb / total_ms / 1e3:.2f} TB/s)"
    )
    times = [r["ms_per_step"] for r in rows]
    for lo, hi in ((0.05, None), (0.02, 0.05), (0.005, 0.02), (0.0, 0.005)):
        sel = [m for m in times if m >= lo and (hi is None or m < hi)]
        band = f">= {1e3 * lo:.0f} us" if hi is None else f"{1e3 * lo:.0f}-{1e3 * hi:.0f} us"
        print(f"kernels of {band}: {len(sel)}, {sum(sel):.3f} ms per step")


def save_artifacts(compiled, trace_dir: str, out: Path, tag: str) -> None:
    """Write ``compiled``'s optimised HLO and the newest trace under ``out``, gzipped, for
    reading off the machine that ran them."""
    import gzip
    import shutil

    out.mkdir(parents=True, exist_ok=True)
    with gzip.open(out / f"hlo_{tag}.txt.gz", "wt") as fh:
        fh.write(compiled.as_text())
    traces = sorted(Path(trace_dir).rglob("*.trace.json.gz"))
    if traces:
        shutil.copy(traces[-1], out / f"trace_{tag}.json.gz")


if __name__ == "__main__":
    sys.exit(main())

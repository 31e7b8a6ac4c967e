"""The finite-difference sampler with and without its GPU kernel, in one process.

    python bench/ab_gpu_kernel.py [--points M] [--rounds R] [--repeats K] [--blocks 256x4 ...]
                                  [--no-record]

``waves.sample`` at ``M`` points and one time (as in a fleet step), the layers an argument, for the
work unit's finite differences (δ = 0.5 m, 3 rounds) and the cheapest ones at the accuracy bar
(δ = 0.005 m, 5 rounds), each with ``SamplingConfig.gpu_kernel`` "off" (XLA's fusion) and
"auto" (:mod:`wavejax.gerstner_kernel`), and ``analytic/exact1`` for the equal-accuracy ratio,
with its root evaluated (XLA) and extrapolated (``exact1x``: XLA, and the exact kernel).
``--blocks`` also times the kernel at other points per program × warps, ``--shared`` the
kernel with the neighbours' phases shared (``gerstner_kernel.SHARE_PHASES``),
``--computed-terms`` the exact kernel both ways, its coefficients read from the packed
constants (``auto packed``) and formed by every thread (``auto computed``;
``gerstner_kernel.EXACT_PACKED_TERMS``). Prints the table, the
best-of ratios and each form's error against the float64 exact surface (height m, normal deg)
on the first 65,536 points; rows go to ``bench/results/gpu_kernel_<platform>.jsonl``.
"""

from __future__ import annotations

import os
import sys

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import harness  # noqa: E402
from ab_sincos import ab_parser  # noqa: E402
from run import exact_surface, parse_kernel_block  # noqa: E402

from wavejax import gerstner_kernel as gk  # noqa: E402
from wavejax import waves  # noqa: E402

MODES = {
    "fd(δ=0.5)/iter3": dict(height_mode=0, height_iterations=3, normal_mode=0),
    "fd(δ=0.005)/iter5": dict(
        height_mode=0, height_iterations=5, normal_mode=0, normal_sample_offset=0.005
    ),
    "analytic/exact1": dict(height_mode=1, normal_mode=1, exact_iterations=1),
    # the root's values extrapolated from the step's sums (SamplingConfig.exact_root)
    "analytic/exact1x": dict(
        height_mode=1, normal_mode=1, exact_iterations=1, exact_root="extrapolate"
    ),
}
CHECK = 1 << 16


def errors(s, ref):
    h, n = np.asarray(s.height, np.float64)[:CHECK], np.asarray(s.normal, np.float64)[:CHECK]
    cos = np.clip(np.sum(n * ref[1], -1) / np.linalg.norm(n, axis=-1), -1, 1)
    return float(np.max(np.abs(h - ref[0]))), float(np.degrees(np.max(np.arccos(cos))))


def main(argv=None) -> list[dict]:
    ap = ab_parser(__doc__)
    ap.add_argument("--blocks", nargs="*", default=[], help="more kernel shapes, e.g. 512x4")
    ap.add_argument("--shared", action="store_true", help="also the shared-phases form")
    ap.add_argument(
        "--computed-terms",
        action="store_true",
        help="time the exact kernel both ways: reading its coefficients from the "
        "packed constants (auto packed) and forming them itself (auto "
        "computed; gerstner_kernel.EXACT_PACKED_TERMS)",
    )
    ap.add_argument(
        "--no-off", action="store_true", help="time the kernels only (not XLA's form of each mode)"
    )
    ap.add_argument(
        "--modes",
        nargs="*",
        default=list(MODES),
        choices=list(MODES),
        help="the modes to time (default all)",
    )
    a = ap.parse_args(argv)
    modes = {name: MODES[name] for name in a.modes}
    lay = waves.effective_layers(waves.reference_profile())
    rng = np.random.default_rng(1)
    xz = jnp.asarray(rng.uniform(-300, 300, (a.points, 2)), jnp.float32)
    t = jnp.asarray(37.3, jnp.float32)
    dev = jax.devices()[0]
    # the float64 NumPy surface at the points and time as float32 represents them
    check = min(CHECK, a.points)
    ref = exact_surface(lay, np.asarray(xz, float)[:check], np.full(check, float(t)))
    forms = [] if a.no_off else [(name, kw, "off", False) for name, kw in modes.items()]
    for shared in (False, True) if a.shared else (False,):
        # the kernels: the finite differences' (both phase forms), the extrapolated exact root's
        forms += [
            (name, kw, "auto", shared)
            for name, kw in modes.items()
            if kw["normal_mode"] == 0 or (kw.get("exact_root") == "extrapolate" and not shared)
        ]
    if a.computed_terms:  # the exact kernel's two forms, named apart
        exact = [f for f in forms if f[2] == "auto" and f[1].get("exact_root") == "extrapolate"]
        forms = [f for f in forms if f not in exact]
        forms += [
            (name, kw, f"auto {terms}", False)
            for name, kw, _, _ in exact
            for terms in ("packed", "computed")
        ]
    packed_terms = gk.EXACT_PACKED_TERMS
    shapes = [(gk.BLOCK, gk.NUM_WARPS)] + [parse_kernel_block(b, "--blocks") for b in a.blocks]
    rows, best = [], {}
    for rnd in range(a.rounds):
        for name, kw, kernel, shared in forms:
            for block, warps in shapes if kernel.startswith("auto") else [(0, 0)]:
                gk.BLOCK, gk.NUM_WARPS = (block, warps) if block else (shapes[0])
                gk.EXACT_BLOCK, gk.EXACT_NUM_WARPS = gk.BLOCK, gk.NUM_WARPS
                gk.SHARE_PHASES = shared
                gk.EXACT_ON_AUTO = True  # "auto" times the exact kernel too
                gk.EXACT_PACKED_TERMS = (
                    packed_terms if kernel == "auto" else kernel == "auto packed"
                )
                cfg = waves.SamplingConfig(**kw, gpu_kernel=kernel.split()[0])
                compiled, comp_s = harness.compile_fn(
                    lambda ly, p, tt, cfg=cfg: waves.sample(ly, p, tt, cfg, 0.02), lay, xz, t
                )
                tm = harness.time_compiled(compiled, lay, xz, t, repeats=a.repeats, warmup=1)
                eh, en = errors(compiled(lay, xz, t), ref)
                form = (
                    f"{kernel}"
                    + (f" {block}x{warps}" if block else "")
                    + (" shared" if shared else "")
                )
                row = {
                    "bench": "gpu_kernel",
                    "mode": name,
                    "form": form,
                    "round": rnd,
                    "points": a.points,
                    "device_kind": dev.device_kind,
                    **tm,
                    "compile_s": comp_s,
                    "height_err_m": eh,
                    "normal_err_deg": en,
                }
                rows.append(row)
                key = (name, form)
                best[key] = min(best.get(key, np.inf), tm["min_s"])
                print(
                    f"{name:18s} {form:20s} r{rnd} min {1e3 * tm['min_s']:8.3f} ms  median "
                    f"{1e3 * tm['median_s']:8.3f} ms  height err {eh:.2e} m  normal err "
                    f"{en:.3f} deg",
                    flush=True,
                )
                if not a.no_record:
                    harness.record(f"gpu_kernel_{dev.platform}", row)
    gk.BLOCK, gk.NUM_WARPS = gk.EXACT_BLOCK, gk.EXACT_NUM_WARPS = shapes[0]
    gk.SHARE_PHASES = False
    gk.EXACT_PACKED_TERMS = packed_terms
    print(f"\n{dev.device_kind}, {a.points} points, best of {a.rounds} x {a.repeats}:")
    ex = best.get(("analytic/exact1", "off"), np.nan)
    for (name, form), v in sorted(best.items()):
        off = best.get((name, "off"), v)
        print(
            f"  {name:18s} {form:20s} {1e3 * v:8.3f} ms  off/this {off / v:5.2f}x  "
            f"this/exact1 {v / ex:5.2f}x"
        )
    return rows


if __name__ == "__main__":
    main()

"""The sampler with ``math.sincos32`` against its previous form, in one process.

    python bench/ab_sincos.py [--points M] [--rounds R] [--repeats K] [--no-record] [--count]

``previous``: session 8's float32 sin/cos (Cody–Waite reduction by π/2, Cephes polynomials, the
quadrant by selects), kept here only for this comparison. ``current``: ``wavejax.math.sincos32``
(reduction by π, the sign from the multiple's parity). For three sampling modes (the work unit's
finite differences, the cheapest finite differences at the accuracy bar, ``analytic/exact1``),
each form is compiled with the layers as an argument (as in the fleet step) and timed, rounds
alternating. Prints the table and the best-of ratios; one JSON line per measurement in
``bench/results/sincos_<platform>.jsonl``. On a CPU, run it under
``XLA_FLAGS=--xla_cpu_multi_thread_eigen=false taskset -c 1`` for one thread. ``--count``
instead prints, per form and mode, the arithmetic instructions (HLO, bitcasts, broadcasts, slices
and the like left out) of the compiled program's largest fusion and of all its fusions: a static
measure for a platform where nothing can be timed.
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import os
import re
import sys

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import harness  # noqa: E402

from wavejax import math as wm  # noqa: E402
from wavejax import waves  # noqa: E402

_TWO_OVER_PI = 0.6366197723675814
_PIO2 = (1.5703125, 4.837512969970703125e-4, 7.549789948768648e-8)

MODES = {
    "fd(δ=0.5)/iter3": dict(height_mode=0, height_iterations=3, normal_mode=0),
    "fd(δ=0.005)/iter5": dict(
        height_mode=0, height_iterations=5, normal_mode=0, normal_sample_offset=0.005
    ),
    "analytic/exact1": dict(height_mode=1, normal_mode=1, exact_iterations=1),
}


def previous_sincos32(x):
    """Session 8's form (the quadrant of a reduction by π/2 chosen by selects)."""
    j = jnp.round(x * _TWO_OVER_PI)
    y = ((x - j * _PIO2[0]) - j * _PIO2[1]) - j * _PIO2[2]
    z = y * y
    s = y + y * z * (-1.6666654611e-1 + z * (8.3321608736e-3 + z * -1.9515295891e-4))
    c = (
        1.0
        - 0.5 * z
        + z * z * (4.166664568298827e-2 + z * (-1.388731625493765e-3 + z * 2.443315711809948e-5))
    )
    quad = j - 4.0 * jnp.floor(j * 0.25)
    odd = (quad == 1.0) | (quad == 3.0)
    sn = jnp.where(odd, c, s)
    cs = jnp.where(odd, s, c)
    sn = jnp.where(quad >= 2.0, -sn, sn)
    cs = jnp.where((quad == 1.0) | (quad == 2.0), -cs, cs)
    return sn, cs


@contextlib.contextmanager
def sincos_form(fn):
    """``wavejax.math.sincos32`` is ``fn`` inside (``math.sincos`` looks it up when traced)."""
    current = wm.sincos32
    wm.sincos32 = fn
    try:
        yield
    finally:
        wm.sincos32 = current


_FREE = {
    "bitcast",
    "broadcast",
    "parameter",
    "constant",
    "slice",
    "reshape",
    "get-tuple-element",
    "tuple",
    "concatenate",
    "transpose",
    "copy",
    "iota",
}


def fusion_instructions(hlo_text: str) -> list[int]:
    """Arithmetic instructions of each fused computation of an optimised HLO text."""
    counts = []
    for comp in re.split(r"\n(?=\S)", hlo_text):
        if comp.lstrip("%").startswith("fused"):
            ops = collections.Counter(
                m.group(1) for m in re.finditer(r"= \S+(?: \S+)*? ([a-z][\w-]*)\(", comp)
            )
            counts.append(sum(v for k, v in ops.items() if k not in _FREE))
    return counts


def ab_rounds(
    forms: dict,
    modes: dict,
    lay,
    xz,
    t,
    rounds: int,
    repeats: int,
    bench: str,
    record: str | None,
    dt: float = 0.02,
):
    """Time ``waves.sample`` for every form (name → a context manager factory, entered while
    compiling) and mode (name → ``SamplingConfig`` kwargs), the layers as an argument, rounds
    alternating so that a machine's drift hits every form alike. Rows go to ``record`` (a
    ``bench/results`` name) unless it is ``None``. Returns the rows and, per form, the best-of
    ratios' table (printed): ``{(form, mode): min seconds}``."""
    dev = jax.devices()[0]
    rows = []
    for rnd in range(rounds):
        for form, enter in forms.items():
            for name, kw in modes.items():
                cfg = waves.SamplingConfig(**kw)
                with enter():
                    compiled, comp_s = harness.compile_fn(
                        lambda ly, p, tt, cfg=cfg: waves.sample(ly, p, tt, cfg, dt), lay, xz, t
                    )
                tm = harness.time_compiled(compiled, lay, xz, t, repeats=repeats, warmup=1)
                row = {
                    "bench": bench,
                    "form": form,
                    "mode": name,
                    "round": rnd,
                    "points": int(xz.shape[0]),
                    "device_kind": dev.device_kind,
                    **tm,
                    "samples_per_s": xz.shape[0] / tm["median_s"],
                    "compile_s": comp_s,
                }
                rows.append(row)
                print(
                    f"{form:10s} {name:18s} r{rnd}  min {1e3 * tm['min_s']:8.3f} ms  "
                    f"median {1e3 * tm['median_s']:8.3f} ms",
                    flush=True,
                )
                if record:
                    harness.record(record, row)
    best = {}
    for r in rows:
        k = (r["form"], r["mode"])
        best[k] = min(best.get(k, np.inf), r["min_s"])
    first, last = list(forms)[0], list(forms)[-1]
    print(f"\n{dev.device_kind}, {xz.shape[0]} points, best of {rounds} × {repeats}:")
    for name in modes:
        p, c = best[(first, name)], best[(last, name)]
        print(f"  {name:18s} {first} {1e3 * p:8.3f} ms  {last} {1e3 * c:8.3f} ms  {p / c:5.2f}x")
    return rows, best


def ab_parser(doc: str) -> argparse.ArgumentParser:
    """The A/B scripts' common options: points, rounds, repeats per round, no recording."""
    ap = argparse.ArgumentParser(description=doc.split("\n\n")[0])
    ap.add_argument("--points", type=int, default=1 << 18)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=9)
    ap.add_argument("--no-record", action="store_true")
    return ap


def main(argv=None) -> list[dict]:
    ap = ab_parser(__doc__)
    ap.add_argument("--count", action="store_true", help="static instruction counts, no timing")
    a = ap.parse_args(argv)
    current = wm.sincos32
    lay = waves.effective_layers(waves.reference_profile())
    rng = np.random.default_rng(1)
    xz = jnp.asarray(rng.uniform(-300, 300, (a.points, 2)), jnp.float32)
    t = jnp.asarray(rng.uniform(0, 100, a.points), jnp.float32)
    dev = jax.devices()[0]
    rows = []
    if a.count:
        for form, fn in (("previous", previous_sincos32), ("current", current)):
            for i, part in ((1, "cosine"), (0, "sine")):  # one output alone: one fusion
                text = jax.jit(lambda v, fn=fn, i=i: fn(v)[i]).lower(t).compile().as_text()
                print(
                    f"{dev.platform}: {form:9s} a {part} alone: "
                    f"{sum(fusion_instructions(text))} arithmetic HLO instructions"
                )
        for form, fn in (("previous", previous_sincos32), ("current", current)):
            for name, kw in MODES.items():
                cfg = waves.SamplingConfig(**kw)
                with sincos_form(fn):
                    text = (
                        jax.jit(lambda ly, p, tt, cfg=cfg: waves.sample(ly, p, tt, cfg, 0.02))
                        .lower(lay, xz, t)
                        .compile()
                        .as_text()
                    )
                c = fusion_instructions(text)
                rows.append(
                    {"form": form, "mode": name, "largest_fusion": max(c), "all_fusions": sum(c)}
                )
                print(
                    f"{dev.platform}: {form:9s} {name:18s} largest fusion {max(c):6d}  "
                    f"all fusions {sum(c):6d}  (arithmetic HLO instructions)",
                    flush=True,
                )
        return rows
    forms = {
        "previous": lambda: sincos_form(previous_sincos32),
        "current": lambda: sincos_form(current),
    }
    rows, best = ab_rounds(
        forms,
        MODES,
        lay,
        xz,
        t,
        a.rounds,
        a.repeats,
        "sincos",
        None if a.no_record else f"sincos_{dev.platform}",
    )
    fd, ex = "fd(δ=0.005)/iter5", "analytic/exact1"
    for form in ("previous", "current"):
        print(f"  {form}: {fd} / {ex} = {best[(form, fd)] / best[(form, ex)]:.2f}x")
    return rows


if __name__ == "__main__":
    main()

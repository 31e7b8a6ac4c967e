"""The GPU kernels' arithmetic, counted: the equations of each kernel body's ``jnp`` function
(:func:`wavejax.gerstner_kernel.heights`, :func:`~wavejax.gerstner_kernel.exact_values`, what the
kernels run on one block) traced on a block of points, split into per-point equations (a result
of the block's shape) and per-thread ones (scalars: the per-layer constants, which on a GPU every
thread computes for itself).

    python bench/kernel_ops.py [--block 256]

Prints a table of primitives per point for ``fd(δ=0.005)/iter5`` (the accuracy bar's finite
differences), ``fd(δ=0.5)/iter3`` (the work unit's) and ``analytic/exact1x`` (the exact kernel,
its coefficients packed and computed), and the bound those counts put on the ratio of the two
methods' times at an H100's rates (128 float32 results and 16 special-function results a
clock per SM, every multiply-add pair fused).
"""

from __future__ import annotations

import argparse
import collections
import functools
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from wavejax import gerstner_kernel as gk  # noqa: E402
from wavejax import waves  # noqa: E402

SPECIAL = ("sin", "cos", "rsqrt", "floor", "div")  # one special-function (or conversion) op


def count(fn, pack_shape, block: int) -> tuple[collections.Counter, collections.Counter]:
    """``(per-point, per-thread scalar)`` primitive counts of ``fn(const, px, pz, None)``."""
    packed = jnp.ones(pack_shape, jnp.float32)
    px = jnp.ones((block,), jnp.float32)
    jaxpr = jax.make_jaxpr(lambda c, x, z: fn(lambda r, i: c[r, i], x, z, None))(packed, px, px)
    vec, scal = collections.Counter(), collections.Counter()

    def walk(jx):
        for e in jx.eqns:
            inner = e.params.get("jaxpr")
            if inner is not None:  # a nested jit (jnp.where and friends): count its body
                walk(getattr(inner, "jaxpr", inner))
                continue
            shapes = [getattr(v.aval, "shape", None) for v in e.outvars]
            if (block,) in shapes:
                vec[e.primitive.name] += 1
            elif all(s == () for s in shapes) and e.primitive.name != "squeeze":
                scal[e.primitive.name] += 1

    walk(jaxpr.jaxpr)
    return vec, scal


def clocks(c: collections.Counter) -> float:
    """Clocks a point per SM at an H100's rates: the float32 pipe (128 a clock; a mul and an
    add fuse) against the special-function pipe (16 a clock), whichever is longer."""
    fma = max(c["mul"], c["add"] + c["sub"])
    other = sum(v for k, v in c.items() if k not in SPECIAL + ("mul", "add", "sub"))
    special = sum(c[k] for k in SPECIAL)
    return max((fma + other) / 128.0, special / 16.0)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--block", type=int, default=256)
    a = ap.parse_args(argv)
    forms = {
        "fd(δ=0.005)/iter5": (
            functools.partial(gk.heights, iterations=5, tile=waves.TILE),
            gk.PACK_SHAPE,
            None,
        ),
        "fd(δ=0.5)/iter3": (
            functools.partial(gk.heights, iterations=3, tile=waves.TILE),
            gk.PACK_SHAPE,
            None,
        ),
        "exact1x packed": (
            functools.partial(gk.exact_values, steps=1, tile=waves.TILE),
            gk.EXACT_PACK_SHAPE,
            True,
        ),
        "exact1x computed": (
            functools.partial(gk.exact_values, steps=1, tile=waves.TILE),
            gk.EXACT_PACK_SHAPE,
            False,
        ),
    }
    counts, was = {}, gk.EXACT_PACKED_TERMS
    try:
        for name, (fn, shape, packed) in forms.items():
            if packed is not None:
                gk.EXACT_PACKED_TERMS = packed
            counts[name] = count(fn, shape, a.block)
    finally:
        gk.EXACT_PACKED_TERMS = was
    prims = sorted({p for v, _ in counts.values() for p in v})
    print(f"per point ({a.block} points a block)")
    print(f"{'primitive':16s}" + "".join(f"{n:>20s}" for n in forms))
    for p in prims:
        print(f"{p:16s}" + "".join(f"{counts[n][0][p]:20d}" for n in forms))
    print(f"{'all':16s}" + "".join(f"{sum(counts[n][0].values()):20d}" for n in forms))
    print(f"{'scalar/thread':16s}" + "".join(f"{sum(counts[n][1].values()):20d}" for n in forms))
    print(f"{'clocks/pt/SM':16s}" + "".join(f"{clocks(counts[n][0]):20.2f}" for n in forms))
    bound = clocks(counts["fd(δ=0.005)/iter5"][0]) / clocks(counts["exact1x packed"][0])
    print(
        f"\nat an H100's rates, with both kernels at their bound, fd(δ=0.005)/iter5 takes "
        f"{bound:.2f}x analytic/exact1x"
    )
    return {n: (dict(v), dict(s)) for n, (v, s) in counts.items()}


if __name__ == "__main__":
    main()

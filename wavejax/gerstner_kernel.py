"""The finite-difference sampler's four height queries as one GPU kernel (Pallas, Triton).

:func:`wavejax.waves.sample` in finite-difference mode asks, per point, for the height at ``xz``
and ``t``, at ``xz + (δ, 0)``, at ``xz + (0, δ)`` and at ``xz`` and ``t − dt``, each by the fixed
point of SPEC §3.3 (``s ← r − Σ Q A d cos φ(s)``) and ``Y = Σ A sin φ(s)``. On a GPU that
arithmetic is the largest part of the step (``docs/benchmarks.md``). This module computes exactly
those formulas for the directional layers in one Pallas kernel, with the hardware's approximate
sine and cosine (``sin.approx.f32`` / ``cos.approx.f32``: one special-function instruction each,
absolute error about 1e-6 for the phases that occur, under float32's own 2e-6 rad of phase
rounding at |φ| ≈ 30 rad) in place of XLA's polynomial ones. The tile split of the query and the
tile phases are those of :mod:`wavejax.waves` (``waves._pack_fd`` packs the per-call constants in
the layout of :data:`PACK_SHAPE`'s rows below).

Everything here is arithmetic on arrays: :func:`heights` is plain ``jnp`` (what Pallas'
interpreter runs in the tests), and the kernel body calls it on one block of points.
:mod:`wavejax.waves` decides where the kernel runs (a GPU, float32, directional layers, the
iterated height mode, ``SamplingConfig.gpu_kernel``), falls back to its own ``jnp`` path under a
``vmap`` with batched layers, and keeps that path's derivatives (a ``custom_jvp``).
"""

from __future__ import annotations

import functools
from typing import Callable

import jax
import jax.numpy as jnp

Array = jax.Array

NUM_LAYERS = 8
BLOCK = 256  # points per program
NUM_WARPS = 4
# The phases' form (an A/B knob for bench/ab_gpu_kernel.py, read when a program is traced):
# False, each of the four queries splits its own point into a tile and computes its own 8 tile
# phases; True, the three neighbours reuse the first query's tile and phases (the offsets δ are
# then exact rather than float32's ``(xz + δ) − xz``, and the earlier time's phases are the
# first's plus a per-layer constant), a third fewer instructions outside the sine and cosine.
SHARE_PHASES = False

# Rows of the packed constants (columns: the 8 layers); row G holds the per-call scalars.
(KX, KZ, QDX, QDZ, DB3, AMP, WL, SX_STEP, SX_LO, SZ_STEP, SZ_LO,
 TPH0, WRT0, TPH3, WRT3, G) = range(16)
# Columns of row G: the offset's tiles and rests for t (0-3) and t − dt (4-7), then δ, then
# (the shared form) the rest point's shift from t to t − dt. Row DB3: the phases' shift.
MX0, OX0, MZ0, OZ0, MX3, OX3, MZ3, OZ3, DELTA, DRX3, DRZ3 = range(11)
PACK_SHAPE = (16, 16)


def _round(x):
    """Round to nearest (ties up: any integer serves the tile split and the phase reduction).
    Pallas's Triton lowering has no ``round``; exact here, where ``|x| < 2^22``."""
    return jnp.floor(x + 0.5)


def _frac(x):
    return x - _round(x)


def _approx(op: str, x: Array) -> Array:
    from jax.experimental.pallas import triton as plgpu

    (y,) = plgpu.elementwise_inline_asm(
        f"{op}.approx.ftz.f32 $0, $1;", args=[x], constraints="=r,r", pack=1,
        result_shape_dtypes=[jax.ShapeDtypeStruct(x.shape, x.dtype)])
    return y


def heights(const: Callable[[int, int], Array], px: Array, pz: Array, mw: Array | None, *,
            iterations: int, tile: float, shared: bool = False, sin=jnp.sin, cos=jnp.cos):
    """The four heights ``(h(xz, t), h(xz + (δ, 0), t), h(xz + (0, δ), t), h(xz, t − dt))`` (m).

    ``const(row, layer)`` reads the packed constants (:data:`PACK_SHAPE`); ``px, pz`` world
    points (m), any shape; ``mw`` the minimum wavelength per point (m) or ``None`` (no filter);
    ``shared`` the phases' form (:data:`SHARE_PHASES`). ``sin``/``cos`` are the sine and cosine
    to use.
    """
    two_pi = 2.0 * jnp.pi
    inv_tile = 1.0 / tile  # a power of two: exact
    layers = range(NUM_LAYERS)
    kx = [const(KX, i) for i in layers]
    kz = [const(KZ, i) for i in layers]
    qdx = [const(QDX, i) for i in layers]
    qdz = [const(QDZ, i) for i in layers]
    amp = [const(AMP, i) for i in layers]
    if mw is not None:
        keep = [const(WL, i) >= mw for i in layers]
        qdx = [jnp.where(k, v, 0.0) for k, v in zip(keep, qdx, strict=True)]
        qdz = [jnp.where(k, v, 0.0) for k, v in zip(keep, qdz, strict=True)]
        amp = [jnp.where(k, v, 0.0) for k, v in zip(keep, amp, strict=True)]

    def split(x, z, tset):
        """The rest point's remainder and the 8 layers' phases at its tile, time set ``tset``."""
        tph, wrt, mx, ox, mz, oz = ((TPH0, WRT0, MX0, OX0, MZ0, OZ0) if tset == 0 else
                                    (TPH3, WRT3, MX3, OX3, MZ3, OZ3))
        nx, nz = _round(x * inv_tile), _round(z * inv_tile)
        rx = (x - nx * tile) - const(G, ox)
        rz = (z - nz * tile) - const(G, oz)
        nx, nz = nx - const(G, mx), nz - const(G, mz)
        beta = []
        for i in layers:
            cyc = ((_frac(nx * const(SX_STEP, i)) + _frac(nz * const(SZ_STEP, i)) + const(tph, i))
                   + (nx * const(SX_LO, i) + nz * const(SZ_LO, i)))
            beta.append(two_pi * _frac(cyc) + const(wrt, i))
        return rx, rz, beta

    def solve(rx, rz, beta):
        """SPEC §3.3's rounds from the remainder, then ``Y``."""
        sx, sz = rx, rz
        for _ in range(iterations):
            dx = dz = None
            for i in layers:
                c = cos(beta[i] + kx[i] * sx + kz[i] * sz)
                dx = qdx[i] * c if dx is None else dx + qdx[i] * c
                dz = qdz[i] * c if dz is None else dz + qdz[i] * c
            sx, sz = rx - dx, rz - dz
        y = None
        for i in layers:
            v = amp[i] * sin(beta[i] + kx[i] * sx + kz[i] * sz)
            y = v if y is None else y + v
        return y

    d = const(G, DELTA)
    if not shared:
        return (solve(*split(px, pz, 0)), solve(*split(px + d, pz, 0)),
                solve(*split(px, pz + d, 0)), solve(*split(px, pz, 3)))
    rx, rz, beta = split(px, pz, 0)
    beta3 = [b + const(DB3, i) for i, b in zip(layers, beta, strict=True)]
    return (solve(rx, rz, beta), solve(rx + d, rz, beta), solve(rx, rz + d, beta),
            solve(rx + const(G, DRX3), rz + const(G, DRZ3), beta3))


def _kernel(c_ref, px_ref, pz_ref, *refs, iterations, tile, shared, approx, has_mw):
    if has_mw:
        mw_ref, *outs = refs
        mw = mw_ref[...]
    else:
        outs, mw = refs, None
    trig = dict(sin=functools.partial(_approx, "sin"), cos=functools.partial(_approx, "cos")) \
        if approx else {}
    hs = heights(lambda r, i: c_ref[r, i], px_ref[...], pz_ref[...], mw, iterations=iterations,
                 tile=tile, shared=shared, **trig)
    for o, h in zip(outs, hs, strict=True):
        o[...] = h


def kernel_heights(packed: Array, px: Array, pz: Array, mw: Array | None, *, iterations: int,
                   tile: float, shared: bool = False, approx: bool = True,
                   interpret: bool = False):
    """:func:`heights` on flat ``[M]`` float32 points, by the kernel (``interpret`` on a CPU,
    where ``approx`` must be off: the approximate instructions are the GPU's)."""
    from jax.experimental import pallas as pl
    from jax.experimental.pallas import triton as plgpu

    m = px.shape[0]
    if m == 0:  # an empty buffer (a LOD tier's, say): no grid to launch
        return tuple(jnp.zeros((0,), px.dtype) for _ in range(4))
    pad = (-m) % BLOCK
    args = [px, pz] + ([mw] if mw is not None else [])
    if pad:
        args = [jnp.pad(a, (0, pad)) for a in args]
    mp = m + pad
    spec = pl.BlockSpec((BLOCK,), lambda i: (i,))
    out = pl.pallas_call(
        functools.partial(_kernel, iterations=iterations, tile=tile, shared=shared,
                          approx=approx, has_mw=mw is not None),
        out_shape=[jax.ShapeDtypeStruct((mp,), px.dtype)] * 4,
        grid=(mp // BLOCK,),
        in_specs=[pl.BlockSpec(PACK_SHAPE, lambda i: (0, 0))] + [spec] * len(args),
        out_specs=[spec] * 4,
        compiler_params=plgpu.CompilerParams(num_warps=NUM_WARPS, num_stages=1),
        interpret=interpret,
    )(packed, *args)
    return tuple(o[:m] for o in out) if pad else tuple(out)

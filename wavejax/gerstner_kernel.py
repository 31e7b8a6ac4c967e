"""The sampler's GPU kernels (Pallas, Triton): the finite-difference sampler's four height
queries, and the exact mode's sample with its root values extrapolated.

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

The exact mode with ``exact_root="extrapolate"`` (:func:`exact_values`) takes one fixed-point
round, its Chebyshev steps, and the root's height, slopes and ``∂h/∂t`` from the last step's
sums by their Taylor series: :func:`taylor_terms` (each sum's coefficient per layer) and
:func:`extrapolate` (the step and the series) are shared with :mod:`wavejax.waves`' ``jnp`` path,
so the two compute the same formulas.
"""

from __future__ import annotations

import functools
from typing import Callable

import jax
import jax.numpy as jnp

Array = jax.Array

NUM_LAYERS = 8
# A program's points and warps: the finite-difference kernel's (BLOCK, NUM_WARPS) and the exact
# kernel's (EXACT_BLOCK, EXACT_NUM_WARPS), read when a program is traced (bench/ab_gpu_kernel.py
# --blocks and bench/run.py --kernel-block set them for A/Bs).
BLOCK = 256
NUM_WARPS = 4
EXACT_BLOCK = 256
EXACT_NUM_WARPS = 4
# The phases' form (an A/B knob for bench/ab_gpu_kernel.py, read when a program is traced):
# False, each of the four queries splits its own point into a tile and computes its own 8 tile
# phases; True, the three neighbours reuse the first query's tile and phases (the offsets δ are
# then exact rather than float32's ``(xz + δ) − xz``, and the earlier time's phases are the
# first's plus a per-layer constant), a third fewer instructions outside the sine and cosine.
SHARE_PHASES = False
# Whether "auto" picks the exact kernel (kernel_exact) on a GPU. On since session 18, when its
# tests ran on a card (H100, jax 0.11.2: tests/test_exact_root.py -k auto) and its A/B on the
# same card gave the jnp path's errors at 2.40x its speed (docs/benchmarks.md, session 17). A
# switch, so that the A/B and the lowering test can compare both choices.
EXACT_ON_AUTO = True

# Rows of the packed constants (columns: the 8 layers); row G holds the per-call scalars.
(KX, KZ, QDX, QDZ, DB3, AMP, WL, SX_STEP, SX_LO, SZ_STEP, SZ_LO, TPH0, WRT0, TPH3, WRT3, G) = range(
    16
)
# Columns of row G: the offset's tiles and rests for t (0-3) and t − dt (4-7), then δ, then
# (the shared form) the rest point's shift from t to t − dt. Row DB3: the phases' shift.
MX0, OX0, MZ0, OZ0, MX3, OX3, MZ3, OZ3, DELTA, DRX3, DRZ3 = range(11)
PACK_SHAPE = (16, 16)
# The exact kernel's constants: rows 0-15 as above, for the time t alone (rows DB3, TPH3, WRT3
# unused), then per layer the wavenumber, ω, the direction and Q·A; in row G, after the offsets
# for t, the offset velocity and Σ|Q A| (the step's clamp). Triton's blocks are powers of two.
K, OMEGA, DIRX, DIRZ, QA = range(16, 21)
OVX, OVZ, QA_SUM = 11, 12, 13
# Rows 32-63: each term's per-layer coefficient (TERMS below: the order of :func:`layer_terms`
# with every sum), read when EXACT_PACKED_TERMS is on.
TERM_ROW = 32
EXACT_PACK_SHAPE = (64, 16)
# Whether the exact kernel reads its terms' coefficients from the packed constants (computed once
# per call outside) rather than forming them from k, ω, d, Q·A and A. Triton has no scalar unit:
# a per-layer constant costs every thread its multiplies, and with 2 points a thread the
# coefficients' 705 multiplies added about 40 % to the per-point arithmetic
# (bench/kernel_ops.py). Both forms compute the same float32 products (the interpreted kernel
# gives the same bits). On since session 20's A/B on an H100 (bench/ab_gpu_kernel.py
# --computed-terms, 2^23 points, 8 rounds of 9): 0.757 ms against 0.808 ms at best, faster in 7
# of the 8 rounds; the kernels' tests passed on the card both ways.
EXACT_PACKED_TERMS = True


def _round(x):
    """Round to nearest (ties up: any integer serves the tile split and the phase reduction).
    Pallas's Triton lowering has no ``round``; exact here, where ``|x| < 2^22``."""
    return jnp.floor(x + 0.5)


def _frac(x):
    return x - _round(x)


def _approx(op: str, x: Array) -> Array:
    from jax.experimental.pallas import triton as plgpu

    (y,) = plgpu.elementwise_inline_asm(
        f"{op}.approx.ftz.f32 $0, $1;",
        args=[x],
        constraints="=r,r",
        pack=1,
        result_shape_dtypes=[jax.ShapeDtypeStruct(x.shape, x.dtype)],
    )
    return y


def _split(const, x, z, tile: float, tset: int):
    """The rest point's remainder in its tile and the 8 layers' phases at the tile (rad), for
    the time set ``tset`` (0: ``t``, 3: ``t − dt``), as :func:`wavejax.waves._prepare` has them."""
    tph, wrt, mx, ox, mz, oz = (
        (TPH0, WRT0, MX0, OX0, MZ0, OZ0) if tset == 0 else (TPH3, WRT3, MX3, OX3, MZ3, OZ3)
    )
    inv_tile = 1.0 / tile  # a power of two: exact
    nx, nz = _round(x * inv_tile), _round(z * inv_tile)
    rx = (x - nx * tile) - const(G, ox)
    rz = (z - nz * tile) - const(G, oz)
    nx, nz = nx - const(G, mx), nz - const(G, mz)
    beta = []
    for i in range(NUM_LAYERS):
        cyc = (_frac(nx * const(SX_STEP, i) + nz * const(SZ_STEP, i)) + const(tph, i)) + (
            nx * const(SX_LO, i) + nz * const(SZ_LO, i)
        )
        beta.append((2.0 * jnp.pi) * cyc + const(wrt, i))
    return rx, rz, beta


def _layer_coefficients(const, mw):
    """Per layer ``(kx, kz, Q A dx, Q A dz, A)`` from the packed constants, the layers shorter
    than ``mw`` (m, per point; ``None``: none) left out."""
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
    return kx, kz, qdx, qdz, amp


def _solve(coefs, rx, rz, beta, iterations, sin, cos):
    """SPEC §3.3's rounds from the remainder ``(rx, rz)`` (m) and the tile phases ``beta``, then
    ``Y = Σ A sin φ(s)`` (m)."""
    kx, kz, qdx, qdz, amp = coefs
    layers = range(NUM_LAYERS)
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


def height_at(
    const: Callable[[int, int], Array],
    px: Array,
    pz: Array,
    *,
    iterations: int,
    tile: float,
    sin=jnp.sin,
    cos=jnp.cos,
) -> Array:
    """The height ``h(xz, t)`` (m) alone, the first of :func:`heights`' four (the LOD kernel's
    single-point query, :mod:`wavejax.lod_kernel`)."""
    coefs = _layer_coefficients(const, None)
    return _solve(coefs, *_split(const, px, pz, tile, 0), iterations, sin, cos)


def heights(
    const: Callable[[int, int], Array],
    px: Array,
    pz: Array,
    mw: Array | None,
    *,
    iterations: int,
    tile: float,
    shared: bool = False,
    sin=jnp.sin,
    cos=jnp.cos,
):
    """The four heights ``(h(xz, t), h(xz + (δ, 0), t), h(xz + (0, δ), t), h(xz, t − dt))`` (m).

    ``const(row, layer)`` reads the packed constants (:data:`PACK_SHAPE`); ``px, pz`` world
    points (m), any shape; ``mw`` the minimum wavelength per point (m) or ``None`` (no filter);
    ``shared`` the phases' form (:data:`SHARE_PHASES`). ``sin``/``cos`` are the sine and cosine
    to use.
    """

    def split(x, z, tset):
        return _split(const, x, z, tile, tset)

    coefs = _layer_coefficients(const, mw)

    def solve(rx, rz, beta):
        return _solve(coefs, rx, rz, beta, iterations, sin, cos)

    d = const(G, DELTA)
    if not shared:
        return (
            solve(*split(px, pz, 0)),
            solve(*split(px + d, pz, 0)),
            solve(*split(px, pz + d, 0)),
            solve(*split(px, pz, 3)),
        )
    rx, rz, beta = split(px, pz, 0)
    beta3 = [b + const(DB3, i) for i, b in enumerate(beta)]
    return (
        solve(rx, rz, beta),
        solve(rx + d, rz, beta),
        solve(rx, rz + d, beta),
        solve(rx + const(G, DRX3), rz + const(G, DRZ3), beta3),
    )


def _reciprocal(x):
    return 1.0 / x


def layer_terms(
    qa,
    amp,
    k,
    omega,
    dx,
    dz,
    *,
    disp=False,
    y=False,
    deriv=False,
    vel=False,
    curv=False,
    taylor=False,
) -> dict:
    """One directional layer's terms of the sums asked for, ``name: (coefficient, on_sin)``: the
    term is ``coefficient · sin φ`` or ``· cos φ``, with the coefficient a per-layer constant, so
    each term costs one multiply-add per point. ``disp``: ``D = Σ Q A d cos φ`` (dx, dz); ``y``:
    ``Y = Σ A sin φ``; ``deriv``: ``∂D/∂p = −Σ Q A k sin φ d⊗d`` (jxx, jxz, jzz, without the
    identity) and ``∇_p Y = Σ A k cos φ d`` (gx, gz); ``vel``: ``∂X/∂t = Σ Q A ω sin φ d`` (vx,
    vz) and ``∂Y/∂t = −Σ A ω cos φ`` (vy); ``curv``: ``∂²X/∂p² = −Σ Q A k² cos φ d⊗d⊗d`` (txxx,
    txxz, txzz, tzzz); ``taylor``: :func:`taylor_terms` (with ``vel``'s derivatives)."""
    out = {}
    if disp:
        out.update(dx=(qa * dx, False), dz=(qa * dz, False))
    if y:
        out["y"] = (amp, True)
    if deriv:
        w, g = -(qa * k), amp * k
        out.update(
            jxx=(w * (dx * dx), True),
            jxz=(w * (dx * dz), True),
            jzz=(w * (dz * dz), True),
            gx=(g * dx, False),
            gz=(g * dz, False),
        )
    if vel:
        v = qa * omega
        out.update(vx=(v * dx, True), vz=(v * dz, True), vy=(-(amp * omega), False))
    if curv:
        w2 = -(qa * k * k)
        out.update(
            txxx=(w2 * (dx * dx * dx), False),
            txxz=(w2 * (dx * dx * dz), False),
            txzz=(w2 * (dx * dz * dz), False),
            tzzz=(w2 * (dz * dz * dz), False),
        )
    if taylor:
        out.update(taylor_terms(qa, amp, k, omega, dx, dz, vel))
    return out


def term_coefficients(qa, amp, k, omega, dx, dz):
    """Every term's coefficient (:data:`TERMS`' order), each of the layers' shape: the rows
    :data:`TERM_ROW` on of the exact kernel's constants."""
    terms = layer_terms(
        qa, amp, k, omega, dx, dz, disp=True, y=True, deriv=True, vel=True, curv=True, taylor=True
    )
    return [terms[name][0] for name, _, _ in TERMS]


def taylor_terms(qa, amp, k, omega, dx, dz, velocity: bool = True) -> dict:
    """One directional layer's coefficients of the further sums the extrapolated root needs,
    ``name: (coefficient, on_sin)`` (the term is ``coefficient · sin φ`` or ``· cos φ``):
    ``∂²Y/∂p² = −Σ A k² sin φ d⊗d`` (hy..), ``∂³Y/∂p³ = −Σ A k³ cos φ d⊗d⊗d`` (ty...),
    ``∂³X/∂p³ = Σ Q A k³ sin φ d⊗d⊗d⊗d`` (f0-f4: xxxx, xxxz, xxzz, xzzz, zzzz), and with
    ``velocity`` ``∂(∂X/∂t)/∂p = Σ Q A ω k cos φ d⊗d`` (v..) and
    ``∇_p ∂Y/∂t = Σ A ω k sin φ d`` (vy.), each by its independent components."""
    a2, a3, q3 = -(amp * k * k), -(amp * k * k * k), qa * k * k * k
    out = {
        "hyxx": (a2 * (dx * dx), True),
        "hyxz": (a2 * (dx * dz), True),
        "hyzz": (a2 * (dz * dz), True),
        "tyxxx": (a3 * (dx * dx * dx), False),
        "tyxxz": (a3 * (dx * dx * dz), False),
        "tyxzz": (a3 * (dx * dz * dz), False),
        "tyzzz": (a3 * (dz * dz * dz), False),
        "f0": (q3 * (dx * dx * dx * dx), True),
        "f1": (q3 * (dx * dx * dx * dz), True),
        "f2": (q3 * (dx * dx * dz * dz), True),
        "f3": (q3 * (dx * dz * dz * dz), True),
        "f4": (q3 * (dz * dz * dz * dz), True),
    }
    if velocity:
        v1, v2 = qa * omega * k, amp * omega * k
        out.update(
            {
                "vxx": (v1 * (dx * dx), False),
                "vxz": (v1 * (dx * dz), False),
                "vzz": (v1 * (dz * dz), False),
                "vyx": (v2 * dx, True),
                "vyz": (v2 * dz, True),
            }
        )
    return out


def _term_table():
    """``(name, on_sin, in_step)`` of every term of the exact sample, in :func:`layer_terms`'
    order: ``in_step`` the terms of the sums at each Chebyshev step (the displacement, its
    first and second derivatives), the rest only at the last pass."""
    one = 1.0
    step = layer_terms(one, one, one, one, one, one, disp=True, deriv=True, curv=True)
    every = layer_terms(
        one,
        one,
        one,
        one,
        one,
        one,
        disp=True,
        y=True,
        deriv=True,
        vel=True,
        curv=True,
        taylor=True,
    )
    return tuple((name, on_sin, name in step) for name, (_, on_sin) in every.items())


def chebyshev_step(e, sx, sz, rx, rz, recip=_reciprocal):
    """Chebyshev's step ``−J⁻¹ (F + ½ X''[u, u])``, ``u = J⁻¹ F``, ``F = s + D(s) − r``, from the
    sums ``e`` at ``s`` (attributes as ``waves._Eval``'s). ``J⁻¹`` is formed once for both solves
    (two solves made XLA:CPU split the pass into seven fusions); ``recip`` is ``1/x``."""
    fx, fz = sx + e.dx - rx, sz + e.dz - rz
    det = e.jxx * e.jzz - e.jxz * e.jxz
    inv = recip(jnp.where(jnp.abs(det) > 1e-12, det, 1e-12))
    ixx, ixz, izz = e.jzz * inv, -e.jxz * inv, e.jxx * inv
    ux, uz = ixx * fx + ixz * fz, ixz * fx + izz * fz
    uxx, uxz, uzz = ux * ux, 2.0 * ux * uz, uz * uz
    gx = fx + 0.5 * (e.txxx * uxx + e.txxz * uxz + e.txzz * uzz)
    gz = fz + 0.5 * (e.txxz * uxx + e.txzz * uxz + e.tzzz * uzz)
    return -(ixx * gx + ixz * gz), -(ixz * gx + izz * gz)


def clamp_root(ax, az, sx, sz, rx, rz, qa_sum, rsqrt=jax.lax.rsqrt):
    """The point ``s + Δ``, pulled back to within ``Σ|Q A|`` of ``r`` (where the root lies; only
    where the map folds is there anything to pull)."""
    ex, ez = (sx + ax) - rx, (sz + az) - rz
    n2 = ex * ex + ez * ez
    lim = qa_sum * qa_sum
    f = jnp.where(n2 > lim, qa_sum * rsqrt(jnp.where(n2 > lim, n2, 1.0)), 1.0)
    return rx + f * ex, rz + f * ez


def extrapolate(e, ax, az, velocity: bool = True):
    """The root's values from the sums ``e`` at ``s`` and the step ``Δ = (ax, az)`` to the root,
    by their Taylor series: ``Y`` to third order, ``∇_p Y`` and ``J`` to second, ``∂X/∂t`` and
    ``∂Y/∂t`` to first. Returns ``(Y, (gx, gz), (jxx, jxz, jzz), (vx, vy, vz) or None)``."""
    axx, axz, azz = ax * ax, ax * az, az * az
    y = (
        e.y
        + (e.gx * ax + e.gz * az)
        + 0.5 * (e.hyxx * axx + 2.0 * e.hyxz * axz + e.hyzz * azz)
        + (
            e.tyxxx * (axx * ax)
            + 3.0 * e.tyxxz * (axx * az)
            + 3.0 * e.tyxzz * (ax * azz)
            + e.tyzzz * (azz * az)
        )
        * (1.0 / 6.0)
    )
    grad = (
        e.gx
        + e.hyxx * ax
        + e.hyxz * az
        + 0.5 * (e.tyxxx * axx + 2.0 * e.tyxxz * axz + e.tyxzz * azz),
        e.gz
        + e.hyxz * ax
        + e.hyzz * az
        + 0.5 * (e.tyxxz * axx + 2.0 * e.tyxzz * axz + e.tyzzz * azz),
    )
    jac = (
        e.jxx + e.txxx * ax + e.txxz * az + 0.5 * (e.f0 * axx + 2.0 * e.f1 * axz + e.f2 * azz),
        e.jxz + e.txxz * ax + e.txzz * az + 0.5 * (e.f1 * axx + 2.0 * e.f2 * axz + e.f3 * azz),
        e.jzz + e.txzz * ax + e.tzzz * az + 0.5 * (e.f2 * axx + 2.0 * e.f3 * axz + e.f4 * azz),
    )
    vel = None
    if velocity:
        vel = (
            e.vx + e.vxx * ax + e.vxz * az,
            e.vy + e.vyx * ax + e.vyz * az,
            e.vz + e.vxz * ax + e.vzz * az,
        )
    return y, grad, jac, vel


def solve2(a00, a01, a10, a11, b0, b1, recip=_reciprocal):
    """Solve a 2×2 system in closed form (under clamping these Jacobians have det ≥ 0.05);
    ``recip`` is ``1/x``."""
    det = a00 * a11 - a01 * a10
    inv = recip(jnp.where(jnp.abs(det) > 1e-12, det, 1e-12))
    return (a11 * b0 - a01 * b1) * inv, (a00 * b1 - a10 * b0) * inv


def root_values(y, grad, jac, vel, ovx, ovz, recip=_reciprocal):
    """``(h, hx, hz, ∂h/∂t)``: the slopes ``∇h = J⁻ᵀ ∇_p Y`` (``J`` symmetric) and
    ``∂h/∂t = ∂Y/∂t − ∇h · (∂X/∂t + offset_velocity)`` (``None`` without ``vel``)."""
    hx, hz = solve2(jac[0], jac[1], jac[1], jac[2], *grad, recip=recip)
    return y, hx, hz, None if vel is None else height_rate(vel, hx, hz, ovx, ovz)


def height_rate(vel, hx, hz, ovx, ovz):
    """``∂h/∂t = ∂Y/∂t − ∇h · (∂X/∂t + offset_velocity)`` from ``vel = (∂X/∂t, ∂Y/∂t, ∂Z/∂t)``
    (x, y, z) and the slopes."""
    return vel[1] - hx * (vel[0] + ovx) - hz * (vel[2] + ovz)


TERMS = _term_table()
assert len(TERMS) == EXACT_PACK_SHAPE[0] - TERM_ROW


class _Sums(dict):
    __getattr__ = dict.__getitem__


def exact_values(
    const: Callable[[int, int], Array],
    px: Array,
    pz: Array,
    mw: Array | None,
    *,
    steps: int,
    tile: float,
    sin=jnp.sin,
    cos=jnp.cos,
    rsqrt=jax.lax.rsqrt,
):
    """The exact mode's ``(h, hx, hz, ∂h/∂t)`` at world points ``px, pz`` (m) with its root values
    extrapolated (``SamplingConfig.exact_root="extrapolate"``): one fixed-point round,
    ``steps − 1`` Chebyshev steps, then one pass whose sums give the last step and the root's
    values (:func:`extrapolate`). ``const`` reads :data:`EXACT_PACK_SHAPE`'s constants; ``mw``
    the minimum wavelength per point or ``None``. A layer left out by ``mw`` has its sine and
    cosine zeroed, which zeroes every term it contributes (each carries its A or Q·A)."""
    layers = range(NUM_LAYERS)
    kx = [const(KX, i) for i in layers]
    kz = [const(KZ, i) for i in layers]
    qdx = [const(QDX, i) for i in layers]
    qdz = [const(QDZ, i) for i in layers]
    keep = None if mw is None else [const(WL, i) >= mw for i in layers]
    packed = EXACT_PACKED_TERMS

    def terms_of(i, final):
        """Layer ``i``'s terms, ``name: (coefficient, on_sin)`` (:func:`layer_terms`)."""
        if packed:
            return {
                name: (const(TERM_ROW + j, i), on_sin)
                for j, (name, on_sin, in_step) in enumerate(TERMS)
                if final or in_step
            }
        return layer_terms(
            const(QA, i),
            const(AMP, i),
            const(K, i),
            const(OMEGA, i),
            const(DIRX, i),
            const(DIRZ, i),
            disp=True,
            deriv=True,
            curv=True,
            y=final,
            vel=final,
            taylor=final,
        )

    rx, rz, beta = _split(const, px, pz, tile, 0)

    def trig(i, sx, sz, want_sin=True):
        phi = beta[i] + kx[i] * sx + kz[i] * sz
        sn, cs = (sin(phi) if want_sin else None), cos(phi)
        if keep is not None:
            cs = jnp.where(keep[i], cs, 0.0)
            sn = None if sn is None else jnp.where(keep[i], sn, 0.0)
        return sn, cs

    def sums(sx, sz, final):
        acc = _Sums()

        def add(name, v):
            acc[name] = v if name not in acc else acc[name] + v

        for i in layers:
            sn, cs = trig(i, sx, sz)
            for name, (coef, on_sin) in terms_of(i, final).items():
                add(name, coef * (sn if on_sin else cs))
        acc["jxx"] = 1.0 + acc["jxx"]
        acc["jzz"] = 1.0 + acc["jzz"]
        return acc

    # SPEC §3.3's round from the remainder (cosines only), then the steps
    sx = sz = None
    for i in layers:
        _, cs = trig(i, rx, rz, want_sin=False)
        sx = qdx[i] * cs if sx is None else sx + qdx[i] * cs
        sz = qdz[i] * cs if sz is None else sz + qdz[i] * cs
    sx, sz = rx - sx, rz - sz
    qa_sum = const(G, QA_SUM)
    for n in range(steps):
        e = sums(sx, sz, n == steps - 1)
        nx, nz = clamp_root(*chebyshev_step(e, sx, sz, rx, rz), sx, sz, rx, rz, qa_sum, rsqrt)
        if n < steps - 1:
            sx, sz = nx, nz
    return root_values(*extrapolate(e, nx - sx, nz - sz), const(G, OVX), const(G, OVZ))


def _kernel(c_ref, px_ref, pz_ref, *refs, values, approx, has_mw):
    """A kernel body: ``values(const, px, pz, mw, sin=, cos=)`` (:func:`heights` or
    :func:`exact_values`) on one block, its four outputs stored."""
    if has_mw:
        mw_ref, *outs = refs
        mw = mw_ref[...]
    else:
        outs, mw = refs, None
    trig = (
        dict(sin=functools.partial(_approx, "sin"), cos=functools.partial(_approx, "cos"))
        if approx
        else {}
    )
    vals = values(lambda r, i: c_ref[r, i], px_ref[...], pz_ref[...], mw, **trig)
    for o, v in zip(outs, vals, strict=True):
        o[...] = v


def _launch(body, pack_shape, packed, px, pz, mw, interpret, block, warps):
    """``body`` over blocks of ``block`` points (padded) with ``warps`` warps a program, four
    ``[M]`` outputs."""
    from jax.experimental import pallas as pl
    from jax.experimental.pallas import triton as plgpu

    m = px.shape[0]
    if m == 0:  # an empty buffer (a LOD tier's, say): no grid to launch
        return tuple(jnp.zeros((0,), px.dtype) for _ in range(4))
    pad = (-m) % block
    args = [px, pz] + ([mw] if mw is not None else [])
    if pad:
        args = [jnp.pad(a, (0, pad)) for a in args]
    mp = m + pad
    spec = pl.BlockSpec((block,), lambda i: (i,))
    out = pl.pallas_call(
        body,
        out_shape=[jax.ShapeDtypeStruct((mp,), px.dtype)] * 4,
        grid=(mp // block,),
        in_specs=[pl.BlockSpec(pack_shape, lambda i: (0, 0))] + [spec] * len(args),
        out_specs=[spec] * 4,
        compiler_params=plgpu.CompilerParams(num_warps=warps, num_stages=1),
        interpret=interpret,
    )(packed, *args)
    return tuple(o[:m] for o in out) if pad else tuple(out)


def kernel_heights(
    packed: Array,
    px: Array,
    pz: Array,
    mw: Array | None,
    *,
    iterations: int,
    tile: float,
    shared: bool = False,
    approx: bool = True,
    interpret: bool = False,
):
    """:func:`heights` on flat ``[M]`` float32 points, by the kernel (``interpret`` on a CPU,
    where ``approx`` must be off: the approximate instructions are the GPU's)."""
    values = functools.partial(heights, iterations=iterations, tile=tile, shared=shared)
    return _launch(
        functools.partial(_kernel, values=values, approx=approx, has_mw=mw is not None),
        PACK_SHAPE,
        packed,
        px,
        pz,
        mw,
        interpret,
        BLOCK,
        NUM_WARPS,
    )


def kernel_exact(
    packed: Array,
    px: Array,
    pz: Array,
    mw: Array | None,
    *,
    steps: int,
    tile: float,
    approx: bool = True,
    interpret: bool = False,
):
    """:func:`exact_values` on flat ``[M]`` float32 points, by the kernel: ``(h, hx, hz, ∂h/∂t)``
    (``interpret`` on a CPU, where ``approx`` must be off)."""
    values = functools.partial(exact_values, steps=steps, tile=tile)
    return _launch(
        functools.partial(_kernel, values=values, approx=approx, has_mw=mw is not None),
        EXACT_PACK_SHAPE,
        packed,
        px,
        pz,
        mw,
        interpret,
        EXACT_BLOCK,
        EXACT_NUM_WARPS,
    )

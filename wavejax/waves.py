"""Gerstner waves and the WaterSampler (SPEC §3).

Shapes: a profile has ``NUM_LAYERS = 8`` layers (static); query points are ``xz[..., 2]`` (metres,
world x and z) and every query broadcasts over the leading axes. Time ``t`` is in seconds and
broadcasts against the leading axes of ``xz``.

Pipeline: a :class:`WaveProfile` (what a config file describes, what the wave manager and tweener
edit) is turned once per step into :class:`Layers` (the fully effective per-layer numbers:
wavenumber, angular frequency, amplitude, ``Q·A``, direction or origin) by
:func:`effective_layers`; all queries read ``Layers``.

Queries (the WaterSampler): :func:`height`, :func:`normal`, :func:`vertical_velocity`, and
:func:`sample`, which returns all three while sharing the height samples between them (the
document caches per frame; here a query is computed once and handed on).

How a query is computed (see ``docs/waves.md`` for the measurements behind each choice):

* **Tiles, for float32 far from the origin.** The naive phase ``k (d·p) − ω t`` in float32 is
  off by ~1e-3 rad at 10 km. A query point is split exactly into a multiple of ``TILE`` (16 m) and
  a remainder, and ``t`` into a multiple of ``TIME_TILE`` (8 s) and a remainder. Per call, each
  layer's phase advance per tile step is computed with error-free (double-float) arithmetic and
  reduced mod one cycle; per point the tile part of the phase is then a few exact products. The
  particle search runs on the remainder. The error this leaves is that of float32 numbers of the
  size of a tile, anywhere within ±2¹⁵ tiles (±524 km, 73 h).
* **Our own sin/cos in float32** (Cody–Waite reduction and Cephes polynomials, one shared
  reduction for both): XLA's CPU ``sin``/``cos`` cost ~7× more, and the phases here are always
  small (a tile's worth). float64 uses ``jnp.sin``/``jnp.cos``.
* **Layers unrolled** in Python with per-layer scalars, so that each query is one elementwise loop
  over points (no ``[..., 8]`` temporaries, no reductions over a minor axis of 8).
* **Directional fast path**: a ``lax.cond`` on "is any radial layer active" skips the radial
  distance and direction maths (a ``sqrt`` and a division per layer and round) for the common
  all-directional sea. Both branches are compiled.
"""

from __future__ import annotations

import functools
import math
from decimal import Decimal, getcontext
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.custom_derivatives import SymbolicZero

from wavejax import curves, struct
from wavejax.math import safe_norm

Array = jnp.ndarray

NUM_LAYERS = 8
G = 9.81
MIN_AMPLITUDE = 0.012
STEEPNESS_LIMIT = 0.95

# Enum codes (SPEC §3).
DIRECTIONAL, RADIAL = 0, 1
HEIGHT_ITERATE, HEIGHT_EXACT = 0, 1
NORMAL_FINITE_DIFFERENCE, NORMAL_ANALYTIC = 0, 1

# Precision scheme (module docstring). Both tiles are powers of two, so splits are exact.
TILE = 16.0  # m
TIME_TILE = 8.0  # s
_STEP_BITS = 10  # tile phase steps are rounded to 2^-10 cycles, so n · step is exact for |n| ≤ 2^15


@struct.dataclass
class WaveProfile:
    """A Stylized Water 3 WaveProfile: 8 layers plus global multipliers. Arrays, all traced.

    Per-layer ``[8]``: ``wavelength`` (m), ``amplitude`` (m), ``steepness`` (Q, ≥ 0), ``direction``
    (rad), ``mode`` (int32: directional 0, radial 1), ``origin`` ``[8, 2]`` (x, z m; radial only),
    ``enabled`` (bool). Scalars: the three multipliers, ``steepness_clamping`` (bool). Curves over
    the normalised layer index ``i / 7``. ``position_offset`` and ``offset_velocity`` ``[2]``: the
    surface is sampled at ``p − (position_offset + offset_velocity · t)``.
    """

    wavelength: Array
    amplitude: Array
    steepness: Array
    direction: Array
    mode: Array
    origin: Array
    enabled: Array
    wavelength_multiplier: Array
    amplitude_multiplier: Array
    steepness_multiplier: Array
    wavelength_curve: curves.Curve
    amplitude_curve: curves.Curve
    steepness_curve: curves.Curve
    steepness_clamping: Array
    position_offset: Array
    offset_velocity: Array


@struct.dataclass
class Layers:
    """Effective layers ready to sample (``[8]`` each unless noted).

    ``k`` wavenumber (rad/m; 0 for an inactive layer), ``omega`` (rad/s), ``amplitude`` A (m, 0 when
    inactive), ``qa`` = Q·A after clamping (m), ``direction`` ``[8, 2]`` unit (x, z) for directional
    layers, ``origin`` ``[8, 2]``, ``radial`` (bool), ``wavelength`` (m, for the min-wavelength
    filter), ``offset`` / ``offset_velocity`` ``[2]``.
    """

    k: Array
    omega: Array
    amplitude: Array
    qa: Array
    direction: Array
    origin: Array
    radial: Array
    wavelength: Array
    offset: Array
    offset_velocity: Array


@struct.dataclass
class SamplingConfig:
    """Static sampling choices (a change recompiles). SPEC §3.3 and §14 "sea and sampling".

    ``exact_iterations``: Newton steps of the exact mode (after 2 fixed-point rounds); 6 converge
    to 1e-9 m in float64 on any sea the steepness clamp allows (``tests/test_waves.py``).
    """

    height_mode: int = struct.field(static=True, default=HEIGHT_ITERATE)
    height_iterations: int = struct.field(static=True, default=4)
    normal_mode: int = struct.field(static=True, default=NORMAL_FINITE_DIFFERENCE)
    normal_sample_offset: float = struct.field(static=True, default=0.5)
    exact_iterations: int = struct.field(static=True, default=6)


@struct.dataclass
class WaterSample:
    """What the sampler returns at a point: ``height`` (m), ``normal`` ``[..., 3]`` (unit, up),
    ``vertical_velocity`` (m/s, rate of change of the height at the fixed world point)."""

    height: Array
    normal: Array
    vertical_velocity: Array


# ----------------------------------------------------------------------------- profiles


def make_profile(layers: list[dict] | None = None, **globals_) -> WaveProfile:
    """A profile from a list of layer dicts (file units: degrees) padded to 8 disabled layers.

    Layer keys: ``wavelength``, ``amplitude``, ``steepness``, ``direction`` (deg), ``mode``,
    ``origin`` ([x, z]), ``enabled`` (``name`` is ignored). Global keys as in
    :class:`WaveProfile` (curves as specs). Values are not validated here: :mod:`wavejax.io`
    validates files.
    """
    layers = list(layers or [])
    if len(layers) > NUM_LAYERS:
        raise ValueError(f"a profile has at most {NUM_LAYERS} layers, got {len(layers)}")
    pad = {"wavelength": 1.0, "amplitude": 0.0, "steepness": 0.0, "direction": 0.0, "mode": 0,
           "origin": (0.0, 0.0), "enabled": False}
    full = [dict(pad, **{"enabled": True}, **lay) for lay in layers]
    full += [dict(pad) for _ in range(NUM_LAYERS - len(full))]

    def col(name, fn=float):
        return [fn(lay[name]) for lay in full]

    def curve(spec):
        return curves.from_spec(1.0 if spec is None else spec)

    g = dict(globals_)
    prof = WaveProfile(
        wavelength=col("wavelength"),
        amplitude=col("amplitude"),
        steepness=col("steepness"),
        direction=[math.radians(d) for d in col("direction")],
        mode=col("mode", int),
        origin=[tuple(float(v) for v in lay["origin"]) for lay in full],
        enabled=col("enabled", bool),
        wavelength_multiplier=float(g.pop("wavelength_multiplier", 1.0)),
        amplitude_multiplier=float(g.pop("amplitude_multiplier", 1.0)),
        steepness_multiplier=float(g.pop("steepness_multiplier", 1.0)),
        wavelength_curve=curve(g.pop("wavelength_curve", None)),
        amplitude_curve=curve(g.pop("amplitude_curve", None)),
        steepness_curve=curve(g.pop("steepness_curve", None)),
        steepness_clamping=bool(g.pop("steepness_clamping", True)),
        position_offset=tuple(float(v) for v in g.pop("position_offset", (0.0, 0.0))),
        offset_velocity=tuple(float(v) for v in g.pop("offset_velocity", (0.0, 0.0))),
    )
    if g:
        raise ValueError(f"unknown profile keys {sorted(g)}")
    return struct.to_arrays(prof)


REFERENCE_LAYERS = [
    # The document's ReferenceWaveProfile, with SPEC §3.4's wavelengths and steepness.
    {"wavelength": 60.0, "amplitude": 2.0, "steepness": 0.5, "direction": 0.0},
    {"wavelength": 30.0, "amplitude": 1.0, "steepness": 0.5, "direction": 20.0},
    {"wavelength": 8.0, "amplitude": 0.25, "steepness": 0.5, "direction": 90.0},
    {"wavelength": 6.0, "amplitude": 0.3, "steepness": 0.5, "direction": 150.0},
    {"wavelength": 60.0, "amplitude": MIN_AMPLITUDE, "steepness": 0.5, "direction": 0.0},
    {"wavelength": 30.0, "amplitude": MIN_AMPLITUDE, "steepness": 0.5, "direction": 20.0},
    {"wavelength": 8.0, "amplitude": MIN_AMPLITUDE, "steepness": 0.5, "direction": 90.0},
    {"wavelength": 6.0, "amplitude": MIN_AMPLITUDE, "steepness": 0.5, "direction": 150.0},
]


def reference_profile() -> WaveProfile:
    """SPEC §3.4's reference profile (the same numbers as ``configs/waves/reference.yaml``)."""
    return make_profile(REFERENCE_LAYERS)


def calm_profile() -> WaveProfile:
    """Flat water: every layer disabled."""
    return make_profile([])


def effective_layers(profile: WaveProfile, min_wavelength: Array = 0.0) -> Layers:
    """Fold multipliers, curves, the enabled mask and steepness clamping into per-layer numbers.

    ``min_wavelength`` (m) leaves out layers shorter than it (the object-size filter); it is
    applied before steepness clamping so the clamp sees what is sampled. (The per-query
    ``min_wavelength`` of :func:`height` and friends is applied after it: the clamp then saw more
    layers than are sampled, which only makes it more conservative.)
    """
    idx = jnp.arange(NUM_LAYERS, dtype=profile.wavelength.dtype) / (NUM_LAYERS - 1)
    wl = profile.wavelength * profile.wavelength_multiplier * curves.evaluate(
        profile.wavelength_curve, idx)
    amp = profile.amplitude * profile.amplitude_multiplier * curves.evaluate(
        profile.amplitude_curve, idx)
    q = profile.steepness * profile.steepness_multiplier * curves.evaluate(
        profile.steepness_curve, idx)
    active = profile.enabled & (wl > 0) & (wl >= min_wavelength)
    wl_safe = jnp.where(active, wl, 1.0)
    k = jnp.where(active, 2.0 * jnp.pi / wl_safe, 0.0)
    # Double where: sqrt at k = 0 would give a NaN gradient for a disabled layer.
    omega = jnp.where(active, jnp.sqrt(G * jnp.where(active, k, 1.0)), 0.0)
    amp = jnp.where(active, amp, 0.0)
    q = jnp.where(active, q, 0.0)
    s = jnp.sum(q * k * amp)
    clamp = profile.steepness_clamping & (s > STEEPNESS_LIMIT)
    q = jnp.where(clamp, q * (STEEPNESS_LIMIT / jnp.where(clamp, s, 1.0)), q)
    d = jnp.stack([jnp.sin(profile.direction), jnp.cos(profile.direction)], axis=-1)
    return Layers(
        k=k,
        omega=omega,
        amplitude=amp,
        qa=q * amp,
        direction=d,
        origin=profile.origin,
        radial=profile.mode == RADIAL,
        wavelength=jnp.where(active, wl, 0.0),
        offset=profile.position_offset,
        offset_velocity=profile.offset_velocity,
    )


# ----------------------------------------------------------------------------- error-free arithmetic
# Used once per call on the 8 layers' numbers (and on the offset), never per point and layer.


def _split(a: Array, bits: int | None = None) -> tuple[Array, Array]:
    """``a = hi + lo`` exactly, ``hi`` holding the leading ``bits`` bits of ``a`` (default: half
    the mantissa, Dekker's split). Done by rounding a scaled copy, so no FMA contraction can
    break it."""
    if bits is None:
        bits = (jnp.finfo(a.dtype).nmant + 1) // 2
    m, e = jnp.frexp(a)
    hi = jnp.ldexp(jnp.round(jnp.ldexp(m, bits)), e - bits)
    return hi, a - hi


def _two_sum(a: Array, b: Array) -> tuple[Array, Array]:
    s = a + b
    bb = s - a
    return s, (a - (s - bb)) + (b - bb)


def _two_prod(a: Array, b: Array) -> tuple[Array, Array]:
    p = a * b
    a1, a2 = _split(a)
    b1, b2 = _split(b)
    return p, ((a1 * b1 - p) + a1 * b2 + a2 * b1) + a2 * b2


@functools.lru_cache(maxsize=None)
def _inv_2pi(dtype) -> tuple[float, float]:
    """1/(2π) as ``hi + lo`` in ``dtype`` (about twice its precision)."""
    getcontext().prec = 60
    x = Decimal("0.15915494309189533576888376337251436203445964574045644874766734")
    dt = np.dtype(dtype)
    hi = float(np.asarray(float(x), dt))
    lo = float(np.asarray(float(x - Decimal(hi)), dt))
    return hi, lo


def _tile_step(rate: Array, tile: float) -> tuple[Array, Array]:
    """The phase advance ``rate · tile / 2π`` (cycles) mod 1 as ``step + lo``.

    ``step`` is a multiple of 2^-_STEP_BITS in [−½, ½], so ``n · step`` is exact for |n| ≤ 2^15;
    ``lo`` is the small rest (|lo| ≤ 2^-11). Accurate to ~1e-14 cycles in float32.
    """
    dt = rate.dtype
    c_hi, c_lo = _inv_2pi(dt)
    a = rate * tile  # exact: tile is a power of two
    h, e = _two_prod(a, jnp.asarray(c_hi, dt))
    e = e + a * c_lo
    h = h - jnp.round(h)  # exact
    h, e = _two_sum(h, e)
    scale = 2.0**_STEP_BITS
    step = jnp.round(h * scale) / scale
    return step, (h - step) + e


def _frac(x: Array) -> Array:
    """``x`` minus the nearest integer (exact for a float)."""
    return x - jnp.round(x)


# ----------------------------------------------------------------------------- sin and cos


_TWO_OVER_PI = 0.6366197723675814
_PIO2_1, _PIO2_2, _PIO2_3 = 1.5703125, 4.837512969970703125e-4, 7.549789948768648e-8


def _sincos32(x: Array) -> tuple[Array, Array]:
    """float32 sin and cos with one shared Cody–Waite reduction (accurate for |x| < ~1e4 rad;
    max error ~1e-7 there, against ~3e-8 for XLA's, at a seventh of the cost on CPU)."""
    j = jnp.round(x * _TWO_OVER_PI)
    y = ((x - j * _PIO2_1) - j * _PIO2_2) - j * _PIO2_3
    z = y * y
    s = y + y * z * (-1.6666654611e-1 + z * (8.3321608736e-3 + z * -1.9515295891e-4))
    c = 1.0 - 0.5 * z + z * z * (4.166664568298827e-2 + z * (-1.388731625493765e-3
                                                            + z * 2.443315711809948e-5))
    quad = j - 4.0 * jnp.floor(j * 0.25)  # 0, 1, 2, 3
    odd = (quad == 1.0) | (quad == 3.0)
    sn = jnp.where(odd, c, s)
    cs = jnp.where(odd, s, c)
    sn = jnp.where(quad >= 2.0, -sn, sn)
    cs = jnp.where((quad == 1.0) | (quad == 2.0), -cs, cs)
    return sn, cs


@jax.custom_jvp
def _sincos(x: Array) -> tuple[Array, Array]:
    """``(sin x, cos x)``: :func:`_sincos32` in float32, ``jnp`` otherwise; exact derivatives."""
    if x.dtype == jnp.float32:
        return _sincos32(x)
    return jnp.sin(x), jnp.cos(x)


@_sincos.defjvp
def _sincos_jvp(primals, tangents):
    (x,), (dx,) = primals, tangents
    s, c = _sincos(x)
    return (s, c), (c * dx, -s * dx)


# ----------------------------------------------------------------------------- per-call constants


class _Consts(NamedTuple):
    """Per-layer numbers of one call, ``[8]`` each (tuples of 8 scalars after :func:`_unstack`)."""

    k: Any
    omega: Any
    amp: Any
    qa: Any
    dx: Any  # direction (directional layers)
    dz: Any
    kx: Any  # k d (0 for radial layers: their phase is k |p − o|)
    kz: Any
    radial: Any
    ox_t: Any  # radial origin = tile · TILE + rest
    oz_t: Any
    ox_r: Any
    oz_r: Any
    sx_step: Any  # tile phase steps (cycles): x, z, time
    sx_lo: Any
    sz_step: Any
    sz_lo: Any
    st_step: Any
    st_lo: Any
    offset: Any  # [2]
    offset_velocity: Any  # [2]


def _consts(layers: Layers) -> _Consts:
    radial = layers.radial
    dx, dz = layers.direction[..., 0], layers.direction[..., 1]
    kx = jnp.where(radial, 0.0, layers.k * dx)
    kz = jnp.where(radial, 0.0, layers.k * dz)
    o_t = jnp.round(layers.origin / TILE)
    o_r = layers.origin - o_t * TILE
    sx = _tile_step(kx, TILE)
    sz = _tile_step(kz, TILE)
    st = _tile_step(-layers.omega, TIME_TILE)
    # The steps are per-layer numbers: keep XLA from fusing their error-free arithmetic into
    # (and repeating it in) the per-point loops.
    sx, sz, st = jax.lax.optimization_barrier((sx, sz, st))
    return _Consts(layers.k, layers.omega, layers.amplitude, layers.qa, dx, dz, kx, kz, radial,
                   o_t[..., 0], o_t[..., 1], o_r[..., 0], o_r[..., 1], sx[0], sx[1], sz[0], sz[1],
                   st[0], st[1], layers.offset, layers.offset_velocity)


def _unstack(c: _Consts) -> _Consts:
    """Per-layer fields as tuples of scalars (the layer loops are unrolled)."""
    out = {}
    for name, v in c._asdict().items():
        if name in ("offset", "offset_velocity"):
            out[name] = v
        else:
            out[name] = tuple(v[..., i] for i in range(NUM_LAYERS))
    return _Consts(**out)


def _any_radial(layers: Layers) -> Array:
    return jnp.any(layers.radial & ((layers.amplitude != 0) | (layers.qa != 0)))


# ----------------------------------------------------------------------------- queries


class _Query(NamedTuple):
    """A query in the profile frame: rest point ``p = n · TILE + s`` (the particle search works on
    the small ``s``). ``nx, nz`` tile indices (exact integers), ``rx, rz`` the query remainder,
    ``beta`` the per-layer phase at ``s = 0`` (tile part and time), ``rad_x, rad_z`` per layer the
    vector from the radial origin to ``n · TILE`` less the origin's rest (exact), ``amp, qa`` per
    layer (masked per query by ``min_wavelength``)."""

    nx: Array
    nz: Array
    rx: Array
    rz: Array
    beta: tuple
    rad_x: tuple
    rad_z: tuple
    amp: tuple
    qa: tuple


@jax.custom_jvp
def _tile_phases(kx, kz, w, sx_step, sx_lo, sz_step, sz_lo, st_step, st_lo, nx, nz, nt):
    """Per layer ``(kx · TILE · nx + kz · TILE · nz + w · TIME_TILE · nt) mod 2π`` in (−π, π],
    accurate to float32 rounding of numbers below 2π for |n| ≤ 2^15 (``w = −ω``)."""
    del kx, kz, w
    out = []
    ct = (_frac(nt * st_step[i]) + nt * st_lo[i] for i in range(NUM_LAYERS))
    for i, tpart in enumerate(ct):
        cyc = (_frac(nx * sx_step[i]) + _frac(nz * sz_step[i]) + tpart
               + (nx * sx_lo[i] + nz * sz_lo[i]))
        out.append((2.0 * jnp.pi) * _frac(cyc))
    return tuple(out)


def _tile_phases_jvp(primals, tangents):
    """The derivative of the unreduced phase (the reduction is locally a constant shift)."""
    kx, kz, w = primals[:3]
    nx, nz, nt = primals[9:]
    dkx, dkz, dw = tangents[:3]
    out = _tile_phases(*primals)
    tans = []
    for i in range(NUM_LAYERS):
        tan = jnp.zeros_like(out[i])
        if not isinstance(dkx[i], SymbolicZero):
            tan = tan + (TILE * nx) * dkx[i]
        if not isinstance(dkz[i], SymbolicZero):
            tan = tan + (TILE * nz) * dkz[i]
        if not isinstance(dw[i], SymbolicZero):
            tan = tan + (TIME_TILE * nt) * dw[i]
        tans.append(jnp.broadcast_to(tan, out[i].shape).astype(out[i].dtype))
    return out, tuple(tans)


_tile_phases.defjvp(_tile_phases_jvp, symbolic_zeros=True)


def _offset_split(c: _Consts, nt: Array, rt: Array):
    """``position_offset + offset_velocity · t`` as ``(tile [.., 2] exact, rest [.., 2])``, with
    ``t = nt · TIME_TILE + rt``; accurate to float32 rounding of the rest."""
    off, vel = c.offset, c.offset_velocity
    m0 = jnp.round(off / TILE)
    r0 = off - m0 * TILE
    v1, v2 = _split(vel, 9)  # nt (≤ 15 bits) · v1 (9 bits) is exact
    big = (nt * TIME_TILE)[..., None] * v1
    mb = jnp.round(big / TILE)
    rb = big - mb * TILE
    rest = (r0 + rb) + ((nt * TIME_TILE)[..., None] * v2 + rt[..., None] * vel)
    return m0 + mb, rest


def _split_point(p: Array):
    n = jnp.round(p / TILE)
    return n, p - n * TILE


def _mask_amp(c: _Consts, layers: Layers, min_wavelength) -> tuple[tuple, tuple]:
    if isinstance(min_wavelength, (int, float)) and min_wavelength == 0:
        return c.amp, c.qa
    mw = jnp.asarray(min_wavelength, layers.k.dtype)
    amp, qa = [], []
    for i in range(NUM_LAYERS):
        keep = layers.wavelength[i] >= mw
        amp.append(jnp.where(keep, c.amp[i], 0.0))
        qa.append(jnp.where(keep, c.qa[i], 0.0))
    return tuple(amp), tuple(qa)


def _prepare(layers: Layers, c: _Consts, p: Array, t: Array, world: bool, min_wavelength,
             radial: bool) -> _Query:
    """Split a query (world point ``xz`` when ``world``, else a profile-frame rest point)."""
    dtype = layers.k.dtype
    p = jnp.asarray(p, dtype)
    t = jnp.asarray(t, dtype)
    nt = jnp.round(t / TIME_TILE)
    rt = t - nt * TIME_TILE
    n, r = _split_point(p)
    if world:
        m, rest = _offset_split(c, nt, rt)
        n = n - m
        r = r - rest
    nx, nz, rx, rz = n[..., 0], n[..., 1], r[..., 0], r[..., 1]
    tp = _tile_phases(c.kx, c.kz, tuple(-w for w in c.omega), c.sx_step, c.sx_lo, c.sz_step,
                      c.sz_lo, c.st_step, c.st_lo, nx, nz, nt)
    beta = tuple(tp[i] - c.omega[i] * rt for i in range(NUM_LAYERS))
    rad_x = rad_z = ()
    if radial:
        rad_x = tuple((nx - c.ox_t[i]) * TILE for i in range(NUM_LAYERS))
        rad_z = tuple((nz - c.oz_t[i]) * TILE for i in range(NUM_LAYERS))
    amp, qa = _mask_amp(c, layers, min_wavelength)
    return _Query(nx, nz, rx, rz, beta, rad_x, rad_z, amp, qa)


class _Eval(NamedTuple):
    dx: Any = None  # Σ Q A d cos φ (x, z)
    dz: Any = None
    y: Any = None  # Σ A sin φ
    jxx: Any = None  # ∂X/∂p
    jxz: Any = None
    jzx: Any = None
    jzz: Any = None
    gx: Any = None  # ∇_p Y
    gz: Any = None
    vx: Any = None  # ∂X/∂t
    vz: Any = None
    vy: Any = None  # ∂Y/∂t


def _eval(c: _Consts, q: _Query, sx: Array, sz: Array, *, disp=False, y=False, deriv=False,
          vel=False, radial=True) -> _Eval:
    """Sums over the layers at the local rest point ``s`` (unrolled; only what is asked)."""
    need_sin = y or deriv or vel
    need_cos = disp or deriv or vel
    acc = {}

    def add(name, v):
        acc[name] = v if name not in acc else acc[name] + v

    for i in range(NUM_LAYERS):
        phi = q.beta[i] + c.kx[i] * sx + c.kz[i] * sz
        dxi, dzi, inv_r = c.dx[i], c.dz[i], None
        if radial:
            relx = (sx - c.ox_r[i]) + q.rad_x[i]
            relz = (sz - c.oz_r[i]) + q.rad_z[i]
            rr = relx * relx + relz * relz
            ok = rr > 0
            inv = jnp.where(ok, jax.lax.rsqrt(jnp.where(ok, rr, 1.0)), 0.0)
            rad = c.radial[i]
            phi = jnp.where(rad, q.beta[i] + c.k[i] * (rr * inv), phi)
            dxi = jnp.where(rad, jnp.where(ok, relx * inv, 0.0), dxi)
            dzi = jnp.where(rad, jnp.where(ok, relz * inv, 1.0), dzi)
            inv_r = jnp.where(rad, inv, 0.0)
        if need_sin and need_cos:
            sn, cs = _sincos(phi)
        elif need_sin:
            sn, cs = _sincos(phi)[0], None
        else:
            sn, cs = None, _sincos(phi)[1]
        a, qa = q.amp[i], q.qa[i]
        if disp:
            qac = qa * cs
            add("dx", qac * dxi)
            add("dz", qac * dzi)
        if y:
            add("y", a * sn)
        if deriv:
            # J = I + Σ qa (−sin φ k d dᵀ + cos φ (I − d dᵀ) / r [radial]); ∇Y = Σ A cos φ k d.
            w = -(qa * c.k[i]) * sn
            if inv_r is not None:
                u = qa * cs * inv_r
                w = w - u
                add("jxx", u)
                add("jzz", u)
            add("jxx", w * dxi * dxi)
            add("jxz", w * dxi * dzi)
            add("jzz", w * dzi * dzi)
            g = a * c.k[i] * cs
            add("gx", g * dxi)
            add("gz", g * dzi)
        if vel:
            v = qa * c.omega[i] * sn
            add("vx", v * dxi)
            add("vz", v * dzi)
            add("vy", -(a * c.omega[i]) * cs)
    if deriv:
        acc["jxx"] = 1.0 + acc["jxx"]
        acc["jzz"] = 1.0 + acc["jzz"]
        acc["jzx"] = acc["jxz"]
    return _Eval(**acc)


def _solve2(a00, a01, a10, a11, b0, b1):
    """Solve a 2×2 system in closed form (the Jacobians here have det ≥ 0.05 under clamping)."""
    det = a00 * a11 - a01 * a10
    det = jnp.where(jnp.abs(det) > 1e-12, det, 1e-12)
    return (a11 * b0 - a01 * b1) / det, (a00 * b1 - a10 * b0) / det


_UNROLL = False


def _loop(n, body, init):
    if _UNROLL:
        for i in range(n):
            init = body(i, init)
        return init
    return jax.lax.fori_loop(0, n, body, init)


def _fixed_point(c, q, iterations, radial):
    """``s ← r − Σ Q A d cos φ(s)`` from ``s = r`` (SPEC §3.3), in the tile frame.

    The rounds run in a ``fori_loop`` (one compiled body: the unrolled rounds of 8 unrolled
    layers took many seconds to compile)."""

    def body(_, s):
        e = _eval(c, q, s[0], s[1], disp=True, radial=radial)
        return q.rx - e.dx, q.rz - e.dz

    return _loop(iterations, body, (q.rx, q.rz))


def _newton_raw(c, q, iterations, radial):
    def body(_, s):
        sx, sz = s
        e = _eval(c, q, sx, sz, disp=True, deriv=True, radial=radial)
        ux, uz = _solve2(e.jxx, e.jxz, e.jzx, e.jzz, sx + e.dx - q.rx, sz + e.dz - q.rz)
        return sx - ux, sz - uz

    return _loop(iterations, body, _fixed_point(c, q, 2, radial))


def _invert_exact(c, q, iterations, radial):
    """Newton on ``X(s) = r`` with implicit-function derivatives (no unrolled tangents)."""

    @jax.custom_jvp
    def solve(c, q):
        return _newton_raw(c, q, iterations, radial)

    @solve.defjvp
    def solve_jvp(primals, tangents):
        c, q = primals
        s = solve(c, q)
        sx, sz = jax.lax.stop_gradient(s)

        # F(s; c, q) = s + D(s) − r = 0  →  J ds = −∂F/∂(c, q) · d(c, q)
        def resid(c, q):
            e = _eval(c, q, sx, sz, disp=True, radial=radial)
            return sx + e.dx - q.rx, sz + e.dz - q.rz

        _, (fx, fz) = jax.jvp(resid, primals, tangents)
        e = _eval(c, q, sx, sz, deriv=True, radial=radial)
        ux, uz = _solve2(e.jxx, e.jxz, e.jzx, e.jzz, fx, fz)
        return s, (-ux, -uz)

    return solve(c, q)


def _locate(c, q, cfg: SamplingConfig, radial: bool):
    if cfg.height_mode == HEIGHT_EXACT:
        return _invert_exact(c, q, cfg.exact_iterations, radial)
    return _fixed_point(c, q, cfg.height_iterations, radial)


def _dispatch(layers: Layers, fn):
    """``fn(c, radial)`` with ``radial`` static: a ``lax.cond`` on whether any radial layer is
    active when that is traced, a Python choice when it is concrete."""
    c = _unstack(_consts(layers))
    pred = _any_radial(layers)
    if not isinstance(pred, jax.core.Tracer):
        return fn(c, bool(pred))
    return jax.lax.cond(pred, lambda cc: fn(cc, True), lambda cc: fn(cc, False), c)


def _stack(x, z):
    return jnp.stack([x, z], axis=-1)


def _normal_from(e: _Eval):
    """Unit normal from ``J`` and ``∇_p Y`` at a particle: ``∇h = J⁻ᵀ ∇_p Y``."""
    hx, hz = _solve2(e.jxx, e.jzx, e.jxz, e.jzz, e.gx, e.gz)
    n = jnp.stack([-hx, jnp.ones_like(hx), -hz], axis=-1)
    return n / safe_norm(n, keepdims=True)


# ----------------------------------------------------------------------------- the surface


def gerstner(layers: Layers, p: Array, t: Array) -> tuple[Array, Array]:
    """Particle displacement at rest point ``p`` (profile frame): ``(X [..., 2], Y [...])``.

    ``X = p + Σ Q A d cos φ``, ``Y = Σ A sin φ``.
    """
    p = jnp.asarray(p, layers.k.dtype)

    def fn(c, radial):
        q = _prepare(layers, c, p, t, False, 0.0, radial)
        e = _eval(c, q, q.rx, q.rz, disp=True, y=True, radial=radial)
        return p + _stack(e.dx, e.dz), e.y

    return _dispatch(layers, fn)


def gerstner_velocity(layers: Layers, p: Array, t: Array) -> tuple[Array, Array]:
    """Particle velocity ``(dX/dt [..., 2], dY/dt [...])`` at rest point ``p`` (profile frame)."""

    def fn(c, radial):
        q = _prepare(layers, c, p, t, False, 0.0, radial)
        e = _eval(c, q, q.rx, q.rz, vel=True, radial=radial)
        return _stack(e.vx, e.vz), e.vy

    return _dispatch(layers, fn)


def surface_point(layers: Layers, xz: Array, t: Array, cfg: SamplingConfig) -> Array:
    """The rest point (profile frame) of the particle above ``xz`` under ``cfg``'s height mode."""

    def fn(c, radial):
        q = _prepare(layers, c, xz, t, True, 0.0, radial)
        sx, sz = _locate(c, q, cfg, radial)
        return _stack(q.nx * TILE + sx, q.nz * TILE + sz)

    return _dispatch(layers, fn)


def height(layers: Layers, xz: Array, t: Array, cfg: SamplingConfig = SamplingConfig(),
           min_wavelength: Array = 0.0) -> Array:
    """Surface height (m) at world points ``xz[..., 2]`` and time ``t`` (s).

    ``min_wavelength`` (m, broadcasting against the points) leaves out the layers shorter than it.
    """

    def fn(c, radial):
        return _height(layers, c, xz, t, cfg, min_wavelength, radial)

    return _dispatch(layers, fn)


def _height(layers, c, xz, t, cfg, min_wavelength, radial):
    q = _prepare(layers, c, xz, t, True, min_wavelength, radial)
    sx, sz = _locate(c, q, cfg, radial)
    return _eval(c, q, sx, sz, y=True, radial=radial).y


def _height_normal(layers, c, xz, t, cfg, min_wavelength, radial):
    q = _prepare(layers, c, xz, t, True, min_wavelength, radial)
    sx, sz = _locate(c, q, cfg, radial)
    e = _eval(c, q, sx, sz, y=True, deriv=True, radial=radial)
    return e.y, _normal_from(e)


def _fd_normal(h0: Array, hx: Array, hz: Array, ddx: Array, ddz: Array) -> Array:
    n = jnp.stack([-(hx - h0) / ddx, jnp.ones_like(h0), -(hz - h0) / ddz], axis=-1)
    return n / safe_norm(n, keepdims=True)


def _fd_offsets(xz: Array, delta: float):
    """The offset points and the offsets as represented (exact differences in float32)."""
    px = xz + jnp.asarray([delta, 0.0], xz.dtype)
    pz = xz + jnp.asarray([0.0, delta], xz.dtype)
    return px, pz, px[..., 0] - xz[..., 0], pz[..., 1] - xz[..., 1]


def normal(layers: Layers, xz: Array, t: Array, cfg: SamplingConfig = SamplingConfig(),
           min_wavelength: Array = 0.0) -> Array:
    """Unit surface normal ``[..., 3]`` at ``xz`` in ``cfg.normal_mode``."""
    xz = jnp.asarray(xz, layers.k.dtype)

    def fn(c, radial):
        if cfg.normal_mode == NORMAL_ANALYTIC:
            return _height_normal(layers, c, xz, t, cfg, min_wavelength, radial)[1]
        px, pz, ddx, ddz = _fd_offsets(xz, cfg.normal_sample_offset)
        h0, hx, hz = (_height(layers, c, p, t, cfg, min_wavelength, radial) for p in (xz, px, pz))
        return _fd_normal(h0, hx, hz, ddx, ddz)

    return _dispatch(layers, fn)


def vertical_velocity(layers: Layers, xz: Array, t: Array, dt: float,
                      cfg: SamplingConfig = SamplingConfig(), min_wavelength: Array = 0.0) -> Array:
    """Rate of change (m/s) of the height at the fixed world point ``xz`` in ``cfg.normal_mode``:
    ``(h(t) − h(t − dt)) / dt`` (finite difference) or ``∂h/∂t`` (analytic)."""
    xz = jnp.asarray(xz, layers.k.dtype)
    t = jnp.broadcast_to(jnp.asarray(t, xz.dtype), xz.shape[:-1])

    def fn(c, radial):
        h = lambda tt: _height(layers, c, xz, tt, cfg, min_wavelength, radial)  # noqa: E731
        if cfg.normal_mode == NORMAL_ANALYTIC:
            return jax.jvp(h, (t,), (jnp.ones_like(t),))[1]
        tp = t - jnp.asarray(dt, t.dtype)
        return (h(t) - h(tp)) / (t - tp)

    return _dispatch(layers, fn)


def sample(layers: Layers, xz: Array, t: Array, cfg: SamplingConfig, dt: float,
           min_wavelength: Array = 0.0) -> WaterSample:
    """Height, normal and vertical velocity at ``xz``, sharing the height sample between them.

    Finite-difference mode: 4 height queries per point (``xz`` now, ``xz + (δ, 0)``,
    ``xz + (0, δ)``, and ``xz`` at ``t − dt``); the differences divide by the offsets as float
    arithmetic represents them (``(xz + δ) − xz``, ``t − (t − dt)``), which matters far from the
    origin and late in float32. Analytic mode: one particle search; the normal is the exact normal
    at the particle found, the velocity the time derivative of the height function in use
    (forward-mode AD through the rounds, or the implicit derivative in the exact mode).
    """
    xz = jnp.asarray(xz, layers.k.dtype)
    t = jnp.broadcast_to(jnp.asarray(t, xz.dtype), xz.shape[:-1])

    def fn(c, radial):
        if cfg.normal_mode == NORMAL_ANALYTIC:
            def hn(tt):
                return _height_normal(layers, c, xz, tt, cfg, min_wavelength, radial)

            (h, n), (vv, _) = jax.jvp(hn, (t,), (jnp.ones_like(t),))
            return WaterSample(height=h, normal=n, vertical_velocity=vv)
        px, pz, ddx, ddz = _fd_offsets(xz, cfg.normal_sample_offset)
        tp = t - jnp.asarray(dt, t.dtype)
        h0, hx, hz, hp = (_height(layers, c, p, tt, cfg, min_wavelength, radial)
                          for p, tt in ((xz, t), (px, t), (pz, t), (xz, tp)))
        return WaterSample(height=h0, normal=_fd_normal(h0, hx, hz, ddx, ddz),
                           vertical_velocity=(h0 - hp) / (t - tp))

    return _dispatch(layers, fn)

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
* **Our own sin/cos in float32** (``math.sincos``: one Cody–Waite reduction by π for both, the
  sign from the multiple's parity, minimax polynomials): XLA's CPU ``sin``/``cos`` cost ~7× more,
  and the phases here are always small (a tile's worth). float64 uses ``jnp.sin``/``jnp.cos``.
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
from wavejax import gerstner_kernel as gk
from wavejax import math as wm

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

    ``exact_iterations``: steps of the exact mode: on a directional sea Chebyshev's third-order
    steps after 1 fixed-point round, where a radial layer is active Newton's after 2; 6 converge
    to 1e-9 m in float64 on any sea the steepness clamp allows (``tests/test_waves.py``).
    """

    height_mode: int = struct.field(static=True, default=HEIGHT_ITERATE)
    height_iterations: int = struct.field(static=True, default=4)
    normal_mode: int = struct.field(static=True, default=NORMAL_FINITE_DIFFERENCE)
    normal_sample_offset: float = struct.field(static=True, default=0.5)
    exact_iterations: int = struct.field(static=True, default=6)
    # Where the finite-difference sampler's four height queries run as one Pallas kernel with the
    # hardware's approximate sin/cos (:mod:`wavejax.gerstner_kernel`): "auto" on an NVIDIA GPU
    # (float32, directional layers, the iterated height mode, one time per call), "off" never,
    # "interpret" the same kernel interpreted on any device with exact sin/cos (for tests).
    gpu_kernel: str = struct.field(static=True, default="auto")
    # The exact mode's values at the root: "evaluate" sums the layers again at the particle the
    # last step found; "extrapolate" takes them from the last step's own sums, by their Taylor
    # series to the step's point (third order in the height, second in the slopes, first in the
    # velocities): one pass over the layers fewer, for directional seas (a radial layer's
    # direction moves with the point; there the values are evaluated). docs/waves.md.
    exact_root: str = struct.field(static=True, default="evaluate")


GPU_KERNEL_MODES = ("auto", "off", "interpret")
EXACT_ROOT_MODES = ("evaluate", "extrapolate")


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
    pad = {
        "wavelength": 1.0,
        "amplitude": 0.0,
        "steepness": 0.0,
        "direction": 0.0,
        "mode": 0,
        "origin": (0.0, 0.0),
        "enabled": False,
    }
    full = [{**pad, "enabled": True, **lay} for lay in layers]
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
    wl = (
        profile.wavelength
        * profile.wavelength_multiplier
        * curves.evaluate(profile.wavelength_curve, idx)
    )
    amp = (
        profile.amplitude
        * profile.amplitude_multiplier
        * curves.evaluate(profile.amplitude_curve, idx)
    )
    q = (
        profile.steepness
        * profile.steepness_multiplier
        * curves.evaluate(profile.steepness_curve, idx)
    )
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


# ---------------------------------------------------------------------------- error-free arithmetic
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


def _tile_step(rate: Array, tile: float, rate_lo: Array | None = None) -> tuple[Array, Array]:
    """The phase advance ``(rate + rate_lo) · tile / 2π`` (cycles) mod 1 as ``step + lo``.

    ``rate + rate_lo`` is a double-float (``k · d`` exactly, say). ``step`` is a multiple of
    2^-_STEP_BITS in [−½, ½], so ``n · step`` is exact for |n| ≤ 2^15; ``lo`` is the small rest
    (|lo| ≤ 2^-11). Accurate to ~1e-14 cycles in float32.
    """
    dt = rate.dtype
    c_hi, c_lo = _inv_2pi(dt)
    a = rate * tile  # exact: tile is a power of two
    h, e = _two_prod(a, jnp.asarray(c_hi, dt))
    e = e + a * c_lo
    if rate_lo is not None:
        e = e + (rate_lo * tile) * c_hi
    h = h - jnp.round(h)  # exact
    h, e = _two_sum(h, e)
    scale = 2.0**_STEP_BITS
    step = jnp.round(h * scale) / scale
    return step, (h - step) + e


def _frac(x: Array) -> Array:
    """``x`` minus the nearest integer (exact for a float)."""
    return x - jnp.round(x)


# ----------------------------------------------------------------------------- sin and cos


# The float32 sin/cos (one shared Cody–Waite reduction) live in wavejax.math, for the quaternion
# maths too.
_sincos32, _sincos = wm.sincos32, wm.sincos


def _rsqrt(x: Array) -> Array:
    """``1/sqrt(x)`` for ``x > 0`` from cheap operations only (the bit-level first guess and
    Newton steps: 3 in float32, 4 in float64, to full precision). ``lax.rsqrt`` counts as
    "expensive" to XLA, which then stores each one apart, with a copy of the whole query before
    it: 6× the run time of the radial layers' derivatives."""
    if x.dtype == jnp.float64:
        i = jax.lax.bitcast_convert_type(x, jnp.int64)
        y = jax.lax.bitcast_convert_type(jnp.int64(0x5FE6EB50C7B537A9) - (i >> 1), jnp.float64)
        steps = 4
    else:
        i = jax.lax.bitcast_convert_type(x, jnp.int32)
        y = jax.lax.bitcast_convert_type(jnp.int32(0x5F375A86) - (i >> 1), x.dtype)
        steps = 3
    h = 0.5 * x
    for _ in range(steps):
        y = y * (1.5 - h * y * y)
    return y


def _recip(x: Array) -> Array:
    """``1/x`` for ``1e-30 < |x| < 1e30`` from cheap operations only in float32 (the bit-level
    first guess and 3 Newton steps, to within 2 ulp; ``1/x`` in other dtypes). XLA counts a float
    divide as "expensive" and will not copy one into several fusions: each divide read by more
    than one output of a sampler became a fusion of its own, with the whole pass over the layers
    before it copied in (the exact mode's root pass: 3 passes where 1 would do)."""
    if x.dtype != jnp.float32:
        return 1.0 / x
    bits = jax.lax.bitcast_convert_type(x, jnp.int32)
    sign = bits & jnp.int32(-0x80000000)
    a = jax.lax.bitcast_convert_type(bits ^ sign, jnp.float32)  # |x|
    y = jax.lax.bitcast_convert_type(jnp.int32(0x7EF311C3) - (bits ^ sign), jnp.float32)
    for _ in range(3):
        y = y * (2.0 - a * y)
    return jax.lax.bitcast_convert_type(
        jax.lax.bitcast_convert_type(y, jnp.int32) ^ sign, jnp.float32
    )


def _one_fusion(*xs: Array) -> tuple[Array, ...]:
    """``xs`` (arrays of one shape), computed by one XLA:CPU fusion.

    XLA:CPU makes one loop fusion per output, each with its own copy of every cheap operation
    before it: two outputs of a pass over the layers cost two passes. A variadic ``reduce`` is
    one loop with all its results, so the outputs go through one: each becomes ``[x, 0]`` along a
    new last axis, summed over it (``x + 0 = x``, bit for bit but for the sign of a zero). Its
    derivative is the identity's. For the CPU: other backends fuse siblings themselves."""
    return _one_fusion_p(*xs)


@jax.custom_jvp
def _one_fusion_p(*xs):
    axis = xs[0].ndim
    ops = [jnp.stack([x, jnp.zeros_like(x)], axis=-1) for x in xs]
    inits = [jnp.zeros((), x.dtype) for x in xs]
    return tuple(
        jax.lax.reduce(
            ops, inits, lambda a, b: tuple(u + v for u, v in zip(a, b, strict=True)), (axis,)
        )
    )


@_one_fusion_p.defjvp
def _one_fusion_jvp(primals, tangents):
    return _one_fusion_p(*primals), tuple(tangents)


# ----------------------------------------------------------------------------- per-call constants


class _Consts(NamedTuple):
    """Per-layer numbers of one call: ``[8]`` arrays (general path) or tuples of 8 scalars (the
    unrolled fast path, after :func:`_unstack`); ``offset`` and ``offset_velocity`` ``[2]``."""

    k: Any
    omega: Any
    amp: Any
    qa: Any
    wl: Any
    dx: Any  # direction (directional layers)
    dz: Any
    kx: Any  # k d (0 for radial layers: their phase is k |p − o|)
    kz: Any
    radial: Any
    ox_t: Any  # radial origin = tile · TILE + rest
    oz_t: Any
    ox_r: Any
    oz_r: Any
    sx_step: Any  # tile phase steps (cycles; :func:`_tile_step`): x, z, time
    sx_lo: Any
    sz_step: Any
    sz_lo: Any
    st_step: Any
    st_lo: Any
    offset: Any
    offset_velocity: Any
    qa_sum: Any  # Σ |Q A|: no particle is farther than this from its query point


_SHARED = ("offset", "offset_velocity", "qa_sum")  # not per layer


def _consts(layers: Layers) -> _Consts:
    radial = layers.radial
    dx, dz = layers.direction[..., 0], layers.direction[..., 1]
    # k d exactly, as a double-float: its float32 rounding (6e-8) would cost 6e-5 rad at 10 km.
    kx, kx_lo = _two_prod(layers.k, dx)
    kz, kz_lo = _two_prod(layers.k, dz)
    kx, kx_lo, kz, kz_lo = (jnp.where(radial, 0.0, v) for v in (kx, kx_lo, kz, kz_lo))
    o_t = jnp.round(layers.origin / TILE)
    o_r = layers.origin - o_t * TILE
    sx = _tile_step(kx, TILE, kx_lo)
    sz = _tile_step(kz, TILE, kz_lo)
    st = _tile_step(-layers.omega, TIME_TILE)
    made = (
        dx,
        dz,
        kx,
        kz,
        o_t[..., 0],
        o_t[..., 1],
        o_r[..., 0],
        o_r[..., 1],
        sx[0],
        sx[1],
        sz[0],
        sz[1],
        st[0],
        st[1],
    )
    # On the CPU the 14 [8] arrays come from one fusion, not 14 thunks, each a fixed cost of
    # every call (session 16, one CPU thread, 1,024 points: exact1 52-53 -> 41-43 us a call)
    made = _on_cpu(layers.k, _one_fusion, *made)
    (dx, dz, kx, kz, otx, otz, orx, orz, sx0, sx1, sz0, sz1, st0, st1) = made
    return _Consts(
        layers.k,
        layers.omega,
        layers.amplitude,
        layers.qa,
        layers.wavelength,
        dx,
        dz,
        kx,
        kz,
        radial,
        otx,
        otz,
        orx,
        orz,
        sx0,
        sx1,
        sz0,
        sz1,
        st0,
        st1,
        layers.offset,
        layers.offset_velocity,
        jnp.sum(jnp.abs(layers.qa)),
    )


def _unstack(c: _Consts) -> _Consts:
    """Per-layer fields as tuples of 8 scalars (the fast path's layer loop is unrolled)."""
    out = {}
    for name, v in c._asdict().items():
        if name in _SHARED:
            out[name] = v
        else:
            out[name] = tuple(v[..., i] for i in range(NUM_LAYERS))
    return _Consts(**out)


def _layer_view(c: _Consts, i: int) -> _Consts:
    return _Consts(**{name: (v if name in _SHARED else v[i]) for name, v in c._asdict().items()})


def _concrete(x: Array) -> bool:
    """Whether ``x``'s value is known now (eager, or a JVP of eager values), not under ``jit``."""
    try:
        bool(jnp.all(jnp.asarray(x) == jnp.asarray(x)))
        return True
    except jax.errors.ConcretizationTypeError:
        return False


def _any_radial(layers: Layers) -> Array:
    return jnp.any(layers.radial & ((layers.amplitude != 0) | (layers.qa != 0)))


def _dispatch(layers: Layers, fn):
    """``fn(c, radial)`` with ``c`` unstacked and ``radial`` static: the directional fast path
    (``radial=False``) or the general one, which also does the radial layers' distance and
    direction maths.

    When the layers are traced this is a ``lax.cond`` on "is any radial layer active" (the
    constants, as its operands, are then computed once and not re-fused into per-point loops);
    when they are concrete, a Python choice.
    """
    c = _consts(layers)
    pred = _any_radial(layers)
    if _concrete(pred):
        return fn(_unstack(c), bool(pred))

    def general(cc):
        # The result stored by a lax.cond (see _keep). XLA turns a conditional whose branches are
        # elementwise into a select of both, so every point would pay for the radial maths too
        # (a plain height's branches are elementwise; the radial one has 2-3x the operations);
        # a conditional inside a branch counts as "expensive", and keeps this one.
        uc = _unstack(cc)
        return _keep_tree(uc, fn(uc, True))

    return jax.lax.cond(pred, general, lambda cc: fn(_unstack(cc), False), c)


def _keep_tree(c: _Consts, tree):
    """Every floating leaf of ``tree`` stored by one ``lax.cond`` (as :func:`_keep`)."""
    pred = _run_time_true(c)
    leaves, treedef = jax.tree_util.tree_flatten(tree)
    fl = [i for i, x in enumerate(leaves) if jnp.issubdtype(jnp.result_type(x), jnp.floating)]
    if not fl or pred is None:
        return tree
    vals = jax.lax.cond(
        pred, lambda v: v, lambda v: [x + 0.0 * x for x in v], [leaves[i] for i in fl]
    )
    for i, v in zip(fl, vals, strict=True):
        leaves[i] = v
    return jax.tree_util.tree_unflatten(treedef, leaves)


# ----------------------------------------------------------------------------- queries


class _Query(NamedTuple):
    """A query in the profile frame: rest point ``p = n · TILE + s`` (the particle search works on
    the small ``s``). ``nx, nz`` tile indices (exact integers), ``rx, rz`` the query's remainder.
    Per layer, tuples of 8: ``beta`` the phase at ``s = 0`` (tile part and time), ``amp, qa``
    (masked by ``min_wavelength``), ``keep`` (the mask itself, ``None`` without one) and, on the
    general path, ``rad_x, rad_z``, the exact vector from the radial origin's tile to
    ``n · TILE`` (``None`` on the fast path)."""

    nx: Array
    nz: Array
    rx: Array
    rz: Array
    beta: Any
    amp: Any
    qa: Any
    keep: Any
    rad_x: Any
    rad_z: Any


@jax.custom_jvp
def _tile_phase(kx, kz, w, sx_step, sx_lo, sz_step, sz_lo, st_step, st_lo, nx, nz, nt):
    """``kx · TILE · nx + kz · TILE · nz + w · TIME_TILE · nt`` (``w = −ω``) reduced mod 2π to a
    few cycles (|·| < 2π · (1 + (|nx| + |nz|) · 2^-11)), to float32 rounding of numbers of that
    size for ``|nx| + |nz| ≤ 2^15`` (524 km from the offset in both axes together): every
    ``n · step`` and their sum are exact."""
    del kx, kz, w
    # nx·sx_step + nz·sz_step is a multiple of 2^-10 below 2^14 in magnitude where
    # |nx| + |nz| ≤ 2^15: exact, so one reduction serves both; the rest is a few cycles at most
    # and the sine and cosine reduce it (session 15: 5 ops a layer and pass fewer)
    cyc = (
        _frac(nx * sx_step + nz * sz_step)
        + (_frac(nt * st_step) + nt * st_lo)
        + (nx * sx_lo + nz * sz_lo)
    )
    return (2.0 * jnp.pi) * cyc


def _tile_phase_jvp(primals, tangents):
    """The derivative of the unreduced phase (the reduction is locally a constant shift)."""
    nx, nz, nt = primals[9:]
    out = _tile_phase(*primals)
    tan = jnp.zeros_like(out)
    for d, n, size in zip(tangents[:3], (nx, nz, nt), (TILE, TILE, TIME_TILE), strict=True):
        if not isinstance(d, SymbolicZero):
            tan = tan + (size * n) * d
    return out, jnp.broadcast_to(tan, out.shape).astype(out.dtype)


_tile_phase.defjvp(_tile_phase_jvp, symbolic_zeros=True)


def _split_offset(off: Array, vel: Array, nt: Array, rt: Array):
    """One component of ``position_offset + offset_velocity · t`` as ``(tile, rest)`` (``tile``
    an exact integer), with ``t = nt · TIME_TILE + rt``; accurate to float32 rounding of the
    rest. Per component, so no ``[..., 2]`` temporaries enter the per-point loops."""
    m0 = jnp.round(off / TILE)
    v1, v2 = _split(vel, 9)  # nt (≤ 15 bits) · v1 (9 bits) is exact
    tt = nt * TIME_TILE
    big = tt * v1
    mb = jnp.round(big / TILE)
    rest = ((off - m0 * TILE) + (big - mb * TILE)) + (tt * v2 + rt * vel)
    return m0 + mb, rest


def _prepare(c: _Consts, p: Array, t: Array, world: bool, min_wavelength, radial: bool) -> _Query:
    """Split a query: a world point ``xz`` when ``world``, else a profile-frame rest point."""
    dtype = c.offset.dtype
    p = jnp.asarray(p, dtype)
    t = jnp.asarray(t, dtype)
    nt = jnp.round(t / TIME_TILE)
    rt = t - nt * TIME_TILE
    px, pz = p[..., 0], p[..., 1]
    nx, nz = jnp.round(px / TILE), jnp.round(pz / TILE)
    rx, rz = px - nx * TILE, pz - nz * TILE
    if world:
        mx, ox = _split_offset(c.offset[0], c.offset_velocity[0], nt, rt)
        mz, oz = _split_offset(c.offset[1], c.offset_velocity[1], nt, rt)
        nx, nz, rx, rz = nx - mx, nz - mz, rx - ox, rz - oz
    mw = None
    if not (isinstance(min_wavelength, (int, float)) and min_wavelength == 0):
        mw = jnp.asarray(min_wavelength, dtype)

    def layer(i):
        w = -c.omega[i]
        beta = (
            _tile_phase(
                c.kx[i],
                c.kz[i],
                w,
                c.sx_step[i],
                c.sx_lo[i],
                c.sz_step[i],
                c.sz_lo[i],
                c.st_step[i],
                c.st_lo[i],
                nx,
                nz,
                nt,
            )
            + w * rt
        )
        amp, qa, keep = c.amp[i], c.qa[i], None
        if mw is not None:
            keep = c.wl[i] >= mw
            amp, qa = jnp.where(keep, amp, 0.0), jnp.where(keep, qa, 0.0)
        rad_x = rad_z = None
        if radial:
            rad_x, rad_z = (nx - c.ox_t[i]) * TILE, (nz - c.oz_t[i]) * TILE
        return beta, amp, qa, keep, rad_x, rad_z

    per = [layer(i) for i in range(NUM_LAYERS)]
    return _Query(nx, nz, rx, rz, *(tuple(v) for v in zip(*per, strict=True)))


class _Source(NamedTuple):
    """A world-point query not yet split (:func:`_prepare`): the exact mode's search takes it
    in place of a :class:`_Query`, so that each step's storing cond (:func:`_keep_made`) reads
    the points themselves and splits them in its own fusion (a split query passed in would be
    stored: 12 arrays more written and read). ``mw`` is ``None`` for no wavelength mask."""

    p: Array
    t: Array
    mw: Any


def _source(xz, t, min_wavelength) -> _Source:
    none = isinstance(min_wavelength, (int, float)) and min_wavelength == 0
    return _Source(xz, t, None if none else min_wavelength)


def _query(c: _Consts, q, radial: bool) -> _Query:
    """``q`` itself, or the query a :class:`_Source` splits into."""
    if isinstance(q, _Source):
        return _prepare(c, q.p, q.t, True, 0.0 if q.mw is None else q.mw, radial)
    return q


def _terms(
    c: _Consts, beta, amp, qa, keep, rad_x, rad_z, sx, sz, flags, radial, coarse=False
) -> dict:
    """One layer's contribution to the sums. Directional: :func:`gerstner_kernel.layer_terms`'
    one multiply-add per term, the layer's sine and cosine zeroed where ``keep`` leaves it out;
    ``coarse`` takes them from :func:`wavejax.math.sincos`'s coarse form (a search's passes)."""
    disp, y, deriv, vel, curv, taylor = flags
    phi = beta + c.kx * sx + c.kz * sz
    if not radial:
        sn, cs = _sincos(phi, coarse)  # an unused one is dead code
        if keep is not None:
            sn, cs = jnp.where(keep, sn, 0.0), jnp.where(keep, cs, 0.0)
        terms = gk.layer_terms(
            c.qa,
            c.amp,
            c.k,
            c.omega,
            c.dx,
            c.dz,
            disp=disp,
            y=y,
            deriv=deriv,
            vel=vel,
            curv=curv,
            taylor=taylor,
        )
        return {name: coef * (sn if on_sin else cs) for name, (coef, on_sin) in terms.items()}
    # The general path: a radial layer's phase and direction depend on the point.
    relx = (sx - c.ox_r) + rad_x
    relz = (sz - c.oz_r) + rad_z
    rr = relx * relx + relz * relz
    ok = rr > 0
    inv = jnp.where(ok, _rsqrt(jnp.where(ok, rr, 1.0)), 0.0)
    phi = jnp.where(c.radial, beta + c.k * (rr * inv), phi)
    dx = jnp.where(c.radial, jnp.where(ok, relx * inv, 0.0), c.dx)
    # At the origin itself the direction is undefined: d = 0 (the particle is not pushed and
    # the slope is 0 there, the apex of the rings), not an arbitrary axis.
    dz = jnp.where(c.radial, jnp.where(ok, relz * inv, 0.0), c.dz)
    inv_r = jnp.where(c.radial, inv, 0.0)
    if curv or taylor:
        raise ValueError("waves: the second derivative of X is for directional layers only")
    sn, cs = _sincos(phi)  # an unused one is dead code
    out = {}
    if disp:
        qac = qa * cs
        out["dx"], out["dz"] = qac * dx, qac * dz
    if y:
        out["y"] = amp * sn
    if deriv:
        # ∂X/∂p = Σ qa (−sin φ k d dᵀ + cos φ (I − d dᵀ) / r [radial]); ∇_p Y = Σ A cos φ k d.
        u = qa * cs * inv_r
        w = -(qa * c.k) * sn - u
        out["jxx"], out["jxz"], out["jzz"] = w * dx * dx + u, w * dx * dz, w * dz * dz + u
        g = amp * c.k * cs
        out["gx"], out["gz"] = g * dx, g * dz
    if vel:
        v = qa * c.omega * sn
        out["vx"], out["vz"], out["vy"] = v * dx, v * dz, -(amp * c.omega) * cs
    return out


class _Eval(NamedTuple):
    dx: Any = None  # Σ Q A d cos φ (x, z)
    dz: Any = None
    y: Any = None  # Σ A sin φ
    jxx: Any = None  # ∂X/∂p (symmetric for these surfaces)
    jxz: Any = None
    jzz: Any = None
    gx: Any = None  # ∇_p Y
    gz: Any = None
    vx: Any = None  # ∂X/∂t at a fixed rest point
    vz: Any = None
    vy: Any = None  # ∂Y/∂t
    txxx: Any = None  # ∂²X/∂p² (directional layers), a symmetric 2×2×2 tensor
    txxz: Any = None
    txzz: Any = None
    tzzz: Any = None
    hyxx: Any = None  # ∂²Y/∂p² (taylor=True, directional layers; see _terms)
    hyxz: Any = None
    hyzz: Any = None
    tyxxx: Any = None  # ∂³Y/∂p³
    tyxxz: Any = None
    tyxzz: Any = None
    tyzzz: Any = None
    f0: Any = None  # ∂³X/∂p³ (∂J/∂p's derivative), components xxxx, xxxz, xxzz, xzzz, zzzz
    f1: Any = None
    f2: Any = None
    f3: Any = None
    f4: Any = None
    vxx: Any = None  # ∂(∂X/∂t)/∂p (symmetric)
    vxz: Any = None
    vzz: Any = None
    vyx: Any = None  # ∇_p ∂Y/∂t
    vyz: Any = None


def _eval(
    c: _Consts,
    q: _Query,
    sx: Array,
    sz: Array,
    *,
    disp=False,
    y=False,
    deriv=False,
    vel=False,
    curv=False,
    taylor=False,
    radial=False,
    coarse=False,
) -> _Eval:
    """Sums over the layers at the local rest point ``s``, only those asked for (``coarse``: with
    the search's sine and cosine, :func:`_terms`)."""
    if taylor and radial:
        raise ValueError("waves: the extrapolated root is for directional layers only")
    flags = (disp, y, deriv, vel, curv, taylor)
    acc = {}
    for i in range(NUM_LAYERS):
        terms = _terms(
            _layer_view(c, i),
            q.beta[i],
            q.amp[i],
            q.qa[i],
            q.keep[i],
            q.rad_x[i],
            q.rad_z[i],
            sx,
            sz,
            flags,
            radial,
            coarse,
        )
        for k, v in terms.items():
            acc[k] = v if k not in acc else acc[k] + v
    if deriv:
        acc["jxx"] = 1.0 + acc["jxx"]
        acc["jzz"] = 1.0 + acc["jzz"]
    return _Eval(**acc)


def _solve2(a00, a01, a10, a11, b0, b1):
    """:func:`gerstner_kernel.solve2` (the formulas the kernels share) with :func:`_recip`."""
    return gk.solve2(a00, a01, a10, a11, b0, b1, recip=_recip)


def _run_time_true(c: _Consts):
    """A predicate that is always true but known only at run time (it comes from the layers),
    for the storing conds of :func:`_keep` and :func:`_keep_tree`; ``None`` when eager."""
    k0 = c.k[0] if isinstance(c.k, tuple) else c.k[..., 0]
    return None if _concrete(k0) else jnp.all(k0 == k0)


def _keep(c: _Consts, *xs):
    """``xs`` (one array or a pair), computed once and stored.

    XLA:CPU fuses a cheap elementwise chain into every fusion that consumes it. Results
    consumed by several outputs (a particle's x and z, two slopes, the four samples of a finite
    difference) then have their whole chain (every layer's sin/cos, every round) recomputed per
    consumer, and the program's size, so its compile time, grows with it: 24 s of compile and
    13× the run time for a finite-difference sample, minutes for derivatives through radial
    layers. ``optimization_barrier`` does not stop fusion; a ``lax.cond`` does. Its predicate is
    always true but only known at run time (it comes from the layers, which are unbatched in a
    fleet ``vmap``), and its branches differ, so XLA keeps it. Where the layers are constants
    XLA folds it away (correct, only slower to compile); where they are batched it becomes a
    ``select`` (the same).
    """
    pred = _run_time_true(c)
    if pred is None:  # eager: nothing is fused (and XLA would fold the cond away)
        return xs if len(xs) > 1 else xs[0]
    # A pair travels as one complex number: one fusion computes both (two outputs would be two
    # fusions, each with the whole chain).
    v = jax.lax.complex(*xs) if len(xs) == 2 else xs[0]
    v = jax.lax.cond(pred, lambda v: v, lambda v: v + 0.0 * v, v)
    return (jnp.real(v), jnp.imag(v)) if len(xs) == 2 else v


COARSE_ROOT_PASS = True  # exact_iterations=1: the root's pass with the coarse sin/cos (A/B)
KEEP_MADE = True  # the Newton step computed inside its storing cond (A/B switch, bench/)


def _keep_made(c: _Consts, fn, *args):
    """``fn(*args)`` (one array or a pair), computed inside the ``lax.cond`` that stores it
    (:func:`_keep`): the branch's fusion writes the cond's result, where a cond that passes a
    value computed before it copies that value. The other branch, never taken (the predicate
    is false only where a wavenumber is NaN), returns NaN."""
    pred = _run_time_true(c)
    if pred is None or not KEEP_MADE:
        return _keep(c, *fn(*args)) if pred is not None else fn(*args)

    # Constants unstacked into scalars (the fast path's _Consts) go in restacked, as [8] arrays:
    # each scalar operand of a cond is stored by a thunk of its own (~100 per step: more time
    # than the copy this saves), and XLA folds the stack of an array's slices back into it.
    packed = tuple(isinstance(a, _Consts) and isinstance(a.k, tuple) for a in args)
    args = tuple(
        _Consts(**{n: (v if n in _SHARED else jnp.stack(v)) for n, v in a._asdict().items()})
        if p
        else a
        for a, p in zip(args, packed, strict=True)
    )

    def made(a):
        out = fn(*(_unstack(x) if p else x for x, p in zip(a, packed, strict=True)))
        return jax.lax.complex(*out) if isinstance(out, tuple) else out

    shape = jax.eval_shape(made, args)
    v = jax.lax.cond(pred, made, lambda a: jnp.full(shape.shape, jnp.nan, shape.dtype), args)
    return (jnp.real(v), jnp.imag(v)) if jnp.iscomplexobj(v) else v


def _fixed_point(c, q, iterations, radial, coarse=False):
    """``s ← r − Σ Q A d cos φ(s)`` from ``s = r`` (SPEC §3.3), in the tile frame. The rounds are
    unrolled: for a height alone that is one fused loop over the points, faster to run and to
    compile than a ``fori_loop``."""
    sx, sz = q.rx, q.rz
    for _ in range(iterations):
        e = _eval(c, q, sx, sz, disp=True, radial=radial, coarse=coarse)
        sx, sz = q.rx - e.dx, q.rz - e.dz
    return sx, sz


_NEWTON_UNROLL = 2  # Newton steps unrolled under jit (more run in a fori_loop)
_CHEBYSHEV_START_ROUNDS = 1  # fixed-point rounds before the first step, directional seas
_NEWTON_START_ROUNDS = 2  # the same where a radial layer is active


def _newton_raw(c, q, iterations, radial, chebyshev=None):
    """Fixed-point rounds, then ``iterations`` steps on ``F(s) = s + D(s) − r = 0``: up to
    ``_NEWTON_UNROLL`` unrolled, more in a ``fori_loop`` under ``jit`` (with every step unrolled,
    XLA's compile time exploded).

    On the directional path each step is Chebyshev's (third order): with ``u = J⁻¹ F``,
    ``s ← s − J⁻¹ (F + ½ D''[u, u])``. Its second derivative costs four more sums in the pass
    that already has the layers' sin/cos, so one round fewer before it reaches the accuracy of
    two rounds and a Newton step (``docs/waves.md``). Where a radial layer is active, ``d``
    depends on ``s`` and the steps are Newton's, after 2 rounds. ``chebyshev=False`` takes
    Newton's steps on the directional path too (session 9's form, for ``bench/``'s A/Bs)."""
    cheb = not radial if chebyshev is None else (chebyshev and not radial)

    rounds = _CHEBYSHEV_START_ROUNDS if cheb else _NEWTON_START_ROUNDS

    def step(s, coarse):
        # s None: the first step, from the start rounds, which are computed in its fusion
        def made(c, q, *s_):
            q = _query(c, q, radial)
            sx, sz = s_ if s_ else _fixed_point(c, q, rounds, radial, coarse=True)
            e = _eval(c, q, sx, sz, disp=True, deriv=True, curv=cheb, radial=radial, coarse=coarse)
            if cheb:
                ax, az = gk.chebyshev_step(e, sx, sz, q.rx, q.rz, _recip)
            else:
                ux, uz = _solve2(e.jxx, e.jxz, e.jxz, e.jzz, sx + e.dx - q.rx, sz + e.dz - q.rz)
                ax, az = -ux, -uz
            return gk.clamp_root(ax, az, sx, sz, q.rx, q.rz, c.qa_sum, _rsqrt)

        return _keep_made(c, made, c, q, *(() if s is None else s))

    # The search's sine and cosine are coarse (math.sincos32's coarse form, error ~1e-6), as a
    # later step corrects it. The last of two or more steps is taken with the full form, so the
    # root is float32's (with one step, that step's own error is far larger than the form's).
    def coarse(i):
        return iterations == 1 or i < iterations - 1

    s = None
    if _concrete(c.k[0]) or iterations <= _NEWTON_UNROLL:
        # eager: a Python loop (a fori_loop would compile its body each call); under jit, a few
        # steps unrolled, the start round fused into the first (each step's particle is stored;
        # session 15: exact1 7 % and exact2 5 % faster on one CPU thread than with the round
        # stored apart)
        for i in range(iterations):
            s = step(s, coarse(i))
        return (
            s if iterations else _fixed_point(c, _query(c, q, radial), rounds, radial, coarse=True)
        )
    s = step(None, True)
    s = jax.lax.fori_loop(0, iterations - 2, lambda _, s: step(s, True), s)
    return step(s, False)


def _invert_exact(c, q, iterations, radial):
    """Newton on ``X(s) = r`` with implicit-function derivatives (no unrolled tangents)."""

    @jax.custom_jvp
    def solve(c, q):
        return _newton_raw(c, q, iterations, radial)

    @solve.defjvp
    def solve_jvp(primals, tangents):
        s = solve(*primals)
        sx, sz = jax.lax.stop_gradient(s)

        # F(s; c, q) = s + D(s) − r = 0  →  J ds = −∂F/∂(c, q) · d(c, q)
        def resid(c, q):
            q = _query(c, q, radial)
            e = _eval(c, q, sx, sz, disp=True, radial=radial)
            return sx + e.dx - q.rx, sz + e.dz - q.rz

        _, (fx, fz) = jax.jvp(resid, primals, tangents)
        e = _eval(primals[0], _query(*primals, radial), sx, sz, deriv=True, radial=radial)
        ux, uz = _solve2(e.jxx, e.jxz, e.jxz, e.jzz, fx, fz)
        return s, _keep(primals[0], -ux, -uz)

    return solve(c, q)


def _locate(c, q: _Query, src: _Source, cfg: SamplingConfig, radial: bool):
    """The particle (local rest point) under ``cfg``'s height mode: the iterated rounds on the
    split query ``q``, or the exact mode's search on the same query unsplit (``src``,
    :class:`_Source`)."""
    if cfg.height_mode == HEIGHT_EXACT:
        return _invert_exact(c, src, cfg.exact_iterations, radial)
    return _fixed_point(c, q, cfg.height_iterations, radial)


def _stack(x, z):
    return jnp.stack([x, z], axis=-1)


def _unit_normal(hx: Array, hz: Array) -> Array:
    """``normalise(−hx, 1, −hz)`` from the slopes, per component (no reduction over a trailing
    axis of 3: XLA's CPU reductions would pull the whole query into a slow fused kernel)."""
    inv = jax.lax.rsqrt(1.0 + hx * hx + hz * hz)
    # by selects: XLA:CPU's minor-axis concatenate ran 3x slower (wavejax.math.stack_last)
    return wm.stack_last([-hx * inv, inv, -hz * inv])


# ----------------------------------------------------------------------------- the surface


def gerstner(layers: Layers, p: Array, t: Array) -> tuple[Array, Array]:
    """Particle displacement at rest point ``p`` (profile frame): ``(X [..., 2], Y [...])``.

    ``X = p + Σ Q A d cos φ``, ``Y = Σ A sin φ``.
    """
    p = jnp.asarray(p, layers.k.dtype)

    def fn(c, radial):
        q = _prepare(c, p, t, False, 0.0, radial)
        e = _eval(c, q, q.rx, q.rz, disp=True, y=True, radial=radial)
        return p + _stack(e.dx, e.dz), e.y

    return _dispatch(layers, fn)


def gerstner_velocity(
    layers: Layers, p: Array, t: Array, min_wavelength: Array = 0.0
) -> tuple[Array, Array]:
    """Particle velocity ``(dX/dt [..., 2], dY/dt [...])`` at rest point ``p`` (profile frame),
    leaving out the layers shorter than ``min_wavelength`` (m)."""

    def fn(c, radial):
        q = _prepare(c, p, t, False, min_wavelength, radial)
        e = _eval(c, q, q.rx, q.rz, vel=True, radial=radial)
        return _stack(e.vx, e.vz), e.vy

    return _dispatch(layers, fn)


def surface_point(
    layers: Layers, xz: Array, t: Array, cfg: SamplingConfig, min_wavelength: Array = 0.0
) -> Array:
    """The rest point (profile frame) of the particle above ``xz`` under ``cfg``'s height mode,
    leaving out the layers shorter than ``min_wavelength`` (m)."""

    def fn(c, radial):
        q = _prepare(c, xz, t, True, min_wavelength, radial)
        sx, sz = _locate(c, q, _source(xz, t, min_wavelength), cfg, radial)
        return _stack(q.nx * TILE + sx, q.nz * TILE + sz)

    return _dispatch(layers, fn)


def height(
    layers: Layers,
    xz: Array,
    t: Array,
    cfg: SamplingConfig = SamplingConfig(),
    min_wavelength: Array = 0.0,
) -> Array:
    """Surface height (m) at world points ``xz[..., 2]`` and time ``t`` (s).

    ``min_wavelength`` (m, broadcasting against the points) leaves out the layers shorter than it.
    """
    return _dispatch(layers, lambda c, radial: _height(c, xz, t, cfg, min_wavelength, radial))


def _extrapolates(cfg: SamplingConfig, radial: bool) -> bool:
    """Whether the exact mode's root values are extrapolated (``cfg.exact_root``; directional
    seas only: where a radial layer is active they are evaluated)."""
    if cfg.exact_root not in EXACT_ROOT_MODES:
        raise ValueError(
            f"waves: SamplingConfig.exact_root must be one of {EXACT_ROOT_MODES}, "
            f"got {cfg.exact_root!r}"
        )
    return cfg.height_mode == HEIGHT_EXACT and cfg.exact_root == "extrapolate" and not radial


def _height(c, xz, t, cfg, min_wavelength, radial):
    if _extrapolates(cfg, radial):
        return _extrapolated_ref(cfg.exact_iterations, c, xz, t, min_wavelength, False, False)[0]
    q = _prepare(c, xz, t, True, min_wavelength, radial)
    sx, sz = _locate(c, q, _source(xz, t, min_wavelength), cfg, radial)
    return _eval(c, q, sx, sz, y=True, radial=radial).y


def _analytic_sample(c, xz, t, cfg, min_wavelength, radial, need_velocity=True):
    """Height, analytic normal and ``∂h/∂t`` in the iterated mode. ``∂h/∂t`` is the height's
    derivative in ``t`` through the rounds (what forward-mode AD through them gives), carried
    with them: ``s' = r − D(s, t)`` and ``ṡ' = ṙ − (∂D/∂s · ṡ + ∂D/∂t)`` with ``ṙ = −offset
    velocity`` and ``∂D/∂s = J − I``, so each round is one pass over the layers for both; then
    ``∂h/∂t = ∇_p Y · ṡ + ∂Y/∂t``. The normal is taken at the particle, its derivative not
    through the particle's (as before session 15, when this was a ``jax.jvp``). The exact mode
    has its closed form (:func:`_exact_sample`)."""
    if cfg.height_mode == HEIGHT_EXACT:
        return _exact_sample(c, xz, t, cfg, min_wavelength, radial, need_velocity)
    q = _prepare(c, xz, t, True, min_wavelength, radial)
    ovx, ovz = c.offset_velocity[0], c.offset_velocity[1]
    sx, sz = q.rx, q.rz
    ux, uz = jnp.broadcast_to(-ovx, sx.shape), jnp.broadcast_to(-ovz, sz.shape)  # ṡ
    for _ in range(cfg.height_iterations):
        e = _eval(c, q, sx, sz, disp=True, deriv=need_velocity, vel=need_velocity, radial=radial)
        if need_velocity:
            # each round stored: chained in one fusion, 4 rounds ran 6× and 6 rounds 2·10^4×
            # slower on the CPU (past some size XLA:CPU's loop is no longer vectorised)
            ux, uz = (
                -ovx - ((e.jxx - 1.0) * ux + e.jxz * uz + e.vx),
                -ovz - (e.jxz * ux + (e.jzz - 1.0) * uz + e.vz),
            )
            sx, sz, ux, uz = _stored(c, q.rx - e.dx, q.rz - e.dz, ux, uz)
        else:  # cosines and two sums a round: the rounds fuse, as the height's do
            sx, sz = q.rx - e.dx, q.rz - e.dz
    if not need_velocity:
        sx, sz = _keep(c, sx, sz)
    e = _eval(c, q, sx, sz, y=True, deriv=need_velocity, vel=need_velocity, radial=radial)
    # the normal's pass at the particle with its derivative not through the particle (the same
    # primal as e's: XLA computes the pass once)
    en = _eval(c, q, *jax.lax.stop_gradient((sx, sz)), deriv=True, radial=radial)
    out = [e.y, *_solve2(en.jxx, en.jxz, en.jxz, en.jzz, en.gx, en.gz)]
    if need_velocity:
        out.append(e.vy + e.gx * ux + e.gz * uz)
    out = _together(c, *out)
    return out[0], _unit_normal(out[1], out[2]), (out[3] if need_velocity else None)


def _on_cpu(k: Array, fn, *xs) -> tuple:
    """``fn(*xs)`` where the program is lowered for the CPU; ``xs`` elsewhere and where the
    layers (their wavenumbers ``k``, any part of them) are concrete (eager)."""
    if _concrete(k):
        return tuple(xs)
    return tuple(
        jax.lax.platform_dependent(*xs, cpu=lambda *v: tuple(fn(*v)), default=lambda *v: tuple(v))
    )


def _together(c: _Consts, *xs) -> tuple:
    """Outputs of one pass, computed together: on the CPU by :func:`_one_fusion`."""
    return _on_cpu(c.k[0], _one_fusion, *xs)


def _stored(c: _Consts, *xs) -> tuple:
    """A round's results computed together and stored (:func:`_keep_tree`) on the CPU, so the
    next pass reads them: a variadic ``reduce`` read by a large fusion is otherwise fused into
    it, with its whole pass."""
    return _on_cpu(c.k[0], lambda *v: _keep_tree(c, list(_one_fusion(*v))), *xs)


def _exact_sample(c, xz, t, cfg, min_wavelength, radial, need_velocity=True):
    """Exact mode: height, normal and ``∂h/∂t`` from the sums at the root alone (SPEC §3.3, the
    implicit derivative). At the particle ``X(s, t) = r(t)``, and the query point moves in the
    profile frame as ``∂r/∂t = −offset_velocity``, so ``∂s/∂t = −J⁻¹ (∂X/∂t + offset_velocity)``
    and ``∂h/∂t = ∂Y/∂t − ∇h · (∂X/∂t + offset_velocity)``, with ``∇h = J⁻ᵀ ∇_p Y`` the slopes of
    the normal (``J`` is symmetric). The same value as forward-mode AD in ``t`` through the
    implicit derivative, without its three extra passes over the layers at the root. With
    ``cfg.exact_root="extrapolate"`` (directional seas) the same formulas take the root's values
    from the last step's sums (:func:`_extrapolated_ref`, or the GPU kernel)."""
    if _extrapolates(cfg, radial):
        if _exact_kernel_ok(xz, t, cfg, need_velocity):
            h, hx, hz, vv = _exact_gpu(
                cfg.exact_iterations,
                cfg.gpu_kernel,
                c,
                xz,
                jnp.asarray(t, xz.dtype),
                _kernel_mw(min_wavelength, xz),
            )
        else:
            h, hx, hz, vv = _extrapolated_ref(
                cfg.exact_iterations, c, xz, t, min_wavelength, need_velocity
            )
        return h, _unit_normal(hx, hz), vv
    q = _prepare(c, xz, t, True, min_wavelength, radial)
    # stored by its last step, which splits the points itself (_Source)
    sx, sz = _invert_exact(c, _source(xz, t, min_wavelength), cfg.exact_iterations, radial)
    ovx, ovz = c.offset_velocity[0], c.offset_velocity[1]

    # One pass at the root: XLA:GPU computes its outputs in one multi-output fusion (on an H100
    # at 2^23 points 1.04-1.07 ms against 1.28-1.30 with them stored by one cond and 1.51-1.54
    # in two passes); on the CPU, _one_fusion does (_together).
    # After one step the root's own error (~5e-4 m on the reference sea) dwarfs the coarse sine
    # and cosine's (~1e-6 relative), so that pass takes them too; after more steps the root is
    # float32's, and so is the pass.
    e = _eval(
        c,
        q,
        sx,
        sz,
        y=True,
        deriv=True,
        vel=need_velocity,
        radial=radial,
        coarse=COARSE_ROOT_PASS and cfg.exact_iterations == 1,
    )
    hx, hz = _solve2(e.jxx, e.jxz, e.jxz, e.jzz, e.gx, e.gz)
    out = [e.y, hx, hz]
    if need_velocity:
        out.append(gk.height_rate((e.vx, e.vy, e.vz), hx, hz, ovx, ovz))
    out = _together(c, *out)
    return out[0], _unit_normal(out[1], out[2]), (out[3] if need_velocity else None)


def _extrapolated_parts(c, q, iterations, need_velocity, s=None):
    """``exact_root="extrapolate"`` on a directional sea: the exact mode's start round and first
    ``iterations − 1`` steps, then one pass over the layers at that point ``s``. Its sums give
    the last Chebyshev step ``Δ`` and, by their Taylor series from ``s`` to ``s + Δ``, the root's
    ``Y`` (to third order in ``Δ``), ``∇_p Y`` and ``J`` (second), ``∂X/∂t`` and ``∂Y/∂t``
    (first): :func:`gerstner_kernel.extrapolate`, shared with the GPU kernel. Returns
    ``(Y, (gx, gz), (jxx, jxz, jzz), (vx, vy, vz) or None)``. The errors at the root are of the
    order of the step's own (``docs/waves.md``); derivatives are this function's (plain AD)."""
    sx, sz = _newton_raw(c, q, iterations - 1, False) if s is None else s
    e = _eval(
        c, q, sx, sz, disp=True, y=True, deriv=True, vel=need_velocity, curv=True, taylor=True
    )
    nx, nz = gk.clamp_root(
        *gk.chebyshev_step(e, sx, sz, q.rx, q.rz, _recip), sx, sz, q.rx, q.rz, c.qa_sum, _rsqrt
    )
    return gk.extrapolate(e, nx - sx, nz - sz, need_velocity)


def _extrapolated_ref(iterations, c, xz, t, mw, need_velocity=True, need_normal=True):
    """``(h, hx, hz, ∂h/∂t)`` of :func:`_extrapolated_parts` at world points ``xz`` (``None`` for
    what is not needed), by the ``jnp`` path. The same values as the GPU kernel's
    (:func:`gerstner_kernel.exact_values`); the kernel's derivatives."""
    q = _prepare(c, xz, t, True, mw, False)
    ovx, ovz = c.offset_velocity[0], c.offset_velocity[1]
    if not need_normal and not need_velocity:
        return _extrapolated_parts(c, q, iterations, False)[0], None, None, None

    def stored(q):
        # XLA:CPU makes one fusion per output, each with the layers' sin/cos: the slopes are
        # stored first (a pair), then the height and dh/dt (a pair) read them: two passes.
        s = _newton_raw(c, q, iterations - 1, False)
        y, grad, jac, _ = _extrapolated_parts(c, q, iterations, False, s)
        _, hx, hz, _ = gk.root_values(y, grad, jac, None, ovx, ovz, _recip)
        hx, hz = _keep(c, hx, hz)
        y, _, _, vel = _extrapolated_parts(c, q, iterations, need_velocity, s)
        if vel is None:
            return y, hx, hz, None
        h, vv = _keep(c, y, gk.height_rate(vel, hx, hz, ovx, ovz))
        return h, hx, hz, vv

    def fused(q):
        # XLA:GPU computes every output of the pass in one multi-output fusion.
        return gk.root_values(
            *_extrapolated_parts(c, q, iterations, need_velocity), ovx, ovz, _recip
        )

    if _concrete(c.k[0]):
        return fused(q)
    return jax.lax.platform_dependent(q, cpu=stored, default=fused)


def _fd_points(xz, t, delta, dt, need_normal=True, need_velocity=True):
    """The finite-difference sample's query points and times, as lists: ``xz`` at ``t``, then
    ``xz + (δ, 0)`` and ``xz + (0, δ)`` at ``t`` (``need_normal``), then ``xz`` at ``t − dt``
    (``need_velocity``); ``t`` broadcast to the points."""
    t = jnp.broadcast_to(jnp.asarray(t, xz.dtype), xz.shape[:-1])
    pts, ts = [xz], [t]
    if need_normal:
        pts += [xz + jnp.asarray([delta, 0.0], xz.dtype), xz + jnp.asarray([0.0, delta], xz.dtype)]
        ts += [t, t]
    if need_velocity:
        pts.append(xz)
        ts.append(t - jnp.asarray(dt, xz.dtype))
    return pts, ts


def _fd_sample(c, xz, t, cfg, dt, min_wavelength, radial, need_velocity=True, need_normal=True):
    """The document's samples in one batched height call (one compiled copy of the query): ``xz``
    at ``t``, ``xz + (δ, 0)``, ``xz + (0, δ)`` and ``xz`` at ``t − dt``."""
    delta = cfg.normal_sample_offset
    pts, ts = _fd_points(xz, t, delta, dt, need_normal, need_velocity)
    # the shared form's neighbours are exactly δ away (its jnp fallbacks, batched layers or a
    # non-CUDA lowering, sample at xz + δ as rounded: a far-field difference of rounding)
    exact_offsets = False
    if _fd_kernel_ok(c, xz, t, cfg, radial, need_velocity, need_normal):
        exact_offsets = bool(gk.SHARE_PHASES)
        hs = _fd_heights_gpu(
            cfg.height_iterations,
            float(dt),
            float(delta),
            cfg.gpu_kernel,
            exact_offsets,
            c,
            xz,
            jnp.asarray(t, xz.dtype),
            _kernel_mw(min_wavelength, xz),
        )
    else:
        hs = _keep(c, _height(c, jnp.stack(pts), jnp.stack(ts), cfg, min_wavelength, radial))
    h0, n, vv = hs[0], None, None
    if need_normal:
        # Divide by the offsets as float arithmetic represents them: far out in float32
        # xz + δ − xz is not δ.
        ddx = delta if exact_offsets else pts[1][..., 0] - xz[..., 0]
        ddz = delta if exact_offsets else pts[2][..., 1] - xz[..., 1]
        n = _unit_normal((hs[1] - h0) / ddx, (hs[2] - h0) / ddz)
    if need_velocity:
        vv = (h0 - hs[-1]) / (ts[0] - ts[-1])
    return h0, n, vv


# ----------------------------------------------------------------------------- the GPU kernel


def _kernel_mode_on(cfg: SamplingConfig) -> bool:
    """``cfg.gpu_kernel`` asks for a kernel here: "interpret" anywhere, "auto" where the default
    backend is a GPU (on a CPU-only install the program is the jnp one, unchanged)."""
    if cfg.gpu_kernel not in GPU_KERNEL_MODES:
        raise ValueError(
            f"waves: SamplingConfig.gpu_kernel must be one of {GPU_KERNEL_MODES}, "
            f"got {cfg.gpu_kernel!r}"
        )
    return cfg.gpu_kernel == "interpret" or (
        cfg.gpu_kernel == "auto" and jax.default_backend() == "gpu"
    )


def _kernel_dtype_ok(cfg: SamplingConfig, xz: Array, t: Array) -> bool:
    """One time per call, float32 (the approximate sin/cos are float32's; the interpreter runs
    float64 too, for the tests)."""
    return jnp.ndim(t) == 0 and (cfg.gpu_kernel == "interpret" or xz.dtype == jnp.float32)


def _kernel_mw(min_wavelength, xz):
    """The minimum wavelength per point for a kernel, or ``None`` for the unfiltered sea."""
    if isinstance(min_wavelength, (int, float)) and min_wavelength == 0:
        return None
    return jnp.broadcast_to(jnp.asarray(min_wavelength, xz.dtype), xz.shape[:-1])


def _fd_kernel_ok(c, xz, t, cfg, radial, need_velocity, need_normal) -> bool:
    """Whether :func:`_fd_sample`'s four queries go to :mod:`wavejax.gerstner_kernel` (a static
    choice; "auto" further picks the kernel only where the program is lowered for CUDA)."""
    return (
        _kernel_mode_on(cfg)
        and not radial
        and cfg.height_mode == HEIGHT_ITERATE
        and need_velocity
        and need_normal
        and _kernel_dtype_ok(cfg, xz, t)
    )


def _exact_kernel_ok(xz, t, cfg, need_velocity) -> bool:
    """Whether the extrapolated exact sample (a directional sea, :func:`_extrapolates`) goes to
    :func:`gerstner_kernel.kernel_exact` (static, as :func:`_fd_kernel_ok`)."""
    if cfg.gpu_kernel == "auto" and not gk.EXACT_ON_AUTO:
        return False
    return _kernel_mode_on(cfg) and need_velocity and _kernel_dtype_ok(cfg, xz, t)


def _pack_fd(c: _Consts, t: Array, dt: float, delta: float) -> Array:
    """The kernel's constants (:data:`gerstner_kernel.PACK_SHAPE`): per layer the wavenumber
    vector, ``Q A d``, ``A``, the wavelength, the tile steps, and for ``t`` and ``t − dt`` the
    time's tile phase (cycles) and ``−ω · rest``; then the offset's split for both times, and δ.
    The same numbers :func:`_prepare` computes per query, computed once."""
    dtype = c.offset.dtype
    rows = {r: [jnp.zeros((), dtype)] * 16 for r in range(16)}
    g = [jnp.zeros((), dtype)] * 16
    for tset, tt in ((0, t), (3, t - jnp.asarray(dt, dtype))):
        nt = jnp.round(tt / TIME_TILE)
        rt = tt - nt * TIME_TILE
        mx, ox = _split_offset(c.offset[0], c.offset_velocity[0], nt, rt)
        mz, oz = _split_offset(c.offset[1], c.offset_velocity[1], nt, rt)
        base = gk.MX0 if tset == 0 else gk.MX3
        g[base : base + 4] = [mx, ox, mz, oz]
        tph, wrt = (gk.TPH0, gk.WRT0) if tset == 0 else (gk.TPH3, gk.WRT3)
        for i in range(NUM_LAYERS):
            rows[tph][i] = _frac(nt * c.st_step[i]) + nt * c.st_lo[i]
            rows[wrt][i] = -c.omega[i] * rt
    g[gk.DELTA] = jnp.asarray(delta, dtype)
    for i in range(NUM_LAYERS):
        for r, v in (
            (gk.KX, c.kx[i]),
            (gk.KZ, c.kz[i]),
            (gk.QDX, c.qa[i] * c.dx[i]),
            (gk.QDZ, c.qa[i] * c.dz[i]),
            (gk.AMP, c.amp[i]),
            (gk.WL, c.wl[i]),
            (gk.SX_STEP, c.sx_step[i]),
            (gk.SX_LO, c.sx_lo[i]),
            (gk.SZ_STEP, c.sz_step[i]),
            (gk.SZ_LO, c.sz_lo[i]),
        ):
            rows[r][i] = v
    # the shared form (gerstner_kernel.SHARE_PHASES): t − dt's rest point and phases as shifts
    # of t's, at t's tiles
    g[gk.DRX3] = (g[gk.OX0] - g[gk.OX3]) + (g[gk.MX0] - g[gk.MX3]) * TILE
    g[gk.DRZ3] = (g[gk.OZ0] - g[gk.OZ3]) + (g[gk.MZ0] - g[gk.MZ3]) * TILE
    for i in range(NUM_LAYERS):
        rows[gk.DB3][i] = (2.0 * jnp.pi) * _frac(rows[gk.TPH3][i] - rows[gk.TPH0][i]) + (
            rows[gk.WRT3][i] - rows[gk.WRT0][i]
        )
    rows[gk.G] = g
    return jnp.stack([jnp.stack([jnp.asarray(v, dtype) for v in rows[r]]) for r in range(16)])


def _pack_exact(c: _Consts, t: Array) -> Array:
    """The exact kernel's constants (:data:`gerstner_kernel.EXACT_PACK_SHAPE`): those of
    :func:`_pack_fd` for ``t``, then per layer ``k``, ``ω``, ``d`` and ``Q A``; the offset
    velocity and ``Σ|Q A|`` in row G; from row :data:`gerstner_kernel.TERM_ROW` each term's
    coefficient per layer (:func:`gerstner_kernel.term_coefficients`), zeros while
    ``gerstner_kernel.EXACT_PACKED_TERMS`` is off (the kernel then forms them itself)."""
    dtype = c.offset.dtype
    fd = _pack_fd(c, t, 0.0, 0.0)
    g = fd[gk.G]
    g = g.at[gk.OVX].set(c.offset_velocity[0]).at[gk.OVZ].set(c.offset_velocity[1])
    g = g.at[gk.QA_SUM].set(c.qa_sum)

    def row(v):
        return jnp.stack(list(v) + [jnp.zeros((), dtype)] * (16 - NUM_LAYERS)).astype(dtype)

    rows = [row(v) for v in (c.k, c.omega, c.dx, c.dz, c.qa)]
    pad = jnp.zeros((gk.TERM_ROW - gk.QA - 1, 16), dtype)
    if gk.EXACT_PACKED_TERMS:  # the 8 layers at once: elementwise, the kernel's own products
        layer = [jnp.stack(v).astype(dtype) for v in (c.qa, c.amp, c.k, c.omega, c.dx, c.dz)]
        terms = jnp.stack([row(v) for v in gk.term_coefficients(*layer)])
    else:
        terms = jnp.zeros((len(gk.TERMS), 16), dtype)
    return jnp.concatenate([fd.at[gk.G].set(g), jnp.stack(rows), pad, terms])


def _fd_heights_ref(iterations, dt, delta, c, xz, t, mw):
    """The four heights by the ``jnp`` path (:func:`_height`): the kernel's derivatives."""
    cfg = SamplingConfig(height_mode=HEIGHT_ITERATE, height_iterations=iterations)
    pts, ts = _fd_points(xz, t, delta, dt)
    return _height(c, jnp.stack(pts), jnp.stack(ts), cfg, 0.0 if mw is None else mw, False)


def kernel_mode(cfg: SamplingConfig, dtype) -> str | None:
    """The form a caller's own kernel takes under ``cfg.gpu_kernel`` for points of ``dtype``
    (:mod:`wavejax.lod_kernel`): "interpret" (anywhere), "auto" (a GPU backend, float32: the
    caller still picks the kernel only where the program is lowered for CUDA), or ``None``."""
    if not _kernel_mode_on(cfg):
        return None
    if cfg.gpu_kernel == "interpret":
        return "interpret"
    return "auto" if jnp.dtype(dtype) == jnp.float32 else None


def with_directional_pack(layers: Layers, t: Array, directional, general):
    """``directional(packed)`` while no radial layer is active, ``packed`` the finite-difference
    kernel's constants at time ``t`` (:data:`gerstner_kernel.PACK_SHAPE`; the rows for ``t``
    alone are meant), else ``general()``: by :func:`_dispatch` (a ``lax.cond`` on traced layers,
    since SeaCommands can crossfade a radial layer in at run time)."""
    return _dispatch(
        layers, lambda c, radial: general() if radial else directional(_pack_fd(c, t, 0.0, 0.0))
    )


def _kernel_flat(kernel, packed, px, pz, mw):
    """``kernel(packed, px, pz, mw)`` (a :mod:`gerstner_kernel` launcher on flat points) on
    points of any shape: ``[4, ...]``."""
    shape = px.shape
    flat = [a.reshape(-1) for a in (px, pz)] + [None if mw is None else mw.reshape(-1)]
    return jnp.stack([o.reshape(shape) for o in kernel(packed, *flat)])


def _kernel_batched(kernel, ref, c, packed, xz, t, mw):
    """``[4, ...]`` outputs of ``kernel`` (see :func:`_kernel_flat`): a ``custom_vmap`` so that a
    fleet's ``vmap`` over boats becomes one kernel over every boat's points (Pallas would
    otherwise add a grid axis per boat). Where the layers or times are batched too (one set per
    boat), ``ref(c, xz, t, mw)``, the ``jnp`` path, as without the kernel."""

    @jax.custom_batching.custom_vmap
    def run(c, packed, xz, t, mw):
        return _kernel_flat(kernel, packed, xz[..., 0], xz[..., 1], mw)

    @run.def_vmap
    def rule(axis_size, in_batched, c, packed, xz, t, mw):
        cb, pb, xb, tb, mb = in_batched
        if pb or tb or any(jax.tree_util.tree_leaves(cb)):
            axes = jax.tree_util.tree_map(lambda b: 0 if b else None, tuple(in_batched))
            out = jax.vmap(lambda c, packed, xz, t, mw: _keep(c, ref(c, xz, t, mw)), in_axes=axes)(
                c, packed, xz, t, mw
            )
            return out, True
        bcast = lambda a, b: a if b else jnp.broadcast_to(a, (axis_size,) + a.shape)  # noqa: E731
        xz = bcast(xz, xb)
        mw = None if mw is None else bcast(mw, mb)
        out = _kernel_batched(kernel, ref, c, packed, xz, t, mw)
        return jnp.moveaxis(out, 1, 0), True  # [B, 4, ...]

    return run(c, packed, xz, t, mw)


def _kernel_or_ref(kernel, ref, mode, c, packed, xz, t, mw):
    """The kernel where the program is lowered for CUDA ("auto") or interpreted
    ("interpret"), else ``ref`` (stored: its four outputs are one fusion's)."""
    run = functools.partial(_kernel_batched, kernel, ref, c)
    if mode == "interpret":
        return run(packed, xz, t, mw)
    return jax.lax.platform_dependent(
        packed, xz, t, mw, cuda=run, default=lambda k, x, tt, m: _keep(c, ref(c, x, tt, m))
    )


@functools.partial(jax.custom_jvp, nondiff_argnums=(0, 1, 2, 3, 4))
def _fd_heights_gpu(iterations, dt, delta, mode, shared, c, xz, t, mw):
    """The four heights ``[4, ...]`` of :func:`_fd_sample` by the kernel where the program is
    lowered for CUDA ("auto") or interpreted ("interpret"), else by the ``jnp`` path
    (:func:`_fd_heights_ref`), whose derivatives these are."""
    kernel = functools.partial(
        gk.kernel_heights,
        iterations=iterations,
        tile=TILE,
        shared=shared,
        approx=mode != "interpret",
        interpret=mode == "interpret",
    )
    ref = functools.partial(_fd_heights_ref, iterations, dt, delta)
    return _kernel_or_ref(kernel, ref, mode, c, _pack_fd(c, t, dt, delta), xz, t, mw)


@_fd_heights_gpu.defjvp
def _fd_heights_gpu_jvp(iterations, dt, delta, mode, shared, primals, tangents):
    return jax.jvp(functools.partial(_fd_heights_ref, iterations, dt, delta), primals, tangents)


def _exact_ref_stacked(iterations, c, xz, t, mw):
    """:func:`_extrapolated_ref`'s four outputs, ``[4, ...]`` (the exact kernel's reference)."""
    return jnp.stack(_extrapolated_ref(iterations, c, xz, t, 0.0 if mw is None else mw))


@functools.partial(jax.custom_jvp, nondiff_argnums=(0, 1))
def _exact_gpu(iterations, mode, c, xz, t, mw):
    """``(h, hx, hz, ∂h/∂t)`` of the extrapolated exact sample by
    :func:`gerstner_kernel.kernel_exact` where the program is lowered for CUDA ("auto") or
    interpreted, else by the ``jnp`` path, whose derivatives these are."""
    kernel = functools.partial(
        gk.kernel_exact,
        steps=iterations,
        tile=TILE,
        approx=mode != "interpret",
        interpret=mode == "interpret",
    )
    ref = functools.partial(_exact_ref_stacked, iterations)
    return tuple(_kernel_or_ref(kernel, ref, mode, c, _pack_exact(c, t), xz, t, mw))


@_exact_gpu.defjvp
def _exact_gpu_jvp(iterations, mode, primals, tangents):
    out, tan = jax.jvp(functools.partial(_exact_ref_stacked, iterations), primals, tangents)
    return tuple(out), tuple(tan)


def normal(
    layers: Layers,
    xz: Array,
    t: Array,
    cfg: SamplingConfig = SamplingConfig(),
    min_wavelength: Array = 0.0,
) -> Array:
    """Unit surface normal ``[..., 3]`` at ``xz`` in ``cfg.normal_mode``."""
    xz = jnp.asarray(xz, layers.k.dtype)

    def fn(c, radial):
        if cfg.normal_mode == NORMAL_ANALYTIC:
            return _analytic_sample(c, xz, t, cfg, min_wavelength, radial, need_velocity=False)[1]
        return _fd_sample(c, xz, t, cfg, 0.0, min_wavelength, radial, need_velocity=False)[1]

    return _dispatch(layers, fn)


def vertical_velocity(
    layers: Layers,
    xz: Array,
    t: Array,
    dt: float,
    cfg: SamplingConfig = SamplingConfig(),
    min_wavelength: Array = 0.0,
) -> Array:
    """Rate of change (m/s) of the height at the fixed world point ``xz`` in ``cfg.normal_mode``:
    ``(h(t) − h(t − dt)) / dt`` (finite difference) or ``∂h/∂t`` (analytic)."""
    xz = jnp.asarray(xz, layers.k.dtype)

    def fn(c, radial):
        if cfg.normal_mode == NORMAL_ANALYTIC:
            # the sample's own dh/dt (the rounds carry it; the normal it also makes is dropped)
            return _analytic_sample(c, xz, t, cfg, min_wavelength, radial)[2]
        return _fd_sample(c, xz, t, cfg, dt, min_wavelength, radial, need_normal=False)[2]

    return _dispatch(layers, fn)


def sample(
    layers: Layers, xz: Array, t: Array, cfg: SamplingConfig, dt: float, min_wavelength: Array = 0.0
) -> WaterSample:
    """Height, normal and vertical velocity at ``xz``, sharing the height sample between them.

    Finite-difference mode: 4 height queries per point (``xz`` now, ``xz + (δ, 0)``,
    ``xz + (0, δ)``, and ``xz`` at ``t − dt``) in one batched call; the differences divide by the
    offsets as float arithmetic represents them (``(xz + δ) − xz``, ``t − (t − dt)``), which
    matters far from the origin and late in float32. Analytic mode: one particle search; the
    normal is the exact normal at the particle found, the velocity the time derivative of the
    height function in use (forward-mode AD through the rounds, or the implicit derivative in the
    exact mode).
    """
    xz = jnp.asarray(xz, layers.k.dtype)

    def fn(c, radial):
        if cfg.normal_mode == NORMAL_ANALYTIC:
            h, n, vv = _analytic_sample(c, xz, t, cfg, min_wavelength, radial)
        else:
            h, n, vv = _fd_sample(c, xz, t, cfg, dt, min_wavelength, radial)
        return WaterSample(height=h, normal=n, vertical_velocity=vv)

    return _dispatch(layers, fn)

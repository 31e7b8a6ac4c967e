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
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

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
    """Static sampling choices (a change recompiles). SPEC §3.3 and §14 "sea and sampling"."""

    height_mode: int = struct.field(static=True, default=HEIGHT_ITERATE)
    height_iterations: int = struct.field(static=True, default=4)
    normal_mode: int = struct.field(static=True, default=NORMAL_FINITE_DIFFERENCE)
    normal_sample_offset: float = struct.field(static=True, default=0.5)
    exact_iterations: int = struct.field(static=True, default=12)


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
    ``origin`` ([x, z]), ``enabled``. Global keys as in :class:`WaveProfile` (curves as specs).
    Values are not validated here: :mod:`wavejax.io` validates files.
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
    applied before steepness clamping so the clamp sees what is sampled.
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
    omega = jnp.sqrt(G * k)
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


# ----------------------------------------------------------------------------- the surface


def _dir_phase(layers: Layers, p: Array, t: Array):
    """Per-layer unit direction ``[..., 8, 2]`` and phase ``[..., 8]`` at rest points ``p[..., 2]``.

    ``p`` is already in the profile's frame (offset removed).
    """
    pe = p[..., None, :]  # [..., 1, 2]
    rel = pe - layers.origin  # [..., 8, 2]
    r = safe_norm(rel)
    d_rad = rel / jnp.where(r > 0, r, 1.0)[..., None]
    d_rad = jnp.where((r > 0)[..., None], d_rad, jnp.asarray([0.0, 1.0], p.dtype))
    radial = layers.radial[..., :]
    d = jnp.where(radial[..., None], d_rad, layers.direction)
    dist = jnp.where(radial, r, jnp.sum(layers.direction * pe, axis=-1))
    t = jnp.asarray(t, p.dtype)[..., None]
    phase = layers.k * dist - layers.omega * t
    return d, phase, r


def _local(layers: Layers, xz: Array, t: Array) -> Array:
    t = jnp.asarray(t, xz.dtype)
    return xz - (layers.offset + layers.offset_velocity * t[..., None])


def _mask(layers: Layers, min_wavelength) -> Layers:
    if isinstance(min_wavelength, (int, float)) and min_wavelength == 0:
        return layers
    keep = layers.wavelength >= min_wavelength
    return layers.replace(amplitude=jnp.where(keep, layers.amplitude, 0.0),
                          qa=jnp.where(keep, layers.qa, 0.0))


def gerstner(layers: Layers, p: Array, t: Array) -> tuple[Array, Array]:
    """Particle displacement at rest point ``p`` (profile frame): ``(X [..., 2], Y [...])``.

    ``X = p + Σ Q A d cos φ``, ``Y = Σ A sin φ``.
    """
    d, phase, _ = _dir_phase(layers, p, t)
    c, s = jnp.cos(phase), jnp.sin(phase)
    x = p + jnp.sum((layers.qa * c)[..., None] * d, axis=-2)
    y = jnp.sum(layers.amplitude * s, axis=-1)
    return x, y


def gerstner_velocity(layers: Layers, p: Array, t: Array) -> tuple[Array, Array]:
    """Particle velocity ``(dX/dt [..., 2], dY/dt [...])`` at rest point ``p`` (profile frame)."""
    d, phase, _ = _dir_phase(layers, p, t)
    c, s = jnp.cos(phase), jnp.sin(phase)
    dx = jnp.sum((layers.qa * layers.omega * s)[..., None] * d, axis=-2)
    dy = -jnp.sum(layers.amplitude * layers.omega * c, axis=-1)
    return dx, dy


def _jacobian(layers: Layers, p: Array, t: Array):
    """``J = ∂X/∂p`` ``[..., 2, 2]`` and ``∇_p Y`` ``[..., 2]`` at rest point ``p``."""
    d, phase, r = _dir_phase(layers, p, t)
    c, s = jnp.cos(phase), jnp.sin(phase)
    kd = layers.k[..., None] * d  # ∂φ/∂p, [..., 8, 2]
    # X = p + Σ qa d cos φ  →  J = I + Σ qa (−sin φ d ⊗ ∂φ/∂p + cos φ ∂d/∂p)
    outer = d[..., :, None] * kd[..., None, :]
    eye = jnp.eye(2, dtype=p.dtype)
    inv_r = jnp.where(r > 0, 1.0 / jnp.where(r > 0, r, 1.0), 0.0)
    dd = (eye - d[..., :, None] * d[..., None, :]) * inv_r[..., None, None]
    dd = jnp.where(layers.radial[..., None, None], dd, 0.0)
    terms = layers.qa[..., None, None] * (-s[..., None, None] * outer + c[..., None, None] * dd)
    jac = eye + jnp.sum(terms, axis=-3)
    grad_y = jnp.sum((layers.amplitude * c)[..., None] * kd, axis=-2)
    return jac, grad_y


def _solve2(a: Array, b: Array) -> Array:
    """Solve the 2×2 systems ``a x = b`` (``a [..., 2, 2]``, ``b [..., 2]``) in closed form."""
    det = a[..., 0, 0] * a[..., 1, 1] - a[..., 0, 1] * a[..., 1, 0]
    det = jnp.where(jnp.abs(det) > 1e-12, det, 1e-12)
    x0 = (a[..., 1, 1] * b[..., 0] - a[..., 0, 1] * b[..., 1]) / det
    x1 = (a[..., 0, 0] * b[..., 1] - a[..., 1, 0] * b[..., 0]) / det
    return jnp.stack([x0, x1], axis=-1)


def _invert_iterate(layers: Layers, q: Array, t: Array, iterations: int) -> Array:
    """Fixed-point rounds ``p ← q − Σ Q A d cos φ(p)`` from ``p = q`` (SPEC §3.3)."""
    p = q
    for _ in range(iterations):
        x, _ = gerstner(layers, p, t)
        p = q - (x - p)
    return p


def _newton_raw(layers: Layers, q: Array, t: Array, iterations: int) -> Array:
    p = _invert_iterate(layers, q, t, 2)
    for _ in range(iterations):
        x, _ = gerstner(layers, p, t)
        jac, _ = _jacobian(layers, p, t)
        p = p - _solve2(jac, x - q)
    return p


def _invert_exact(layers: Layers, q: Array, t: Array, iterations: int) -> Array:
    """Newton's method on ``X(p) = q`` with implicit-function derivatives (no unrolled tangents)."""

    @jax.custom_jvp
    def solve(layers, q, t):
        return _newton_raw(layers, q, t, iterations)

    @solve.defjvp
    def solve_jvp(primals, tangents):
        layers, q, t = primals
        dlayers, dq, dt_ = tangents
        p = solve(layers, q, t)
        # X(p, θ) = q  →  J dp = dq − ∂X/∂θ · dθ
        _, dx = jax.jvp(lambda lay, tt: gerstner(lay, jax.lax.stop_gradient(p), tt)[0],
                        (layers, t), (dlayers, dt_))
        jac, _ = _jacobian(layers, p, t)
        dp = _solve2(jac, dq - dx)
        return p, dp

    return solve(layers, q, jnp.asarray(t, q.dtype))


def surface_point(layers: Layers, xz: Array, t: Array, cfg: SamplingConfig) -> Array:
    """The rest point (profile frame) of the particle above ``xz`` under ``cfg``'s height mode."""
    q = _local(layers, xz, t)
    if cfg.height_mode == HEIGHT_EXACT:
        return _invert_exact(layers, q, t, cfg.exact_iterations)
    return _invert_iterate(layers, q, t, cfg.height_iterations)


def height(layers: Layers, xz: Array, t: Array, cfg: SamplingConfig = SamplingConfig(),
           min_wavelength: Array = 0.0) -> Array:
    """Surface height (m) at world points ``xz[..., 2]`` and time ``t`` (s)."""
    layers = _mask(layers, min_wavelength)
    p = surface_point(layers, xz, t, cfg)
    return gerstner(layers, p, t)[1]


def _analytic_normal(layers: Layers, p: Array, t: Array) -> Array:
    jac, grad_y = _jacobian(layers, p, t)
    # ∇h = J⁻ᵀ ∇_p Y
    grad_h = _solve2(jnp.swapaxes(jac, -1, -2), grad_y)
    n = jnp.stack([-grad_h[..., 0], jnp.ones_like(grad_h[..., 0]), -grad_h[..., 1]], axis=-1)
    return n / safe_norm(n, keepdims=True)


def _fd_normal(h0: Array, hx: Array, hz: Array, delta: float) -> Array:
    n = jnp.stack([-(hx - h0) / delta, jnp.ones_like(h0), -(hz - h0) / delta], axis=-1)
    return n / safe_norm(n, keepdims=True)


def _analytic_vertical_velocity(layers: Layers, xz: Array, t: Array, cfg: SamplingConfig):
    """``∂h/∂t`` at fixed ``xz``: forward-mode AD through the height function in use."""
    t = jnp.broadcast_to(jnp.asarray(t, xz.dtype), xz.shape[:-1])
    h, dh = jax.jvp(lambda tt: height(layers, xz, tt, cfg), (t,), (jnp.ones_like(t),))
    return h, dh


def normal(layers: Layers, xz: Array, t: Array, cfg: SamplingConfig = SamplingConfig(),
           min_wavelength: Array = 0.0) -> Array:
    """Unit surface normal ``[..., 3]`` at ``xz`` in ``cfg.normal_mode``."""
    return sample(layers, xz, t, cfg, dt=1.0, min_wavelength=min_wavelength).normal


def vertical_velocity(layers: Layers, xz: Array, t: Array, dt: float,
                      cfg: SamplingConfig = SamplingConfig(), min_wavelength: Array = 0.0) -> Array:
    """Rate of change (m/s) of the height at the fixed world point ``xz`` in ``cfg.normal_mode``:
    ``(h(t) − h(t − dt)) / dt`` (finite difference) or ``∂h/∂t`` (analytic)."""
    return sample(layers, xz, t, cfg, dt=dt, min_wavelength=min_wavelength).vertical_velocity


def sample(layers: Layers, xz: Array, t: Array, cfg: SamplingConfig, dt: float,
           min_wavelength: Array = 0.0) -> WaterSample:
    """Height, normal and vertical velocity at ``xz``, sharing the height sample between them.

    Finite-difference mode: 4 height queries per point (``xz`` now, ``xz + (δ, 0)``,
    ``xz + (0, δ)``, and ``xz`` at ``t − dt``), computed in one batched call. Analytic mode: one
    inversion; the normal is the exact normal at the particle found, the velocity the time
    derivative of the height function in use.
    """
    layers = _mask(layers, min_wavelength)
    xz = jnp.asarray(xz)
    t = jnp.broadcast_to(jnp.asarray(t, xz.dtype), xz.shape[:-1])
    if cfg.normal_mode == NORMAL_ANALYTIC:
        if cfg.height_mode == HEIGHT_EXACT:
            q = _local(layers, xz, t)
            p = _invert_exact(layers, q, t, cfg.exact_iterations)
            _, y = gerstner(layers, p, t)
            jac, grad_y = _jacobian(layers, p, t)
            dxdt, dydt = gerstner_velocity(layers, p, t)
            # X(p(t), t) − offset(t) = xz  →  J ṗ = −(∂X/∂t) − offset_velocity
            pdot = _solve2(jac, -dxdt - layers.offset_velocity)
            vv = dydt + jnp.sum(grad_y * pdot, axis=-1)
            n = _analytic_normal(layers, p, t)
            return WaterSample(height=y, normal=n, vertical_velocity=vv)
        h, vv = _analytic_vertical_velocity(layers, xz, t, cfg)
        p = surface_point(layers, xz, t, cfg)
        return WaterSample(height=h, normal=_analytic_normal(layers, p, t), vertical_velocity=vv)
    delta = cfg.normal_sample_offset
    dx = jnp.asarray([delta, 0.0], xz.dtype)
    dz = jnp.asarray([0.0, delta], xz.dtype)
    pts = jnp.stack([xz, xz + dx, xz + dz, xz], axis=0)
    ts = jnp.stack([t, t, t, t - dt], axis=0)
    hs = height(layers, pts, ts, cfg)
    h0, hx, hz, hprev = hs[0], hs[1], hs[2], hs[3]
    return WaterSample(height=h0, normal=_fd_normal(h0, hx, hz, delta),
                       vertical_velocity=(h0 - hprev) / dt)

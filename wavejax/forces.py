"""WaterForces: the force and torque on one boat in one fixed step (SPEC §5).

``compute_forces`` is written for ONE boat (no fleet axis); the fleet step ``vmap``s it over
boats with the water (``layers``, ``t``, ``dt``, ``cfg``, ``env``) broadcast. It follows the
document's ``CalculateForces`` in order, each stage under a ``jax.named_scope``:

1. gravity at the centre of mass;
2. per probe: buoyancy, vertical drag, exit drag, slamming, applied at the probe (torque);
3. the raw wave push (``off`` / ``center_of_mass`` / ``per_probe``);
4. the wave-push pipeline: smoothing (ring buffer), clamping, strength × angle band, damping;
5. horizontal drag at the centre of mass; 6. angular drag;
   (beyond the design, default off: the wind force, and drag relative to a current or to the
   water particles);
7. the pending external force and torque; 8. the force filters (:mod:`wavejax.filters`).

"× M" means "× mass when ``hull.scale_forces_with_mass``"; gravity and slamming always use the
mass. Every enum is an int per boat, selected with ``jnp.where``.

Water queries: each probe's height is sampled once. When some boat of the fleet uses the
per-probe push, the probe points are sampled with :func:`wavejax.waves.sample` (height, normal and
vertical velocity together, the height reused for buoyancy); otherwise with
:func:`wavejax.waves.height` only. The centre-of-mass push takes its own sample at the centre of
mass. Which samples exist is fixed by the static :class:`ForceFeatures` argument (compute it on
the host with :func:`features_for`); a feature left off turns its term off for every boat.
"""

from __future__ import annotations

import math as _math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from wavejax import filters as wf
from wavejax import math as wm
from wavejax import struct, waves
from wavejax.body import BodyState, ForceResult, Pending
from wavejax.hull import HullParams
from wavejax.struct import param

Array = jnp.ndarray

__all__ = [
    "G",
    "AIR_DENSITY",
    "MAX_ANGLE_BANDS",
    "DEFAULT_RING_SIZE",
    "ring_size_for",
    "OFF",
    "CENTER_OF_MASS",
    "PER_PROBE",
    "ABSOLUTE",
    "RELATIVE",
    "POSITIVE_FORCE",
    "NEGATIVE_FORCE",
    "DIMINISH",
    "LINEAR",
    "QUADRATIC",
    "DRAG_WORLD",
    "DRAG_CURRENT",
    "DRAG_WATER",
    "ForceParams",
    "ForceState",
    "Environment",
    "ForceFeatures",
    "init_force_state",
    "features_for",
    "compute_forces",
    "wave_push_pipeline",
    "angle_bands",
    "angle_bands_from_config",
    "validate_force_params",
]

G = 9.81
AIR_DENSITY = 1.225  # kg/m³, for the wind force
MAX_ANGLE_BANDS = 4
# The longest smoothing a boat file may ask for; a fleet's ring holds its own longest
# (ring_size_for).
DEFAULT_RING_SIZE = 16

# Enum codes (SPEC §5).
OFF, CENTER_OF_MASS, PER_PROBE = 0, 1, 2  # wave_push_mode
ABSOLUTE, RELATIVE = 0, 1  # velocity_mode
POSITIVE_FORCE, NEGATIVE_FORCE, DIMINISH = 0, 1, 2  # wave_backside_mode
LINEAR, QUADRATIC = 0, 1  # drag_mode
DRAG_WORLD, DRAG_CURRENT, DRAG_WATER = 0, 1, 2  # drag_reference (beyond the design)

_FRAME_CAP = 2**30  # the frames-below counter saturates here (no int32 wrap-around)


@struct.dataclass
class ForceParams:
    """Per-boat WaterForces settings (SPEC §14 "vertical forces", "wave push", "drag").

    Units are for ``scale_forces_with_mass`` off; with it on, the parameters of × M terms are per
    kg. Angle bands are fixed-capacity arrays ``[B]`` (``B = MAX_ANGLE_BANDS`` by default) with
    ``wave_push_angle_count`` bands in use, the first matching band winning; the YAML key
    ``wave_push_angle_bands`` (a list of ``{dot_min, dot_max, multiplier}``) fills them through
    :func:`angle_bands_from_config`.

    Beyond the design (defaults keep the design exact): ``drag_reference`` (``world=0``: drag
    on the velocity as in the document; ``current=1``: relative to ``Environment.current``;
    ``water=2``: relative to the current plus the Gerstner particle velocity of the surface above
    the centre of mass), ``wind_drag_coefficient`` and ``wind_area`` (the wind force
    ``½ ρ_air C_d A (1 − immersion) |w − v| (w − v)`` on the horizontal relative air velocity).
    """

    # vertical forces
    vertical_drag: Array = param(2.0, unit="N*s/m", rule=">=0")
    exit_drag: Array = param(0.0, unit="N*s/m", rule=">=0")
    slamming_threshold: Array = param(2.0, unit="m/s", rule=">=0")
    slamming_ramp_speed: Array = param(0.0, unit="m/s", rule=">=0")
    slamming_power: Array = param(1.0, rule=">=0")
    # wave push
    wave_push_mode: Array = param(OFF, kind="enum", enum=("off", "center_of_mass", "per_probe"))
    velocity_mode: Array = param(ABSOLUTE, kind="enum", enum=("absolute", "relative"))
    wave_backside_mode: Array = param(
        POSITIVE_FORCE, kind="enum", enum=("positive_force", "negative_force", "diminish")
    )
    wave_backside_multiplier: Array = param(-0.5)
    wave_push_smoothing_frames: Array = param(1, kind="int", unit="frames", rule=">=0")
    wave_push_min_magnitude: Array = param(0.0, unit="N", rule=">=0")
    wave_push_clamp_direction: Array = param(False, kind="bool")
    wave_push_clamp_magnitude: Array = param(False, kind="bool")
    wave_push_clamp_falloff_frames: Array = param(10, kind="int", unit="frames", rule=">=0")
    wave_push_strength: Array = param(1.0)
    wave_push_angle_enabled: Array = param(False, kind="bool")
    wave_push_angle_dot_min: Array = struct.field(default=(1.0,) * MAX_ANGLE_BANDS)
    wave_push_angle_dot_max: Array = struct.field(default=(-1.0,) * MAX_ANGLE_BANDS)
    wave_push_angle_multiplier: Array = struct.field(default=(1.0,) * MAX_ANGLE_BANDS)
    wave_push_angle_count: Array = struct.field(default=0)
    wave_push_angle_fallback_multiplier: Array = param(1.0)
    wave_push_damping_speed: Array = param(0.0, unit="1/s", rule=">=0")
    # drag
    drag_mode: Array = param(LINEAR, kind="enum", enum=("linear", "quadratic"))
    forward_drag: Array = param(0.5, unit="N*s/m", rule=">=0")
    lateral_drag: Array = param(2.0, unit="N*s/m", rule=">=0")
    scale_drag_with_submersion: Array = param(True, kind="bool")
    tilt_drag: Array = param(2.0, unit="N*m*s/rad", rule=">=0")
    yaw_drag: Array = param(1.0, unit="N*m*s/rad", rule=">=0")
    # beyond the design (default off)
    drag_reference: Array = param(DRAG_WORLD, kind="enum", enum=("world", "current", "water"))
    wind_drag_coefficient: Array = param(0.0, rule=">=0")
    wind_area: Array = param(0.0, unit="m2", rule=">=0")
    # The object-size filter (issue 2): wave layers shorter than this are left out of every water
    # sample of the boat, so a big hull does not jitter on ripples. 0 = off (the design).
    min_wavelength: Array = param(0.0, unit="m", rule=">=0")


@struct.dataclass
class ForceState:
    """The wave-push pipeline's memory for one boat (``R`` = the ring buffer's static size).

    ``push_buffer_force [R, 3]``, ``push_buffer_torque [R, 3]``: the last raw pushes (N, N·m);
    ``push_count``: how many slots hold values (≤ R); ``push_index``: the next slot to write;
    ``clamp_force [3]``, ``clamp_torque [3]``: the snapshot of the last valid push;
    ``clamp_has_valid`` (bool); ``clamp_frames_below``: consecutive frames below the minimum;
    ``push_force [3]``, ``push_torque [3]``: the damped push (the damping's ``current``).
    """

    push_buffer_force: Array
    push_buffer_torque: Array
    push_count: Array
    push_index: Array
    clamp_force: Array
    clamp_torque: Array
    clamp_has_valid: Array
    clamp_frames_below: Array
    push_force: Array
    push_torque: Array

    @property
    def ring_size(self) -> int:
        return self.push_buffer_force.shape[-2]


def ring_size_for(fp: ForceParams) -> int:
    """The ring buffer a fleet needs: its largest ``wave_push_smoothing_frames``, at least one
    slot. The buffer is the largest part of a boat's state (2 × R × 3 floats), read and written
    every step, so it holds no more frames than some boat of the fleet averages."""
    frames = np.asarray(fp.wave_push_smoothing_frames)
    return max(1, int(frames.max(initial=0)))


def init_force_state(ring_size: int = DEFAULT_RING_SIZE, dtype=None) -> ForceState:
    """An empty force-state with a ring buffer of ``ring_size`` frames (static, ≥ 1)."""
    if int(ring_size) < 1:
        raise ValueError(f"the wave-push ring buffer needs at least 1 slot, got {ring_size}")
    dtype = dtype or jnp.zeros(()).dtype
    z3 = jnp.zeros((3,), dtype)
    zr = jnp.zeros((int(ring_size), 3), dtype)
    zi = jnp.zeros((), jnp.int32)
    return ForceState(
        push_buffer_force=zr,
        push_buffer_torque=zr,
        push_count=zi,
        push_index=zi,
        clamp_force=z3,
        clamp_torque=z3,
        clamp_has_valid=jnp.zeros((), jnp.bool_),
        clamp_frames_below=zi,
        push_force=z3,
        push_torque=z3,
    )


@struct.dataclass
class Environment:
    """Uniform ``current [3]`` (m/s, the water's drift) and ``wind [3]`` (m/s), world axes.
    Only their horizontal parts are used (by ``drag_reference`` and the wind force)."""

    current: Array = (0.0, 0.0, 0.0)
    wind: Array = (0.0, 0.0, 0.0)


@struct.dataclass
class ForceFeatures:
    """Static switches for the water samples a fleet needs (a change recompiles).

    ``per_probe_push``: sample normal and vertical velocity at every probe (for
    ``wave_push_mode = per_probe``); ``center_of_mass_push``: sample at the centre of mass (for
    ``center_of_mass``); ``water_velocity``: the particle velocity above the centre of mass (for
    ``drag_reference = water``). The default (all on) is right for any params; the fleet step
    passes ``features_for(params)`` so a fleet that never uses a feature does not pay for it.
    """

    per_probe_push: bool = struct.field(static=True, default=True)
    center_of_mass_push: bool = struct.field(static=True, default=True)
    water_velocity: bool = struct.field(static=True, default=True)
    # Pass ``ForceParams.min_wavelength`` to the sampler. Off by default here (a fleet whose
    # boats all have 0 skips the per-layer mask); ``compute_forces(features=None)`` turns it on.
    min_wavelength: bool = struct.field(static=True, default=False)


def features_for(fp: ForceParams) -> ForceFeatures:
    """The features that concrete (host) params need, over every boat of a fleet."""
    mode = np.asarray(fp.wave_push_mode)
    ref = np.asarray(fp.drag_reference)
    return ForceFeatures(
        per_probe_push=bool(np.any(mode == PER_PROBE)),
        center_of_mass_push=bool(np.any(mode == CENTER_OF_MASS)),
        water_velocity=bool(np.any(ref == DRAG_WATER)),
        min_wavelength=bool(np.any(np.asarray(fp.min_wavelength) > 0)),
    )


# ----------------------------------------------------------------------------- angle bands


def angle_bands(bands, capacity: int = MAX_ANGLE_BANDS) -> dict[str, np.ndarray]:
    """The ForceParams fields for a list of ``(dot_min, dot_max, multiplier)`` bands (or maps
    with those keys): ``wave_push_angle_dot_min/dot_max/multiplier [capacity]`` and
    ``wave_push_angle_count``. Raises ``ValueError`` on bad input."""
    out, faults = angle_bands_from_config(list(bands), capacity)
    if faults:
        raise ValueError("; ".join(f"{k}: {r}" for k, r in faults))
    return out


def angle_bands_from_config(raw: Any, capacity: int = MAX_ANGLE_BANDS):
    """Read the YAML ``wave_push_angle_bands`` key. Returns ``(fields or None, faults)`` with
    ``faults`` a list of ``(key, rule)`` for the loader to report with the file name."""
    key = "wave_push_angle_bands"
    if raw is None:
        raw = []
    if not isinstance(raw, (list, tuple)):
        return None, [(key, "must be a list of {dot_min, dot_max, multiplier} maps")]
    faults: list[tuple[str, str]] = []
    if len(raw) > capacity:
        faults.append((key, f"at most {capacity} bands (the static capacity), got {len(raw)}"))
    rows = []
    for i, band in enumerate(raw[:capacity]):
        k = f"{key}[{i}]"
        if isinstance(band, dict):
            extra = set(band) - {"dot_min", "dot_max", "multiplier"}
            if extra:
                faults.append(
                    (k, f"unknown keys {sorted(extra)} (known: dot_min, dot_max, multiplier)")
                )
                continue
            missing = {"dot_min", "dot_max", "multiplier"} - set(band)
            if missing:
                faults.append((k, f"needs {', '.join(sorted(missing))}"))
                continue
            vals = [band["dot_min"], band["dot_max"], band["multiplier"]]
        elif isinstance(band, (list, tuple)) and len(band) == 3:
            vals = list(band)
        else:
            faults.append((k, f"must be a map {{dot_min, dot_max, multiplier}}, got {band!r}"))
            continue
        ok = True
        for name, v in zip(("dot_min", "dot_max", "multiplier"), vals, strict=True):
            if (
                isinstance(v, bool)
                or not isinstance(v, (int, float, np.integer, np.floating))
                or not _math.isfinite(float(v))
            ):
                faults.append((f"{k}.{name}", f"must be a finite number, got {v!r}"))
                ok = False
        if not ok:
            continue
        lo, hi, mult = (float(v) for v in vals)
        if lo > hi:
            faults.append((f"{k}", f"dot_min {lo:g} > dot_max {hi:g} (rule: dot_min <= dot_max)"))
            continue
        rows.append((lo, hi, mult))
    if faults:
        return None, faults
    n = len(rows)
    pad = [(1.0, -1.0, 1.0)] * (capacity - n)
    arr = np.asarray(rows + pad, dtype=np.float64).reshape(capacity, 3)
    return {
        "wave_push_angle_dot_min": arr[:, 0],
        "wave_push_angle_dot_max": arr[:, 1],
        "wave_push_angle_multiplier": arr[:, 2],
        "wave_push_angle_count": np.int32(n),
    }, []


def validate_force_params(fp: ForceParams, ring_size: int) -> list[str]:
    """Cross-field problems of concrete ForceParams (a fleet axis allowed), each message naming
    the key and the rule: smoothing beyond the ring buffer, bands with ``dot_min > dot_max``, a
    band count beyond the capacity, enum codes out of range. Single-field rules live in the
    ``rule=`` metadata the loader checks."""
    out: list[str] = []

    def flat(x):
        return np.asarray(x).reshape(-1)

    dmin = np.asarray(fp.wave_push_angle_dot_min)
    dmax = np.asarray(fp.wave_push_angle_dot_max)
    mult = np.asarray(fp.wave_push_angle_multiplier)
    cap = dmin.shape[-1] if dmin.ndim else 0
    if dmax.shape != dmin.shape or mult.shape != dmin.shape:
        out.append(
            f"wave_push_angle_bands: dot_min {dmin.shape}, dot_max {dmax.shape} and "
            f"multiplier {mult.shape} arrays differ (rule: one capacity for all three)"
        )
        return out
    dmin2, dmax2 = dmin.reshape(-1, cap), dmax.reshape(-1, cap)
    count = flat(fp.wave_push_angle_count)
    smooth = flat(fp.wave_push_smoothing_frames)
    n_boats = max(len(dmin2), len(count), len(smooth))
    many = n_boats > 1

    def tag(i):
        return f" (boat {i})" if many else ""

    def at(a, i):
        return a[min(i, len(a) - 1)]

    for i in range(len(smooth)):
        if smooth[i] > ring_size:
            out.append(
                f"wave_push_smoothing_frames: {int(smooth[i])} frames exceed the wave-push "
                f"ring buffer's size {ring_size}{tag(i)} (rule: "
                f"wave_push_smoothing_frames <= ring size {ring_size})"
            )
    for i in range(n_boats):
        c = int(at(count, i))
        if c < 0 or c > cap:
            out.append(
                f"wave_push_angle_bands: {c} bands, beyond the capacity {cap}{tag(i)} "
                f"(rule: 0 <= count <= {cap})"
            )
            continue
        lo, hi = at(dmin2, i), at(dmax2, i)
        for b in range(c):
            if lo[b] > hi[b]:
                out.append(
                    f"wave_push_angle_bands[{b}]: dot_min {lo[b]:g} > dot_max {hi[b]:g}"
                    f"{tag(i)} (rule: dot_min <= dot_max)"
                )
    enums = {
        "wave_push_mode": 3,
        "velocity_mode": 2,
        "wave_backside_mode": 3,
        "drag_mode": 2,
        "drag_reference": 3,
    }
    for name, n in enums.items():
        v = flat(getattr(fp, name))
        for i in range(len(v)):
            if not 0 <= int(v[i]) < n:
                out.append(f"{name}: code {int(v[i])}{tag(i)} (rule: a code 0..{n - 1})")
    return out


# ----------------------------------------------------------------------------- the stages


def _probe_vertical(
    hull: HullParams, fp: ForceParams, m_scale, dt, com, body: BodyState, w, weight, h
):
    """One probe at world point ``w`` with water height ``h``: submersion and the vertical force
    (SPEC §5.2)."""
    r = w - com
    u = body.velocity + jnp.cross(body.angular_velocity, r)
    uy = u[1]
    disp = w[1] - h - hull.draft
    submerged = (disp < 0) & (weight > 0)
    depth = jnp.clip(-disp, 0.0, hull.hull_depth)
    ratio = wm.safe_div(depth, hull.hull_depth)
    buoy = ratio * hull.buoyancy_force * weight * m_scale
    vdrag = -uy * fp.vertical_drag * weight * m_scale
    exit_on = (fp.exit_drag > 0) & (uy > 0)
    exitd = jnp.where(exit_on, -uy * fp.exit_drag * (1.0 - ratio) * weight * m_scale, 0.0)
    s = -uy
    slam_on = (fp.slamming_ramp_speed > 0) & (s > fp.slamming_threshold)
    s_pos = jnp.where(slam_on, s, 1.0)
    ramp = jnp.where(slam_on, fp.slamming_ramp_speed, 1.0)
    intensity = jnp.minimum(1.0, wm.safe_pow(s_pos / ramp, fp.slamming_power))
    slam = jnp.where(slam_on, hull.mass * s_pos / dt * intensity * weight, 0.0)
    fy = jnp.where(submerged, buoy + vdrag + exitd + slam, 0.0)
    depth = jnp.where(submerged, depth, 0.0)
    ratio = jnp.where(submerged, ratio, 0.0)
    return r, uy, fy, depth, ratio, submerged


def _raw_push(fp: ForceParams, m_scale, n, vw, uy):
    """Raw push at one sample point (SPEC §5.3): ``(n.x, 0, n.z) |vt|`` (× M), backside rule."""
    vt = jnp.where(fp.velocity_mode == RELATIVE, vw - uy, vw)
    push = wm.flatten_y(n) * (jnp.abs(vt) * m_scale)[..., None]
    back = jnp.where(
        fp.wave_backside_mode == NEGATIVE_FORCE,
        fp.wave_backside_multiplier,
        jnp.where(fp.wave_backside_mode == DIMINISH, 0.0, 1.0),
    )
    return push * jnp.where(vw < 0, back, 1.0)[..., None]


def wave_push_pipeline(
    fp: ForceParams, state: ForceState, raw_force: Array, raw_torque: Array, heading: Array, dt
) -> tuple[Array, Array, ForceState]:
    """SPEC §5.4 a–d on one boat's raw push: returns ``(push_force [3], push_torque [3],
    new_state)``, the damped push (applied by the caller only while some probe is submerged)."""
    dtype = raw_force.dtype
    R = state.push_buffer_force.shape[-2]
    slots = jnp.arange(R)
    # a. smoothing: write the raw value, average the last n (n = min(frames, filled)).
    idx = state.push_index
    here = (slots == idx)[:, None]
    buf_f = jnp.where(here, raw_force, state.push_buffer_force)
    buf_t = jnp.where(here, raw_torque, state.push_buffer_torque)
    count = jnp.minimum(state.push_count + 1, R)
    n = jnp.minimum(jnp.clip(fp.wave_push_smoothing_frames, 1, R), count)
    age = jnp.mod(idx - slots, R)
    sel = (age < n)[:, None]
    nf = n.astype(dtype)
    sm_f = jnp.sum(jnp.where(sel, buf_f, 0.0), axis=0) / nf
    sm_t = jnp.sum(jnp.where(sel, buf_t, 0.0), axis=0) / nf
    sm_f = jnp.where(n == 1, raw_force, sm_f)  # exact pass-through without smoothing
    sm_t = jnp.where(n == 1, raw_torque, sm_t)
    # b. clamping
    mag = wm.safe_norm(sm_f)
    valid = mag >= fp.wave_push_min_magnitude
    j = jnp.minimum(state.clamp_frames_below + 1, _FRAME_CAP)
    hold_dir = fp.wave_push_clamp_direction
    hold_mag = fp.wave_push_clamp_magnitude
    snap_f, snap_t = state.clamp_force, state.clamp_torque
    direction = jnp.where(hold_dir, wm.safe_normalize(snap_f), wm.safe_normalize(sm_f))
    big_f = fp.wave_push_clamp_falloff_frames.astype(dtype)
    jf = j.astype(dtype)
    fall = jnp.where(big_f > 0, jnp.clip(wm.safe_div(big_f - jf + 1.0, big_f), 0.0, 1.0), 0.0)
    magnitude = jnp.where(hold_mag, wm.safe_norm(snap_f) * fall, mag)
    below_f = direction * magnitude
    src_f = jnp.where(hold_dir, snap_f, sm_f)
    src_t = jnp.where(hold_dir, snap_t, sm_t)
    below_t = src_t * wm.safe_div(wm.safe_norm(below_f), wm.safe_norm(src_f))
    neither = ~hold_dir & ~hold_mag
    below_f = jnp.where(neither, sm_f, below_f)
    below_t = jnp.where(neither, sm_t, below_t)
    below_f = jnp.where(state.clamp_has_valid, below_f, 0.0)
    below_t = jnp.where(state.clamp_has_valid, below_t, 0.0)
    cl_f = jnp.where(valid, sm_f, below_f)
    cl_t = jnp.where(valid, sm_t, below_t)
    # c. strength × the first matching angle band
    # clipped: a push along ±heading normalises to a dot of 1 ± an ulp, which would miss a
    # band whose edge is ±1 (the natural "ahead" / "astern" bands; SPEC's test is inclusive)
    d = jnp.clip(wm.dot(heading, wm.safe_normalize(cl_f)), -1.0, 1.0)
    nb = fp.wave_push_angle_dot_min.shape[-1]
    inband = (
        (jnp.arange(nb) < fp.wave_push_angle_count)
        & (fp.wave_push_angle_dot_min <= d)
        & (d <= fp.wave_push_angle_dot_max)
    )
    first = jnp.argmax(inband)
    band_mult = jnp.where(
        jnp.any(inband),
        fp.wave_push_angle_multiplier[first],
        fp.wave_push_angle_fallback_multiplier,
    )
    mult = fp.wave_push_strength * jnp.where(fp.wave_push_angle_enabled, band_mult, 1.0)
    tgt_f, tgt_t = cl_f * mult, cl_t * mult
    # d. damping toward the target (speed 0: off, the target passes)
    k = jnp.where(
        fp.wave_push_damping_speed > 0, 1.0 - jnp.exp(-fp.wave_push_damping_speed * dt), 1.0
    )
    cur_f = state.push_force + (tgt_f - state.push_force) * k
    cur_t = state.push_torque + (tgt_t - state.push_torque) * k
    new = state.replace(
        push_buffer_force=buf_f,
        push_buffer_torque=buf_t,
        push_count=count,
        push_index=jnp.mod(idx + 1, R).astype(jnp.int32),
        clamp_force=jnp.where(valid, sm_f, snap_f),
        clamp_torque=jnp.where(valid, sm_t, snap_t),
        clamp_has_valid=state.clamp_has_valid | valid,
        clamp_frames_below=jnp.where(valid, 0, j).astype(jnp.int32),
        push_force=cur_f,
        push_torque=cur_t,
    )
    return cur_f, cur_t, new


def _horizontal_drag(fp: ForceParams, v_rel: Array, hdg: Array) -> Array:
    vh = wm.flatten_y(v_rel)
    fwd = wm.dot(vh, hdg) * hdg
    lat = vh - fwd
    lin = -fp.forward_drag * fwd - fp.lateral_drag * lat
    quad = -fp.forward_drag * wm.safe_norm(fwd) * fwd - fp.lateral_drag * wm.safe_norm(lat) * lat
    return jnp.where(fp.drag_mode == QUADRATIC, quad, lin)


def _angular_drag(fp: ForceParams, q: Array, omega: Array) -> Array:
    wl = wm.rotate_inv(q, omega)
    tl = jnp.stack([-wl[0] * fp.tilt_drag, -wl[1] * fp.yaw_drag, -wl[2] * fp.tilt_drag])
    return wm.rotate(q, tl)


def _wind(fp: ForceParams, env_wind: Array, v: Array, immersion: Array) -> Array:
    rel = wm.flatten_y(env_wind - v)
    coef = 0.5 * AIR_DENSITY * fp.wind_drag_coefficient * fp.wind_area
    return coef * jnp.clip(1.0 - immersion, 0.0, 1.0) * wm.safe_norm(rel) * rel


# ----------------------------------------------------------------------------- the step


def compute_forces(
    hull: HullParams,
    fp: ForceParams,
    filt: wf.FilterParams,
    body: BodyState,
    layers: waves.Layers,
    t,
    force_state: ForceState,
    pending: Pending,
    dt,
    cfg: waves.SamplingConfig | None = None,
    env: Environment | None = None,
    features: ForceFeatures | None = None,
) -> tuple[ForceResult, ForceState]:
    """WaterForces for ONE boat in one fixed step (SPEC §5). Returns ``(result, new_state)``.

    ``t`` (s) is the step's time, ``dt`` (s) the fixed step. The caller resets ``pending`` to 0
    after the step (it is drained into the result here). ``cfg`` (static, default
    ``SamplingConfig()``) chooses the sampler; ``env`` defaults to no current and no wind;
    ``features`` is static (default all on, see :class:`ForceFeatures`).
    """
    dtype = body.velocity.dtype
    cfg = cfg if cfg is not None else waves.SamplingConfig()
    env = env if env is not None else Environment()
    features = features if features is not None else ForceFeatures(min_wavelength=True)
    mw = fp.min_wavelength if features.min_wavelength else 0.0
    current = jnp.asarray(env.current, dtype)
    wind = jnp.asarray(env.wind, dtype)
    pos = jnp.asarray(hull.probe_position, dtype)
    weight = jnp.asarray(hull.probe_weight, dtype)
    if pos.ndim != 2:
        raise ValueError(
            f"compute_forces takes one boat (probe_position [P, 3]); got {pos.shape}: vmap it"
        )
    q = body.rotation
    v, omega = body.velocity, body.angular_velocity
    com = body.com(hull.center_of_mass)
    m_scale = jnp.where(hull.scale_forces_with_mass, hull.mass, 1.0)

    with jax.named_scope("gravity"):
        gy = -hull.mass * G * hull.gravity_multiplier
        force = jnp.stack([jnp.zeros_like(gy), gy, jnp.zeros_like(gy)])
        torque = jnp.zeros((3,), dtype)

    with jax.named_scope("probe_sampling"):
        w_all = body.position + wm.rotate(q, pos)
        xz = w_all[:, jnp.asarray([0, 2])]
        com_xz = com[jnp.asarray([0, 2])]
        n_p = pos.shape[0]
        com_sample = None
        if features.per_probe_push:
            # one batched query: the probes, plus the centre of mass when its push is needed
            pts = jnp.concatenate([xz, com_xz[None]]) if features.center_of_mass_push else xz
            s = waves.sample(layers, pts, t, cfg, dt, mw)
            heights, p_normal, p_vw = s.height[:n_p], s.normal[:n_p], s.vertical_velocity[:n_p]
            if features.center_of_mass_push:
                com_sample = (s.normal[n_p], s.vertical_velocity[n_p])
        else:
            heights = waves.height(layers, xz, t, cfg, mw)
            p_normal = p_vw = None
            if features.center_of_mass_push:
                s = waves.sample(layers, com_xz, t, cfg, dt, mw)
                com_sample = (s.normal, s.vertical_velocity)

    with jax.named_scope("probe_forces"):
        per_probe = jax.vmap(_probe_vertical, in_axes=(None, None, None, None, None, None, 0, 0, 0))
        # A fusion barrier (XLA:CPU removes it before fusion): on an H100 the per-probe values
        # otherwise fuse into the physics' largest kernel, and the work unit at 10^6 boats runs
        # 1.25x slower (bench/ab_barriers.py, docs/benchmarks.md, session 10).
        r, uy, fy, depth, ratio, submerged = jax.lax.optimization_barrier(
            per_probe(hull, fp, m_scale, dt, com, body, w_all, weight, heights)
        )
        f_probe = jnp.stack([jnp.zeros_like(fy), fy, jnp.zeros_like(fy)], axis=-1)
        force = force + jnp.sum(f_probe, axis=0)
        torque = torque + jnp.sum(jnp.cross(r, f_probe), axis=0)
        sub_ratio = jnp.sum(jnp.where(submerged, weight, 0.0))
        any_sub = jnp.any(submerged)

    with jax.named_scope("wave_push"):
        raw_f = jnp.zeros((3,), dtype)
        raw_t = jnp.zeros((3,), dtype)
        if features.per_probe_push:
            pp = _raw_push(fp, m_scale, p_normal, p_vw, uy)
            pp = pp * jnp.where(submerged, weight, 0.0)[:, None]
            pp_t = jnp.sum(jnp.cross(r, pp), axis=0)
            on = fp.wave_push_mode == PER_PROBE
            raw_f = jnp.where(on, jnp.sum(pp, axis=0), raw_f)
            raw_t = jnp.where(on, pp_t, raw_t)
        if com_sample is not None:
            cp = _raw_push(fp, m_scale, com_sample[0], com_sample[1], v[1])
            on = (fp.wave_push_mode == CENTER_OF_MASS) & any_sub
            raw_f = jnp.where(on, cp, raw_f)
        hdg = wm.heading(q)
        push_f, push_t, new_state = wave_push_pipeline(fp, force_state, raw_f, raw_t, hdg, dt)
        force = force + jnp.where(any_sub, push_f, 0.0)
        torque = torque + jnp.where(any_sub, push_t, 0.0)

    with jax.named_scope("horizontal_drag"):
        v_ref = jnp.where(fp.drag_reference == DRAG_WORLD, 0.0, 1.0) * current
        if features.water_velocity:
            p = waves.surface_point(layers, com_xz, t, cfg, mw)
            dxdt, _ = waves.gerstner_velocity(layers, p, t, mw)
            wv = dxdt + layers.offset_velocity
            orbital = jnp.stack([wv[0], jnp.zeros_like(wv[0]), wv[1]])
            v_ref = v_ref + jnp.where(fp.drag_reference == DRAG_WATER, 1.0, 0.0) * orbital
        sub_scale = jnp.where(fp.scale_drag_with_submersion, sub_ratio, 1.0)
        drag_scale = jnp.where(any_sub, m_scale * sub_scale, 0.0)
        force = force + _horizontal_drag(fp, v - v_ref, hdg) * drag_scale

    with jax.named_scope("angular_drag"):
        torque = torque + _angular_drag(fp, q, omega) * drag_scale

    with jax.named_scope("wind"):
        immersion = jnp.sum(weight * ratio)
        force = force + _wind(fp, wind, v, immersion)

    with jax.named_scope("pending"):
        force = force + pending.force
        torque = torque + pending.torque

    result = ForceResult(
        force=force,
        torque=torque,
        submerged_ratio=sub_ratio,
        velocity=v,
        angular_velocity=omega,
        wave_push_force=push_f,
        probe_depth=depth,
        probe_submerged=submerged,
    )
    result = wf.apply_filters(result, body, hull, filt)
    return result, new_state

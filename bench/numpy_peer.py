"""The NumPy peer: the benchmark work unit as vectorised NumPy, written from SPEC's formulas.

One call of :func:`step` advances the whole fleet by one fixed step, the way a careful NumPy user
would write it: every array has the fleet axis first (``[N]``, ``[N, P]`` for the probes), the 8
wave layers are a Python loop over whole-fleet arrays, nothing loops over boats. The arithmetic
is float32 by default (``dtype``), like wavejax's default.

What it computes (the work unit, ``bench/work_unit.yaml``), in the order of SPEC §12:

- the wave manager's amplitude blend (no influence areas: the target is ``ocean_max_amplitude``)
  and the effective layers with steepness clamping (SPEC §3.1, §10);
- NPC ``follow_path`` (waypoint advance, anticipation, PD steering, throttle law; no chase
  target, no navigation grid, SPEC §9);
- BoatDynamics: throttle/turning smoothing, the lagging thrust direction, thrust with the
  acceleration boost, rudder, planing and banking torques (SPEC §8; the anchor is never dropped
  by an NPC following its path, so it is left out);
- WaterForces (SPEC §5): gravity; per probe the Gerstner height by ``height_iterations``
  fixed-point rounds, the finite-difference normal (offset δ) and water vertical velocity
  (``h(t) − h(t − dt)``), i.e. 4 height queries per probe; buoyancy, vertical drag, exit drag,
  slamming; the per-probe wave push with its whole pipeline (ring-buffer smoothing, clamping,
  strength × angle band, damping); linear horizontal drag; angular drag; the pending dynamics
  forces; the capsizing-prevention filter (SPEC §6);
- the manual applier (SPEC §7): semi-implicit Euler about the centre of mass with the
  exponential-map rotation update and ``unity_style`` / ``exponential`` damping.

It refuses (``ValueError`` in :func:`from_wavejax`) a configuration outside the work unit (radial
layers, other push modes, quadratic drag, other filters, wind, drag relative to a current, LOD,
collisions, a navigation grid or chase targets), rather than silently computing something else.
Parameters and the initial state are taken from a loaded wavejax fleet (the loader is host code;
the step itself shares no code with wavejax). Props (renderer outputs only) are not computed.

``tests/test_bench_peers.py`` checks it against ``wavejax.fleet.step`` step by step.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any

import numpy as np

G = 9.81
STEEPNESS_LIMIT = 0.95
NUM_LAYERS = 8


# ----------------------------------------------------------------------------- small maths


def _cross(a, b):
    ax, ay, az = a[..., 0], a[..., 1], a[..., 2]
    bx, by, bz = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx], axis=-1)


def _rotate(q, v):
    """``q v q*`` for unit quaternions ``q [..., 4]`` (w, x, y, z) and vectors ``v [..., 3]``."""
    w = q[..., :1]
    u = q[..., 1:]
    t = 2.0 * _cross(u, v)
    return v + w * t + _cross(u, t)


def _rotate_inv(q, v):
    return _rotate(q * np.asarray([1, -1, -1, -1], q.dtype), v)


def _quat_mul(a, b):
    aw, ax, ay, az = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bw, bx, by, bz = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def _norm(v):
    return np.sqrt(np.sum(v * v, axis=-1))


def _normalize(v, fallback=None):
    n = _norm(v)[..., None]
    ok = n > 0
    out = np.where(ok, v / np.where(ok, n, 1), 0)
    if fallback is not None:
        out = np.where(ok, out, np.broadcast_to(np.asarray(fallback, v.dtype), out.shape))
    return out.astype(v.dtype)


def _safe_div(a, b, default=0.0):
    ok = b != 0
    return np.where(ok, a / np.where(ok, b, 1), default)


def _quat_from_rotvec(r):
    th = _norm(r)[..., None]
    small = th < 1e-4
    ts = np.where(small, 1, th)
    k = np.where(small, 0.5 - th * th / 48.0, np.sin(0.5 * ts) / ts)
    return np.concatenate([np.cos(0.5 * th), k * r], axis=-1).astype(r.dtype)


def _move_towards(cur, tgt, max_delta):
    d = tgt - cur
    return np.where(np.abs(d) <= max_delta, tgt, cur + np.sign(d) * max_delta)


def _smoothstep(e0, e1, x):
    w = e1 - e0
    u = np.clip(_safe_div(x - e0, w), 0, 1)
    u = np.where(w == 0, np.where(x >= e1, 1.0, 0.0), u)
    return u * u * (3 - 2 * u)


def _forward(q):
    return _rotate(q, np.broadcast_to(np.asarray([0, 0, 1], q.dtype), q.shape[:-1] + (3,)))


def _right(q):
    return _rotate(q, np.broadcast_to(np.asarray([1, 0, 0], q.dtype), q.shape[:-1] + (3,)))


def _up(q):
    return _rotate(q, np.broadcast_to(np.asarray([0, 1, 0], q.dtype), q.shape[:-1] + (3,)))


def _flat(v):
    return v * np.asarray([1, 0, 1], v.dtype)


def _heading(q):
    return _normalize(_flat(_forward(q)), fallback=[0, 0, 1])


def curve(keys: np.ndarray, x):
    """Unity AnimationCurve (SPEC §2) with keys ``[K, 4]`` (time, value, in, out) at ``x``."""
    keys = np.asarray(keys)
    x = np.asarray(x, keys.dtype)
    k = keys.shape[0]
    if k == 1:
        return np.broadcast_to(keys[0, 1], x.shape).astype(keys.dtype)
    times, values, tin, tout = keys[:, 0], keys[:, 1], keys[:, 2], keys[:, 3]
    i = np.clip(np.searchsorted(times[: k - 1], x, side="right") - 1, 0, k - 2)
    t0, t1 = times[i], times[i + 1]
    seg = t1 - t0
    zero = seg <= 0
    u = (x - t0) / np.where(zero, 1, seg)
    m0, m1 = tout[i], tin[i + 1]
    stepped = np.isinf(m0) | np.isinf(m1)
    m0 = np.where(stepped, 0, m0)
    m1 = np.where(stepped, 0, m1)
    u2, u3 = u * u, u * u * u
    y = (
        (2 * u3 - 3 * u2 + 1) * values[i]
        + (u3 - 2 * u2 + u) * seg * m0
        + (-2 * u3 + 3 * u2) * values[i + 1]
        + (u3 - u2) * seg * m1
    )
    y = np.where(stepped, values[i], y)
    y = np.where(zero, values[i + 1], y)
    y = np.where(x <= times[0], values[0], y)
    y = np.where(x >= times[k - 1], values[k - 1], y)
    return y.astype(keys.dtype)


# ----------------------------------------------------------------------------- containers


@dataclasses.dataclass
class Params:
    """Scalars of the (one) boat type and the world, as NumPy values in ``dtype``."""

    dtype: Any
    dt: float
    iterations: int
    delta: float
    # the profile (SPEC §3.1), per layer [8]
    wavelength: np.ndarray
    amplitude: np.ndarray
    steepness: np.ndarray
    direction: np.ndarray
    enabled: np.ndarray
    wavelength_multiplier: float
    steepness_multiplier: float
    wl_curve: np.ndarray
    amp_curve: np.ndarray
    q_curve: np.ndarray
    clamping: bool
    position_offset: np.ndarray
    offset_velocity: np.ndarray
    # wave manager
    ocean_strength: float
    ocean_max_amplitude: float
    blend_speed: float
    # hull
    mass: float
    inertia: np.ndarray
    com: np.ndarray
    hull_depth: float
    draft: float
    gravity_multiplier: float
    m_scale: float
    buoyancy: float
    probe_pos: np.ndarray
    probe_w: np.ndarray
    # vertical forces
    vertical_drag: float
    exit_drag: float
    slam_threshold: float
    slam_ramp: float
    slam_power: float
    # wave push
    relative: bool
    backside_mult: float  # the factor on the back of a wave (1, the multiplier, or 0)
    smoothing: int
    min_magnitude: float
    clamp_dir: bool
    clamp_mag: bool
    falloff: int
    strength: float
    angle_enabled: bool
    band_min: np.ndarray
    band_max: np.ndarray
    band_mult: np.ndarray
    fallback_mult: float
    damping_speed: float
    # drag
    forward_drag: float
    lateral_drag: float
    scale_sub: bool
    tilt_drag: float
    yaw_drag: float
    # capsizing filter
    caps_min: float
    caps_max: float
    caps_spring: float
    caps_damper: float
    # applier
    exponential_damping: bool
    damping_eps: float
    mask_v: np.ndarray
    mask_w: np.ndarray
    # dynamics
    thrust: float
    reverse: float
    throttle_curve: np.ndarray
    accel_boost: float
    boost_curve: np.ndarray
    rudder: float
    rudder_curve: np.ndarray
    turn_boost: float
    planing: float
    planing_curve: np.ndarray
    banking: float
    banking_speed: float
    heading_speed: float
    ramp_up: float
    ramp_down: float
    turning_ramp: float
    # NPC
    arrival: float
    anticipation: float
    anticipation_distance: float
    full_angle: float
    steering_curve: np.ndarray
    yaw_full_rate: float
    yaw_gain: float
    slowdown: float
    distance_curve: np.ndarray
    alignment_curve: np.ndarray
    min_turn_throttle: float
    waypoints: np.ndarray  # [W, 2]
    count: int
    ping_pong: bool
    ring: int


@dataclasses.dataclass
class State:
    """The fleet's state, fleet axis first."""

    step: int
    amplitude: float
    pos: np.ndarray  # [N, 3]
    rot: np.ndarray  # [N, 4]
    vel: np.ndarray
    avel: np.ndarray
    last_vel: np.ndarray  # the previous ForceResult
    last_avel: np.ndarray
    last_sub: np.ndarray  # [N]
    buf_f: np.ndarray  # [N, R, 3]
    buf_t: np.ndarray
    push_count: np.ndarray  # [N] int32
    push_index: np.ndarray
    clamp_f: np.ndarray  # [N, 3]
    clamp_t: np.ndarray
    has_valid: np.ndarray  # [N] bool
    frames_below: np.ndarray  # [N] int32
    push_f: np.ndarray  # [N, 3]
    push_t: np.ndarray
    throttle: np.ndarray  # [N]
    turning: np.ndarray
    direction: np.ndarray  # [N, 3]
    bank: np.ndarray
    waypoint: np.ndarray  # [N] int32
    wdir: np.ndarray
    cooldown: np.ndarray

    def copy(self) -> "State":
        return State(
            **{
                k: (v.copy() if isinstance(v, np.ndarray) else v)
                for k, v in dataclasses.asdict(self).items()
            }
        )


def _one(x, dtype=None):
    """The first (only) boat type's value of a stats leaf."""
    a = np.asarray(x)
    a = a[0] if a.ndim and a.shape[0] == 1 else a
    return a.astype(dtype) if dtype is not None else a


def from_wavejax(config, params, state, dtype=np.float32) -> tuple[Params, State]:
    """Copy a loaded wavejax work-unit fleet (config, FleetParams, FleetState) into NumPy.

    Raises ``ValueError`` for anything outside what this peer implements (module docstring)."""
    f = lambda x: float(_one(x))  # noqa: E731
    st = params.stats
    if np.asarray(st.hull.mass).reshape(-1).shape[0] != 1:
        raise ValueError("the NumPy peer takes a fleet of one boat type")
    if config.lod or config.collisions or config.navigation or config.applier != "manual":
        raise ValueError("the NumPy peer runs the work unit: no LOD, collisions, navigation, MJX")
    cfg = config.sampling
    if cfg.height_mode != 0 or cfg.normal_mode != 0:
        raise ValueError("the NumPy peer implements iterated heights and finite-difference normals")
    if np.any(np.asarray(params.chase_slot) >= 0) or np.any(np.asarray(params.driver) != 1):
        raise ValueError("the NumPy peer drives every boat by the NPC driver without chase targets")
    ar = params.areas
    if any(np.any(np.asarray(m)) for m in (ar.sphere_mask, ar.box_mask, ar.capsule_mask)):
        raise ValueError("the NumPy peer has no influence areas")
    fp, hull, filt = st.forces, st.hull, st.filters
    if int(_one(fp.wave_push_mode)) != 2 or int(_one(fp.drag_mode)) != 0:
        raise ValueError("the NumPy peer implements the per-probe push and linear drag")
    if int(_one(fp.drag_reference)) != 0 or f(fp.wind_drag_coefficient) * f(fp.wind_area) != 0:
        raise ValueError("the NumPy peer has no current-relative drag and no wind")
    order = [int(x) for x in np.asarray(_one(filt.filter_order)).reshape(-1) if int(x) >= 0]
    if order != [0]:
        raise ValueError(f"the NumPy peer implements the capsizing filter only, got {order}")
    prof = state.sea.active
    if np.any(np.asarray(prof.mode) != 0):
        raise ValueError("the NumPy peer has directional layers only")
    if int(np.asarray(state.sea.phase)) != 0 or bool(np.asarray(state.sea.locked)):
        raise ValueError("the NumPy peer needs an idle tweener and an unlocked sea")
    if (
        float(np.asarray(params.sea.wave_ramp_duration)) != 0
        or int(np.asarray(params.sea.amplitude_mode)) != 0
    ):
        raise ValueError("the NumPy peer has no wave ramp and a global amplitude")
    route = params.route
    if not np.all(np.asarray(route.waypoints) == np.asarray(route.waypoints)[:1]):
        raise ValueError("the NumPy peer takes one route for all boats")
    dy, npc = st.dynamics, st.npc
    d = np.dtype(dtype)
    bm = int(_one(fp.wave_backside_mode))
    p = Params(
        dtype=d,
        dt=float(config.dt),
        iterations=int(cfg.height_iterations),
        delta=float(cfg.normal_sample_offset),
        wavelength=np.asarray(prof.wavelength, d),
        amplitude=np.asarray(prof.amplitude, d),
        steepness=np.asarray(prof.steepness, d),
        direction=np.asarray(prof.direction, d),
        enabled=np.asarray(prof.enabled, bool),
        wavelength_multiplier=float(np.asarray(prof.wavelength_multiplier)),
        steepness_multiplier=float(np.asarray(prof.steepness_multiplier)),
        wl_curve=np.asarray(prof.wavelength_curve.keys, d),
        amp_curve=np.asarray(prof.amplitude_curve.keys, d),
        q_curve=np.asarray(prof.steepness_curve.keys, d),
        clamping=bool(np.asarray(prof.steepness_clamping)),
        position_offset=np.asarray(prof.position_offset, d),
        offset_velocity=np.asarray(prof.offset_velocity, d),
        ocean_strength=float(np.asarray(params.sea.ocean_strength)),
        ocean_max_amplitude=float(np.asarray(params.sea.ocean_max_amplitude)),
        blend_speed=float(np.asarray(params.sea.amplitude_blend_speed)),
        mass=f(hull.mass),
        inertia=_one(hull.inertia, d),
        com=_one(hull.center_of_mass, d),
        hull_depth=f(hull.hull_depth),
        draft=f(hull.draft),
        gravity_multiplier=f(hull.gravity_multiplier),
        m_scale=f(hull.mass) if bool(_one(hull.scale_forces_with_mass)) else 1.0,
        buoyancy=f(hull.buoyancy_force),
        probe_pos=_one(hull.probe_position, d),
        probe_w=_one(hull.probe_weight, d),
        vertical_drag=f(fp.vertical_drag),
        exit_drag=f(fp.exit_drag),
        slam_threshold=f(fp.slamming_threshold),
        slam_ramp=f(fp.slamming_ramp_speed),
        slam_power=f(fp.slamming_power),
        relative=int(_one(fp.velocity_mode)) == 1,
        backside_mult=(f(fp.wave_backside_multiplier) if bm == 1 else 0.0 if bm == 2 else 1.0),
        smoothing=int(_one(fp.wave_push_smoothing_frames)),
        min_magnitude=f(fp.wave_push_min_magnitude),
        clamp_dir=bool(_one(fp.wave_push_clamp_direction)),
        clamp_mag=bool(_one(fp.wave_push_clamp_magnitude)),
        falloff=int(_one(fp.wave_push_clamp_falloff_frames)),
        strength=f(fp.wave_push_strength),
        angle_enabled=bool(_one(fp.wave_push_angle_enabled)),
        band_min=_one(fp.wave_push_angle_dot_min, d)[: int(_one(fp.wave_push_angle_count))],
        band_max=_one(fp.wave_push_angle_dot_max, d)[: int(_one(fp.wave_push_angle_count))],
        band_mult=_one(fp.wave_push_angle_multiplier, d)[: int(_one(fp.wave_push_angle_count))],
        fallback_mult=f(fp.wave_push_angle_fallback_multiplier),
        damping_speed=f(fp.wave_push_damping_speed),
        forward_drag=f(fp.forward_drag),
        lateral_drag=f(fp.lateral_drag),
        scale_sub=bool(_one(fp.scale_drag_with_submersion)),
        tilt_drag=f(fp.tilt_drag),
        yaw_drag=f(fp.yaw_drag),
        caps_min=f(filt.capsizing_min_angle),
        caps_max=f(filt.capsizing_max_angle),
        caps_spring=f(filt.capsizing_spring),
        caps_damper=f(filt.capsizing_damper),
        exponential_damping=int(_one(st.applier.damping_mode)) == 1,
        damping_eps=f(st.applier.damping_epsilon),
        mask_v=_one(st.applier.apply_position).astype(bool),
        mask_w=_one(st.applier.apply_rotation).astype(bool),
        thrust=f(dy.thrust_force),
        reverse=f(dy.reverse_thrust),
        throttle_curve=_one(dy.throttle_curve.keys, d),
        accel_boost=f(dy.acceleration_boost),
        boost_curve=_one(dy.acceleration_boost_curve.keys, d),
        rudder=f(dy.rudder_torque),
        rudder_curve=_one(dy.rudder_curve.keys, d),
        turn_boost=f(dy.throttle_turn_boost),
        planing=f(dy.planing_torque),
        planing_curve=_one(dy.planing_curve.keys, d),
        banking=f(dy.banking_torque),
        banking_speed=f(dy.banking_speed),
        heading_speed=f(dy.heading_speed),
        ramp_up=f(dy.throttle_ramp_up),
        ramp_down=f(dy.throttle_ramp_down),
        turning_ramp=f(dy.turning_ramp),
        arrival=f(npc.arrival_radius),
        anticipation=f(npc.anticipation),
        anticipation_distance=f(npc.anticipation_distance),
        full_angle=f(npc.full_angle),
        steering_curve=_one(npc.steering_curve.keys, d),
        yaw_full_rate=f(npc.yaw_damping_full_rate),
        yaw_gain=f(npc.yaw_damping_gain),
        slowdown=f(npc.slowdown_distance),
        distance_curve=_one(npc.distance_curve.keys, d),
        alignment_curve=_one(npc.alignment_curve.keys, d),
        min_turn_throttle=f(npc.min_turning_throttle),
        waypoints=np.asarray(route.waypoints, d)[0],
        count=int(np.asarray(route.count)[0]),
        ping_pong=bool(np.asarray(route.ping_pong)[0]),
        ring=int(np.asarray(state.forces.push_buffer_force).shape[-2]),
    )
    s = state
    a = lambda x, t=d: np.array(x, dtype=t)  # noqa: E731
    ns = State(
        step=int(np.asarray(s.step)),
        amplitude=float(np.asarray(s.sea.amplitude)),
        pos=a(s.body.position),
        rot=a(s.body.rotation),
        vel=a(s.body.velocity),
        avel=a(s.body.angular_velocity),
        last_vel=a(s.last.velocity),
        last_avel=a(s.last.angular_velocity),
        last_sub=a(s.last.submerged_ratio),
        buf_f=a(s.forces.push_buffer_force),
        buf_t=a(s.forces.push_buffer_torque),
        push_count=a(s.forces.push_count, np.int32),
        push_index=a(s.forces.push_index, np.int32),
        clamp_f=a(s.forces.clamp_force),
        clamp_t=a(s.forces.clamp_torque),
        has_valid=a(s.forces.clamp_has_valid, bool),
        frames_below=a(s.forces.clamp_frames_below, np.int32),
        push_f=a(s.forces.push_force),
        push_t=a(s.forces.push_torque),
        throttle=a(s.dynamics.throttle),
        turning=a(s.dynamics.turning),
        direction=a(s.dynamics.direction),
        bank=a(s.dynamics.bank),
        waypoint=a(s.npc.waypoint, np.int32),
        wdir=a(s.npc.direction, np.int32),
        cooldown=a(s.npc.cooldown),
    )
    return p, ns


# ----------------------------------------------------------------------------- the sea


@dataclasses.dataclass
class Layers:
    kdx: np.ndarray  # k d_x  [8]
    kdz: np.ndarray
    omega: np.ndarray
    amp: np.ndarray
    qadx: np.ndarray  # Q A d_x
    qadz: np.ndarray
    offset: np.ndarray  # [2]


def effective_layers(p: Params, amplitude_multiplier: float) -> Layers:
    """SPEC §3.1: multipliers, curves over i/7, the enabled mask and steepness clamping."""
    d = p.dtype
    idx = np.arange(NUM_LAYERS, dtype=d) / (NUM_LAYERS - 1)
    wl = p.wavelength * d.type(p.wavelength_multiplier) * curve(p.wl_curve, idx)
    amp = p.amplitude * d.type(amplitude_multiplier) * curve(p.amp_curve, idx)
    q = p.steepness * d.type(p.steepness_multiplier) * curve(p.q_curve, idx)
    on = p.enabled & (wl > 0)
    k = np.where(on, 2 * np.pi / np.where(on, wl, 1), 0).astype(d)
    omega = np.sqrt(G * k).astype(d)
    amp = np.where(on, amp, 0).astype(d)
    q = np.where(on, q, 0).astype(d)
    s = float(np.sum(q * k * amp))
    if p.clamping and s > STEEPNESS_LIMIT:
        q = (q * (STEEPNESS_LIMIT / s)).astype(d)
    dx, dz = np.sin(p.direction).astype(d), np.cos(p.direction).astype(d)
    qa = q * amp
    return Layers(
        kdx=k * dx,
        kdz=k * dz,
        omega=omega,
        amp=amp,
        qadx=qa * dx,
        qadz=qa * dz,
        offset=p.position_offset,
    )


def heights(lay: Layers, x: np.ndarray, z: np.ndarray, t: np.ndarray, iterations: int):
    """Surface heights at world points ``(x, z)`` (any equal shapes) at times ``t`` (broadcast):
    ``iterations`` fixed-point rounds ``p ← xz − Σ Q A d cos φ(p)`` from ``p = xz``, then
    ``Y(p) = Σ A sin φ(p)`` (SPEC §3.2–3.3)."""
    active = [
        i for i in range(NUM_LAYERS) if lay.amp[i] != 0 or lay.qadx[i] != 0 or lay.qadz[i] != 0
    ]
    wt = [lay.omega[i] * t for i in active]
    px, pz = x, z
    for _ in range(iterations):
        sx = np.zeros_like(x)
        sz = np.zeros_like(z)
        for j, i in enumerate(active):
            c = np.cos(lay.kdx[i] * px + lay.kdz[i] * pz - wt[j])
            sx += lay.qadx[i] * c
            sz += lay.qadz[i] * c
        px = x - sx
        pz = z - sz
    h = np.zeros_like(x)
    for j, i in enumerate(active):
        h += lay.amp[i] * np.sin(lay.kdx[i] * px + lay.kdz[i] * pz - wt[j])
    return h


def sample_fd(p: Params, lay: Layers, xz: np.ndarray, t: float):
    """The work unit's sampler at points ``xz [..., 2]``: ``(height, normal [..., 3], vw)`` from
    4 height queries per point (now, +δ in x, +δ in z, and at t − dt), in one batch."""
    d = p.dtype
    t = d.type(t)
    tp = d.type(t - d.type(p.dt))
    off = lay.offset + p.offset_velocity * t  # (0 in the work unit)
    offp = lay.offset + p.offset_velocity * tp
    x, z = xz[..., 0], xz[..., 1]
    xd = (x + d.type(p.delta)).astype(d)
    zd = (z + d.type(p.delta)).astype(d)
    X = np.stack([x - off[0], xd - off[0], x - off[0], x - offp[0]])
    Z = np.stack([z - off[1], z - off[1], zd - off[1], z - offp[1]])
    T = np.asarray([t, t, t, tp], d).reshape((4,) + (1,) * x.ndim)
    h0, hx, hz, hp = heights(lay, X, Z, T, p.iterations)
    ddx, ddz = xd - x, zd - z  # the offsets as float arithmetic represents them
    n = np.stack([-(hx - h0) / ddx, np.ones_like(h0), -(hz - h0) / ddz], axis=-1)
    n = n / _norm(n)[..., None]
    vw = (h0 - hp) / (t - tp)
    return h0, n, vw


# ----------------------------------------------------------------------------- the step


def _signed_angle(hd, to):
    cr = hd[..., 1] * to[..., 0] - hd[..., 0] * to[..., 1]
    dt = hd[..., 0] * to[..., 0] + hd[..., 1] * to[..., 1]
    nz = (cr != 0) | (dt != 0)
    return np.where(nz, np.arctan2(np.where(nz, cr, 0), np.where(nz, dt, 1)), 0)


def _npc(p: Params, s: State):
    """NPC follow_path for every boat (SPEC §9): ``(waypoint, wdir, cooldown, throttle, turning)``.
    Every boat follows the one route (no chase target: the state stays follow_path)."""
    d = p.dtype
    pos = s.pos[:, [0, 2]]
    cooldown = np.maximum(s.cooldown - d.type(p.dt), 0).astype(d)
    last = max(p.count - 1, 0)
    wp_all = p.waypoints

    def nxt(i, direction):
        if p.ping_pong:
            step = i + direction
            out = (step < 0) | (step > last)
            ndir = np.where(out, -direction, direction)
            return np.clip(i + ndir, 0, last), ndir
        return np.where(i + 1 > last, 0, i + 1), np.ones_like(direction)

    wi = np.clip(s.waypoint, 0, last)
    arrived = _norm(wp_all[wi] - pos) <= p.arrival
    ni, nd = nxt(wi, s.wdir)
    wi = np.where(arrived, ni, wi).astype(np.int32)
    wdir = np.where(arrived, nd, s.wdir).astype(np.int32)
    wp = wp_all[wi]
    wnext, _ = nxt(wi, wdir)
    wp2 = wp_all[wnext]
    d_wp = _norm(wp - pos)
    blend = np.where(
        (p.anticipation > 0) & (d_wp <= p.anticipation_distance),
        np.clip(p.anticipation * (1 - d_wp / p.anticipation_distance), 0, 1),
        0,
    )
    goal = (wp + (wp2 - wp) * blend[:, None]).astype(d)
    hd = _heading(s.rot)[:, [0, 2]]
    to = goal - pos
    alpha = _signed_angle(hd, to)
    yaw_rate = s.last_avel[:, 1]
    pterm = curve(p.steering_curve, np.abs(alpha) / d.type(p.full_angle)) * np.sign(alpha)
    turning = np.clip(pterm - yaw_rate / d.type(p.yaw_full_rate) * d.type(p.yaw_gain), -1, 1)
    tn = np.where((_norm(to) > 0)[:, None], _normalize(to), hd)  # fallback: the heading
    align = np.sum(hd * tn, axis=-1)
    dist = _norm(goal - pos)
    a = curve(p.distance_curve, dist / d.type(p.slowdown)) * curve(
        p.alignment_curve, 0.5 * (align + 1)
    )
    b = p.min_turn_throttle * np.clip(np.abs(alpha) / p.full_angle, 0, 1)
    throttle = np.maximum(a, b).astype(d)
    return wi, wdir, cooldown, throttle, turning.astype(d)


def _dynamics(p: Params, s: State, th_in, tu_in):
    """BoatDynamics (SPEC §8): new (throttle, turning, direction, bank), pending force, torque."""
    d = p.dtype
    dt = d.type(p.dt)
    th_t = np.clip(th_in, -1, 1)
    tu_t = np.clip(tu_in, -1, 1)
    up = (np.abs(th_t) > np.abs(s.throttle)) | (th_t * s.throttle < 0)
    th = _move_towards(s.throttle, th_t, np.where(up, p.ramp_up, p.ramp_down) * dt).astype(d)
    tu = _move_towards(s.turning, tu_t, d.type(p.turning_ramp) * dt).astype(d)
    hd = _heading(s.rot)
    blend = d.type(1 - np.exp(-d.type(p.heading_speed) * dt))
    direction = _normalize(s.direction + (hd - s.direction) * blend)
    direction = np.where(
        _norm(s.direction + (hd - s.direction) * blend)[:, None] > 0, direction, hd
    )
    tu_eff = np.where(th < 0, -tu, tu)
    speed = _norm(_flat(s.last_vel))
    t_full = float(curve(p.throttle_curve, np.asarray(1.0, d))) * p.thrust
    c = p.forward_drag * p.m_scale
    vmax = t_full / c if c != 0 else np.inf
    vmax = max(vmax, 0.0)
    n = (speed / d.type(vmax) if vmax != 0 else np.zeros_like(speed)).astype(d)
    curved = np.sign(th) * curve(p.throttle_curve, np.abs(th)) * d.type(p.thrust)
    curved = curved * np.where(th < 0, d.type(p.reverse), 1)
    boost = curve(p.boost_curve, n) * d.type(p.accel_boost) * np.maximum(th, 0)
    thrust = direction * ((curved + boost) * s.last_sub)[:, None]
    rudder = (
        tu_eff
        * d.type(p.rudder)
        * curve(p.rudder_curve, n)
        * (1 + d.type(p.turn_boost) * np.abs(th))
        * d.type(p.mass)
    )
    torque = np.zeros_like(s.pos)
    torque[:, 1] = rudder
    torque -= (curve(p.planing_curve, n) * d.type(p.planing * p.mass))[:, None] * _right(s.rot)
    bank = s.bank + (tu_eff * n * d.type(p.banking) - s.bank) * d.type(
        1 - np.exp(-d.type(p.banking_speed) * dt)
    )
    torque -= (bank * d.type(p.mass))[:, None] * _forward(s.rot)
    return th, tu, direction.astype(d), bank.astype(d), thrust.astype(d), torque.astype(d)


def _push_pipeline(p: Params, s: State, raw_f, raw_t, hdg):
    """SPEC §5.4 a–d for every boat: the damped push and the new pipeline state."""
    d = p.dtype
    R = p.ring
    n_b = raw_f.shape[0]
    rows = np.arange(n_b)
    buf_f = s.buf_f.copy()
    buf_t = s.buf_t.copy()
    buf_f[rows, s.push_index] = raw_f
    buf_t[rows, s.push_index] = raw_t
    count = np.minimum(s.push_count + 1, R)
    n = np.minimum(np.clip(p.smoothing, 1, R), count)
    age = np.mod(s.push_index[:, None] - np.arange(R)[None], R)
    sel = (age < n[:, None])[..., None]
    nf = n.astype(d)[:, None]
    sm_f = np.where(sel, buf_f, 0).sum(1) / nf
    sm_t = np.where(sel, buf_t, 0).sum(1) / nf
    one = (n == 1)[:, None]
    sm_f = np.where(one, raw_f, sm_f).astype(d)
    sm_t = np.where(one, raw_t, sm_t).astype(d)
    # b. clamping
    mag = _norm(sm_f)
    valid = mag >= p.min_magnitude
    j = s.frames_below + 1
    snap_f, snap_t = s.clamp_f, s.clamp_t
    if p.clamp_dir or p.clamp_mag:
        direction = _normalize(snap_f) if p.clamp_dir else _normalize(sm_f)
        if p.clamp_mag:
            F = d.type(p.falloff)
            fall = np.clip((F - j.astype(d) + 1) / F, 0, 1) if p.falloff > 0 else np.zeros_like(mag)
            magnitude = _norm(snap_f) * fall
        else:
            magnitude = mag
        below_f = direction * magnitude[:, None]
        src_f = snap_f if p.clamp_dir else sm_f
        src_t = snap_t if p.clamp_dir else sm_t
        below_t = src_t * _safe_div(_norm(below_f), _norm(src_f))[:, None]
    else:
        below_f, below_t = sm_f, sm_t
    hv = s.has_valid[:, None]
    below_f = np.where(hv, below_f, 0)
    below_t = np.where(hv, below_t, 0)
    cl_f = np.where(valid[:, None], sm_f, below_f)
    cl_t = np.where(valid[:, None], sm_t, below_t)
    # c. strength × the first matching angle band
    mult = np.full(n_b, p.fallback_mult, d)
    if p.angle_enabled:
        dot = np.clip(np.sum(hdg * _normalize(cl_f), axis=-1), -1.0, 1.0)  # as wavejax
        done = np.zeros(n_b, bool)
        for lo, hi, m in zip(p.band_min, p.band_max, p.band_mult, strict=True):
            hit = ~done & (lo <= dot) & (dot <= hi)
            mult = np.where(hit, m, mult)
            done |= hit
    else:
        mult[:] = 1
    mult = mult * d.type(p.strength)
    tgt_f = cl_f * mult[:, None]
    tgt_t = cl_t * mult[:, None]
    # d. damping
    k = d.type(1 - np.exp(-d.type(p.damping_speed) * d.type(p.dt))) if p.damping_speed > 0 else 1
    cur_f = (s.push_f + (tgt_f - s.push_f) * k).astype(d)
    cur_t = (s.push_t + (tgt_t - s.push_t) * k).astype(d)
    new = dict(
        buf_f=buf_f,
        buf_t=buf_t,
        push_count=count.astype(np.int32),
        push_index=np.mod(s.push_index + 1, R).astype(np.int32),
        clamp_f=np.where(valid[:, None], sm_f, snap_f).astype(d),
        clamp_t=np.where(valid[:, None], sm_t, snap_t).astype(d),
        has_valid=s.has_valid | valid,
        frames_below=np.where(valid, 0, j).astype(np.int32),
        push_f=cur_f,
        push_t=cur_t,
    )
    return cur_f, cur_t, new


def water_forces(p: Params, lay: Layers, s: State, t: float, pend_f, pend_t, advance: bool = True):
    """WaterForces for every boat (SPEC §5) and the capsizing filter (SPEC §6).

    Returns ``(force [N, 3], torque [N, 3], submerged_ratio [N], push_force [N, 3],
    pipeline state dict)``."""
    d = p.dtype
    q, v, w_ang = s.rot, s.vel, s.avel
    com = s.pos + _rotate(q, p.com)
    m = d.type(p.mass)
    ms = d.type(p.m_scale)
    wgt = p.probe_w
    # probes [N, P, 3]
    qp = np.broadcast_to(q[:, None, :], (q.shape[0], wgt.shape[0], 4))
    wp = s.pos[:, None, :] + _rotate(qp, p.probe_pos[None])
    r = wp - com[:, None, :]
    u = v[:, None, :] + _cross(np.broadcast_to(w_ang[:, None, :], r.shape), r)
    uy = u[..., 1]
    h, nrm, vw = sample_fd(p, lay, wp[..., [0, 2]], t)
    # 2. vertical forces
    disp = wp[..., 1] - h - d.type(p.draft)
    sub = (disp < 0) & (wgt > 0)
    depth = np.clip(-disp, 0, p.hull_depth)
    ratio = depth / d.type(p.hull_depth)
    buoy = ratio * d.type(p.buoyancy) * wgt * ms
    vdrag = -uy * d.type(p.vertical_drag) * wgt * ms
    exitd = np.where(
        (p.exit_drag > 0) & (uy > 0), -uy * d.type(p.exit_drag) * (1 - ratio) * wgt * ms, 0
    )
    sp = -uy
    slam_on = (p.slam_ramp > 0) & (sp > p.slam_threshold)
    s_pos = np.where(slam_on, sp, 1)
    ramp = d.type(p.slam_ramp) if p.slam_ramp > 0 else d.type(1)
    inten = np.minimum(1, (s_pos / ramp) ** d.type(p.slam_power))
    slam = np.where(slam_on, m * s_pos / d.type(p.dt) * inten * wgt, 0)
    fy = np.where(sub, buoy + vdrag + exitd + slam, 0).astype(d)
    force = np.zeros_like(s.pos)
    force[:, 1] = -m * d.type(G) * d.type(p.gravity_multiplier) + fy.sum(1)
    torque = np.zeros_like(s.pos)
    torque[:, 0] = -(r[..., 2] * fy).sum(1)
    torque[:, 2] = (r[..., 0] * fy).sum(1)
    wsub = np.where(sub, wgt, 0).astype(d)
    sub_ratio = wsub.sum(1)
    any_sub = sub.any(1)
    # 3. raw per-probe push
    vt = vw - uy if p.relative else vw
    back = np.where(vw < 0, d.type(p.backside_mult), 1)
    push = _flat(nrm) * (np.abs(vt) * ms * back * wsub)[..., None]
    raw_f = push.sum(1)
    raw_t = _cross(r, push).sum(1)
    hdg = _heading(q)
    push_f, push_t, new = _push_pipeline(p, s, raw_f.astype(d), raw_t.astype(d), hdg)
    force += np.where(any_sub[:, None], push_f, 0)
    torque += np.where(any_sub[:, None], push_t, 0)
    # 5. linear horizontal drag; 6. angular drag
    vh = _flat(v)
    fwd = np.sum(vh * hdg, axis=-1)[:, None] * hdg
    lat = vh - fwd
    scale = np.where(any_sub, ms * (sub_ratio if p.scale_sub else 1), 0).astype(d)[:, None]
    force += (-d.type(p.forward_drag) * fwd - d.type(p.lateral_drag) * lat) * scale
    wl = _rotate_inv(q, w_ang)
    tl = np.stack(
        [-wl[:, 0] * p.tilt_drag, -wl[:, 1] * p.yaw_drag, -wl[:, 2] * p.tilt_drag], -1
    ).astype(d)
    torque += _rotate(q, tl) * scale
    # 7. pending (the dynamics' forces)
    force += pend_f
    torque += pend_t
    # 8. capsizing prevention
    upv = _up(q)
    c = np.stack([-upv[:, 2], np.zeros_like(upv[:, 0]), upv[:, 0]], -1)  # up × +Y
    cn = _norm(c)
    tilt = np.arctan2(cn, upv[:, 1])
    e = _smoothstep(d.type(p.caps_min), d.type(p.caps_max), tilt)
    axis = _normalize(c)
    upside = (np.sum(c * c, -1) == 0) & (upv[:, 1] < 0)
    axis = np.where(upside[:, None], _forward(q), axis)
    w_ax = np.sum(w_ang * axis, -1)
    torque += (
        axis * ((d.type(p.caps_spring) * tilt - d.type(p.caps_damper) * w_ax) * e * ms)[:, None]
    )
    return force.astype(d), torque.astype(d), sub_ratio, push_f, new


def integrate(p: Params, s: State, force, torque):
    """The manual applier (SPEC §7): ``(pos, rot, vel, avel)`` after one step."""
    d = p.dtype
    dt = d.type(p.dt)
    m = d.type(p.mass)
    moments = (p.inertia * m).astype(d)
    q0 = s.rot
    com0 = s.pos + _rotate(q0, p.com)
    v = s.vel + force / m * dt
    w = s.avel + _rotate(q0, _rotate_inv(q0, torque) / moments) * dt
    v = np.where(p.mask_v, v, 0)
    w = np.where(p.mask_w, w, 0)
    com = com0 + v * dt
    q = _quat_mul(_quat_from_rotvec((w * dt).astype(d)), q0)
    q = _normalize(q, fallback=[1, 0, 0, 0])
    pos = com - _rotate(q, p.com)
    eps = d.type(p.damping_eps)
    k = np.exp(-eps * dt) if p.exponential_damping else max(d.type(0), d.type(1) - eps * dt)
    k = d.type(k)
    return pos.astype(d), q.astype(d), (v * k).astype(d), (w * k).astype(d)


def step(p: Params, s: State) -> tuple[State, dict[str, np.ndarray]]:
    """Advance the fleet by one fixed step (SPEC §12's order). Returns the new state and
    the step's ``force``, ``torque``, ``submerged_ratio``, ``throttle``, ``turning``."""
    d = p.dtype
    t = d.type(s.step) * d.type(p.dt)
    # the wave manager (no areas: the IDW target is the ocean's amplitude), effective layers
    tgt = p.ocean_max_amplitude
    amp = tgt + (s.amplitude - tgt) * float(d.type(np.exp(-d.type(p.blend_speed) * d.type(p.dt))))
    amp = float(d.type(amp))
    lay = effective_layers(p, amp)
    # drivers, dynamics
    wi, wdir, cooldown, th_in, tu_in = _npc(p, s)
    th, tu, direction, bank, pend_f, pend_t = _dynamics(p, s, th_in, tu_in)
    # WaterForces, the applier
    force, torque, sub, _, new_push = water_forces(p, lay, s, t, pend_f, pend_t)
    pos, rot, vel, avel = integrate(p, s, force, torque)
    ns = State(
        step=s.step + 1,
        amplitude=amp,
        pos=pos,
        rot=rot,
        vel=vel,
        avel=avel,
        last_vel=s.vel.copy(),
        last_avel=s.avel.copy(),
        last_sub=sub.astype(d),
        throttle=th,
        turning=tu,
        direction=direction,
        bank=bank,
        waypoint=wi,
        wdir=wdir,
        cooldown=cooldown,
        **new_push,
    )
    return ns, {
        "force": force,
        "torque": torque,
        "submerged_ratio": sub,
        "throttle": th,
        "turning": tu,
    }


def rollout(p: Params, s: State, num_steps: int) -> State:
    for _ in range(num_steps):
        s, _ = step(p, s)
    return s


def bench(p: Params, s0: State, steps: int, repeats: int = 5, warmup: int = 1) -> dict[str, Any]:
    """Boat-steps per second of :func:`rollout` (median of ``repeats`` after ``warmup``)."""
    n = s0.pos.shape[0]
    for _ in range(warmup):
        rollout(p, s0.copy(), min(steps, 2))
    times, cpu = [], 0.0
    for _ in range(max(1, repeats)):
        s = s0.copy()
        c0 = time.process_time()
        t0 = time.perf_counter()
        rollout(p, s, steps)
        times.append(time.perf_counter() - t0)
        cpu += time.process_time() - c0
    med = float(np.median(times))
    return {
        "median_s": med,
        "min_s": float(min(times)),
        "repeats": len(times),
        "boat_steps_per_s": n * steps / med,
        "cpu_s_per_call": cpu / len(times),
        "cores_busy": cpu / sum(times),
    }


__all__ = [
    "Params",
    "State",
    "from_wavejax",
    "effective_layers",
    "heights",
    "sample_fd",
    "water_forces",
    "integrate",
    "step",
    "rollout",
    "bench",
    "curve",
]

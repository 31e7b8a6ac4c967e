"""WaterForces (SPEC §5) against float64 NumPy references written in this file from SPEC.

The reference (``ref_boat``) is a plain per-probe loop over SPEC §5's formulas with its own
Gerstner sampler (SPEC §3.2–3.3: fixed-point inversion, finite-difference normal and vertical
velocity) and the filter reference of ``test_filters.py``. JAX runs the same cases as one vmapped
fleet. Tolerances: both sides are float64 evaluations of the same formulas in different orders,
so they agree to ~1e-12 relative; forces reach ~1e5 N (slamming is ``m s / dt``), hence
``rtol 1e-9`` with ``atol 1e-6`` N.
"""

import dataclasses
import functools
import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import test_filters as tfl
from np_reference import np_qmul

from wavejax import body as wb
from wavejax import filters as wf
from wavejax import forces as F
from wavejax import hull as wh
from wavejax import probes, struct, waves

G = 9.81
RING = 6
NP = 8
DT = 0.02
T0 = 3.7
RTOL, ATOL = 1e-9, 1e-6
ITERS, DELTA = 4, 0.5


# ============================================================================= NumPy Gerstner


def np_layers(layers):
    return {
        k: np.asarray(getattr(layers, k), np.float64)
        if k != "radial"
        else np.asarray(layers.radial)
        for k in (
            "k",
            "omega",
            "amplitude",
            "qa",
            "direction",
            "origin",
            "radial",
            "offset",
            "offset_velocity",
        )
    }


def np_dir_phase(L, p, t):
    rel = p[..., None, :] - L["origin"]
    r = np.sqrt(np.sum(rel * rel, -1))
    d_rad = np.where(r[..., None] > 0, rel / np.where(r > 0, r, 1)[..., None], [0.0, 0.0])
    d = np.where(L["radial"][..., None], d_rad, L["direction"])
    dist = np.where(L["radial"], r, np.sum(L["direction"] * p[..., None, :], -1))
    return d, L["k"] * dist - L["omega"] * np.asarray(t)[..., None]


def np_gerstner(L, p, t):
    d, ph = np_dir_phase(L, p, t)
    x = p + np.sum((L["qa"] * np.cos(ph))[..., None] * d, -2)
    y = np.sum(L["amplitude"] * np.sin(ph), -1)
    return x, y


def np_rest_point(L, xz, t, iters=ITERS):
    q = xz - (L["offset"] + L["offset_velocity"] * np.asarray(t)[..., None])
    p = q.copy()
    for _ in range(iters):
        x, _ = np_gerstner(L, p, t)
        p = q - (x - p)
    return p


def np_height(L, xz, t, iters=ITERS):
    return np_gerstner(L, np_rest_point(L, xz, t, iters), t)[1]


def np_sample(L, xz, t, dt, iters=ITERS, delta=DELTA):
    """SPEC §3.3 finite-difference mode: height, normal, vertical velocity at points xz[n, 2]."""
    t = np.full(xz.shape[:-1], t)
    h0 = np_height(L, xz, t, iters)
    hx = np_height(L, xz + [delta, 0], t, iters)
    hz = np_height(L, xz + [0, delta], t, iters)
    hp = np_height(L, xz, t - dt, iters)
    n = np.stack([-(hx - h0) / delta, np.ones_like(h0), -(hz - h0) / delta], -1)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    return h0, n, (h0 - hp) / dt


def np_particle_velocity(L, xz, t, iters=ITERS):
    """Horizontal world velocity (x, z) of the surface particle above xz (SPEC §3.2's dX/dt plus
    the drift of the offset)."""
    p = np_rest_point(L, xz, t, iters)
    d, ph = np_dir_phase(L, p, t)
    return np.sum((L["qa"] * L["omega"] * np.sin(ph))[..., None] * d, -2) + L["offset_velocity"]


# ============================================================================= NumPy WaterForces


def cross(a, b):
    return np.array(
        [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
    )


def np_heading(Rm):
    f = Rm @ [0.0, 0.0, 1.0]
    f[1] = 0.0
    n = np.linalg.norm(f)
    return f / n if n > 0 else np.array([0.0, 0.0, 1.0])


def ref_pipeline(f, st, raw_f, raw_t, hdg, dt):
    """SPEC §5.4 a–d, sequentially. ``st`` is a dict with the ForceState field names."""
    st = {k: np.array(v, copy=True) for k, v in st.items()}
    R = st["push_buffer_force"].shape[0]
    i = int(st["push_index"])
    st["push_buffer_force"][i] = raw_f
    st["push_buffer_torque"][i] = raw_t
    cnt = min(int(st["push_count"]) + 1, R)
    st["push_count"], st["push_index"] = cnt, (i + 1) % R
    n = min(max(int(f["wave_push_smoothing_frames"]), 1), R, cnt)
    idx = [(i - a) % R for a in range(n)]
    sf = st["push_buffer_force"][idx].mean(0)
    sm_t = st["push_buffer_torque"][idx].mean(0)
    # b. clamping
    if np.linalg.norm(sf) >= f["wave_push_min_magnitude"]:
        of, ot = sf, sm_t
        st["clamp_force"], st["clamp_torque"] = sf, sm_t
        st["clamp_has_valid"], st["clamp_frames_below"] = True, 0
    else:
        j = int(st["clamp_frames_below"]) + 1
        st["clamp_frames_below"] = j
        hd, hm = bool(f["wave_push_clamp_direction"]), bool(f["wave_push_clamp_magnitude"])
        snap_f, snap_t = st["clamp_force"], st["clamp_torque"]
        if not st["clamp_has_valid"]:
            of, ot = np.zeros(3), np.zeros(3)
        elif not hd and not hm:
            of, ot = sf, sm_t
        else:
            src_f, src_t = (snap_f, snap_t) if hd else (sf, sm_t)
            ns = np.linalg.norm(src_f)
            dirv = src_f / ns if ns > 0 else np.zeros(3)
            if hm:
                fr = int(f["wave_push_clamp_falloff_frames"])
                mg = np.linalg.norm(snap_f) * max(0.0, (fr - j + 1) / fr) if fr > 0 else 0.0
            else:
                mg = np.linalg.norm(sf)
            of = dirv * mg
            ot = src_t * np.linalg.norm(of) / ns if ns > 0 else np.zeros(3)
    # c. strength and the first matching band
    no = np.linalg.norm(of)
    d = np.dot(hdg, of / no) if no > 0 else 0.0
    mult = 1.0
    if f["wave_push_angle_enabled"]:
        mult = f["wave_push_angle_fallback_multiplier"]
        for b in range(int(f["wave_push_angle_count"])):
            if f["wave_push_angle_dot_min"][b] <= d <= f["wave_push_angle_dot_max"][b]:
                mult = f["wave_push_angle_multiplier"][b]
                break
    tgt_f = of * f["wave_push_strength"] * mult
    tgt_t = ot * f["wave_push_strength"] * mult
    # d. damping
    sp = f["wave_push_damping_speed"]
    k = 1.0 - np.exp(-sp * dt) if sp > 0 else 1.0
    st["push_force"] = st["push_force"] + (tgt_f - st["push_force"]) * k
    st["push_torque"] = st["push_torque"] + (tgt_t - st["push_torque"]) * k
    return st["push_force"], st["push_torque"], st


def ref_water(h, b, L, t, dt):
    """The water each boat of a fleet sees (vectorised over boats, for speed): per probe height,
    normal and vertical velocity; the same at the centre of mass; the surface particle's
    horizontal velocity above the centre of mass."""
    Rm = np.stack([tfl.np_quat_matrix(q) for q in b["rotation"]])
    wpts = b["position"][:, None, :] + np.einsum("nij,npj->npi", Rm, h["probe_position"])
    com = b["position"] + np.einsum("nij,nj->ni", Rm, h["center_of_mass"])
    n, P = wpts.shape[:2]
    hs, ns, vws = np_sample(L, wpts[..., [0, 2]].reshape(-1, 2), t, dt)
    hc, nc, vwc = np_sample(L, com[:, [0, 2]], t, dt)
    pv = np_particle_velocity(L, com[:, [0, 2]], np.full(n, t))
    return [
        {
            "h": hs.reshape(n, P)[i],
            "n": ns.reshape(n, P, 3)[i],
            "vw": vws.reshape(n, P)[i],
            "com_n": nc[i],
            "com_vw": vwc[i],
            "com_pv": pv[i],
        }
        for i in range(n)
    ]


def ref_boat(h, f, fl, b, L, t, st, pend, dt, env, water=None):
    """One boat, one step. Returns a dict: ``terms`` (name → [force, torque]), the filtered
    ``force``/``torque``, ``ratio``, ``depth``, ``sub``, ``wave_push_force``, ``state``.
    ``water``: this boat's entry of :func:`ref_water` (computed here when absent)."""
    if water is None:
        one_boat = {k: np.asarray(v)[None] for k, v in h.items()}
        water = ref_water(one_boat, {k: np.asarray(v)[None] for k, v in b.items()}, L, t, dt)[0]
    m = h["mass"]
    M = m if h["scale_forces_with_mass"] else 1.0
    Rm = tfl.np_quat_matrix(b["rotation"])
    v, om = b["velocity"], b["angular_velocity"]
    com = b["position"] + Rm @ h["center_of_mass"]
    terms = {}

    def add(name, force, torque=None):
        acc = terms.setdefault(name, [np.zeros(3), np.zeros(3)])
        acc[0] = acc[0] + force
        if torque is not None:
            acc[1] = acc[1] + torque

    # 1. gravity
    add("gravity", np.array([0.0, -m * G * h["gravity_multiplier"], 0.0]))
    # 2. probes
    pos, wts = h["probe_position"], h["probe_weight"]
    P = len(wts)
    wpts = b["position"] + pos @ Rm.T
    hs, ns, vws = water["h"], water["n"], water["vw"]
    depth, ratio, uy = np.zeros(P), np.zeros(P), np.zeros(P)
    sub = np.zeros(P, bool)
    rs = wpts - com
    for i in range(P):
        r = rs[i]
        u = v + cross(om, r)
        uy[i] = u[1]
        disp = wpts[i, 1] - hs[i] - h["draft"]
        if not (disp < 0 and wts[i] > 0):
            continue
        sub[i] = True
        depth[i] = min(max(-disp, 0.0), h["hull_depth"])
        rat = ratio[i] = depth[i] / h["hull_depth"]
        w = wts[i]

        def at(name, fy, r=r):
            fv = np.array([0.0, fy, 0.0])
            add(name, fv, cross(r, fv))

        at("buoyancy", rat * h["buoyancy_force"] * w * M)
        at("vertical_drag", -u[1] * f["vertical_drag"] * w * M)
        if f["exit_drag"] > 0 and u[1] > 0:
            at("exit_drag", -u[1] * f["exit_drag"] * (1 - rat) * w * M)
        s = -u[1]
        if f["slamming_ramp_speed"] > 0 and s > f["slamming_threshold"]:
            intensity = min(1.0, (s / f["slamming_ramp_speed"]) ** f["slamming_power"])
            at("slamming", m * s / dt * intensity * w)
    sub_ratio = wts[sub].sum()
    any_sub = bool(sub.any())

    # 3. raw wave push
    def raw(n, vw, u_y):
        vt = vw - u_y if f["velocity_mode"] == 1 else vw
        p = np.array([n[0], 0.0, n[2]]) * abs(vt) * M
        if vw < 0:
            if f["wave_backside_mode"] == 1:
                p = p * f["wave_backside_multiplier"]
            elif f["wave_backside_mode"] == 2:
                p = p * 0.0
        return p

    raw_f, raw_t = np.zeros(3), np.zeros(3)
    if f["wave_push_mode"] == 1 and any_sub:
        raw_f = raw(water["com_n"], water["com_vw"], v[1])
    elif f["wave_push_mode"] == 2:
        for i in np.nonzero(sub)[0]:
            p = raw(ns[i], vws[i], uy[i]) * wts[i]
            raw_f, raw_t = raw_f + p, raw_t + cross(rs[i], p)
    hdg = np_heading(Rm)
    # 4. pipeline
    pf, pt, st_new = ref_pipeline(f, st, raw_f, raw_t, hdg, dt)
    if any_sub:
        add("wave_push", pf, pt)
    # 5., 6. drag
    if any_sub:
        vref = np.zeros(3)
        if f["drag_reference"] >= 1:
            vref = vref + env["current"]
        if f["drag_reference"] == 2:
            pv = water["com_pv"]
            vref = vref + [pv[0], 0.0, pv[1]]
        vh = v - vref
        vh[1] = 0.0
        fwd = np.dot(vh, hdg) * hdg
        lat = vh - fwd
        if f["drag_mode"] == 0:
            fd = -f["forward_drag"] * fwd - f["lateral_drag"] * lat
        else:
            fd = (
                -f["forward_drag"] * np.linalg.norm(fwd) * fwd
                - f["lateral_drag"] * np.linalg.norm(lat) * lat
            )
        scale = M * (sub_ratio if f["scale_drag_with_submersion"] else 1.0)
        add("horizontal_drag", fd * scale)
        wl = Rm.T @ om
        tl = np.array([-wl[0] * f["tilt_drag"], -wl[1] * f["yaw_drag"], -wl[2] * f["tilt_drag"]])
        add("angular_drag", np.zeros(3), Rm @ tl * scale)
    # beyond the design: wind on the part above water
    rel = env["wind"] - v
    rel[1] = 0.0
    immersion = np.sum(wts * ratio)
    add(
        "wind",
        0.5
        * F.AIR_DENSITY
        * f["wind_drag_coefficient"]
        * f["wind_area"]
        * (1 - immersion)
        * np.linalg.norm(rel)
        * rel,
    )
    # 7. pending
    add("pending", pend["force"], pend["torque"])
    tot_f = sum(x[0] for x in terms.values())
    tot_t = sum(x[1] for x in terms.values())
    ff, ft = tfl.ref_filters(tot_f, tot_t, b, h, fl)
    return {
        "terms": terms,
        "force": ff,
        "torque": ft,
        "unfiltered": (tot_f, tot_t),
        "ratio": sub_ratio,
        "depth": depth,
        "sub": sub,
        "wave_push_force": pf,
        "state": st_new,
    }


# ============================================================================= fleets


def defaults(cls, n):
    d = struct.to_arrays(cls())
    return {
        fd.name: np.broadcast_to(
            np.asarray(getattr(d, fd.name)), (n,) + np.shape(getattr(d, fd.name))
        ).copy()
        for fd in dataclasses.fields(cls)
    }


def to_dc(cls, d):
    return struct.to_arrays(cls(**d))


def one(d, i):
    return {k: v[i] for k, v in d.items()}


def random_quat(rng, max_angle):
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    a = rng.uniform(0, max_angle)
    yaw = rng.uniform(-np.pi, np.pi)
    q = np.concatenate([[np.cos(a / 2)], np.sin(a / 2) * axis])
    qy = np.array([np.cos(yaw / 2), 0, np.sin(yaw / 2), 0])
    return np_qmul(qy, q)


VERTICAL_Q = np.array([0.5, -0.5, -0.5, -0.5])  # forward (+Z) → +Y exactly
UPSIDE_DOWN_Q = np.array([0.0, 1.0, 0.0, 0.0])


def random_fleet(rng, n, L, *, ring=RING):
    """Random hulls, force params, filters, bodies (cycling partial level / partial tilted /
    airborne / fully sunk), prior force-states and pending forces, as dicts of stacked NumPy."""
    h = defaults(wh.HullParams, n)
    pos, w = probes.preset("square8", (1.0, 2.0), 0.0)
    h["probe_position"] = np.broadcast_to(pos, (n, NP, 3)).copy()
    h["probe_weight"] = np.broadcast_to(w, (n, NP)).copy()
    h["mass"] = rng.uniform(200, 2000, n)
    h["hull_depth"] = rng.uniform(0.5, 1.5, n)
    h["draft"] = rng.uniform(-0.2, 0.2, n)
    h["gravity_multiplier"] = rng.uniform(0.5, 3, n)
    h["scale_forces_with_mass"] = rng.uniform(size=n) < 0.5
    M = np.where(h["scale_forces_with_mass"], h["mass"], 1.0)
    h["buoyancy_force"] = rng.uniform(15, 40, n) * h["mass"] / M
    h["center_of_mass"] = rng.uniform(-0.3, 0.3, (n, 3))

    f = defaults(F.ForceParams, n)
    f["vertical_drag"] = rng.uniform(0, 5, n) * h["mass"] / M
    f["exit_drag"] = np.where(rng.uniform(size=n) < 0.3, 0.0, rng.uniform(0, 3, n)) * h["mass"] / M
    f["slamming_threshold"] = rng.uniform(0, 1.5, n)
    f["slamming_ramp_speed"] = np.where(rng.uniform(size=n) < 0.25, 0.0, rng.uniform(0.5, 6, n))
    f["slamming_power"] = rng.uniform(0.5, 3, n)
    f["wave_push_mode"] = rng.integers(0, 3, n)
    f["velocity_mode"] = rng.integers(0, 2, n)
    f["wave_backside_mode"] = rng.integers(0, 3, n)
    f["wave_backside_multiplier"] = rng.uniform(-1, 1, n)
    f["wave_push_smoothing_frames"] = rng.integers(0, ring + 1, n)
    f["wave_push_min_magnitude"] = np.where(
        rng.uniform(size=n) < 0.3, 0.0, rng.uniform(0, 0.4, n) * M
    )
    f["wave_push_clamp_direction"] = rng.uniform(size=n) < 0.5
    f["wave_push_clamp_magnitude"] = rng.uniform(size=n) < 0.5
    f["wave_push_clamp_falloff_frames"] = rng.integers(0, 5, n)
    f["wave_push_strength"] = rng.uniform(0.5, 2, n)
    f["wave_push_angle_enabled"] = rng.uniform(size=n) < 0.5
    lo = rng.uniform(-1, 0.8, (n, F.MAX_ANGLE_BANDS))
    f["wave_push_angle_dot_min"] = lo
    f["wave_push_angle_dot_max"] = lo + rng.uniform(0, 1.2, (n, F.MAX_ANGLE_BANDS))
    f["wave_push_angle_multiplier"] = rng.uniform(0, 3, (n, F.MAX_ANGLE_BANDS))
    f["wave_push_angle_count"] = rng.integers(0, F.MAX_ANGLE_BANDS + 1, n)
    f["wave_push_angle_fallback_multiplier"] = rng.uniform(0, 2, n)
    f["wave_push_damping_speed"] = np.where(rng.uniform(size=n) < 0.3, 0.0, rng.uniform(0.5, 10, n))
    f["drag_mode"] = rng.integers(0, 2, n)
    f["forward_drag"] = rng.uniform(0, 3, n) * h["mass"] / M
    f["lateral_drag"] = rng.uniform(0, 3, n) * h["mass"] / M
    f["scale_drag_with_submersion"] = rng.uniform(size=n) < 0.5
    f["tilt_drag"] = rng.uniform(0, 3, n) * h["mass"] / M
    f["yaw_drag"] = rng.uniform(0, 3, n) * h["mass"] / M
    f["drag_reference"] = rng.integers(0, 3, n)
    f["wind_drag_coefficient"] = rng.uniform(0, 1.2, n)
    f["wind_area"] = rng.uniform(0, 5, n)

    fl = defaults(wf.FilterParams, n)
    fl["filter_order"] = rng.integers(-1, 4, (n, wf.MAX_FILTERS))
    lo = np.radians(rng.uniform(5, 30, n))
    fl["capsizing_min_angle"] = lo
    fl["capsizing_max_angle"] = lo + np.radians(rng.uniform(0, 60, n))
    fl["capsizing_spring"] = rng.uniform(0, 20, n)
    fl["capsizing_damper"] = rng.uniform(0, 5, n)
    fl["max_force"] = rng.uniform(0.3, 2, n) * h["mass"] * G
    fl["max_torque"] = rng.uniform(0.3, 2, n) * h["mass"] * G
    fl["force_scale"] = rng.uniform(0.5, 1.5, n)
    fl["torque_scale"] = rng.uniform(0.5, 1.5, n)
    fl["vertical_min_y"] = rng.uniform(-4, -1, n)
    fl["vertical_max_y"] = rng.uniform(1, 4, n)
    fl["vertical_spring"] = rng.uniform(0, 20, n)
    fl["vertical_damping"] = rng.uniform(0, 5, n)

    b = random_bodies(rng, n, L, h)
    s = {
        "push_buffer_force": rng.normal(0, 0.3, (n, ring, 3)) * M[:, None, None],
        "push_buffer_torque": rng.normal(0, 0.3, (n, ring, 3)) * M[:, None, None],
        "push_count": rng.integers(0, ring + 1, n),
        "push_index": rng.integers(0, ring, n),
        "clamp_force": rng.normal(0, 0.3, (n, 3)) * M[:, None],
        "clamp_torque": rng.normal(0, 0.3, (n, 3)) * M[:, None],
        "clamp_has_valid": rng.uniform(size=n) < 0.7,
        "clamp_frames_below": rng.integers(0, 6, n),
        "push_force": rng.normal(0, 0.3, (n, 3)) * M[:, None],
        "push_torque": rng.normal(0, 0.3, (n, 3)) * M[:, None],
    }
    for k in ("push_buffer_force", "clamp_force", "push_force"):
        s[k][..., 1] = 0.0  # pushes are horizontal
    p = {"force": rng.normal(0, 500, (n, 3)), "torque": rng.normal(0, 500, (n, 3))}
    return h, f, fl, b, s, p


def random_bodies(rng, n, L, h):
    cat = np.arange(n) % 4
    quats = np.stack([random_quat(rng, np.radians(10 if c == 0 else 50)) for c in cat])
    xz = rng.uniform(-30, 30, (n, 2))
    hw = np_height(L, xz, np.full(n, T0))
    y = hw + rng.uniform(-0.9, 0.4, n) * h["hull_depth"]
    y = np.where(cat == 2, 10.0, np.where(cat == 3, -10.0, y))
    b = {
        "position": np.stack([xz[:, 0], y, xz[:, 1]], -1),
        "rotation": quats,
        "velocity": rng.normal(0, 2.5, (n, 3)),
        "angular_velocity": rng.normal(0, 1, (n, 3)),
    }
    if n >= 12:
        b["velocity"][4:6] = 0.0
        b["angular_velocity"][4:6] = 0.0
        b["rotation"][6] = VERTICAL_Q
        b["rotation"][7] = UPSIDE_DOWN_Q
        b["rotation"][9] = VERTICAL_Q
    return b


ENV = {"current": np.array([0.4, 0.0, -0.7]), "wind": np.array([6.0, 0.0, 3.0])}


def jax_args(h, f, fl, b, s, p):
    return (
        to_dc(wh.HullParams, h),
        to_dc(F.ForceParams, f),
        to_dc(wf.FilterParams, fl),
        to_dc(wb.BodyState, b),
        to_dc(F.ForceState, s),
        to_dc(wb.Pending, p),
    )


ALL = F.ForceFeatures()  # every water sample
FD = waves.SamplingConfig()  # the document's sampler: 4 fixed-point rounds, finite differences
CHUNK = 64  # every x64 fleet call has this many boats: one compilation serves every test


@functools.lru_cache(maxsize=None)
def sea(x64: bool = True):
    """The reference sea (drifting), built once per dtype: ``(Layers, NumPy layers)``."""
    with jax.enable_x64(x64):
        prof = waves.reference_profile().replace(offset_velocity=jnp.asarray([0.3, -0.2]))
        layers = waves.effective_layers(prof)
    return layers, np_layers(layers)


@functools.lru_cache(maxsize=None)
def fleet_fn(features=ALL, cfg=FD, traced_layers=False):
    """The jitted fleet call. With ``traced_layers`` the sea is an argument (the sampler then
    compiles both of its radial / directional paths, one program for any sea); otherwise the
    reference sea is a constant (the directional path only: about half the compile time)."""

    def fn(h, f, fl, b, L, t, s, p, dt, env):
        L = L if traced_layers else sea()[0]
        return F.compute_forces(h, f, fl, b, L, t, s, p, dt, cfg, env, features)

    return jax.jit(jax.vmap(fn, in_axes=(0, 0, 0, 0, None, None, 0, 0, None, None)))


def env_arrays(env=ENV):
    return struct.to_arrays(F.Environment(current=tuple(env["current"]), wind=tuple(env["wind"])))


def run_fleet(h, f, fl, b, s, p, layers=None, t=T0, features=ALL, env=ENV, cfg=FD):
    """Run a fleet (dicts of stacked NumPy) in chunks of CHUNK boats (the last one padded) on
    the reference sea, or on ``layers`` (then traced)."""
    n = h["mass"].shape[0]
    fn = fleet_fn(features, cfg, layers is not None)
    e = env_arrays(env)
    outs = []
    for c0 in range(0, n, CHUNK):
        idx = np.minimum(np.arange(c0, c0 + CHUNK), n - 1)
        args = jax_args(*({k: v[idx] for k, v in d.items()} for d in (h, f, fl, b, s, p)))
        jh, jf, jfl, jb, js, jp = args
        outs.append(fn(jh, jf, jfl, jb, layers, jnp.asarray(t), js, jp, jnp.asarray(DT), e))
    return jax.tree_util.tree_map(
        lambda *xs: np.concatenate([np.asarray(x) for x in xs])[:n], *outs
    )


def check_against_ref(res, new_state, h, f, fl, b, s, p, L, t=T0, env=ENV):
    """Every field of the result and of the new force-state against the reference, boat by
    boat (compared as stacked arrays, naming the first bad boat)."""
    n = h["mass"].shape[0]
    water = ref_water(h, b, L, t, DT)
    refs = [
        ref_boat(
            one(h, i),
            one(f, i),
            one(fl, i),
            one(b, i),
            L,
            t,
            one(s, i),
            one(p, i),
            DT,
            env,
            water[i],
        )
        for i in range(n)
    ]

    def cmp(got, want, what, rtol=RTOL, atol=ATOL):
        got, want = np.asarray(got, np.float64), np.asarray(want, np.float64)
        bad = ~np.isclose(got, want, rtol=rtol, atol=atol)
        bad = bad.reshape(n, -1).any(-1)
        if bad.any():
            i = int(np.argmax(bad))
            raise AssertionError(
                f"{what}: {bad.sum()} boats differ, first boat {i}: got {got[i]}, want {want[i]}"
            )

    cmp(res.force, [r["force"] for r in refs], "force")
    cmp(res.torque, [r["torque"] for r in refs], "torque")
    cmp(res.submerged_ratio, [r["ratio"] for r in refs], "submerged_ratio", atol=1e-12)
    cmp(res.probe_depth, [r["depth"] for r in refs], "probe_depth", atol=1e-12)
    cmp(res.probe_submerged, [r["sub"] for r in refs], "probe_submerged", rtol=0, atol=0)
    cmp(res.wave_push_force, [r["wave_push_force"] for r in refs], "wave_push_force")
    cmp(res.velocity, b["velocity"], "velocity", rtol=0, atol=0)
    cmp(res.angular_velocity, b["angular_velocity"], "angular_velocity", rtol=0, atol=0)
    for k in refs[0]["state"]:
        cmp(
            getattr(new_state, k),
            [np.asarray(r["state"][k], np.float64) for r in refs],
            f"state.{k}",
        )
    return refs


# ============================================================================= term by term

ALL_OFF_HULL = {"gravity_multiplier": 0.0, "buoyancy_force": 0.0}
ALL_OFF_FORCES = {
    "vertical_drag": 0.0,
    "exit_drag": 0.0,
    "slamming_ramp_speed": 0.0,
    "wave_push_mode": 0,
    "forward_drag": 0.0,
    "lateral_drag": 0.0,
    "tilt_drag": 0.0,
    "yaw_drag": 0.0,
    "wind_drag_coefficient": 0.0,
    "wave_push_smoothing_frames": 1,
    "wave_push_min_magnitude": 0.0,
    "wave_push_strength": 1.0,
    "wave_push_angle_enabled": False,
    "wave_push_damping_speed": 0.0,
}

# term → (hull keys, force-param keys) that switch it back on (to the random values)
TERMS = {
    "gravity": (["gravity_multiplier"], []),
    "buoyancy": (["buoyancy_force"], []),
    "vertical_drag": ([], ["vertical_drag"]),
    "exit_drag": ([], ["exit_drag"]),
    "slamming": ([], ["slamming_ramp_speed"]),
    "wave_push": ([], ["wave_push_mode"]),
    "horizontal_drag": ([], ["forward_drag", "lateral_drag"]),
    "angular_drag": ([], ["tilt_drag", "yaw_drag"]),
    "wind": ([], ["wind_drag_coefficient"]),
    "pending": ([], []),
}


def _isolate(h, f, fl, s, p, term, n):
    """Switch every term off but ``term`` (kept at its random values)."""
    on_h, on_f = TERMS[term]
    keep_h = {k: h[k].copy() for k in on_h}
    keep_f = {k: f[k].copy() for k in on_f}
    for k, v in ALL_OFF_HULL.items():
        h[k][:] = v
    for k, v in ALL_OFF_FORCES.items():
        f[k][:] = v
    h.update(keep_h)
    f.update(keep_f)
    if term == "wave_push":
        f["wave_push_mode"] = np.arange(n) % 3  # off, center_of_mass, per_probe
    fl["filter_order"][:] = -1
    s = {k: np.zeros_like(v) for k, v in s.items()}
    if term != "pending":
        p = {k: np.zeros_like(v) for k, v in p.items()}
    return s, p


@pytest.mark.parametrize("term", list(TERMS))
def test_each_term_alone(x64, term):
    """Each term of SPEC §5 with all the others off, against its reference term."""
    layers, L = sea()
    rng = np.random.default_rng(list(TERMS).index(term))
    n = CHUNK
    h, f, fl, b, s, p = random_fleet(rng, n, L)
    s, p = _isolate(h, f, fl, s, p, term, n)
    res, _ = run_fleet(h, f, fl, b, s, p)
    water = ref_water(h, b, L, T0, DT)
    active = 0
    for i in range(n):
        r = ref_boat(
            one(h, i),
            one(f, i),
            one(fl, i),
            one(b, i),
            L,
            T0,
            one(s, i),
            one(p, i),
            DT,
            ENV,
            water[i],
        )
        want_f, want_t = r["terms"].get(term, [np.zeros(3), np.zeros(3)])
        np.testing.assert_allclose(res.force[i], want_f, RTOL, ATOL, err_msg=f"boat {i}")
        np.testing.assert_allclose(res.torque[i], want_t, RTOL, ATOL, err_msg=f"boat {i}")
        active += bool(np.any(np.abs(want_f) > 1e-9) or np.any(np.abs(want_t) > 1e-9))
    assert active >= n // 8, f"{term} active on only {active} of {n} boats"


def test_whole_result_every_mode_combination(x64):
    """Every combination of the enums and switches (3·2·3·2·3 enums × 2⁵ switches = 3456
    boats), each at a random state (partly submerged level or tilted, airborne, fully sunk, at
    rest, exactly vertical, upside down) with a random prior force-state, filters and pending
    forces: all of the result and the new force-state against the reference."""
    layers, L = sea()
    combos = list(
        itertools.product(range(3), range(2), range(3), range(2), range(3), *[(False, True)] * 5)
    )
    n = len(combos)
    rng = np.random.default_rng(7)
    h, f, fl, b, s, p = random_fleet(rng, n, L)
    c = np.asarray(combos, dtype=np.int64)
    f["wave_push_mode"], f["velocity_mode"], f["wave_backside_mode"] = c[:, 0], c[:, 1], c[:, 2]
    f["drag_mode"], f["drag_reference"] = c[:, 3], c[:, 4]
    f["scale_drag_with_submersion"] = c[:, 5].astype(bool)
    h["scale_forces_with_mass"] = c[:, 6].astype(bool)
    f["wave_push_clamp_direction"] = c[:, 7].astype(bool)
    f["wave_push_clamp_magnitude"] = c[:, 8].astype(bool)
    f["wave_push_angle_enabled"] = c[:, 9].astype(bool)
    res, st = run_fleet(h, f, fl, b, s, p)
    check_against_ref(res, st, h, f, fl, b, s, p, L)
    cats = np.arange(n) % 4
    assert np.all(res.submerged_ratio[cats == 2] == 0)  # airborne
    np.testing.assert_allclose(res.submerged_ratio[cats == 3], 1.0)  # fully sunk
    np.testing.assert_allclose(
        res.probe_depth[cats == 3], np.repeat(h["hull_depth"][cats == 3, None], NP, axis=1)
    )
    part = res.submerged_ratio[cats < 2]
    assert np.mean((part > 0) & (part < 1)) > 0.3  # many partly submerged


def test_sequence_against_reference(x64):
    """Thirty steps from an empty force-state, carried (the ring buffer wraps, clamps hold and
    fall off, the damping integrates), fresh random bodies each step."""
    layers, L = sea()
    rng = np.random.default_rng(11)
    n = CHUNK
    h, f, fl, b, s, p = random_fleet(rng, n, L)
    f["wave_push_mode"] = np.where(np.arange(n) % 3 == 0, 1, 2)
    s = {k: np.repeat(v[None], n, axis=0) for k, v in _empty_state(RING).items()}
    ref_states = [one(s, i) for i in range(n)]
    for step in range(30):
        t = T0 + step * DT
        b = random_bodies(rng, n, L, h)
        res, s = run_fleet(h, f, fl, b, s, p, t=t)
        s = {fd.name: getattr(s, fd.name) for fd in dataclasses.fields(F.ForceState)}
        water = ref_water(h, b, L, t, DT)
        for i in range(0, n, 2):
            r = ref_boat(
                one(h, i),
                one(f, i),
                one(fl, i),
                one(b, i),
                L,
                t,
                ref_states[i],
                one(p, i),
                DT,
                ENV,
                water[i],
            )
            ref_states[i] = r["state"]
            msg = f"step {step} boat {i}"
            np.testing.assert_allclose(res.force[i], r["force"], RTOL, ATOL, err_msg=msg)
            np.testing.assert_allclose(res.torque[i], r["torque"], RTOL, ATOL, err_msg=msg)
            np.testing.assert_allclose(
                res.wave_push_force[i], r["wave_push_force"], RTOL, ATOL, err_msg=msg
            )
            for k, v in r["state"].items():
                np.testing.assert_allclose(
                    np.asarray(s[k][i], np.float64),
                    np.asarray(v, np.float64),
                    RTOL,
                    ATOL,
                    err_msg=msg,
                )


def _empty_state(ring):
    st = F.init_force_state(ring, jnp.float64)
    return {fd.name: np.asarray(getattr(st, fd.name)) for fd in dataclasses.fields(F.ForceState)}


# ============================================================================= closed forms


def test_calm_water_settles_at_draft_depth(x64):
    """On flat water a boat at rest settles where buoyancy balances gravity: every probe at
    depth ``ratio · hull_depth`` below the draft line, ``ratio = m g gm / (B M)``, for any
    gravity multiplier, with and without ``scale_forces_with_mass``; semi-implicit Euler."""
    layers = waves.effective_layers(waves.calm_profile())
    cases = [
        (1.0, True, 0.0),
        (3.0, True, 0.15),
        (0.5, False, -0.1),
        (3.0, False, 0.0),
        (2.0, True, 0.3),
        (1.5, False, 0.05),
    ]
    n = CHUNK
    cs = [cases[i % len(cases)] for i in range(n)]
    rng = np.random.default_rng(9)
    m = rng.uniform(100, 3000, n)
    hd = rng.uniform(0.5, 2.0, n)
    b_per_kg = 4 * G
    h = defaults(wh.HullParams, n)
    pos, w = probes.preset("square8", (1.0, 2.0), 0.0)
    h["probe_position"] = np.repeat(pos[None], n, 0)
    h["probe_weight"] = np.repeat(w[None], n, 0)
    h["center_of_mass"][:] = 0.0
    h["mass"], h["hull_depth"] = m, hd
    h["gravity_multiplier"] = np.array([c[0] for c in cs])
    h["scale_forces_with_mass"] = np.array([c[1] for c in cs])
    h["draft"] = np.array([c[2] for c in cs])
    M = np.where(h["scale_forces_with_mass"], m, 1.0)
    h["buoyancy_force"] = b_per_kg * m / M
    f = defaults(F.ForceParams, n)
    # about critically damped: c = 2 sqrt(k m) with k = B M / hull_depth
    f["vertical_drag"] = 2.0 * np.sqrt(b_per_kg / hd) * m / M
    ratio = m * G * h["gravity_multiplier"] / (h["buoyancy_force"] * M)
    assert np.all((0 <= ratio) & (ratio < 1))
    expected_y = h["draft"] - ratio * hd
    body = {
        "position": np.tile([0.0, 0.5, 0.0], (n, 1)),
        "rotation": np.tile([1.0, 0, 0, 0], (n, 1)),
        "velocity": np.zeros((n, 3)),
        "angular_velocity": np.zeros((n, 3)),
    }
    jh, jf, jfl, jb, js, jp = jax_args(
        h,
        f,
        defaults(wf.FilterParams, n),
        body,
        {k: np.repeat(v[None], n, 0) for k, v in _empty_state(RING).items()},
        {"force": np.zeros((n, 3)), "torque": np.zeros((n, 3))},
    )
    fn = fleet_fn(F.ForceFeatures(False, False, False), waves.SamplingConfig(), True)
    e = env_arrays()
    y, v = body["position"][:, 1].copy(), np.zeros(n)
    for i in range(600):
        jb = jb.replace(
            position=jnp.asarray(np.stack([np.zeros(n), y, np.zeros(n)], -1)),
            velocity=jnp.asarray(np.stack([np.zeros(n), v, np.zeros(n)], -1)),
        )
        res, js = fn(jh, jf, jfl, jb, layers, jnp.asarray(i * DT), js, jp, jnp.asarray(DT), e)
        fy = np.asarray(res.force[:, 1])
        v = v + fy / m * DT  # semi-implicit Euler (symmetric hull, level: no torque)
        y = y + v * DT
    np.testing.assert_allclose(y, expected_y, atol=1e-8)
    assert np.all(np.abs(fy) <= 1e-7 * m * G), fy
    np.testing.assert_allclose(np.asarray(res.submerged_ratio), 1.0)  # all 8 probes wet


def test_slamming_never_exceeds_stopping_force(x64):
    """A one-probe boat entering the water: the slamming force is at most ``m s / dt``, so one
    step never reverses the probe's downward motion; it equals it once intensity saturates."""
    n = 2 * CHUNK
    rng = np.random.default_rng(2)
    layers, L = sea()
    h, f, fl, b, s, p = random_fleet(rng, n, L)
    h["probe_position"][:] = 0.0
    h["probe_weight"][:] = 0.0
    h["probe_weight"][:, 0] = 1.0
    h["center_of_mass"][:] = 0.0
    s, p = _isolate(h, f, fl, s, p, "slamming", n)
    f["slamming_ramp_speed"] = rng.uniform(0.1, 8, n)
    f["slamming_power"] = rng.uniform(0.2, 4, n)
    f["slamming_threshold"] = rng.uniform(0, 1, n)
    speed = rng.uniform(0, 20, n)
    b["velocity"] = np.stack([np.zeros(n), -speed, np.zeros(n)], -1)
    b["angular_velocity"][:] = 0.0
    b["rotation"][:] = [1.0, 0, 0, 0]
    b["position"][:, 1] = np_height(L, b["position"][:, [0, 2]], np.full(n, T0)) - 0.2
    res, _ = run_fleet(h, f, fl, b, s, p)
    fy = res.force[:, 1]
    stop = h["mass"] * speed / DT
    on = speed > f["slamming_threshold"]
    assert np.all(fy <= stop * (1 + 1e-12))
    assert np.all(fy >= 0)
    assert np.all(-speed + fy / h["mass"] * DT <= 1e-9)  # never reverses in one step
    sat = on & (speed >= f["slamming_ramp_speed"])
    np.testing.assert_allclose(fy[sat], stop[sat], rtol=1e-12)
    assert np.all(fy[~on] == 0)
    assert sat.sum() > 30 and (on & ~sat).sum() > 10


def _pipe_params(**kw):
    base = dict(
        wave_push_smoothing_frames=1,
        wave_push_min_magnitude=0.0,
        wave_push_strength=1.0,
        wave_push_angle_enabled=False,
        wave_push_damping_speed=0.0,
    )
    base.update(kw)
    return struct.to_arrays(F.ForceParams(**base))


_pipeline = jax.jit(F.wave_push_pipeline)


def _run_pipeline(fp, raws, ring, heading=(0.0, 0.0, 1.0), torques=None):
    st = F.init_force_state(ring)
    hdg = jnp.asarray(heading)
    outs, touts = [], []
    for k, r in enumerate(raws):
        tq = jnp.zeros(3) if torques is None else jnp.asarray(torques[k])
        of, ot, st = _pipeline(fp, st, jnp.asarray(r), tq, hdg, DT)
        outs.append(np.asarray(of))
        touts.append(np.asarray(ot))
    return np.stack(outs), np.stack(touts), st


@pytest.mark.parametrize("ring_of", ["8", "frames"])
@pytest.mark.parametrize("frames", [0, 1, 3, 5, 8])
def test_smoothing_is_a_moving_average(x64, frames, ring_of):
    """A moving average of the last ``frames`` raw pushes, in a ring of 8 slots or in one that
    holds exactly the frames (as fleets size it: ``ring_size_for``)."""
    fp = _pipe_params(wave_push_smoothing_frames=frames)
    ring = 8 if ring_of == "8" else F.ring_size_for(fp)
    assert ring == (8 if ring_of == "8" else max(frames, 1))
    rng = np.random.default_rng(frames)
    raws = rng.normal(0, 10, (25, 3))
    raws[:, 1] = 0
    out, _, _ = _run_pipeline(fp, raws, ring)
    n = max(frames, 1)
    for k in range(len(raws)):
        want = raws[max(0, k - n + 1) : k + 1].mean(0)  # before it fills: the mean of what it has
        np.testing.assert_allclose(out[k], want, rtol=1e-12, atol=1e-12)


def test_clamp_holds_and_falls_off(x64):
    """Before any valid push: 0. Then a valid push becomes the snapshot; below the minimum the
    magnitude falls off as (F − j + 1)/F, the direction is held; the torque scales with it."""
    ff = 4
    fp = _pipe_params(
        wave_push_min_magnitude=5.0,
        wave_push_clamp_direction=True,
        wave_push_clamp_magnitude=True,
        wave_push_clamp_falloff_frames=ff,
    )
    snap = np.array([6.0, 0.0, 8.0])  # |snap| = 10
    weak = np.array([-1.0, 0.0, 0.5])  # below the minimum, another direction
    raws = [weak, weak, snap] + [weak] * 7
    torques = [np.zeros(3), np.zeros(3), np.array([1.0, 2.0, 3.0])] + [np.ones(3)] * 7
    out, tout, _ = _run_pipeline(fp, raws, 4, torques=torques)
    np.testing.assert_array_equal(out[:2], 0.0)
    np.testing.assert_allclose(out[2], snap)
    for j in range(1, 8):
        fall = max(0.0, (ff - j + 1) / ff)
        np.testing.assert_allclose(out[2 + j], snap * fall, atol=1e-12)
        np.testing.assert_allclose(tout[2 + j], np.array([1.0, 2.0, 3.0]) * fall, atol=1e-12)
    # falloff 0: zero at once; neither flag: the weak value passes
    out, _, _ = _run_pipeline(
        fp.replace(wave_push_clamp_falloff_frames=jnp.int32(0)), [snap, weak], 4
    )
    np.testing.assert_allclose(out[1], 0.0)
    fp2 = fp.replace(
        wave_push_clamp_direction=jnp.bool_(False), wave_push_clamp_magnitude=jnp.bool_(False)
    )
    out, _, _ = _run_pipeline(fp2, [weak, snap, weak], 4)
    np.testing.assert_allclose(out, [np.zeros(3), snap, weak])
    # magnitude only: the weak direction with the snapshot's falling magnitude
    fp3 = fp.replace(wave_push_clamp_direction=jnp.bool_(False))
    out, _, _ = _run_pipeline(fp3, [snap, weak, np.zeros(3)], 4)
    np.testing.assert_allclose(out[1], weak / np.linalg.norm(weak) * 10.0)
    np.testing.assert_allclose(out[2], 0.0)  # a zero push has no direction
    # direction only: the snapshot's direction with the weak magnitude
    fp4 = fp.replace(wave_push_clamp_magnitude=jnp.bool_(False))
    out, _, _ = _run_pipeline(fp4, [snap, weak], 4)
    np.testing.assert_allclose(out[1], snap / 10.0 * np.linalg.norm(weak))


def test_first_matching_angle_band_wins(x64):
    bands = F.angle_bands([(-1.0, 1.0, 2.0), (0.0, 1.0, 3.0), (0.5, 0.5, 5.0)])
    fp = _pipe_params(
        wave_push_angle_enabled=True, wave_push_angle_fallback_multiplier=0.25, **bands
    )
    hdg = jnp.asarray([0.0, 0.0, 1.0])

    def mult(fp, push):
        st = F.init_force_state(2)
        of, _, _ = _pipeline(fp, st, jnp.asarray(push, jnp.float64), jnp.zeros(3), hdg, DT)
        return np.linalg.norm(np.asarray(of)) / np.linalg.norm(push)

    c60 = np.array([np.sin(np.pi / 3), 0, 0.5]) * 4  # dot 0.5: all three match, band 0 wins
    assert mult(fp, c60) == pytest.approx(2.0)
    # without band 0, band 1 wins over band 2 (both inclusive at 0.5)
    fp1 = fp.replace(
        wave_push_angle_dot_min=jnp.asarray([2.0, 0.0, 0.5, 1.0]),
        wave_push_angle_dot_max=jnp.asarray([3.0, 1.0, 0.5, -1.0]),
    )
    assert mult(fp1, c60) == pytest.approx(3.0)
    assert mult(fp1, np.array([0, 0, 2.0])) == pytest.approx(3.0)  # dot 1 = dot_max: inclusive
    assert mult(fp1, np.array([0, 0, -2.0])) == pytest.approx(0.25)  # no band: the fallback
    # band 1 alone past the count: 0.5 matches band 2 only if counted
    fp2 = fp1.replace(wave_push_angle_count=jnp.int32(1))
    assert mult(fp2, c60) == pytest.approx(0.25)
    # disabled: multiplier 1 (the strength still applies)
    fp3 = fp1.replace(wave_push_angle_enabled=jnp.bool_(False), wave_push_strength=jnp.float64(2))
    assert mult(fp3, np.array([0, 0, -2.0])) == pytest.approx(2.0)


@pytest.mark.parametrize("dtype", [jnp.float64, jnp.float32])
def test_a_push_along_the_heading_is_in_a_band_with_edge_one(x64, dtype):
    """A push exactly along ±heading has dot ±1: it is in [a, 1] and [−1, b] (inclusive, SPEC
    §5.4c), although normalising it can give 1 + an ulp (audit, session 18: 31 % of random
    yaws in float64, 25 % in float32 got the fallback)."""
    bands = F.angle_bands([(0.5, 1.0, 2.0), (-1.0, -0.5, 3.0)])
    fp = struct.to_arrays(
        _pipe_params(
            wave_push_angle_enabled=True, wave_push_angle_fallback_multiplier=0.25, **bands
        ),
        dtype,
    )
    run = jax.jit(
        jax.vmap(
            lambda push, hdg: _pipeline(
                fp, F.init_force_state(2), push, jnp.zeros(3, dtype), hdg, DT
            )[0]
        )
    )
    yaw = np.random.default_rng(5).uniform(-np.pi, np.pi, 400)
    hdg = np.stack([np.sin(yaw), np.zeros_like(yaw), np.cos(yaw)], -1)
    for sign, want in ((1.0, 2.0), (-1.0, 3.0)):
        push = sign * 5.0 * hdg
        out = np.asarray(run(jnp.asarray(push, dtype), jnp.asarray(hdg, dtype)))
        ratio = np.linalg.norm(out, axis=-1) / 5.0
        np.testing.assert_allclose(ratio, want, rtol=1e-5)
        # the push keeps its direction
        np.testing.assert_allclose(out, want * push, rtol=1e-5, atol=1e-5)


def test_damping_follows_the_exponential(x64):
    k = 3.0
    fp = _pipe_params(wave_push_damping_speed=k)
    target = np.array([5.0, 0.0, -2.0])
    out, _, _ = _run_pipeline(fp, [target] * 40, 2)
    for n in range(1, 41):
        np.testing.assert_allclose(out[n - 1], target * (1 - np.exp(-k * n * DT)), rtol=1e-12)


# ============================================================================= features


def test_features_for_and_equivalence(x64):
    """A fleet that uses neither push nor water-relative drag needs no extra samples; the lean
    program gives the same result as the full one."""
    layers, L = sea()
    rng = np.random.default_rng(4)
    n = CHUNK
    h, f, fl, b, s, p = random_fleet(rng, n, L)
    f["wave_push_mode"][:] = 0
    f["drag_reference"] = np.arange(n) % 2  # world or current
    feats = F.features_for(to_dc(F.ForceParams, f))
    assert feats == F.ForceFeatures(
        per_probe_push=False, center_of_mass_push=False, water_velocity=False
    )
    full = run_fleet(h, f, fl, b, s, p)
    lean = run_fleet(h, f, fl, b, s, p, sea()[0], features=feats)
    for a, c in zip(jax.tree_util.tree_leaves(full), jax.tree_util.tree_leaves(lean), strict=True):
        np.testing.assert_allclose(a, c, rtol=1e-12, atol=1e-9)
    f["wave_push_mode"][0] = 2
    f["drag_reference"][1] = 2
    assert F.features_for(to_dc(F.ForceParams, f)) == F.ForceFeatures(
        per_probe_push=True, center_of_mass_push=False, water_velocity=True
    )
    # a feature left off turns its term off: per-probe boats get no push without the samples
    s0, _ = _isolate(h, f, fl, s, p, "wave_push", n)
    f["wave_push_mode"][:] = 2
    res, _ = run_fleet(h, f, fl, b, s0, p, sea()[0], features=feats)
    np.testing.assert_array_equal(res.wave_push_force, 0.0)


# ============================================================================= batch, gradients


def test_4096_boats_float32_traced_once_no_nan():
    """4,096 boats × 8 probes in one jitted vmapped call, float32, every mode mixed, three
    batches of random states (12,288 ≥ 10,000) with zero velocities, exactly vertical, pitched
    90° and upside-down boats; the force-state carried between calls; traced once."""
    n = 4096
    layers = waves.effective_layers(waves.reference_profile())
    _, L = sea()
    traces = []
    env = struct.to_arrays(
        F.Environment(current=(0.3, 0.0, 0.1), wind=(5.0, 0.0, 0.0)), jnp.float32
    )

    def fn(h, f, fl, b, s, p, t):
        traces.append(1)
        return jax.vmap(
            lambda h, f, fl, b, s, p: F.compute_forces(
                h, f, fl, b, layers, t, s, p, DT, waves.SamplingConfig(), env
            )
        )(h, f, fl, b, s, p)

    jfn = jax.jit(fn)
    rng = np.random.default_rng(0)
    h, f, fl, b, s, p = random_fleet(rng, n, L)
    s = {k: np.repeat(v[None], n, 0) for k, v in _empty_state(RING).items()}
    js = None
    for call in range(3):
        b = random_bodies(rng, n, L, h)
        b["velocity"][::7] = 0.0
        b["angular_velocity"][::7] = 0.0
        b["rotation"][1::11] = VERTICAL_Q
        b["rotation"][2::13] = UPSIDE_DOWN_Q
        b["rotation"][3::17] = [np.sqrt(0.5), np.sqrt(0.5), 0, 0]  # pitched 90°
        args = jax.tree_util.tree_map(
            lambda x: x.astype(jnp.float32) if jnp.issubdtype(x.dtype, jnp.floating) else x,
            jax_args(h, f, fl, b, s, p),
        )
        jh, jf, jfl, jb, js0, jp = args
        res, js = jfn(jh, jf, jfl, jb, js0 if js is None else js, jp, jnp.float32(T0 + call * DT))
        assert res.force.dtype == jnp.float32
        for leaf in jax.tree_util.tree_leaves((res, js)):
            a = np.asarray(leaf)
            if np.issubdtype(a.dtype, np.floating):
                assert np.all(np.isfinite(a)), "non-finite output"
    assert len(traces) == 1


def _float_fields(obj, skip=()):
    return [
        fd.name
        for fd in dataclasses.fields(obj)
        if fd.name not in skip
        and jnp.issubdtype(jnp.asarray(getattr(obj, fd.name)).dtype, jnp.floating)
    ]


# Parameters whose gradient is zero almost everywhere (thresholds and band edges: the force is
# piecewise constant in them), or that no term reads.
ZERO_GRAD_OK = {
    "slamming_threshold",
    "wave_push_min_magnitude",
    "wave_push_angle_dot_min",
    "wave_push_angle_dot_max",
    "min_wavelength",  # a threshold on the layers: piecewise constant
    "inertia",
    "size",
    "custom_params",
}
# Hull geometry moves the water sample points: its gradient runs through the sampler (tested
# for finiteness below; its accuracy is the sampler's). Everything else is checked against FD.
GEOMETRY = ("probe_position", "probe_weight", "center_of_mass")


def _generic_gradient_case(rng):
    layers, L = sea()
    n = 6
    h, f, fl, b, s, p = random_fleet(rng, n, L)
    b["position"][:, 1] = np_height(L, b["position"][:, [0, 2]], np.full(n, T0)) - 0.3
    b["rotation"] = np.stack([random_quat(rng, np.radians(25)) for _ in range(n)])
    b["velocity"][:, 1] = np.linspace(-4, 1.5, n)
    f["wave_push_mode"] = np.array([2, 1, 2, 1, 2, 2])
    f["velocity_mode"] = np.array([1, 0, 0, 1, 1, 0])
    f["wave_backside_mode"] = np.array([1, 1, 0, 2, 1, 1])
    f["drag_mode"] = np.array([1, 0, 1, 0, 1, 0])
    f["drag_reference"] = np.array([2, 1, 0, 2, 1, 2])
    f["scale_drag_with_submersion"] = np.array([True, False, True, True, False, True])
    f["wave_push_smoothing_frames"] = np.array([3, 1, 4, 2, 6, 1])
    f["wave_push_min_magnitude"] = np.zeros(n)
    f["wave_push_min_magnitude"][[1, 4]] = 1e9  # below: the held-snapshot path
    f["wave_push_clamp_direction"] = np.array([False, True, False, True, True, False])
    f["wave_push_clamp_magnitude"] = np.array([False, True, False, False, True, False])
    f["wave_push_clamp_falloff_frames"] = np.full(n, 6)
    f["wave_push_angle_enabled"] = np.array([True, True, True, False, True, True])
    f["wave_push_angle_count"] = np.array([2, 1, 0, 0, 4, 3])
    f["wave_push_angle_dot_min"][:] = -1.0
    f["wave_push_angle_dot_max"][:] = 1.0
    # (speed 0 is "off", a jump: the FD step must not cross it)
    f["wave_push_damping_speed"] = np.array([4.0, 0.5, 2.0, 7.0, 1.0, 3.0])
    f["exit_drag"][:] = 1.5 * h["mass"] / np.where(h["scale_forces_with_mass"], h["mass"], 1)
    f["slamming_ramp_speed"][:] = 9.0  # intensity < 1: smooth in speed, ramp and power
    f["slamming_threshold"][:] = 0.2
    s["clamp_has_valid"][:] = True
    s["clamp_frames_below"][:] = 2
    fl["filter_order"] = np.tile([0, 3, 1, 2], (n, 1))
    fl["capsizing_min_angle"][:] = 0.0
    fl["capsizing_max_angle"][:] = np.radians(80.0)
    fl["vertical_min_y"][:] = 2.0  # below it: the spring acts ...
    fl["vertical_min_y"][5], fl["vertical_max_y"][5] = -10.0, -5.0  # ... above it, for boat 5
    fl["max_force"][:] = 1e12
    fl["max_force"][[0, 3]] = 10.0  # the clamp acts on these
    fl["max_torque"][:] = 1e12
    fl["max_torque"][[2]] = 10.0
    return layers, n, jax_args(h, f, fl, b, s, p)


@functools.lru_cache(maxsize=None)
def _value_and_grad(cf, ct):
    """jit(value_and_grad) of a scalar of the result w.r.t. the float parameters (hull scalars,
    forces, filters) of 6 boats on the reference sea; the body, state and pending are inputs."""
    layers = sea()[0]
    e = env_arrays()
    cf, ct = jnp.asarray(cf), jnp.asarray(ct)

    def loss(ph, pf, pfl, jh, jf, jfl, jb, js, jp):
        res, st = jax.vmap(
            lambda a, b_, c, d, s_, g: F.compute_forces(
                a, b_, c, d, layers, T0, s_, g, DT, waves.SamplingConfig(), e
            )
        )(jh.replace(**ph), jf.replace(**pf), jfl.replace(**pfl), jb, js, jp)
        return (
            jnp.sum(res.force * cf)
            + jnp.sum(res.torque * ct)
            + jnp.sum(res.wave_push_force * cf)
            + jnp.sum(st.push_torque * ct)
        ) / 1e3

    return jax.jit(jax.value_and_grad(loss, argnums=(0, 1, 2)))


def _grad_params(jh, jf, jfl):
    names = (_float_fields(jh, GEOMETRY), _float_fields(jf), _float_fields(jfl))
    return names, tuple(
        {k: getattr(o, k) for k in nm} for o, nm in zip((jh, jf, jfl), names, strict=True)
    )


_CF = tuple(map(tuple, np.random.default_rng(3).normal(size=(6, 3))))
_CT = tuple(map(tuple, np.random.default_rng(4).normal(size=(6, 3))))


def test_gradients_match_finite_differences(x64):
    """d(result)/d(every float parameter of forces, filters and the hull's scalars) by
    jax.grad against central differences along a random direction per field, at generic states
    that switch every term and the pipeline's paths on (per boat, see the case)."""
    rng = np.random.default_rng(21)
    _, n, (jh, jf, jfl, jb, js, jp) = _generic_gradient_case(rng)
    vg = _value_and_grad(_CF, _CT)
    names, params = _grad_params(jh, jf, jfl)
    rest = (jh, jf, jfl, jb, js, jp)
    _, grads = vg(*params, *rest)
    reached = set()
    for gi, group in enumerate(params):
        for k, v in group.items():
            g = np.asarray(grads[gi][k])
            assert np.all(np.isfinite(g)), k
            if np.any(np.abs(g) > 1e-9):
                reached.add(k)
            # a random direction, each entry scaled to its own size (steps stay off the kinks)
            d = rng.normal(size=np.shape(v)) * 1e-6 * np.maximum(1.0, np.abs(np.asarray(v)))

            def at(sign, gi=gi, k=k, v=v, d=d):
                new = [dict(x) for x in params]
                new[gi][k] = v + sign * jnp.asarray(d)
                return float(vg(*new, *rest)[0])

            fd = (at(1) - at(-1)) / 2
            an = float(np.sum(g * d))
            # central differences: truncation ~|d|² relative, round-off ~1e-16 |loss| / |d|
            assert abs(an - fd) <= 1e-5 * abs(an) + 1e-11, (k, an, fd)
    missing = set().union(*names) - reached - ZERO_GRAD_OK
    assert not missing, f"no gradient reached {sorted(missing)}"


def _degenerate_case(rng, n):
    h, f, fl, b, s, p = random_fleet(rng, n, sea()[1])
    b["velocity"][: n // 2] = 0.0
    b["angular_velocity"][: n // 2] = 0.0
    b["rotation"][0] = VERTICAL_Q
    b["rotation"][1] = UPSIDE_DOWN_Q
    b["rotation"][2] = [1.0, 0, 0, 0]
    b["rotation"][3] = VERTICAL_Q
    b["rotation"][4] = [np.sqrt(0.5), np.sqrt(0.5), 0, 0]
    f["drag_mode"][::2] = 1
    f["wave_push_mode"] = np.arange(n) % 3
    fl["filter_order"][:] = [0, 1, 2, 3]
    fl["capsizing_min_angle"][:] = 0.0
    s["push_buffer_force"][:3] = 0.0
    s["clamp_force"][:3] = 0.0
    s["push_force"][:3] = 0.0
    return h, f, fl, b, s, p


def test_gradients_finite_at_degenerate_states(x64):
    """At rest, exactly vertical, pitched 90°, upside down, airborne and sunk, with zero
    pushes: reverse-mode gradients w.r.t. every float parameter (the reference sea, all terms)
    and forward-mode derivatives along random body tangents (flat water, lean: the degenerate
    points are in the force terms, not the sampler) stay finite."""
    rng = np.random.default_rng(5)
    h, f, fl, b, s, p = _degenerate_case(rng, 6)
    jh, jf, jfl, jb, js, jp = jax_args(h, f, fl, b, s, p)
    _, params = _grad_params(jh, jf, jfl)
    _, grads = _value_and_grad(_CF, _CT)(*params, jh, jf, jfl, jb, js, jp)
    for path, g in jax.tree_util.tree_leaves_with_path(grads):
        assert np.all(np.isfinite(np.asarray(g))), jax.tree_util.keystr(path)

    calm = waves.effective_layers(waves.calm_profile())
    lean = F.ForceFeatures(False, False, False)
    e = env_arrays({"current": np.zeros(3), "wind": np.zeros(3)})
    h, f, fl, b, s, p = _degenerate_case(rng, 12)
    b["position"][:8, 1] = -0.3
    jh, jf, jfl, jb, js, jp = jax_args(h, f, fl, b, s, p)

    def out(jb, jh):
        res, st = jax.vmap(
            lambda a, b_, c, d, s_, g: F.compute_forces(
                a, b_, c, d, calm, T0, s_, g, DT, waves.SamplingConfig(), e, lean
            )
        )(jh, jf, jfl, jb, js, jp)
        return res.force, res.torque, res.wave_push_force, st.push_force

    jvp = jax.jit(lambda jb, tb, jh, th: jax.jvp(out, (jb, jh), (tb, th)))
    for _ in range(3):
        tb = jax.tree_util.tree_map(lambda x: jnp.asarray(rng.normal(size=x.shape)), jb)
        th = jax.tree_util.tree_map(
            lambda x: (
                jnp.asarray(rng.normal(size=x.shape))
                if jnp.issubdtype(x.dtype, jnp.floating)
                else np.zeros(x.shape, jax.dtypes.float0)
            ),
            jh,
        )
        primal, tangent = jvp(jb, tb, jh, th)
        for x in jax.tree_util.tree_leaves((primal, tangent)):
            assert np.all(np.isfinite(np.asarray(x)))


# ============================================================================= validation


def test_validate_force_params():
    fp = F.ForceParams()
    assert F.validate_force_params(fp, RING) == []
    bad = fp.replace(
        wave_push_smoothing_frames=RING + 1,
        wave_push_angle_dot_min=np.array([0.0, 0.9, 0, 0]),
        wave_push_angle_dot_max=np.array([1.0, 0.2, 0, 0]),
        wave_push_angle_count=2,
        drag_mode=5,
    )
    msgs = F.validate_force_params(bad, RING)
    assert any(
        m.startswith("wave_push_smoothing_frames") and "rule" in m and str(RING) in m for m in msgs
    ), msgs
    assert any(
        m.startswith("wave_push_angle_bands[1]") and "dot_min" in m and "rule" in m for m in msgs
    ), msgs
    assert any(m.startswith("drag_mode") and "rule" in m for m in msgs), msgs
    assert len(msgs) == 3, msgs
    over = fp.replace(wave_push_angle_count=9)
    assert any("capacity" in m for m in F.validate_force_params(over, RING))
    # a fleet axis: the fault names the boat
    fleet = fp.replace(wave_push_smoothing_frames=np.array([1, 2, 99]))
    msgs = F.validate_force_params(fleet, RING)
    assert len(msgs) == 1 and "boat 2" in msgs[0]


def test_angle_bands_from_config():
    out, faults = F.angle_bands_from_config(
        [{"dot_min": -0.5, "dot_max": 0.5, "multiplier": 2.0}, [0.6, 1.0, 0.1]]
    )
    assert faults == []
    assert out["wave_push_angle_count"] == 2
    np.testing.assert_allclose(out["wave_push_angle_dot_min"][:2], [-0.5, 0.6])
    np.testing.assert_allclose(out["wave_push_angle_multiplier"][:2], [2.0, 0.1])
    _, faults = F.angle_bands_from_config([{"dot_min": 0.5, "dot_max": 0.1, "multiplier": 1}])
    assert faults and faults[0][0] == "wave_push_angle_bands[0]" and "rule" in faults[0][1]
    _, faults = F.angle_bands_from_config([{"dot_min": 0.5}])
    assert faults
    _, faults = F.angle_bands_from_config([[0, 1, 1]] * 5)
    assert faults and "capacity" in faults[0][1]
    _, faults = F.angle_bands_from_config([[0, "x", 1]])
    assert faults and faults[0][0].endswith("dot_max")
    with pytest.raises(ValueError):
        F.angle_bands([(1.0, 0.0, 1.0)])


def test_init_force_state():
    st = F.init_force_state(5)
    assert st.push_buffer_force.shape == (5, 3) and st.ring_size == 5
    assert st.push_count.dtype == jnp.int32 and not bool(st.clamp_has_valid)
    with pytest.raises(ValueError):
        F.init_force_state(0)

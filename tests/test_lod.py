"""LOD tiers, swing-twist and SimpleWaterAlign (SPEC §11) against float64 NumPy references."""

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from np_reference import np_qmul, np_rotate

from wavejax import fleet, lod, struct, waves
from wavejax import math as wm

DT = 0.02
D1, D2, H = 100.0, 250.0, 10.0
HX, HZ = 1.0, 2.0
TRIANGLE = np.array([[0.0, 0.0, HZ], [-HX, 0.0, -HZ], [HX, 0.0, -HZ]])  # SPEC §4's preset
NAIVE = waves.SamplingConfig(height_iterations=0)  # Y(xz, t): simple to write in NumPy
LAYERS = [
    {"wavelength": 40.0, "amplitude": 0.8, "steepness": 0.5, "direction": 30.0},
    {"wavelength": 25.0, "amplitude": 0.4, "steepness": 0.5, "direction": 120.0},
]


def _params(**kw):
    return struct.to_arrays(lod.LODParams().replace(**kw))


# ----------------------------------------------------------------------------- swing-twist


def _same_rotation(a, b, tol=1e-12):
    return (
        min(
            np.abs(np.asarray(a) - np.asarray(b)).max(), np.abs(np.asarray(a) + np.asarray(b)).max()
        )
        < tol
    )


def test_swing_twist_recomposes_and_twists_about_the_axis(x64, rng):
    q = rng.normal(size=(64, 4))
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    axis = rng.normal(size=(64, 3))
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    axis[:16] = [0.0, 1.0, 0.0]
    swing, twist = (np.asarray(x) for x in wm.swing_twist(jnp.asarray(q), jnp.asarray(axis)))
    for i in range(64):
        assert _same_rotation(np_qmul(swing[i], twist[i]), q[i])  # q = swing ⊗ twist
        assert np.linalg.norm(np.cross(twist[i, 1:], axis[i])) < 1e-12  # twist about the axis
        assert abs(np.dot(swing[i, 1:], axis[i])) < 1e-12  # swing has no part about it
        assert (
            abs(np.linalg.norm(twist[i]) - 1) < 1e-12 and abs(np.linalg.norm(swing[i]) - 1) < 1e-12
        )


def test_swing_twist_keeps_yaw(x64, rng):
    for _ in range(32):
        yaw = rng.uniform(-np.pi, np.pi)
        tilt_axis = np.array([rng.normal(), 0.0, rng.normal()])
        tilt_axis /= np.linalg.norm(tilt_axis)
        tilt = np.concatenate([[math.cos(0.3)], math.sin(0.3) * tilt_axis])  # 0.6 rad tilt
        qy = np.array([math.cos(yaw / 2), 0.0, math.sin(yaw / 2), 0.0])
        _, twist = wm.swing_twist(jnp.asarray(np_qmul(tilt, qy)), jnp.asarray([0.0, 1.0, 0.0]))
        assert _same_rotation(twist, qy)


# ----------------------------------------------------------------------------- tiers


def _np_tier(tier, d):
    if tier == 0:
        return 2 if d > D2 + H else (1 if d > D1 + H else 0)
    if tier == 1:
        return 2 if d > D2 + H else (0 if d < D1 - H else 1)
    return 0 if d < D1 - H else (1 if d < D2 - H else 2)


def test_update_tier_matches_numpy_over_a_fleet(rng):
    p = _params()
    n = 32
    d = rng.uniform(0, 400, size=n)
    tier = np.zeros(n, np.int32)
    step = jax.jit(jax.vmap(lod.update_tier, in_axes=(0, 0, None)))
    for _ in range(200):
        d = np.clip(
            d + rng.normal(0, 8, size=n) + rng.choice([0, 150, -150], size=n, p=[0.96, 0.02, 0.02]),
            0,
            500,
        )
        got = np.asarray(step(jnp.asarray(tier), jnp.asarray(d), p))
        tier = np.array([_np_tier(t, x) for t, x in zip(tier, d, strict=True)], np.int32)
        np.testing.assert_array_equal(got, tier)


@pytest.mark.parametrize("threshold", [D1, D2])
def test_no_flicker_within_the_hysteresis(threshold):
    p = _params()
    below, above = (0, 1) if threshold == D1 else (1, 2)
    for start in (below, above):
        tier = jnp.asarray(start)
        for n in range(200):
            d = threshold + 0.99 * H * math.sin(0.7 * n)
            tier = lod.update_tier(tier, d, p)
            assert int(tier) == start


def test_tier_crossings_and_jumps():
    p = _params()

    def run(tier, ds):
        out = []
        for d in ds:
            tier = lod.update_tier(jnp.asarray(tier), d, p)
            out.append(int(tier))
        return out

    up = run(0, [D1 + H, D1 + H + 0.1, D2 + H, D2 + H + 0.1])
    assert up == [0, 1, 1, 2]
    down = run(2, [D2 - H, D2 - H - 0.1, D1 - H, D1 - H - 0.1])
    assert down == [2, 1, 1, 0]
    assert run(0, [D2 + H + 1]) == [2]  # 0 -> 2 in one step
    assert run(2, [D1 - H - 1]) == [0]  # 2 -> 0 in one step
    assert (
        int(lod.align_mode(1)) == lod.ALIGN_TRIANGLE and int(lod.align_mode(2)) == lod.ALIGN_SINGLE
    )


# ----------------------------------------------------------------------------- SimpleWaterAlign


def _np_height(xz, t):
    """Y(xz, t) of LAYERS (no inversion rounds, no offset)."""
    h = 0.0
    for lay in LAYERS:
        k = 2 * np.pi / lay["wavelength"]
        th = math.radians(lay["direction"])
        d = np.array([math.sin(th), math.cos(th)])
        h += lay["amplitude"] * np.sin(k * (np.asarray(xz) @ d) - math.sqrt(9.81 * k) * t)
    return h


def _np_plane(position, yaw, t):
    qy = np.array([math.cos(yaw / 2), 0.0, math.sin(yaw / 2), 0.0])
    pts = np.array([position + np_rotate(qy, v) for v in TRIANGLE])
    pts[:, 1] = [_np_height(p[[0, 2]], t) for p in pts]
    n = np.cross(pts[1] - pts[0], pts[2] - pts[0])
    n = n / np.linalg.norm(n) * np.sign(n[1])
    h = pts[0, 1] - (n[0] * (position[0] - pts[0, 0]) + n[2] * (position[2] - pts[0, 2])) / n[1]
    return h, n


@functools.lru_cache(maxsize=None)
def _layers_of(dtype):
    return waves.effective_layers(waves.make_profile(LAYERS))


def _layers():
    return _layers_of(jnp.zeros(()).dtype)  # built once per dtype


# One jitted kernel for every float64 test (the sampler takes seconds to compile): always called
# with the same argument kinds so that it compiles once.
_ALIGN = jax.jit(lod.simple_water_align, static_argnums=(8,))


def _align(p, mode, state, pos, yaw, t, dt=DT):
    f = jnp.float64
    state = lod.AlignState(
        height=jnp.asarray(state.height, f), rotation=jnp.asarray(state.rotation, f)
    )
    return _ALIGN(
        p,
        jnp.asarray(mode, jnp.int32),
        state,
        jnp.asarray(pos, f),
        jnp.asarray(yaw, f),
        _layers(),
        jnp.asarray(t, f),
        jnp.asarray(TRIANGLE, f),
        NAIVE,
        jnp.asarray(dt, f),
    )


def _twist_is_yaw(q, yaw, tol):
    _, twist = wm.swing_twist(q, jnp.asarray([0.0, 1.0, 0.0], q.dtype))
    return _same_rotation(twist, wm.quat_from_yaw(jnp.asarray(yaw, q.dtype)), tol)


def test_triangle_converges_to_the_plane(x64):
    p = _params(align_speed=5.0)
    pos, yaw, t = np.array([12.0, 3.0, -7.0]), 0.8, 1.3
    state = lod.AlignState(height=2.0, rotation=wm.quat_from_euler_deg(20.0, -40.0, 10.0))
    want_h, want_n = _np_plane(pos, yaw, t)
    a = 1 - math.exp(-5.0 * DT)
    h_ref = 2.0
    for _ in range(400):  # the water held at t: exp(-5 * 8) ~ 4e-18
        state = _align(p, lod.ALIGN_TRIANGLE, state, pos, yaw, t)
        h_ref += (want_h - h_ref) * a
        assert float(state.height) == pytest.approx(h_ref, abs=1e-12)
        assert _twist_is_yaw(state.rotation, yaw, 1e-12)  # yaw kept every step
    np.testing.assert_allclose(np.asarray(wm.up(state.rotation)), want_n, atol=1e-12)
    assert abs(want_n[1]) < 0.9995  # the plane is really tilted (by about 2 degrees)


def _np_slerp_swing(q0, n, a, yaw):
    """NumPy: the swing of q0 about +Y, slerped by a toward the shortest arc from +Y to n, times
    the yaw rotation."""
    tw = np.array([q0[0], 0.0, q0[2], 0.0])
    tw /= np.linalg.norm(tw)
    swing0 = np_qmul(q0, tw * [1, -1, -1, -1])
    target = np.concatenate([[1.0 + n[1]], np.cross([0.0, 1.0, 0.0], n)])
    target /= np.linalg.norm(target)
    if np.dot(swing0, target) < 0:
        target = -target
    om = math.acos(min(np.dot(swing0, target), 1.0))
    if om < 1e-9:
        swing = target
    else:
        swing = (math.sin((1 - a) * om) * swing0 + math.sin(a * om) * target) / math.sin(om)
    return np_qmul(swing, [math.cos(yaw / 2), 0.0, math.sin(yaw / 2), 0.0])


def test_triangle_rotation_follows_by_the_blend_factor(x64):
    p = _params(align_speed=3.0)
    pos, yaw, t = np.array([-5.0, 0.0, 9.0]), -2.0, 0.4
    start = wm.quat_mul(
        wm.quat_from_axis_angle(jnp.asarray([1.0, 0.0, 0.0]), 0.4),
        wm.quat_from_yaw(jnp.asarray(1.0)),
    )
    new = _align(p, lod.ALIGN_TRIANGLE, lod.AlignState(height=0.0, rotation=start), pos, yaw, t)
    _, n = _np_plane(pos, yaw, t)
    a = 1 - math.exp(-3.0 * DT)
    assert _same_rotation(new.rotation, _np_slerp_swing(np.asarray(start), n, a, yaw), 1e-12)
    # the up vector ends between the old tilt and the normal; the new yaw replaces the old one
    assert np.dot(np.asarray(wm.up(new.rotation)), n) > np.dot(np.asarray(wm.up(start)), n)
    assert _twist_is_yaw(new.rotation, yaw, 1e-12)


def _bob(t):
    return 0.3 * math.sin(2 * np.pi * 0.25 * t + math.radians(40.0))


def test_single_point_height_and_bob(x64):
    p = _params(
        align_speed=4.0, bob_amplitude=0.3, bob_frequency=0.25, bob_phase=math.radians(40.0)
    )
    pos, yaw = np.array([3.0, 0.0, 4.0]), 0.5
    state = lod.AlignState(height=-1.0, rotation=wm.quat_from_euler_deg(25.0, 70.0, -15.0))
    a = 1 - math.exp(-4.0 * DT)
    h_ref = -1.0
    for n in range(400):
        t = n * DT
        state = _align(p, lod.ALIGN_SINGLE, state, pos, yaw, t)
        h_ref += (_np_height(pos[[0, 2]], t) + _bob(t) - h_ref) * a
        assert float(state.height) == pytest.approx(h_ref, abs=1e-12)
        assert _twist_is_yaw(state.rotation, yaw, 1e-12)
    np.testing.assert_allclose(np.asarray(wm.up(state.rotation)), [0, 1, 0], atol=1e-12)  # upright
    # with an instant follow the height is exactly the water height plus the bob
    fast = p.replace(align_speed=jnp.asarray(1e9, jnp.float64))
    for t in (0.0, 0.7, 2.9):
        s = _align(fast, lod.ALIGN_SINGLE, state, pos, yaw, t)
        assert float(s.height) == pytest.approx(_np_height(pos[[0, 2]], t) + _bob(t), abs=1e-12)


def test_align_vmaps_over_a_mixed_fleet(rng):
    """float32, jitted, one vmap over boats with per-boat modes and params, against NumPy."""
    n = 6
    p = jax.tree_util.tree_map(
        lambda x: jnp.broadcast_to(x, (n,) + x.shape), struct.to_arrays(lod.LODParams())
    )
    speeds = rng.uniform(1, 8, n)
    p = p.replace(
        align_speed=jnp.asarray(speeds, jnp.float32),
        bob_amplitude=jnp.full(n, 0.3, jnp.float32),
        bob_frequency=jnp.full(n, 0.25, jnp.float32),
        bob_phase=jnp.full(n, math.radians(40.0), jnp.float32),
    )
    mode = np.array([0, 1, 0, 1, 1, 0])
    pos = rng.uniform(-50, 50, (n, 3))
    yaw = rng.uniform(-3, 3, n)
    rot = np.asarray(wm.quat_from_yaw(jnp.asarray(rng.uniform(-3, 3, n), jnp.float32)))
    f32 = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
    state = lod.init_align(f32(pos), f32(rot))
    fleet = jax.jit(
        jax.vmap(lod.simple_water_align, in_axes=(0, 0, 0, 0, 0, None, None, None, None, None)),
        static_argnums=(8,),
    )
    t = 1.0
    out = fleet(
        p,
        jnp.asarray(mode),
        state,
        f32(pos),
        f32(yaw),
        _layers(),
        f32(t),
        f32(TRIANGLE),
        NAIVE,
        f32(DT),
    )
    assert out.height.shape == (n,) and out.rotation.shape == (n, 4)
    assert out.height.dtype == jnp.float32
    for i in range(n):
        a = 1 - math.exp(-speeds[i] * DT)
        if mode[i] == lod.ALIGN_SINGLE:
            target, nrm = _np_height(pos[i, [0, 2]], t) + _bob(t), np.array([0.0, 1.0, 0.0])
        else:
            target, nrm = _np_plane(pos[i], yaw[i], t)
        # float32 heights of ~1 m at |x| ~ 50 m: a few ulps of the phase
        assert float(out.height[i]) == pytest.approx(pos[i, 1] + (target - pos[i, 1]) * a, abs=2e-4)
        assert _same_rotation(
            out.rotation[i], _np_slerp_swing(rot[i].astype(float), nrm, a, yaw[i]), 2e-5
        )
    # tiers vmap too
    tiers = jax.vmap(lod.update_tier)(jnp.zeros(n, jnp.int32), jnp.linspace(0, 400, n), p)
    assert tiers.dtype == jnp.int32 and tiers.shape == (n,)


@pytest.mark.parametrize("capacity", [1, 7, 40, 64])
def test_compaction_takes_the_first_boats_of_the_mask(capacity):
    """fleet._compaction: slot k holds the k-th boat of the mask (np.nonzero order), empty slots
    write nothing back, and ``member`` marks exactly the boats that got a slot."""
    rng = np.random.default_rng(capacity)
    n = 50
    mask = rng.uniform(size=n) < 0.4
    gather, scatter, member = fleet._compaction(jnp.asarray(mask), capacity)
    want = np.nonzero(mask)[0][:capacity]
    np.testing.assert_array_equal(np.nonzero(np.asarray(member))[0], want)
    x = jnp.asarray(rng.normal(size=(n, 3)), jnp.float32)
    buf = gather(x)
    assert buf.shape == (capacity, 3)
    np.testing.assert_array_equal(np.asarray(buf)[: len(want)], np.asarray(x)[want])
    back = np.asarray(scatter(jnp.zeros_like(x), buf + 1.0))
    expect = np.zeros((n, 3), np.float32)
    expect[want] = np.asarray(x)[want] + 1.0
    np.testing.assert_array_equal(back, expect)

"""BoatDynamics (SPEC §8) against a float64 NumPy reference written here from SPEC's formulas.

Tolerances: float64 JAX vs float64 NumPy agree to rounding (the same formulas in a different
order), so 1e-9 relative / 1e-9 absolute is ample; the float32 run is checked at 2e-4 relative
(single-precision rounding through a few products, curves and a normalisation).
"""

from __future__ import annotations

import math
import zlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from np_reference import np_qmul

from wavejax import body as wb
from wavejax import curves, struct
from wavejax import dynamics as dy
from wavejax import hull as wh

RTOL64, ATOL64 = 1e-9, 1e-9

# ----------------------------------------------------------------------------- NumPy reference


def np_curve(keys, x):
    """Unity AnimationCurve (SPEC §2), one key set [K, 4], scalar x."""
    k = np.asarray(keys, np.float64)
    t, v, tin, tout = k.T
    if len(t) == 1 or x <= t[0]:
        return v[0]
    if x >= t[-1]:
        return v[-1]
    i = max(j for j in range(len(t) - 1) if t[j] <= x)
    t0, t1 = t[i], t[i + 1]
    if t1 - t0 <= 0:
        return v[i + 1]
    u = (x - t0) / (t1 - t0)
    s = t1 - t0
    h00, h10 = 2 * u**3 - 3 * u**2 + 1, u**3 - 2 * u**2 + u
    h01, h11 = -2 * u**3 + 3 * u**2, u**3 - u**2
    return h00 * v[i] + h10 * s * tout[i] + h01 * v[i + 1] + h11 * s * tin[i + 1]


def np_rot(q, v):
    w, x, y, z = q
    r = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )
    return r @ np.asarray(v, np.float64)


def np_heading(q):
    f = np_rot(q, [0, 0, 1.0])
    f[1] = 0.0
    n = np.linalg.norm(f)
    return f / n if n > 0 else np.array([0, 0, 1.0])


def np_move_towards(c, t, d):
    return t if abs(t - c) <= d else c + np.sign(t - c) * d


def np_max_speed(h, p, fd, mode):
    T = np_curve(p["throttle_curve"], 1.0) * p["thrust_force"]
    c = fd * (h["mass"] if h["scale"] else 1.0)
    return math.sqrt(T / c) if mode == 1 else T / c


def ref_step(h, p, s, u, b, last, dt, fd, mode):
    """SPEC §8 one step: returns (state dict, force [3], torque [3])."""
    mass = h["mass"]
    m_scale = mass if h["scale"] else 1.0
    anchored, ap = s["anchored"], np.array(s["anchor_point"], float)
    if u["anchor"] == 1:
        anchored, ap = True, np.array(b["position"], float)
    elif u["anchor"] == 2:
        anchored = False
    tht, tut = np.clip(u["throttle"], -1, 1), np.clip(u["turning"], -1, 1)
    cur = s["throttle"]
    up = abs(tht) > abs(cur) or tht * cur < 0
    th = np_move_towards(cur, tht, (p["throttle_ramp_up"] if up else p["throttle_ramp_down"]) * dt)
    tu = np_move_towards(s["turning"], tut, p["turning_ramp"] * dt)
    q = np.asarray(b["rotation"], float)
    hd = np_heading(q)
    d = np.asarray(s["direction"], float)
    d = d + (hd - d) * (1 - math.exp(-p["heading_speed"] * dt))
    d = d / np.linalg.norm(d)
    tue = -tu if th < 0 else tu
    vh = np.array(last["velocity"], float)
    vh[1] = 0.0
    vmax = np_max_speed(h, p, fd, mode)
    n = np.linalg.norm(vh) / vmax if vmax > 0 else 0.0  # wavejax's choice: no thrust -> n = 0
    thrust = (
        np.sign(th)
        * np_curve(p["throttle_curve"], abs(th))
        * p["thrust_force"]
        * (p["reverse_thrust"] if th < 0 else 1.0)
        + np_curve(p["acceleration_boost_curve"], n) * p["acceleration_boost"] * max(th, 0.0)
        + u["boost_thrust"]
    ) * last["submerged_ratio"]
    force = d * thrust
    rud = (
        tue
        * p["rudder_torque"]
        * np_curve(p["rudder_curve"], n)
        * (1 + p["throttle_turn_boost"] * abs(th))
        * (1 - u["boost_torque_reduction"])
        * mass
    )
    torque = np.array([0.0, rud, 0.0])
    torque -= np_curve(p["planing_curve"], n) * p["planing_torque"] * mass * np_rot(q, [1.0, 0, 0])
    bank = s["bank"] + (tue * n * p["banking_torque"] - s["bank"]) * (
        1 - math.exp(-p["banking_speed"] * dt)
    )
    torque -= bank * mass * np_rot(q, [0, 0, 1.0])
    if anchored:
        D = ap - np.asarray(b["position"], float)
        D[1] = 0.0
        dist = np.linalg.norm(D)
        if dist > p["anchor_slack"]:
            force = (
                force
                + (
                    p["anchor_spring"] * (dist - p["anchor_slack"]) * D / dist
                    - p["anchor_damper"] * vh
                )
                * m_scale
            )
    st = dict(throttle=th, turning=tu, direction=d, bank=bank, anchored=anchored, anchor_point=ap)
    return st, force, torque


# ----------------------------------------------------------------------------- set-up

LIN = [[0.0, 0.0, 1.0, 1.0], [0.5, 0.5, 1.0, 1.0], [1.0, 1.0, 1.0, 1.0]]  # K = 3 everywhere
ONE = [[0.0, 1.0, 0.0, 0.0], [0.5, 1.0, 0.0, 0.0], [1.0, 1.0, 0.0, 0.0]]
ZERO = [[0.0, 0.0, 0.0, 0.0], [0.5, 0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0]]
BENT = [[0.0, 0.0, 0.0, 0.3], [0.5, 0.2, 0.8, 1.4], [1.0, 1.0, 2.0, 0.0]]  # Hermite, not linear
DOWN = [[0.0, 1.0, -1.2, -1.2], [0.5, 0.35, -1.0, -0.9], [1.0, 0.0, -0.5, 0.0]]
HUMP = [[0.0, 0.1, 0.0, 2.0], [0.6, 1.0, 0.0, 0.0], [1.0, 0.6, -1.0, 0.0]]

CURVES = ("throttle_curve", "acceleration_boost_curve", "rudder_curve", "planing_curve")
BASE = dict(  # every term off; a case turns on what it tests
    thrust_force=0.0,
    reverse_thrust=1.0,
    throttle_curve=LIN,
    acceleration_boost=0.0,
    acceleration_boost_curve=ONE,
    rudder_torque=0.0,
    rudder_curve=ONE,
    throttle_turn_boost=0.0,
    planing_torque=0.0,
    planing_curve=ONE,
    banking_torque=0.0,
    banking_speed=0.0,
    heading_speed=0.0,
    throttle_ramp_up=1e6,
    throttle_ramp_down=1e6,
    turning_ramp=1e6,
    anchor_spring=0.0,
    anchor_slack=0.0,
    anchor_damper=0.0,
)
FULL = dict(
    thrust_force=5000.0,
    reverse_thrust=0.4,
    throttle_curve=BENT,
    acceleration_boost=2500.0,
    acceleration_boost_curve=DOWN,
    rudder_torque=2.0,
    rudder_curve=HUMP,
    throttle_turn_boost=0.7,
    planing_torque=0.3,
    planing_curve=HUMP,
    banking_torque=0.6,
    banking_speed=3.0,
    heading_speed=4.0,
    throttle_ramp_up=1.5,
    throttle_ramp_down=3.0,
    turning_ramp=4.0,
    anchor_spring=2.0,
    anchor_slack=3.0,
    anchor_damper=1.5,
)
HULL = dict(mass=900.0, scale=True)
FD, MODE = 0.8, 0  # forward_drag, drag_mode


def make_dp(p):
    kw = {
        k: (curves.Curve(keys=np.asarray(v, np.float64)) if k in CURVES else v)
        for k, v in p.items()
    }
    return struct.to_arrays(dy.DynamicsParams(**kw))


def make_hull(h):
    return struct.to_arrays(wh.HullParams(mass=h["mass"], scale_forces_with_mass=h["scale"]))


def quat(yaw=0.0, pitch=0.0, roll=0.0):
    def ax(a, v):
        return np.array([math.cos(a / 2), *(math.sin(a / 2) * np.asarray(v))])

    return np_qmul(ax(yaw, [0, 1, 0]), np_qmul(ax(pitch, [1, 0, 0]), ax(roll, [0, 0, 1])))


def make_case(rng, **over):
    q = quat(rng.uniform(-3, 3), rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3))
    d0 = np_heading(quat(rng.uniform(-3, 3)))
    c = dict(
        s=dict(
            throttle=rng.uniform(-1, 1),
            turning=rng.uniform(-1, 1),
            direction=d0,
            bank=rng.uniform(-0.5, 0.5),
            anchored=False,
            anchor_point=np.zeros(3),
        ),
        u=dict(
            throttle=rng.uniform(-1.2, 1.2),
            turning=rng.uniform(-1.2, 1.2),
            boost_thrust=0.0,
            boost_torque_reduction=0.0,
            anchor=0,
        ),
        b=dict(
            position=rng.uniform(-5, 5, 3),
            rotation=q,
            velocity=np.zeros(3),
            angular_velocity=np.zeros(3),
        ),
        last=dict(
            velocity=rng.uniform(-4, 4, 3),
            angular_velocity=rng.uniform(-1, 1, 3),
            submerged_ratio=rng.uniform(0.2, 1.0),
        ),
    )
    for k, v in over.items():
        grp, key = k.split("__")
        c[grp][key] = v
    return c


def jax_args(c, dtype):
    s, u, b, last = c["s"], c["u"], c["b"], c["last"]
    a = lambda x: jnp.asarray(x, dtype)  # noqa: E731
    st = dy.DynamicsState(
        throttle=a(s["throttle"]),
        turning=a(s["turning"]),
        direction=a(s["direction"]),
        bank=a(s["bank"]),
        anchored=jnp.asarray(s["anchored"]),
        anchor_point=a(s["anchor_point"]),
    )
    inp = dy.DynamicsInputs(
        throttle=a(u["throttle"]),
        turning=a(u["turning"]),
        boost_thrust=a(u["boost_thrust"]),
        boost_torque_reduction=a(u["boost_torque_reduction"]),
        anchor=jnp.asarray(u["anchor"], jnp.int32),
    )
    body = wb.BodyState(
        position=a(b["position"]),
        rotation=a(b["rotation"]),
        velocity=a(b["velocity"]),
        angular_velocity=a(b["angular_velocity"]),
    )
    fr = wb.ForceResult(
        force=a(np.zeros(3)),
        torque=a(np.zeros(3)),
        submerged_ratio=a(last["submerged_ratio"]),
        velocity=a(last["velocity"]),
        angular_velocity=a(last["angular_velocity"]),
        wave_push_force=a(np.zeros(3)),
        probe_depth=a(np.zeros(4)),
        probe_submerged=jnp.zeros(4, bool),
    )
    return st, inp, body, fr


_step = jax.jit(dy.boat_dynamics)


def run_jax(p, c, h=HULL, fd=FD, mode=MODE, dt=0.02, dtype=jnp.float64):
    st, inp, body, fr = jax_args(c, dtype)
    drag = dy.DragInfo(forward_drag=jnp.asarray(fd, dtype), drag_mode=jnp.asarray(mode, jnp.int32))
    return _step(make_hull(h), drag, make_dp(p), st, inp, body, fr, jnp.asarray(dt, dtype))


def check(p, c, h=HULL, fd=FD, mode=MODE, dt=0.02):
    ns, pend = run_jax(p, c, h, fd, mode, dt)
    rs, rf, rt = ref_step(h, p, c["s"], c["u"], c["b"], c["last"], dt, fd, mode)
    np.testing.assert_allclose(np.asarray(pend.force), rf, rtol=RTOL64, atol=ATOL64)
    np.testing.assert_allclose(np.asarray(pend.torque), rt, rtol=RTOL64, atol=ATOL64)
    for k in ("throttle", "turning", "direction", "bank", "anchor_point"):
        np.testing.assert_allclose(
            np.asarray(getattr(ns, k)), rs[k], rtol=RTOL64, atol=ATOL64, err_msg=k
        )
    assert bool(ns.anchored) == rs["anchored"]
    return ns, pend, rs, rf, rt


def P(**kw):
    return {**BASE, **kw}


# ----------------------------------------------------------------------------- reference cases

CASES = {
    "thrust_throttle_curve": (P(thrust_force=5000.0, throttle_curve=BENT), {}),
    "reverse_thrust": (
        P(thrust_force=5000.0, reverse_thrust=0.35, throttle_curve=BENT),
        dict(s__throttle=-0.6, u__throttle=-0.6),
    ),
    "accel_boost": (
        P(thrust_force=3000.0, acceleration_boost=2000.0, acceleration_boost_curve=DOWN),
        dict(s__throttle=0.7, u__throttle=0.7),
    ),
    "accel_boost_not_reversing": (
        P(acceleration_boost=2000.0, acceleration_boost_curve=DOWN),
        dict(s__throttle=-0.7, u__throttle=-0.7),
    ),
    "boost_input": (
        P(thrust_force=1000.0),
        dict(u__boost_thrust=750.0, u__throttle=0.0, s__throttle=0.0),
    ),
    "submersion_gating": (
        P(thrust_force=4000.0, acceleration_boost=900.0),
        dict(last__submerged_ratio=0.0, u__boost_thrust=300.0),
    ),
    "rudder": (
        P(rudder_torque=2.0, rudder_curve=HUMP, throttle_turn_boost=0.8),
        dict(u__boost_torque_reduction=0.3),
    ),
    "planing": (P(planing_torque=0.4, planing_curve=HUMP), {}),
    "banking": (P(banking_torque=0.6, banking_speed=2.5), {}),
    "anchor_drop": (P(anchor_spring=2.0, anchor_slack=1.0, anchor_damper=1.0), dict(u__anchor=1)),
    "anchor_pull": (
        P(anchor_spring=2.0, anchor_slack=1.5, anchor_damper=1.0),
        dict(s__anchored=True, s__anchor_point=np.array([12.0, 3.0, -9.0])),
    ),
    "anchor_slack": (
        P(anchor_spring=2.0, anchor_slack=50.0, anchor_damper=1.0),
        dict(s__anchored=True, s__anchor_point=np.array([12.0, 3.0, -9.0])),
    ),
    "anchor_raise": (
        P(anchor_spring=2.0, anchor_damper=1.0),
        dict(s__anchored=True, s__anchor_point=np.array([12.0, 0.0, -9.0]), u__anchor=2),
    ),
    "direction_lag": (P(thrust_force=2000.0, heading_speed=3.0), {}),
    "ramps": (
        P(
            thrust_force=2000.0,
            throttle_ramp_up=1.5,
            throttle_ramp_down=3.0,
            turning_ramp=4.0,
            rudder_torque=1.0,
        ),
        {},
    ),
    "reverse_steering": (
        P(thrust_force=1000.0, rudder_torque=2.0, banking_torque=0.5, banking_speed=3.0),
        dict(s__throttle=-0.4, u__throttle=-0.4),
    ),
    "everything": (dict(FULL), {}),
}


@pytest.mark.parametrize("name", list(CASES))
def test_matches_reference(x64, name):
    """Each term alone (and all together) against the NumPy reference, over random states."""
    p, over = CASES[name]
    rng = np.random.default_rng(zlib.crc32(name.encode()))
    for _ in range(4):
        check(p, make_case(rng, **over))


def test_matches_reference_quadratic_and_unscaled(x64, rng):
    for h, mode in (
        (dict(mass=700.0, scale=False), 1),
        (dict(mass=1500.0, scale=True), 1),
        (dict(mass=1500.0, scale=False), 0),
    ):
        for _ in range(3):
            c = make_case(rng, s__anchored=True, s__anchor_point=np.array([20.0, 0.0, 4.0]))
            check(dict(FULL), c, h=h, fd=60.0 if not h["scale"] else FD, mode=mode)


def test_float32_close_to_reference(rng):
    for _ in range(4):
        c = make_case(rng, s__anchored=True, s__anchor_point=np.array([15.0, 0.0, 8.0]))
        ns, pend = run_jax(FULL, c, dtype=jnp.float32)
        rs, rf, rt = ref_step(HULL, FULL, c["s"], c["u"], c["b"], c["last"], 0.02, FD, MODE)
        scale_f, scale_t = np.abs(rf).max() + 1.0, np.abs(rt).max() + 1.0
        np.testing.assert_allclose(np.asarray(pend.force), rf, rtol=2e-4, atol=2e-4 * scale_f)
        np.testing.assert_allclose(np.asarray(pend.torque), rt, rtol=2e-4, atol=2e-4 * scale_t)


# ----------------------------------------------------------------------------- hand checks


def _still(**over):
    """A level boat at yaw 0, direction +Z, everything settled; ``over`` as in make_case."""
    c = make_case(np.random.default_rng(1))
    c["b"]["rotation"] = quat(0.0)
    c["b"]["position"] = np.zeros(3)
    c["s"].update(throttle=0.0, turning=0.0, direction=np.array([0, 0, 1.0]), bank=0.0)
    c["u"].update(throttle=0.0, turning=0.0)
    c["last"].update(velocity=np.zeros(3), angular_velocity=np.zeros(3), submerged_ratio=1.0)
    for k, v in over.items():
        grp, key = k.split("__")
        c[grp][key] = v
    return c


def test_thrust_hand_values(x64):
    # BENT at 0.5 is its key value 0.2; along +Z; gated by the submerged ratio 0.5.
    p = P(thrust_force=5000.0, throttle_curve=BENT)
    _, pend = run_jax(p, _still(s__throttle=0.5, u__throttle=0.5, last__submerged_ratio=0.5))
    np.testing.assert_allclose(np.asarray(pend.force), [0, 0, 0.2 * 5000 * 0.5], atol=1e-9)
    # Reverse: −curve(0.5) · thrust · reverse_thrust.
    p = P(thrust_force=5000.0, throttle_curve=BENT, reverse_thrust=0.4)
    _, pend = run_jax(p, _still(s__throttle=-0.5, u__throttle=-0.5))
    np.testing.assert_allclose(np.asarray(pend.force), [0, 0, -0.2 * 5000 * 0.4], atol=1e-9)
    # Boost input alone, and nothing at all when dry.
    _, pend = run_jax(P(), _still(u__boost_thrust=321.0))
    np.testing.assert_allclose(np.asarray(pend.force), [0, 0, 321.0], atol=1e-9)
    _, pend = run_jax(
        P(thrust_force=5000.0),
        _still(s__throttle=1.0, u__throttle=1.0, u__boost_thrust=321.0, last__submerged_ratio=0.0),
    )
    np.testing.assert_allclose(np.asarray(pend.force), 0.0, atol=1e-12)


def test_accel_boost_hand_value(x64):
    # max_speed = 3000 / (0.8 · 900); speed half of it -> n = 0.5, DOWN(0.5) = 0.35.
    vmax = 3000.0 / (FD * 900.0)
    p = P(thrust_force=3000.0, acceleration_boost=2000.0, acceleration_boost_curve=DOWN)
    c = _still(s__throttle=0.5, u__throttle=0.5, last__velocity=np.array([0.0, 7.0, 0.5 * vmax]))
    _, pend = run_jax(p, c)
    np.testing.assert_allclose(float(pend.force[2]), 0.5 * 3000 + 0.35 * 2000 * 0.5, rtol=1e-12)


def test_rudder_hand_value_and_sign(x64):
    # turning 0.5, curve ONE, throttle 0.5 with boost 0.8, reduction 0.25, mass 900.
    p = P(rudder_torque=2.0, throttle_turn_boost=0.8)
    c = _still(
        s__throttle=0.5,
        u__throttle=0.5,
        s__turning=0.5,
        u__turning=0.5,
        u__boost_torque_reduction=0.25,
    )
    _, pend = run_jax(p, c)
    want = 0.5 * 2.0 * 1.0 * (1 + 0.8 * 0.5) * 0.75 * 900.0
    np.testing.assert_allclose(np.asarray(pend.torque), [0, want, 0], atol=1e-9)
    # + about +Y turns the bow toward +X (right): ω × forward has +x.
    assert np.cross([0, want, 0], [0, 0, 1.0])[0] > 0


def test_planing_is_bow_up_and_banking_rolls_into_turn(x64):
    p = P(planing_torque=0.4, planing_curve=ONE)
    _, pend = run_jax(p, _still())
    tau = np.asarray(pend.torque)
    np.testing.assert_allclose(tau, [-0.4 * 900.0, 0, 0], atol=1e-9)
    assert np.cross(tau, [0, 0, 1.0])[1] > 0  # the bow rises
    # Banking while turning right at speed: the right side goes down.
    vmax = 1.0 / (FD * 900.0)
    p = P(thrust_force=1.0, banking_torque=0.5, banking_speed=2.0)
    c = _still(s__turning=1.0, u__turning=1.0, last__velocity=np.array([0, 0, vmax]))
    ns, pend = run_jax(p, c)
    np.testing.assert_allclose(float(ns.bank), 0.5 * (1 - math.exp(-2.0 * 0.02)), rtol=1e-12)
    tau = np.asarray(pend.torque)
    assert np.cross(tau, [1.0, 0, 0])[1] < 0


def test_bank_converges_exponentially(x64):
    p = P(thrust_force=1.0, banking_torque=0.5, banking_speed=2.0)
    vmax = 1.0 / (FD * 900.0)
    c = _still(s__turning=0.6, u__turning=0.6, last__velocity=np.array([0, 0, 0.5 * vmax]))
    for k in range(1, 31):
        ns, _ = run_jax(p, c)
        c["s"]["bank"] = float(ns.bank)
        want = 0.6 * 0.5 * 0.5 * (1 - math.exp(-2.0 * 0.02 * k))
        np.testing.assert_allclose(c["s"]["bank"], want, rtol=1e-10)


def test_anchor_slack_and_spring(x64):
    p = P(anchor_spring=2.0, anchor_slack=3.0, anchor_damper=1.5)
    # Drop: stores the origin position; no force on that step.
    ns, pend = run_jax(p, _still(u__anchor=1, b__position=np.array([4.0, 1.0, -2.0])))
    assert bool(ns.anchored)
    np.testing.assert_allclose(np.asarray(ns.anchor_point), [4.0, 1.0, -2.0])
    np.testing.assert_allclose(np.asarray(pend.force), 0.0, atol=1e-12)
    # 5 m away along +X (anchor at x = 5), moving 1 m/s in +X: beyond slack by 2.
    c = _still(
        s__anchored=True,
        s__anchor_point=np.array([5.0, -2.0, 0.0]),
        last__velocity=np.array([1.0, 3.0, 0.0]),
    )
    _, pend = run_jax(p, c)
    np.testing.assert_allclose(
        np.asarray(pend.force), [(2.0 * 2.0 - 1.5 * 1.0) * 900, 0, 0], atol=1e-9
    )
    # Within slack (2.9 m): nothing, even moving.
    c["s"]["anchor_point"] = np.array([2.9, 0.0, 0.0])
    _, pend = run_jax(p, c)
    np.testing.assert_allclose(np.asarray(pend.force), 0.0, atol=1e-12)
    # Not scaled by mass when scale_forces_with_mass is off.
    c["s"]["anchor_point"] = np.array([5.0, 0.0, 0.0])
    _, pend = run_jax(p, c, h=dict(mass=900.0, scale=False))
    np.testing.assert_allclose(np.asarray(pend.force), [2.0 * 2.0 - 1.5, 0, 0], atol=1e-9)
    # Raise: released on that very step.
    c["u"]["anchor"] = 2
    ns, pend = run_jax(p, c)
    assert not bool(ns.anchored)
    np.testing.assert_allclose(np.asarray(pend.force), 0.0, atol=1e-12)


def test_direction_lags_heading(x64):
    """The thrust direction starts at +Z, the boat faces +X: it swings over at heading_speed."""
    p = P(thrust_force=1000.0, heading_speed=3.0)
    c = _still(s__throttle=1.0, u__throttle=1.0, b__rotation=quat(math.pi / 2, 0.2, 0.1))
    d_ref = np.array([0, 0, 1.0])
    hd = np_heading(c["b"]["rotation"])
    angles = []
    for _ in range(60):
        ns, pend = run_jax(p, c)
        d_ref = d_ref + (hd - d_ref) * (1 - math.exp(-3.0 * 0.02))
        d_ref /= np.linalg.norm(d_ref)
        np.testing.assert_allclose(np.asarray(ns.direction), d_ref, atol=1e-12)
        np.testing.assert_allclose(np.asarray(pend.force), 1000.0 * d_ref, atol=1e-9)
        c["s"]["direction"] = np.asarray(ns.direction)
        angles.append(math.acos(np.clip(d_ref @ hd, -1, 1)))
    assert np.all(np.diff(angles) < 0) and angles[-1] < 0.1 and abs(ns.direction[1]) < 1e-15


def test_throttle_and_turning_ramps(x64):
    p = P(throttle_ramp_up=1.5, throttle_ramp_down=3.0, turning_ramp=4.0)
    dt = 0.02

    def run(th0, target, steps, tu0=0.0, tu_target=0.0):
        c = _still(s__throttle=th0, u__throttle=target, s__turning=tu0, u__turning=tu_target)
        out = []
        for _ in range(steps):
            ns, _ = run_jax(p, c, dt=dt)
            c["s"]["throttle"], c["s"]["turning"] = float(ns.throttle), float(ns.turning)
            out.append((c["s"]["throttle"], c["s"]["turning"]))
        return np.array(out)

    k = np.arange(1, 41)
    up = run(0.0, 1.0, 40, 0.0, -1.0)
    np.testing.assert_allclose(up[:, 0], np.minimum(1.5 * dt * k, 1.0), atol=1e-12)
    np.testing.assert_allclose(up[:, 1], -np.minimum(4.0 * dt * k, 1.0), atol=1e-12)
    down = run(1.0, 0.2, 20)
    np.testing.assert_allclose(down[:, 0], np.maximum(1.0 - 3.0 * dt * k[:20], 0.2), atol=1e-12)
    # 1 -> -1: strictly opposite signs, then |target| > |current|: ramp_up all the way.
    flip = run(1.0, -1.0, 40)
    np.testing.assert_allclose(flip[:, 0], 1.0 - 1.5 * dt * k, atol=1e-12)
    # Inputs beyond ±1 are clipped.
    over = run(0.99, 5.0, 3)
    np.testing.assert_allclose(over[:, 0], 1.0, atol=1e-12)


def test_reverse_steering_negates_rudder_and_bank(x64):
    vmax = 1000.0 / (FD * 900.0)
    p = P(thrust_force=1000.0, rudder_torque=2.0, banking_torque=0.5, banking_speed=3.0)
    fwd = _still(
        s__throttle=0.4,
        u__throttle=0.4,
        s__turning=0.5,
        u__turning=0.5,
        last__velocity=np.array([0, 0, 0.5 * vmax]),
    )
    rev = _still(
        s__throttle=-0.4,
        u__throttle=-0.4,
        s__turning=0.5,
        u__turning=0.5,
        last__velocity=np.array([0, 0, 0.5 * vmax]),
    )
    nf, pf = run_jax(p, fwd)
    nr, pr = run_jax(p, rev)
    assert float(pf.torque[1]) > 0 and float(pr.torque[1]) < 0
    np.testing.assert_allclose(float(pr.torque[1]), -float(pf.torque[1]), rtol=1e-12)
    np.testing.assert_allclose(float(nr.bank), -float(nf.bank), rtol=1e-12)
    assert float(nr.turning) == 0.5  # the state keeps the input's sign


# ----------------------------------------------------------------------------- max speed


@pytest.mark.parametrize("scale", [True, False])
def test_max_speed_closed_form(x64, scale):
    p = dict(FULL, thrust_force=4000.0)
    dp = make_dp(p)
    h = make_hull(dict(mass=800.0, scale=scale))
    c = 0.9 * (800.0 if scale else 1.0)
    t = np_curve(BENT, 1.0) * 4000.0
    lin = dy.max_speed(h, dp, jnp.asarray(0.9), jnp.asarray(dy.DRAG_LINEAR))
    quad = dy.max_speed(h, dp, jnp.asarray(0.9), jnp.asarray(dy.DRAG_QUADRATIC))
    np.testing.assert_allclose(float(lin), t / c, rtol=1e-14)
    np.testing.assert_allclose(float(quad), math.sqrt(t / c), rtol=1e-14)
    # The terminal speed of the drag law: thrust = drag there.
    np.testing.assert_allclose(c * float(lin), t, rtol=1e-14)
    np.testing.assert_allclose(c * float(quad) ** 2, t, rtol=1e-14)
    # Degenerate: no drag -> inf (n = 0), no thrust -> 0.
    assert np.isinf(float(dy.max_speed(h, dp, jnp.asarray(0.0), jnp.asarray(0))))
    dp0 = make_dp(dict(FULL, thrust_force=0.0))
    assert float(dy.max_speed(h, dp0, jnp.asarray(0.9), jnp.asarray(1))) == 0.0


# ----------------------------------------------------------------------------- batching, grads


def test_jit_vmap_over_fleet(rng):
    n = 6
    cases = [
        make_case(
            rng, s__anchored=bool(i % 2), s__anchor_point=rng.uniform(-20, 20, 3), u__anchor=i % 3
        )
        for i in range(n)
    ]
    args = [jax_args(c, jnp.float32) for c in cases]
    dps = [
        make_dp(dict(FULL, thrust_force=1000.0 * (i + 1), rudder_torque=0.5 * i)) for i in range(n)
    ]
    hulls = [make_hull(dict(mass=500.0 + 100 * i, scale=i % 2 == 0)) for i in range(n)]
    stack = lambda xs: jax.tree_util.tree_map(lambda *a: jnp.stack(a), *xs)  # noqa: E731
    drag = dy.DragInfo(forward_drag=jnp.full((n,), 0.8), drag_mode=jnp.arange(n) % 2)
    batched = jax.jit(jax.vmap(dy.boat_dynamics, in_axes=(0, 0, 0, 0, 0, 0, 0, None)))
    bs, bp = batched(
        stack(hulls),
        drag,
        stack(dps),
        stack([a[0] for a in args]),
        stack([a[1] for a in args]),
        stack([a[2] for a in args]),
        stack([a[3] for a in args]),
        jnp.asarray(0.02, jnp.float32),
    )
    for i in range(n):
        d_i = dy.DragInfo(forward_drag=drag.forward_drag[i], drag_mode=drag.drag_mode[i])
        s1, p1 = _step(hulls[i], d_i, dps[i], *args[i], jnp.asarray(0.02, jnp.float32))
        np.testing.assert_allclose(
            np.asarray(bp.force[i]), np.asarray(p1.force), rtol=1e-5, atol=1e-3
        )
        np.testing.assert_allclose(
            np.asarray(bp.torque[i]), np.asarray(p1.torque), rtol=1e-5, atol=1e-3
        )
        assert bool(bs.anchored[i]) == bool(s1.anchored)


def test_no_recompile_on_new_param_values(rng):
    traces = []

    def counted(*a):
        traces.append(1)
        return dy.boat_dynamics(*a)

    f = jax.jit(counted)
    c = make_case(rng)
    st, inp, body, fr = jax_args(c, jnp.float32)
    drag = dy.DragInfo(forward_drag=jnp.asarray(0.8), drag_mode=jnp.asarray(0, jnp.int32))
    for thrust in (1000.0, 2000.0, 3000.0):
        f(
            make_hull(HULL),
            drag,
            make_dp(dict(FULL, thrust_force=thrust)),
            st,
            inp,
            body,
            fr,
            jnp.asarray(0.02),
        )
    assert len(traces) == 1


def test_gradients_finite(x64, rng):
    """d(outputs)/d(thrust_force, rudder_torque), at rest (zero speed, zero anchor offset) too:
    finite, and equal to central differences."""

    def loss(tf, rt, c):
        p = make_dp(dict(FULL))
        p = p.replace(thrust_force=tf, rudder_torque=rt)
        st, inp, body, fr = jax_args(c, jnp.float64)
        drag = dy.DragInfo(forward_drag=jnp.asarray(0.8), drag_mode=jnp.asarray(1, jnp.int32))
        ns, pend = dy.boat_dynamics(make_hull(HULL), drag, p, st, inp, body, fr, 0.02)
        return jnp.sum(pend.force) + jnp.sum(pend.torque) + ns.bank

    g = jax.jit(jax.grad(loss, argnums=(0, 1)), static_argnums=())
    f = jax.jit(loss)
    rest = _still(
        s__throttle=0.5,
        u__throttle=1.0,
        s__turning=0.5,
        u__turning=1.0,
        s__anchored=True,
        s__anchor_point=np.zeros(3),
    )
    for c in (
        rest,
        make_case(rng),
        make_case(rng, s__anchored=True, s__anchor_point=np.array([9.0, 0, 9.0])),
    ):
        tf, rt = jnp.asarray(5000.0), jnp.asarray(2.0)
        gt, gr = g(tf, rt, c)
        assert np.isfinite(float(gt)) and np.isfinite(float(gr))
        assert float(gt) != 0.0 and float(gr) != 0.0
        fd_t = (float(f(tf + 0.5, rt, c)) - float(f(tf - 0.5, rt, c))) / 1.0
        fd_r = (float(f(tf, rt + 1e-4, c)) - float(f(tf, rt - 1e-4, c))) / 2e-4
        assert float(gt) == pytest.approx(fd_t, rel=1e-6, abs=1e-9)
        assert float(gr) == pytest.approx(fd_r, rel=1e-6, abs=1e-9)


# ------------------------------------------------------------------- settle (needs forces)


def test_settles_at_max_speed_on_calm_water():
    """SPEC §8: full throttle on calm water, accel boost 0 at n = 1, drag scaled with
    submersion: the horizontal speed settles within 2 % of max_speed, for linear and quadratic
    drag (two boats of one vmapped rollout). Composes this module with WaterForces and the
    manual applier in the fleet step's order: dynamics, forces, integrate."""
    from wavejax import applier, filters, forces, waves

    hull = struct.to_arrays(wh.HullParams())
    fps = [
        struct.to_arrays(
            forces.ForceParams(drag_mode=m, forward_drag=fd, scale_drag_with_submersion=True)
        )
        for m, fd in ((0, 0.5), (1, 0.05))
    ]
    fp = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *fps)
    dp = struct.to_arrays(dy.DynamicsParams())  # default accel boost curve is 0 at n = 1
    filt = struct.to_arrays(filters.FilterParams())
    ap = struct.to_arrays(applier.ApplierParams())
    layers = waves.effective_layers(struct.to_arrays(waves.calm_profile()))
    feats = forces.ForceFeatures(
        per_probe_push=False, center_of_mass_push=False, water_velocity=False
    )
    dt = jnp.asarray(0.02)
    inputs = dy.neutral_inputs().replace(throttle=jnp.asarray(1.0))

    def rollout(fp):
        # Start afloat near the equilibrium draft (buoyancy 2 g per kg: half the hull depth).
        body = wb.body_at_rest([0.0, -0.5, 0.0], 0.4)
        fs = forces.init_force_state()
        last, _ = forces.compute_forces(
            hull, fp, filt, body, layers, 0.0, fs, wb.Pending.zeros(), dt, features=feats
        )

        def step(carry, k):
            body, ds, fs, last = carry
            ds, pend = dy.boat_dynamics(hull, fp, dp, ds, inputs, body, last, dt)
            res, fs = forces.compute_forces(
                hull, fp, filt, body, layers, k * dt, fs, pend, dt, features=feats
            )
            body = applier.integrate(hull, ap, body, res.force, res.torque, dt)
            return (body, ds, fs, res), jnp.linalg.norm(body.velocity[jnp.array([0, 2])])

        init = (body, dy.init_dynamics_state(body), fs, last)
        speed = jax.lax.scan(step, init, jnp.arange(2000, dtype=dt.dtype))[1]
        return speed, dy.max_speed(hull, dp, fp.forward_drag, fp.drag_mode)

    speed, vmax = jax.jit(jax.vmap(rollout))(fp)
    # The last 5 s (the time constant is ~2 s for the linear drag, shorter for the quadratic).
    ratio = np.asarray(speed)[:, -250:] / np.asarray(vmax)[:, None]
    assert np.all(np.abs(ratio - 1.0) < 0.02), (ratio.min(axis=1), ratio.max(axis=1))

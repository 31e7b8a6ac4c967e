"""Manual applier (SPEC §7): integrator against a float64 NumPy reference, invariants, commands,
render interpolation."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from np_reference import np_qmul

from wavejax import applier as A
from wavejax import math as wm
from wavejax import struct
from wavejax.body import BodyState
from wavejax.hull import HullParams

STEPS = 500
DT = 0.02

# ----------------------------------------------------------------------------- NumPy reference
# Written from SPEC §7, independently of wavejax.math.


def np_mat(q):
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def np_exp(r):
    th = np.linalg.norm(r)
    if th == 0.0:
        return np.array([1.0, 0.0, 0.0, 0.0])
    return np.concatenate([[np.cos(th / 2)], np.sin(th / 2) * r / th])


def np_step(h, mode, eps, mp, mr, s, force, torque, dt):
    pos, q, v, w = s
    m = h["mass"]
    R = np_mat(q)
    Iw = R @ np.diag(h["inertia"] * m) @ R.T
    v = v + force / m * dt
    w = w + np.linalg.solve(Iw, torque) * dt
    v = v * mp
    w = w * mr
    com = pos + R @ h["com"] + v * dt
    q = np_qmul(np_exp(w * dt), q)
    q = q / np.linalg.norm(q)
    pos = com - np_mat(q) @ h["com"]
    k = max(0.0, 1.0 - eps * dt) if mode == 0 else np.exp(-eps * dt)
    return pos, q, v * k, w * k


# ----------------------------------------------------------------------------- helpers


def make_hull(mass=800.0, inertia=(1.2, 2.0, 0.5), com=(0.1, -0.2, 0.3)):
    return struct.to_arrays(HullParams(mass=mass, inertia=inertia, center_of_mass=com))


def make_ap(mode=0, eps=0.5, mp=(True, True, True), mr=(True, True, True)):
    return struct.to_arrays(
        A.ApplierParams(
            damping_mode=mode, damping_epsilon=eps, apply_position=mp, apply_rotation=mr
        )
    )


def body0(rng, dtype=None):
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    return struct.to_arrays(
        BodyState(
            position=rng.normal(size=3),
            rotation=q,
            velocity=rng.normal(size=3),
            angular_velocity=0.5 * rng.normal(size=3),
        ),
        dtype,
    )


def rollout(hull, ap, body, force, torque, steps=STEPS, **kw):
    @jax.jit
    def run(body):
        def f(b, _):
            b = A.integrate(hull, ap, b, force, torque, DT, **kw)
            return b, b

        return jax.lax.scan(f, body, None, length=steps)[1]

    return run(body)


MASKS = [
    ((True, True, True), (True, True, True)),
    ((True, False, True), (False, True, False)),  # a boat that only yaws, on a fixed height
    ((False, True, True), (True, False, True)),
]


@pytest.mark.parametrize("mode", [A.UNITY_STYLE, A.EXPONENTIAL])
@pytest.mark.parametrize("masks", MASKS)
def test_integrator_matches_numpy_reference(x64, rng, mode, masks):
    mp, mr = masks
    hull = make_hull()
    ap = make_ap(mode, 0.5, mp, mr)
    b0 = body0(rng)
    force = jnp.asarray(rng.normal(scale=400.0, size=3))
    torque = jnp.asarray(rng.normal(scale=300.0, size=3))
    traj = rollout(hull, ap, b0, force, torque)

    h = {"mass": 800.0, "inertia": np.array([1.2, 2.0, 0.5]), "com": np.array([0.1, -0.2, 0.3])}
    s = tuple(
        np.asarray(x, np.float64)
        for x in (b0.position, b0.rotation, b0.velocity, b0.angular_velocity)
    )
    ref = []
    for _ in range(STEPS):
        s = np_step(
            h,
            mode,
            0.5,
            np.array(mp, float),
            np.array(mr, float),
            s,
            np.asarray(force),
            np.asarray(torque),
            DT,
        )
        ref.append(s)
    ref = [np.stack([r[i] for r in ref]) for i in range(4)]
    got = [
        np.asarray(traj.position),
        np.asarray(traj.rotation),
        np.asarray(traj.velocity),
        np.asarray(traj.angular_velocity),
    ]
    # float64 against float64, same formulas in a different order: rounding only (~1e-16 per
    # step, grown by the rotation coupling over 500 steps; measured ≤ 1e-13 relative to the
    # scale), so 1e-11.
    names = ["position", "rotation", "velocity", "angular_velocity"]
    for g, r, name in zip(got, ref, names, strict=True):
        scale = max(1.0, np.abs(r).max())
        np.testing.assert_allclose(g, r, rtol=0, atol=1e-11 * scale, err_msg=name)
    # masked axes stay exactly zero
    v, w = got[2], got[3]
    assert np.all(v[:, ~np.array(mp)] == 0.0) and np.all(w[:, ~np.array(mr)] == 0.0)
    # the two damping modes differ measurably at this epsilon (so the test sees the mode)
    other = np_step(
        h,
        1 - mode,
        0.5,
        np.array(mp, float),
        np.array(mr, float),
        ref_first(b0),
        np.asarray(force),
        np.asarray(torque),
        DT,
    )
    assert np.abs(other[2] - got[2][0]).max() > 1e-7


def ref_first(b0):
    return tuple(
        np.asarray(x, np.float64)
        for x in (b0.position, b0.rotation, b0.velocity, b0.angular_velocity)
    )


def test_masked_axis_freezes_com_motion(x64, rng):
    hull = make_hull()
    ap = make_ap(0, 0.0, (True, False, True), (True, True, True))
    b0 = body0(rng).replace(velocity=jnp.asarray([1.0, 0.0, -2.0]))
    traj = rollout(
        hull, ap, b0, jnp.asarray([10.0, -5000.0, 3.0]), jnp.asarray([50.0, 20, 10]), steps=100
    )
    com = np.asarray(traj.position) + np.asarray(
        jax.vmap(wm.rotate, (0, None))(traj.rotation, hull.center_of_mass)
    )
    com0 = np.asarray(b0.com(hull.center_of_mass))
    np.testing.assert_allclose(com[:, 1], com0[1], atol=1e-12)  # no vertical motion of the COM
    assert np.abs(com[-1, 0] - com0[0]) > 1.0


def test_rotation_stays_unit_float32(rng):
    hull = make_hull()
    ap = make_ap(0, 0.001)
    b0 = body0(rng, jnp.float32)
    traj = rollout(
        hull, ap, b0, jnp.zeros(3), jnp.asarray([300.0, -500.0, 200.0], jnp.float32), steps=2000
    )
    n = np.linalg.norm(np.asarray(traj.rotation, np.float64), axis=-1)
    assert np.abs(n - 1.0).max() < 1e-6  # renormalised every step: float32 rounding only
    assert np.abs(np.asarray(traj.angular_velocity)).max() > 5.0  # it really spun


def test_torque_free_principal_axis_spin_keeps_momentum(x64, rng):
    """SPEC integrator: a spin about a principal axis (at an arbitrary orientation) of an
    asymmetric body keeps its angular momentum to rounding (1e-12 relative over 500 steps)."""
    hull = make_hull(inertia=(1.2, 2.0, 0.5))
    ap = make_ap(0, 0.0)
    b0 = body0(rng)
    axis = np.asarray(wm.rotate(b0.rotation, jnp.asarray([0.0, 0.0, 1.0])))
    b0 = b0.replace(angular_velocity=jnp.asarray(3.0 * axis))
    traj = rollout(hull, ap, b0, jnp.zeros(3), jnp.zeros(3))
    L0 = np.asarray(A.angular_momentum(hull, b0))
    L = np.asarray(jax.vmap(A.angular_momentum, (None, 0))(hull, traj))
    assert np.abs(L - L0).max() <= 1e-12 * np.linalg.norm(L0) * STEPS


def test_torque_free_general_spin(x64, rng):
    """A torque-free spin about a general axis of an asymmetric body.

    The SPEC (document) integrator has no gyroscopic term: it keeps the world angular velocity
    exactly, so the angular momentum I_w(q) ω wanders by O(1) (asserted, so that a change of this
    documented behaviour is noticed). ``conserve_angular_momentum=True`` keeps the momentum to
    rounding: tolerance 1e-11 relative over 500 steps in float64, 1e-4 in float32; the kinetic
    energy (not an invariant of the scheme) stays within 1e-3 over 10 s (measured 6e-5).
    """
    hull = make_hull(inertia=(1.2, 2.0, 0.5), com=(0.0, 0.0, 0.0))
    ap = make_ap(0, 0.0)
    b0 = body0(rng).replace(angular_velocity=jnp.asarray([0.8, 1.5, -0.6]))
    L0 = np.asarray(A.angular_momentum(hull, b0))

    spec = rollout(hull, ap, b0, jnp.zeros(3), jnp.zeros(3))
    np.testing.assert_allclose(
        np.asarray(spec.angular_velocity),
        np.broadcast_to(np.asarray(b0.angular_velocity), (STEPS, 3)),
        atol=1e-13,
    )
    Ls = np.asarray(jax.vmap(A.angular_momentum, (None, 0))(hull, spec))
    assert np.abs(Ls - L0).max() > 0.05 * np.linalg.norm(L0)

    cons = rollout(hull, ap, b0, jnp.zeros(3), jnp.zeros(3), conserve_angular_momentum=True)
    Lc = np.asarray(jax.vmap(A.angular_momentum, (None, 0))(hull, cons))
    assert np.abs(Lc - L0).max() <= 1e-11 * np.linalg.norm(L0)
    moments = np.asarray(hull.inertia * hull.mass)

    def energy(b):
        wl = np.asarray(wm.rotate_inv(b.rotation, b.angular_velocity))
        return 0.5 * np.sum(moments * wl * wl, axis=-1)

    e0 = energy(b0)
    assert np.abs(energy(cons) / e0 - 1.0).max() < 1e-3  # measured 6e-5
    # the body really tumbles (its body-frame spin changes)
    wl = np.asarray(jax.vmap(wm.rotate_inv)(cons.rotation, cons.angular_velocity))
    assert np.ptp(wl, axis=0).max() > 0.5

    hull32 = struct.to_arrays(hull, jnp.float32)
    b32 = struct.to_arrays(b0, jnp.float32)
    ap32 = struct.to_arrays(ap, jnp.float32)
    c32 = rollout(
        hull32,
        ap32,
        b32,
        jnp.zeros(3, jnp.float32),
        jnp.zeros(3, jnp.float32),
        conserve_angular_momentum=True,
    )
    L32 = np.asarray(jax.vmap(A.angular_momentum, (None, 0))(hull32, c32), np.float64)
    # float32: every step re-expresses the momentum through two rotations (~1e-7 relative each,
    # a random walk over 500 steps; measured 2e-5)
    assert np.abs(L32 - L0).max() <= 1e-4 * np.linalg.norm(L0)


def test_free_flight_closed_form(x64):
    """Constant force, no damping, no spin: v_n = v0 + a n dt, com_n = com0 + dt Σ v_k."""
    hull = make_hull()
    ap = make_ap(0, 0.0)
    b0 = struct.to_arrays(
        BodyState(
            position=np.zeros(3),
            rotation=np.array([1.0, 0, 0, 0]),
            velocity=np.array([1.0, 2.0, 0.0]),
            angular_velocity=np.zeros(3),
        )
    )
    f = jnp.asarray([0.0, -800.0 * 9.81, 400.0])
    traj = rollout(hull, ap, b0, f, jnp.zeros(3), steps=50)
    n = np.arange(1, 51)[:, None]
    a = np.asarray(f) / 800.0
    v = np.array([1.0, 2.0, 0.0]) + a * n * DT
    com = np.asarray(hull.center_of_mass) + DT * (
        np.array([1.0, 2.0, 0.0]) * n + a * DT * n * (n + 1) / 2
    )
    np.testing.assert_allclose(np.asarray(traj.velocity), v, atol=1e-12)
    np.testing.assert_allclose(
        np.asarray(traj.position) + np.asarray(hull.center_of_mass), com, atol=1e-11
    )


def test_fleet_vmap_mixed_modes_no_recompile(rng):
    hull = make_hull()
    n = 4
    aps = struct.to_arrays(
        A.ApplierParams(
            damping_mode=np.array([0, 1, 0, 1]),
            damping_epsilon=np.array([0.0, 0.5, 0.5, 2.0]),
            apply_position=np.ones((n, 3), bool),
            apply_rotation=np.ones((n, 3), bool),
        )
    )
    bodies = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *[body0(rng) for _ in range(n)])
    traces = []

    @jax.jit
    def step(aps, bodies, f):
        traces.append(1)
        return jax.vmap(A.integrate, (None, 0, 0, 0, None, None))(
            hull, aps, bodies, f, jnp.zeros(3), DT
        )

    f = jnp.ones((n, 3))
    out = step(aps, bodies, f)
    for i in range(n):
        api = jax.tree_util.tree_map(lambda x, i=i: x[i], aps)
        bi = jax.tree_util.tree_map(lambda x, i=i: x[i], bodies)
        oi = A.integrate(hull, api, bi, f[i], jnp.zeros(3), DT)
        np.testing.assert_allclose(np.asarray(out.velocity[i]), np.asarray(oi.velocity), rtol=1e-6)
    step(aps.replace(damping_epsilon=aps.damping_epsilon * 2), bodies, f + 1)
    assert len(traces) == 1


# ----------------------------------------------------------------------------- commands


def test_commands_none_is_identity(rng):
    hull = make_hull()
    b = body0(rng, jnp.float32)
    out = A.apply_commands(hull, b, A.Commands.none(jnp.float32))
    for x, y in zip(jax.tree_util.tree_leaves(out), jax.tree_util.tree_leaves(b), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


@pytest.mark.parametrize("reset", [False, True])
def test_teleport(rng, reset):
    hull = make_hull()
    b = body0(rng, jnp.float32)
    rot = np.array([2.0, 0.0, 2.0, 0.0])  # not unit: renormalised
    cmd = A.Commands.none(jnp.float32).with_teleport([5.0, 1.0, -3.0], rot, reset)
    out = jax.jit(A.apply_commands)(hull, b, cmd)
    np.testing.assert_allclose(np.asarray(out.position), [5.0, 1.0, -3.0])
    np.testing.assert_allclose(np.asarray(out.rotation), rot / np.linalg.norm(rot), rtol=1e-6)
    if reset:
        assert np.all(np.asarray(out.velocity) == 0) and np.all(
            np.asarray(out.angular_velocity) == 0
        )
    else:
        np.testing.assert_array_equal(np.asarray(out.velocity), np.asarray(b.velocity))
        np.testing.assert_array_equal(
            np.asarray(out.angular_velocity), np.asarray(b.angular_velocity)
        )


def test_reset_momentum_without_teleport_does_nothing(rng):
    hull = make_hull()
    b = body0(rng, jnp.float32)
    cmd = A.Commands.none(jnp.float32).replace(reset_momentum=jnp.asarray(True))
    out = A.apply_commands(hull, b, cmd)
    # the whole body, not only the velocity: momentum is angular too, and the pose stays
    for x, y in zip(jax.tree_util.tree_leaves(out), jax.tree_util.tree_leaves(b), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_add_impulse_is_a_velocity_change_not_masked(rng):
    hull = make_hull()
    b = body0(rng, jnp.float32)
    dv = np.array([0.0, 3.0, -1.0], np.float32)
    cmd = A.Commands.none(jnp.float32).with_impulse(dv).with_impulse(dv)
    out = A.apply_commands(hull, b, cmd)
    np.testing.assert_allclose(np.asarray(out.velocity), np.asarray(b.velocity) + 2 * dv, rtol=1e-6)
    # teleport with reset, then impulse: the impulse survives the reset
    cmd2 = A.Commands.none(jnp.float32).with_teleport([0, 0, 0], [1, 0, 0, 0], True)
    out2 = A.apply_commands(hull, b, cmd2.with_impulse(dv))
    np.testing.assert_allclose(np.asarray(out2.velocity), dv)
    # integrate with a y-masked applier: the impulse is in the command's result (not masked), the
    # next integration step then zeroes the masked axis, as SPEC §7 says
    ap = make_ap(0, 0.0, (True, False, True))
    nxt = A.integrate(hull, struct.to_arrays(ap, jnp.float32), out2, jnp.zeros(3), jnp.zeros(3), DT)
    assert float(nxt.velocity[1]) == 0.0 and float(nxt.velocity[2]) == pytest.approx(-1.0)


def test_commands_vmap_per_boat():
    hull = make_hull()
    n = 3
    bodies = BodyState(
        position=jnp.zeros((n, 3)),
        rotation=wm.quat_identity((n,)),
        velocity=jnp.ones((n, 3)),
        angular_velocity=jnp.ones((n, 3)),
    )
    none = A.Commands.none()
    cmds = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (n,) + x.shape), none)
    cmds = cmds.replace(
        teleport=jnp.array([False, True, True]),
        reset_momentum=jnp.array([True, False, True]),
        teleport_position=jnp.full((n, 3), 7.0),
    )
    out = jax.vmap(A.apply_commands, (None, 0, 0))(hull, bodies, cmds)
    np.testing.assert_allclose(np.asarray(out.position[:, 0]), [0.0, 7.0, 7.0])
    np.testing.assert_allclose(np.asarray(out.velocity[:, 0]), [1.0, 1.0, 0.0])


# ----------------------------------------------------------------------------- interpolation


def test_interpolate(x64):
    q0 = wm.quat_from_yaw(jnp.asarray(0.0))
    q1 = wm.quat_from_yaw(jnp.asarray(1.2))
    prev = BodyState(
        position=jnp.asarray([0.0, 1.0, 2.0]),
        rotation=q0,
        velocity=jnp.zeros(3),
        angular_velocity=jnp.zeros(3),
    )
    cur = BodyState(
        position=jnp.asarray([2.0, 3.0, -2.0]),
        rotation=q1,
        velocity=jnp.ones(3),
        angular_velocity=jnp.asarray([0.0, 2.0, 0.0]),
    )
    for a in (0.0, 0.25, 0.5, 1.0):
        out = A.interpolate(prev, cur, a)
        np.testing.assert_allclose(
            np.asarray(out.position),
            np.array([0.0, 1.0, 2.0]) * (1 - a) + np.array([2.0, 3.0, -2.0]) * a,
            atol=1e-12,
        )
        np.testing.assert_allclose(
            np.asarray(out.rotation), np.asarray(wm.quat_from_yaw(jnp.asarray(1.2 * a))), atol=1e-12
        )
        np.testing.assert_allclose(np.asarray(out.velocity), np.full(3, a), atol=1e-12)
    # the shorter arc: q and −q are the same rotation
    out = A.interpolate(prev, cur.replace(rotation=-q1), 0.5)
    np.testing.assert_allclose(
        np.abs(np.asarray(out.rotation)),
        np.abs(np.asarray(wm.quat_from_yaw(jnp.asarray(0.6)))),
        atol=1e-12,
    )

"""Gradient-safe primitives (STYLE 10): values and gradients at zero and at the boundaries,
under vmap with one zero row; quaternion algebra against float64 NumPy."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from wavejax import math as wm


def test_safe_norm_vmap_zero_row_finite_gradients():
    x = jnp.asarray([[3.0, 4.0, 0.0], [0.0, 0.0, 0.0], [1.0, -2.0, 2.0]])
    n = jax.vmap(wm.safe_norm)(x)
    np.testing.assert_allclose(n, [5.0, 0.0, 3.0], rtol=1e-6)
    g = jax.grad(lambda v: jnp.sum(jax.vmap(wm.safe_norm)(v)))(x)
    assert np.all(np.isfinite(g))
    np.testing.assert_allclose(g[0], [0.6, 0.8, 0.0], rtol=1e-6)
    np.testing.assert_array_equal(g[1], [0.0, 0.0, 0.0])
    gn = jax.grad(lambda v: jnp.sum(wm.safe_normalize(v, fallback=jnp.asarray([0.0, 0, 1]))))(x)
    assert np.all(np.isfinite(gn))
    np.testing.assert_allclose(
        wm.safe_normalize(x[1:2], fallback=jnp.asarray([0.0, 0, 1])), [[0.0, 0.0, 1.0]]
    )


def test_safe_div_pow_acos_edges():
    assert float(wm.safe_div(1.0, 0.0, 7.0)) == 7.0
    assert np.isfinite(jax.grad(lambda b: wm.safe_div(1.0, b))(0.0))
    assert float(wm.safe_pow(0.0, 1.5)) == 0.0 and float(wm.safe_pow(0.0, 0.0)) == 1.0
    assert np.isfinite(jax.grad(lambda x: wm.safe_pow(x, 1.5))(0.0))
    np.testing.assert_allclose(float(wm.safe_pow(4.0, 1.5)), 8.0, rtol=1e-6)
    assert np.all(np.isfinite(jax.vmap(jax.grad(wm.safe_acos))(jnp.asarray([-1.0, 1.0, 0.3]))))
    # smoothstep: 0 below, 1 above, 3u²-2u³ between; a zero-width step is a Heaviside.
    np.testing.assert_allclose(
        wm.smoothstep(1.0, 3.0, jnp.asarray([0.0, 2.0, 4.0, 1.5])),
        [0.0, 0.5, 1.0, 3 * 0.25**2 - 2 * 0.25**3],
        rtol=1e-6,
    )
    assert float(wm.smoothstep(1.0, 1.0, 1.0)) == 1.0 and float(wm.smoothstep(1.0, 1.0, 0.5)) == 0.0


def _np_qmul(a, b):
    aw, av = a[0], a[1:]
    bw, bv = b[0], b[1:]
    return np.concatenate([[aw * bw - av @ bv], aw * bv + bw * av + np.cross(av, bv)])


def test_quaternions_against_numpy(x64, rng):
    for _ in range(20):
        a = rng.normal(size=4)
        a /= np.linalg.norm(a)
        b = rng.normal(size=4)
        b /= np.linalg.norm(b)
        v = rng.normal(size=3)
        np.testing.assert_allclose(
            wm.quat_mul(jnp.asarray(a), jnp.asarray(b)), _np_qmul(a, b), atol=1e-12
        )
        qv = _np_qmul(_np_qmul(a, np.concatenate([[0.0], v])), a * [1, -1, -1, -1])[1:]
        np.testing.assert_allclose(wm.rotate(jnp.asarray(a), jnp.asarray(v)), qv, atol=1e-12)
        m = np.asarray(wm.quat_to_matrix(jnp.asarray(a)))
        np.testing.assert_allclose(m @ v, qv, atol=1e-12)
        q2 = np.asarray(wm.quat_from_matrix(jnp.asarray(m)))
        assert min(np.abs(q2 - a).max(), np.abs(q2 + a).max()) < 1e-9
        sw, tw = wm.swing_twist(jnp.asarray(a), jnp.asarray([0.0, 1.0, 0.0]))
        np.testing.assert_allclose(wm.quat_mul(sw, tw), a, atol=1e-12)
        assert abs(float(tw[1])) < 1e-12 and abs(float(tw[3])) < 1e-12
    # Yaw ψ maps +Z to (sin ψ, 0, cos ψ); exp of a rotation vector at and near 0.
    psi = 0.7
    np.testing.assert_allclose(
        wm.forward(wm.quat_from_yaw(psi)), [np.sin(psi), 0, np.cos(psi)], atol=1e-12
    )
    np.testing.assert_allclose(wm.quat_from_rotvec(jnp.zeros(3)), [1, 0, 0, 0])
    r = jnp.asarray([0.3, -0.2, 0.5])
    th = float(np.linalg.norm(r))
    want = np.concatenate([[np.cos(th / 2)], np.sin(th / 2) * np.asarray(r) / th])
    np.testing.assert_allclose(wm.quat_from_rotvec(r), want, atol=1e-12)
    assert np.all(np.isfinite(jax.jacfwd(wm.quat_from_rotvec)(jnp.zeros(3))))
    # heading of a vertical boat falls back to +Z.
    up = wm.quat_from_axis_angle(jnp.asarray([1.0, 0, 0]), -np.pi / 2)
    np.testing.assert_allclose(wm.heading(up), [0, 0, 1], atol=1e-9)


def _np_slerp(q0, q1, t):
    d = float(q0 @ q1)
    if d < 0:
        q1, d = -q1, -d
    th = np.arccos(min(d, 1.0))
    out = (np.sin((1 - t) * th) * q0 + np.sin(t * th) * q1) / np.sin(th)
    return out / np.linalg.norm(out)


def test_fast_atan2_wrap_and_slerp_in_float32(rng):
    """The vectorisable float32 atan2 (and the acos and slerp built on it) against float64
    NumPy: random points over 12 decades, the axes, the origin, and finite gradients at 0."""
    n = 50_000
    y = np.concatenate(
        [
            rng.normal(size=n) * 10.0 ** rng.uniform(-6, 6, n),
            [0, 0, 0, 1, -1, 1, -1, 0, 1e-30, -1e-30, 3],
        ]
    ).astype(np.float32)
    x = np.concatenate(
        [rng.normal(size=n) * 10.0 ** rng.uniform(-6, 6, n), [0, 1, -1, 0, 0, 1, -1, -1, 1, -1, 3]]
    ).astype(np.float32)
    got = np.asarray(jax.jit(wm.atan2)(y, x))
    assert got.dtype == np.float32
    ref = np.arctan2(y.astype(np.float64), x.astype(np.float64))
    assert np.max(np.abs(got - ref)) < 3e-7
    g = jax.grad(lambda a, b: wm.atan2(a, b), argnums=(0, 1))
    np.testing.assert_array_equal(np.asarray(g(0.0, 0.0)), [0.0, 0.0])
    np.testing.assert_allclose(np.asarray(g(1.0, 2.0)), [0.4, -0.2], rtol=1e-5)
    # acos through atan2 stays within float32 rounding of the clamped value.
    c = np.linspace(-1, 1, 20001).astype(np.float32)
    ref_c = np.arccos(np.clip(c.astype(np.float64), -1 + 1e-7, 1 - 1e-7))
    assert np.max(np.abs(np.asarray(wm.safe_acos(c)) - ref_c)) < 5e-5
    assert np.max(np.abs(np.asarray(wm.safe_acos(c))[500:-500] - ref_c[500:-500])) < 1e-6
    # wrap_angle lands in [-π, π] and agrees with atan2(sin, cos).
    a = rng.uniform(-7, 7, 1000)
    w = np.asarray(wm.wrap_angle(jnp.asarray(a, jnp.float32)))
    assert np.all(np.abs(w) <= np.pi + 1e-6)
    np.testing.assert_allclose(np.cos(w), np.cos(a), atol=2e-6)
    np.testing.assert_allclose(np.sin(w), np.sin(a), atol=2e-6)
    # slerp (two trigonometric calls) against the three-sine formula in float64.
    for _ in range(50):
        q0, q1 = rng.normal(size=4), rng.normal(size=4)
        q0, q1 = q0 / np.linalg.norm(q0), q1 / np.linalg.norm(q1)
        t = float(rng.uniform())
        got = np.asarray(wm.slerp(jnp.asarray(q0, jnp.float32), jnp.asarray(q1, jnp.float32), t))
        np.testing.assert_allclose(got, _np_slerp(q0, q1, t), atol=2e-6)


def test_swing_about_up_is_the_swing_of_swing_twist(x64, rng):
    up = jnp.asarray([0.0, 1.0, 0.0])
    for _ in range(20):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        sw, _ = wm.swing_twist(jnp.asarray(q), up)
        got = np.asarray(wm.swing_about_up(jnp.asarray(q)))
        np.testing.assert_allclose(got, np.asarray(sw), atol=1e-12)
        assert got[2] == 0.0
    # A 180° swing (w = y = 0): the twist is the identity, the swing q itself.
    q = np.asarray([0.0, 0.6, 0.0, 0.8])
    np.testing.assert_allclose(np.asarray(wm.swing_about_up(jnp.asarray(q))), q)


def test_twist_yaw_rebuilds_the_rotation(x64):
    """``swing_about_up(q) ⊗ quat_from_yaw(twist_yaw(q)) = ±q``, and upright the twist is the
    yaw (``yaw_of``); on a tilted rotation the heading angle is not the twist."""
    rng = np.random.default_rng(7)
    q = rng.normal(size=(500, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    psi = np.asarray(wm.twist_yaw(jnp.asarray(q)))
    back = np.asarray(wm.quat_mul(wm.swing_about_up(jnp.asarray(q)), wm.quat_from_yaw(psi)))
    sign = np.sign(np.sum(back * q, axis=1, keepdims=True))
    np.testing.assert_allclose(back * sign, q, atol=1e-12)
    np.testing.assert_allclose(
        psi,
        2 * np.arctan2(q[:, 2], q[:, 0])
        - 2 * np.pi * np.round(np.arctan2(q[:, 2], q[:, 0]) / np.pi),
        atol=1e-12,
    )
    yaws = rng.uniform(-3.1, 3.1, 50)
    np.testing.assert_allclose(np.asarray(wm.twist_yaw(wm.quat_from_yaw(yaws))), yaws, atol=1e-12)
    np.testing.assert_allclose(np.asarray(wm.yaw_of(wm.quat_from_yaw(yaws))), yaws, atol=1e-12)
    tilted = wm.quat_mul(
        wm.quat_from_axis_angle(jnp.asarray([1.0, 0, 1.0]) / np.sqrt(2), np.radians(20.0)),
        wm.quat_from_yaw(0.0),
    )
    assert abs(float(wm.twist_yaw(tilted))) < 1e-12 < abs(float(wm.yaw_of(tilted)))


@pytest.mark.parametrize("yaw", [10.0, 30.0, 135.0])  # not 0: its heading is the fallback's
def test_heading_of_a_vertical_boat_is_forward_in_float32(yaw):
    # pitched to vertical, float32's forward keeps a ~1e-7 horizontal residue in some direction
    q = wm.quat_from_euler_deg(jnp.float32(-90.0), jnp.float32(yaw), jnp.float32(0.0))
    assert q.dtype == jnp.float32
    np.testing.assert_array_equal(np.asarray(wm.heading(q)), [0.0, 0.0, 1.0])
    # 1e-3 rad short of vertical the heading is the boat's own
    q = wm.quat_from_euler_deg(
        jnp.float32(-90.0 + np.degrees(1e-3)), jnp.float32(yaw), jnp.float32(0.0)
    )
    want = [np.sin(np.radians(yaw)), 0.0, np.cos(np.radians(yaw))]
    # the ~1e-7 residue against a 1e-3 horizontal part: ~1e-4 of the direction
    np.testing.assert_allclose(np.asarray(wm.heading(q)), want, atol=3e-4)


@pytest.mark.parametrize("shape", [(), (5,), (2, 3)])
def test_stack_last_equals_jnp_stack(shape):
    rng = np.random.default_rng(3)
    parts = [jnp.asarray(rng.normal(size=shape), jnp.float32) for _ in range(4)]
    np.testing.assert_array_equal(wm.stack_last(parts), jnp.stack(parts, axis=-1))
    np.testing.assert_array_equal(jax.jit(wm.stack_last)(parts), jnp.stack(parts, axis=-1))
    # the derivative is the stack's
    f = lambda *p: jnp.sum(wm.stack_last(p) * jnp.arange(1.0, 5.0))  # noqa: E731
    grads = jax.grad(f, argnums=(0, 1, 2, 3))(*parts)
    for i, g in enumerate(grads):
        np.testing.assert_array_equal(g, np.full(shape, i + 1.0, np.float32))

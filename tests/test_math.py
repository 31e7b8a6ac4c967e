"""Gradient-safe primitives (STYLE 10): values and gradients at zero and at the boundaries,
under vmap with one zero row; quaternion algebra against float64 NumPy."""

import jax
import jax.numpy as jnp
import numpy as np

from wavejax import math as wm


def test_safe_norm_vmap_zero_row_finite_gradients():
    x = jnp.asarray([[3.0, 4.0, 0.0], [0.0, 0.0, 0.0], [1.0, -2.0, 2.0]])
    n = jax.vmap(wm.safe_norm)(x)
    np.testing.assert_allclose(n, [5.0, 0.0, 3.0], rtol=1e-6)
    g = jax.grad(lambda v: jnp.sum(jax.vmap(wm.safe_norm)(v)))(x)
    assert np.all(np.isfinite(g))
    np.testing.assert_allclose(g[0], [0.6, 0.8, 0.0], rtol=1e-6)
    np.testing.assert_array_equal(g[1], [0.0, 0.0, 0.0])
    gn = jax.grad(lambda v: jnp.sum(wm.safe_normalize(v, fallback=jnp.asarray([0., 0, 1]))))(x)
    assert np.all(np.isfinite(gn))
    np.testing.assert_allclose(wm.safe_normalize(x[1:2], fallback=jnp.asarray([0., 0, 1])),
                               [[0.0, 0.0, 1.0]])


def test_safe_div_pow_acos_edges():
    assert float(wm.safe_div(1.0, 0.0, 7.0)) == 7.0
    assert np.isfinite(jax.grad(lambda b: wm.safe_div(1.0, b))(0.0))
    assert float(wm.safe_pow(0.0, 1.5)) == 0.0 and float(wm.safe_pow(0.0, 0.0)) == 1.0
    assert np.isfinite(jax.grad(lambda x: wm.safe_pow(x, 1.5))(0.0))
    np.testing.assert_allclose(float(wm.safe_pow(4.0, 1.5)), 8.0, rtol=1e-6)
    assert np.all(np.isfinite(jax.vmap(jax.grad(wm.safe_acos))(jnp.asarray([-1.0, 1.0, 0.3]))))
    # smoothstep: 0 below, 1 above, 3u²-2u³ between; a zero-width step is a Heaviside.
    np.testing.assert_allclose(wm.smoothstep(1.0, 3.0, jnp.asarray([0.0, 2.0, 4.0, 1.5])),
                               [0.0, 0.5, 1.0, 3 * 0.25**2 - 2 * 0.25**3], rtol=1e-6)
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
        np.testing.assert_allclose(wm.quat_mul(jnp.asarray(a), jnp.asarray(b)), _np_qmul(a, b),
                                   atol=1e-12)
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
    np.testing.assert_allclose(wm.forward(wm.quat_from_yaw(psi)), [np.sin(psi), 0, np.cos(psi)],
                               atol=1e-12)
    np.testing.assert_allclose(wm.quat_from_rotvec(jnp.zeros(3)), [1, 0, 0, 0])
    r = jnp.asarray([0.3, -0.2, 0.5])
    th = float(np.linalg.norm(r))
    np.testing.assert_allclose(wm.quat_from_rotvec(r),
                               np.concatenate([[np.cos(th / 2)], np.sin(th / 2) * np.asarray(r) / th]),
                               atol=1e-12)
    assert np.all(np.isfinite(jax.jacfwd(wm.quat_from_rotvec)(jnp.zeros(3))))
    # heading of a vertical boat falls back to +Z.
    up = wm.quat_from_axis_angle(jnp.asarray([1.0, 0, 0]), -np.pi / 2)
    np.testing.assert_allclose(wm.heading(up), [0, 0, 1], atol=1e-9)

"""Unity AnimationCurve (SPEC §2) against a float64 NumPy reference written here from SPEC."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from wavejax import curves

# ----------------------------------------------------------------------------- the reference


def ref_eval(keys: np.ndarray, x: float) -> float:
    """SPEC §2 in plain float64 Python: Hermite between keys, clamped outside, a zero-length
    segment gives its right key, an infinite tangent holds the left key."""
    t, v, tin, tout = (keys[:, j].astype(np.float64) for j in range(4))
    if x < t[0]:
        return float(v[0])
    if x >= t[-1]:
        return float(v[-1])
    # The last segment whose left key is at or before x.
    i = max(j for j in range(len(t) - 1) if t[j] <= x)
    t0, t1, v0, v1, m0, m1 = t[i], t[i + 1], v[i], v[i + 1], tout[i], tin[i + 1]
    dt = t1 - t0
    if dt <= 0:
        return float(v1)
    if math.isinf(m0) or math.isinf(m1):
        return float(v0)
    u = (x - t0) / dt
    return float(
        (2 * u**3 - 3 * u**2 + 1) * v0
        + (u**3 - 2 * u**2 + u) * dt * m0
        + (-2 * u**3 + 3 * u**2) * v1
        + (u**3 - u**2) * dt * m1
    )


def random_keys(rng, n: int) -> np.ndarray:
    t = np.sort(rng.uniform(-2.0, 3.0, n))
    return np.stack([t, rng.normal(size=n), rng.normal(size=n) * 2, rng.normal(size=n) * 2], -1)


def ev(curve, x):
    return np.asarray(curves.evaluate(curves.Curve(keys=jnp.asarray(curve.keys)), jnp.asarray(x)))


# ----------------------------------------------------------------------------- evaluation


def test_matches_reference_at_random_points(x64, rng):
    # Hermite segments, clamping at both ends, every K from 1 to 6, float64: rounding only.
    for n in range(1, 7):
        for _ in range(4):
            keys = random_keys(rng, n)
            x = rng.uniform(-3.5, 4.5, 300)
            got = ev(curves.Curve(keys=keys), x)
            want = np.array([ref_eval(keys, xi) for xi in x])
            np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)


def test_at_the_keys_and_outside(x64):
    keys = np.array([[0.0, 1.0, 0.0, 5.0], [1.0, -2.0, 3.0, 0.0], [2.5, 4.0, 0.0, 0.0]])
    c = curves.Curve(keys=keys)
    np.testing.assert_array_equal(ev(c, [-10.0, 0.0, 1.0, 2.5, 99.0]), [1.0, 1.0, -2.0, 4.0, 4.0])


def test_padding_is_inert(x64, rng):
    keys = random_keys(rng, 4)
    x = np.concatenate([rng.uniform(-3, 4, 500), keys[:, 0]])
    base = ev(curves.Curve(keys=keys), x)
    for k in (5, 8, 16):
        padded = curves.pad(curves.Curve(keys=keys), k)
        assert padded.keys.shape == (k, 4)
        np.testing.assert_array_equal(ev(padded, x), base)
    with pytest.raises(ValueError):
        curves.pad(curves.Curve(keys=keys), 3)


def test_zero_length_segment_returns_right_key(x64):
    # A jump at t = 1: keys (1, 5) and (1, -3) share a time.
    keys = np.array(
        [[0.0, 0.0, 5.0, 5.0], [1.0, 5.0, 5.0, 0.0], [1.0, -3.0, 0.0, 1.0], [2.0, -2.0, 1.0, 1.0]]
    )
    c = curves.Curve(keys=keys)
    got = ev(c, [0.5, 1.0 - 1e-12, 1.0, 1.5])
    np.testing.assert_allclose(
        got, [ref_eval(keys, x) for x in (0.5, 1.0 - 1e-12, 1.0, 1.5)], atol=1e-12
    )
    assert got[2] == -3.0  # at the jump: the right key
    # A zero-length first segment: at its time, the right key too.
    keys0 = np.array([[0.0, 7.0, 0.0, 0.0], [0.0, 2.0, 0.0, 0.0], [1.0, 3.0, 0.0, 0.0]])
    assert ev(curves.Curve(keys=keys0), 0.0) == 2.0
    assert ev(curves.Curve(keys=keys0), -1.0) == 7.0  # before it: clamped to the first key


def test_infinite_tangent_holds_left_value(x64):
    for m0, m1 in ((np.inf, 0.0), (0.0, -np.inf), (np.inf, np.inf)):
        keys = np.array([[0.0, 1.0, 0.0, m0], [2.0, 4.0, m1, 0.0], [3.0, 0.0, 0.0, 0.0]])
        x = np.array([0.0, 0.3, 1.0, 1.999, 2.0, 2.5])
        got = ev(curves.Curve(keys=keys), x)
        np.testing.assert_allclose(got, [ref_eval(keys, xi) for xi in x], atol=1e-12)
        np.testing.assert_array_equal(got[:4], 1.0)
        assert got[4] == 4.0
        assert np.all(np.isfinite(got))


def test_vectorised_and_vmapped(x64, rng):
    keys = random_keys(rng, 5)
    c = curves.Curve(keys=jnp.asarray(keys))
    x = rng.uniform(-3, 4, (3, 4, 5))
    got = np.asarray(curves.evaluate(c, x))
    assert got.shape == (3, 4, 5)
    np.testing.assert_allclose(got, np.vectorize(lambda xi: ref_eval(keys, xi))(x), atol=1e-12)
    # A batch of curves: vmap over the keys (evaluate takes one curve and says so otherwise).
    batch = np.stack([random_keys(rng, 5) for _ in range(6)])
    out = jax.vmap(lambda k, xx: curves.evaluate(curves.Curve(keys=k), xx))(
        batch, x[0, 0, :1].repeat(6)
    )
    np.testing.assert_allclose(out, [ref_eval(b, x[0, 0, 0]) for b in batch], atol=1e-12)
    with pytest.raises(ValueError, match="vmap"):
        curves.evaluate(curves.Curve(keys=jnp.asarray(batch)), 0.5)


def test_float32_and_jit(rng):
    keys = random_keys(rng, 6)
    x = rng.uniform(-3, 4, 1000).astype(np.float32)
    c = curves.Curve(keys=jnp.asarray(keys, jnp.float32))
    got = np.asarray(jax.jit(curves.evaluate)(c, x))
    assert got.dtype == np.float32
    want = [ref_eval(np.asarray(c.keys, np.float64), float(xi)) for xi in x]
    # float32: the Hermite basis at u ~ 1 with |v|, |m| ~ 3 rounds to a few 1e-7.
    np.testing.assert_allclose(got, want, rtol=0, atol=5e-6)


# ----------------------------------------------------------------------------- gradients


def test_gradients_match_central_differences(x64, rng):
    keys = random_keys(rng, 5)
    xs = jnp.asarray(rng.uniform(keys[0, 0], keys[-1, 0], 7))

    def f(vals, tin, tout):
        k = jnp.stack([jnp.asarray(keys[:, 0]), vals, tin, tout], -1)
        return jnp.sum(jnp.sin(3.0 * curves.evaluate(curves.Curve(keys=k), xs)))

    args = [jnp.asarray(keys[:, j]) for j in (1, 2, 3)]
    grads = jax.grad(f, argnums=(0, 1, 2))(*args)
    h = 1e-6
    for a, g in enumerate(grads):
        assert np.all(np.isfinite(np.asarray(g)))
        for j in range(5):
            up = [x.at[j].add(h) if i == a else x for i, x in enumerate(args)]
            dn = [x.at[j].add(-h) if i == a else x for i, x in enumerate(args)]
            fd = (f(*up) - f(*dn)) / (2 * h)
            # Central differences in float64: truncation ~h² f''' ≈ 1e-11, rounding ~1e-10.
            assert abs(float(g[j]) - float(fd)) < 1e-7, (a, j, float(g[j]), float(fd))


def test_gradients_finite_at_stepped_and_zero_length_keys(x64):
    keys = jnp.asarray(
        [[0.0, 1.0, 0.0, np.inf], [1.0, 2.0, 0.0, 0.0], [1.0, 3.0, 0.0, 0.0], [2.0, 0.0, 1.0, 1.0]]
    )

    def f(k):
        return jnp.sum(curves.evaluate(curves.Curve(keys=k), jnp.asarray([0.5, 1.0, 1.5, 3.0])))

    g = np.asarray(jax.grad(f)(keys))
    assert np.all(np.isfinite(g))
    # The stepped segment holds key 0: its value gets the weight of x = 0.5, nothing else.
    assert g[0, 1] == 1.0


# ------------------------------------------------------------------------- YAML forms and helpers


def test_yaml_number_is_constant(x64):
    c = curves.from_spec(2.5)
    np.testing.assert_array_equal(ev(c, [-5.0, 0.0, 0.3, 100.0]), 2.5)
    assert curves.to_spec(c) == 2.5
    assert curves.from_spec(3).keys.shape == (1, 4)


def test_yaml_pairs_are_exactly_piecewise_linear(x64, rng):
    pts = [[0.0, 1.0], [0.5, 3.0], [0.75, -1.0], [2.0, 0.0]]
    c = curves.from_spec(pts)
    x = rng.uniform(-1, 3, 1000)
    np.testing.assert_allclose(ev(c, x), np.interp(x, *np.asarray(pts).T), rtol=0, atol=1e-12)
    # The same through padding (what a loader does to fit K keys).
    np.testing.assert_allclose(
        ev(curves.pad(c, 8), x), np.interp(x, *np.asarray(pts).T), atol=1e-12
    )
    # A jump (two pairs at one time) stays a jump.
    cj = curves.from_spec([[0.0, 0.0], [1.0, 1.0], [1.0, 5.0], [2.0, 5.0]])
    np.testing.assert_allclose(ev(cj, [0.5, 1.0, 1.5]), [0.5, 5.0, 5.0], atol=1e-12)


def test_yaml_key_maps(x64):
    spec = [
        {"time": 0.0, "value": 0.0, "out": 2.0},
        {"time": 1.0, "value": 1.0, "in": 0.0},
        {"time": 2.0, "value": 3.0, "in": "inf", "out": 0.0},
    ]
    c = curves.from_spec(spec)
    keys = np.array([[0, 0, 0, 2], [1, 1, 0, 0], [2, 3, np.inf, 0]], dtype=float)
    np.testing.assert_array_equal(np.asarray(c.keys), keys)
    x = np.linspace(-0.5, 2.5, 61)
    np.testing.assert_allclose(ev(c, x), [ref_eval(keys, xi) for xi in x], atol=1e-12)
    assert curves.from_spec(curves.to_spec(c)).keys.tolist() == c.keys.tolist()


@pytest.mark.parametrize(
    "bad",
    [
        True,
        "x",
        [],
        [[0, 1], [1]],
        [[1, 0], [0, 1]],
        [{"time": 0}],
        [{"time": 0, "value": 1, "slope": 2}],
        [{"time": 0, "value": float("nan")}],
        float("inf"),
        [[0, 1], {"time": 1, "value": 2}],
    ],
)
def test_yaml_refuses_bad_specs(bad):
    with pytest.raises(ValueError):
        curves.from_spec(bad)


def test_helpers(x64):
    np.testing.assert_allclose(
        ev(curves.linear(1.0, 2.0, 3.0, 6.0), [0.0, 1.0, 2.0, 3.0, 4.0]),
        [2.0, 2.0, 4.0, 6.0, 6.0],
        atol=1e-12,
    )
    u = np.linspace(0, 1, 11)
    # EaseInOut: flat tangents, the smoothstep 3u² − 2u³ between the two keys.
    np.testing.assert_allclose(ev(curves.ease_in_out(), u), 3 * u**2 - 2 * u**3, atol=1e-12)
    np.testing.assert_allclose(ev(curves.ease_in_out(0.0, 2.0, 2.0, 4.0), [1.0]), [3.0])
    assert ev(curves.constant(-1.5), 7.0) == -1.5


def test_linear_with_equal_times_is_unitys_single_key(x64):
    """AnimationCurve.Linear(t, v0, t, v1) is one key (t, v0), not a division by zero."""
    c = curves.linear(2.0, 3.0, 2.0, 9.0)
    np.testing.assert_array_equal(np.asarray(c.keys), [[2.0, 3.0, 0.0, 0.0]])
    np.testing.assert_array_equal(ev(c, [0.0, 2.0, 5.0]), [3.0, 3.0, 3.0])
    # padded to a key capacity, it stays the constant v0
    np.testing.assert_array_equal(ev(curves.pad(c, 4), [0.0, 2.0, 5.0]), [3.0, 3.0, 3.0])


def test_linear_with_reversed_times_is_the_same_line(x64):
    """AnimationCurve keeps its keys sorted: Linear(2, 3, 0, 1) is the line through (0, 1) and
    (2, 3), clamped outside."""
    c = curves.linear(2.0, 3.0, 0.0, 1.0)
    np.testing.assert_array_equal(np.asarray(c.keys)[:, 0], [0.0, 2.0])
    np.testing.assert_allclose(ev(c, [-1.0, 0.5, 1.5, 4.0]), [1.0, 1.5, 2.5, 3.0], atol=1e-12)
    np.testing.assert_allclose(
        ev(c, [0.5, 1.5]), ev(curves.linear(0.0, 1.0, 2.0, 3.0), [0.5, 1.5]), atol=1e-15
    )

"""Force filters (SPEC §6) against float64 NumPy references written from SPEC.

``ref_filters`` here is also the filter reference of ``test_forces.py``.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from wavejax import body as wb
from wavejax import filters as wf
from wavejax import hull as wh
from wavejax import struct

# Tolerance: float64 on both sides, the same formulas in a different order: ~1e-12 relative.
RTOL, ATOL = 1e-10, 1e-9


# ----------------------------------------------------------------------------- NumPy reference


def np_quat_matrix(q):
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def np_smoothstep(a, b, x):
    if b == a:
        return 1.0 if x >= b else 0.0
    u = min(1.0, max(0.0, (x - a) / (b - a)))
    return u * u * (3 - 2 * u)


def ref_capsizing(force, torque, b, h, fl):
    R = np_quat_matrix(b["rotation"])
    up = R @ [0, 1, 0]
    tilt = np.arccos(np.clip(up[1], -1, 1))
    e = np_smoothstep(fl["capsizing_min_angle"], fl["capsizing_max_angle"], tilt)
    c = np.cross(up, [0, 1, 0])
    n = np.linalg.norm(c)
    if n > 0:
        axis = c / n
    elif up[1] < 0:
        axis = R @ [0, 0, 1]
    else:
        axis = np.zeros(3)
    M = h["mass"] if h["scale_forces_with_mass"] else 1.0
    tau = (
        axis
        * (
            fl["capsizing_spring"] * tilt
            - fl["capsizing_damper"] * np.dot(b["angular_velocity"], axis)
        )
        * e
        * M
    )
    return force, torque + tau


def ref_clamp(force, torque, b, h, fl):
    def cl(v, m):
        n = np.linalg.norm(v)
        return v * (m / n) if n > m else v

    return cl(force, fl["max_force"]), cl(torque, fl["max_torque"])


def ref_scale(force, torque, b, h, fl):
    return force * fl["force_scale"], torque * fl["torque_scale"]


def ref_vertical(force, torque, b, h, fl):
    y = (b["position"] + np_quat_matrix(b["rotation"]) @ h["center_of_mass"])[1]
    vy = b["velocity"][1]
    f = force.copy()
    M = h["mass"] if h["scale_forces_with_mass"] else 1.0
    if y > fl["vertical_max_y"]:
        f[1] += (
            -fl["vertical_spring"] * (y - fl["vertical_max_y"]) - fl["vertical_damping"] * vy
        ) * M
    elif y < fl["vertical_min_y"]:
        f[1] += (
            fl["vertical_spring"] * (fl["vertical_min_y"] - y) - fl["vertical_damping"] * vy
        ) * M
    return f, torque


REF = {0: ref_capsizing, 1: ref_clamp, 2: ref_scale, 3: ref_vertical}


def ref_filters(force, torque, b, h, fl):
    """Run boat ``fl["filter_order"]`` in order (dicts of float64 NumPy values, one boat)."""
    for code in fl["filter_order"]:
        if code >= 0:
            force, torque = REF[int(code)](force, torque, b, h, fl)
    return force, torque


# ----------------------------------------------------------------------------- helpers


def _random_quat(rng, max_angle):
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    ang = rng.uniform(0, max_angle)
    return np.concatenate([[np.cos(ang / 2)], np.sin(ang / 2) * axis])


def random_case(rng, n):
    """n boats: bodies, hulls and filter params (stacked dicts of NumPy arrays)."""
    quats = [_random_quat(rng, np.pi) for _ in range(n)]
    if n >= 2:
        quats[0] = np.array([0.0, 1.0, 0.0, 0.0])  # exactly upside down
        quats[1] = np.array([1.0, 0.0, 0.0, 0.0])  # exactly upright
    body = {
        "position": rng.uniform(-5, 5, (n, 3)),
        "rotation": np.stack(quats),
        "velocity": rng.normal(0, 2, (n, 3)),
        "angular_velocity": rng.normal(0, 1, (n, 3)),
    }
    hull = {
        "mass": rng.uniform(100, 2000, n),
        "center_of_mass": rng.uniform(-0.3, 0.3, (n, 3)),
        "scale_forces_with_mass": rng.uniform(size=n) < 0.5,
    }
    lo = np.radians(rng.uniform(5, 40, n))
    filt = {
        "capsizing_min_angle": lo,
        "capsizing_max_angle": lo + np.radians(rng.uniform(0, 60, n)),
        "capsizing_spring": rng.uniform(0, 20, n),
        "capsizing_damper": rng.uniform(0, 5, n),
        "max_force": rng.uniform(1, 30, n),
        "max_torque": rng.uniform(1, 30, n),
        "force_scale": rng.uniform(0.2, 2, n),
        "torque_scale": rng.uniform(0.2, 2, n),
        "vertical_min_y": rng.uniform(-4, 0, n),
        "vertical_max_y": rng.uniform(0, 4, n),
        "vertical_spring": rng.uniform(0, 30, n),
        "vertical_damping": rng.uniform(0, 5, n),
    }
    force = rng.normal(0, 20, (n, 3))
    torque = rng.normal(0, 20, (n, 3))
    return body, hull, filt, force, torque


def to_jax(body, hull, filt, force, torque, order):
    n = force.shape[0]
    b = wb.BodyState(**{k: jnp.asarray(v) for k, v in body.items()})
    h = struct.to_arrays(wh.HullParams())
    h = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (n,) + x.shape), h)
    h = h.replace(**{k: jnp.asarray(v) for k, v in hull.items()})
    f = struct.to_arrays(wf.FilterParams())
    f = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (n,) + x.shape), f)
    f = f.replace(
        filter_order=jnp.asarray(order, jnp.int32), **{k: jnp.asarray(v) for k, v in filt.items()}
    )
    z = jnp.zeros((n, 3))
    res = wb.ForceResult(
        force=jnp.asarray(force),
        torque=jnp.asarray(torque),
        submerged_ratio=jnp.zeros(n),
        velocity=z,
        angular_velocity=z,
        wave_push_force=z,
        probe_depth=jnp.zeros((n, 4)),
        probe_submerged=jnp.zeros((n, 4), bool),
    )
    return res, b, h, f


def one(d, i):
    return {k: v[i] for k, v in d.items()}


run = jax.jit(jax.vmap(wf.apply_filters))


# ----------------------------------------------------------------------------- tests


@pytest.mark.parametrize("code", [0, 1, 2, 3])
def test_each_builtin_against_reference(x64, code):
    rng = np.random.default_rng(10 + code)
    n = 64
    body, hull, filt, force, torque = random_case(rng, n)
    order = np.full((n, wf.MAX_FILTERS), -1)
    order[:, 0] = code
    out = run(*to_jax(body, hull, filt, force, torque, order))
    for i in range(n):
        fi = dict(one(filt, i), filter_order=order[i])
        rf, rt = ref_filters(force[i], torque[i], one(body, i), one(hull, i), fi)
        np.testing.assert_allclose(out.force[i], rf, rtol=RTOL, atol=ATOL)
        np.testing.assert_allclose(out.torque[i], rt, rtol=RTOL, atol=ATOL)


def test_mixed_fleet_orders_run_in_order(x64):
    """A fleet mixing filter lists (random orders, repeats, padding) in one vmapped call."""
    rng = np.random.default_rng(3)
    n = 96
    body, hull, filt, force, torque = random_case(rng, n)
    order = rng.integers(-1, 4, (n, wf.MAX_FILTERS))
    order[0] = [-1, -1, -1, -1]
    order[1] = [1, 2, -1, -1]  # clamp then scale ...
    order[2] = [2, 1, -1, -1]  # ... differs from scale then clamp
    out = run(*to_jax(body, hull, filt, force, torque, order))
    np.testing.assert_array_equal(out.force[0], force[0])
    for i in range(n):
        fi = dict(one(filt, i), filter_order=order[i])
        rf, rt = ref_filters(force[i], torque[i], one(body, i), one(hull, i), fi)
        np.testing.assert_allclose(out.force[i], rf, rtol=RTOL, atol=ATOL)
        np.testing.assert_allclose(out.torque[i], rt, rtol=RTOL, atol=ATOL)


def test_capsizing_closed_forms(x64):
    """Rolled by θ about +Z, fully engaged (e = 1): τ = axis (spring θ − damper ω·axis) M with
    the axis −Z, i.e. restoring."""
    th = np.radians(70.0)
    q = np.array([np.cos(th / 2), 0, 0, np.sin(th / 2)])  # roll about +Z: up tips toward −X
    body = {
        "position": np.zeros((1, 3)),
        "rotation": q[None],
        "velocity": np.zeros((1, 3)),
        "angular_velocity": np.array([[0.0, 0.0, 0.5]]),
    }
    hull = {
        "mass": np.array([500.0]),
        "center_of_mass": np.zeros((1, 3)),
        "scale_forces_with_mass": np.array([True]),
    }
    _, _, filt, _, _ = random_case(np.random.default_rng(0), 1)
    filt.update(
        capsizing_min_angle=np.radians([10.0]),
        capsizing_max_angle=np.radians([30.0]),
        capsizing_spring=np.array([4.0]),
        capsizing_damper=np.array([1.0]),
    )
    res, b, h, f = to_jax(body, hull, filt, np.zeros((1, 3)), np.zeros((1, 3)), [[0, -1, -1, -1]])
    out = run(res, b, h, f)
    # up = (−sin θ, cos θ, 0); up × Y = (0, 0, −sin θ) → axis −Z (rolls back); ω·axis = −0.5
    np.testing.assert_allclose(out.torque[0], [0, 0, -(4.0 * th + 0.5) * 500.0], rtol=1e-12)


def test_custom_filter_registration(x64):
    def flip_yaw(result, body, hull, filt):
        return result.replace(
            torque=result.torque * jnp.asarray([1.0, -1.0, 1.0]) + filt.custom_params[0]
        )

    code = wf.register_filter("flip_yaw_test", flip_yaw)
    try:
        assert code >= 4 and wf.filter_code("flip_yaw_test") == code
        assert wf.register_filter("flip_yaw_test", flip_yaw) == code  # re-register keeps code
        order = wf.filter_order(["scale_forces", "flip_yaw_test"])
        np.testing.assert_array_equal(order, [2, code, -1, -1])
        rng = np.random.default_rng(5)
        body, hull, filt, force, torque = random_case(rng, 4)
        res, b, h, f = to_jax(body, hull, filt, force, torque, np.stack([order] * 4))
        f = f.replace(custom_params=jnp.full((4, 4), 0.25))
        out = jax.jit(jax.vmap(wf.apply_filters))(res, b, h, f)
        expect = torque * filt["torque_scale"][:, None] * [1, -1, 1] + 0.25
        np.testing.assert_allclose(out.torque, expect, rtol=1e-12)
        np.testing.assert_allclose(out.force, force * filt["force_scale"][:, None], rtol=1e-12)
    finally:
        wf.unregister_filter("flip_yaw_test")
    with pytest.raises(ValueError):
        wf.register_filter("clamp_forces", flip_yaw)
    with pytest.raises(ValueError):
        wf.filter_code("flip_yaw_test")


def _keel4(result, body, hull, filt):
    """Extended form: τ −= c0 (ω·x̂) x̂ (× M), F.y += c1."""
    m = jnp.where(hull.scale_forces_with_mass, hull.mass, 1.0)
    x = jnp.asarray([1.0, 0.0, 0.0])
    roll = jnp.sum(body.angular_velocity * x)
    return result.replace(
        torque=result.torque - filt.custom_params[0] * roll * x * m,
        force=result.force + jnp.asarray([0.0, 1.0, 0.0]) * filt.custom_params[1],
    )


def _keel3(result, body, params):
    """The same filter in SPEC §6's form ``(result, body, params)``."""
    assert isinstance(params, wf.FilterArgs)
    return _keel4(result, body, params.hull, params.filt)


def test_spec_three_argument_filter_matches_four_argument(x64):
    """SPEC §6's ``fn(result, body, params)`` registers and runs through ``apply_filters`` with
    the very numbers of the equivalent ``fn(result, body, hull, filt)``, and both match NumPy."""
    n = 8
    rng = np.random.default_rng(7)
    body, hull, filt, force, torque = random_case(rng, n)
    cp = np.zeros((n, 4))
    cp[:, 0] = rng.uniform(0.5, 3.0, n)
    cp[:, 1] = rng.uniform(-5.0, 5.0, n)
    c3 = wf.register_filter("keel3_test", _keel3)
    c4 = wf.register_filter("keel4_test", _keel4)
    try:
        assert c3 != c4 and {c3, c4} <= set(wf.registered_filters().values())
        outs = []
        for name in ("keel3_test", "keel4_test"):
            order = np.stack([wf.filter_order(["scale_forces", name, "clamp_forces"])] * n)
            res, b, h, f = to_jax(body, hull, filt, force, torque, order)
            f = f.replace(custom_params=jnp.asarray(cp))
            outs.append(jax.jit(jax.vmap(wf.apply_filters))(res, b, h, f))
        out3, out4 = outs
        leaves3, leaves4 = jax.tree_util.tree_leaves(out3), jax.tree_util.tree_leaves(out4)
        assert len(leaves3) == len(leaves4) == 8
        for a, c in zip(leaves3, leaves4, strict=True):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(c))
        # and the numbers themselves: scale, then the keel term, then clamp (NumPy, float64)
        m = np.where(hull["scale_forces_with_mass"], hull["mass"], 1.0)
        for i in range(n):
            fi = one(filt, i)
            F, T = ref_scale(force[i], torque[i], None, None, fi)
            roll = body["angular_velocity"][i, 0]
            T = T - cp[i, 0] * roll * np.array([1.0, 0, 0]) * m[i]
            F = F + np.array([0.0, cp[i, 1], 0.0])
            F, T = ref_clamp(F, T, None, None, fi)
            np.testing.assert_allclose(out3.force[i], F, rtol=RTOL, atol=ATOL)
            np.testing.assert_allclose(out3.torque[i], T, rtol=RTOL, atol=ATOL)
        # the keel term did act (the comparison is not of two untouched results)
        assert not np.allclose(np.asarray(out3.torque), torque * filt["torque_scale"][:, None])
    finally:
        wf.unregister_filter("keel3_test")
        wf.unregister_filter("keel4_test")


def test_filter_form_from_signature(x64):
    """Parameters with defaults are not counted; 2 or 5 required positionals are refused with a
    message naming the filter and the rule."""

    def spec_with_default(result, body, params, gain=2.0):
        return result.replace(force=result.force * gain + params.filt.custom_params[0])

    def ext_with_default(result, body, hull, filt, gain=2.0):
        return result.replace(force=result.force * gain + filt.custom_params[0])

    def two(result, body):
        return result

    def five(result, body, hull, filt, extra):
        return result

    def kw_only(result, body, params, *, extra):
        return result

    names = ("sig3d_test", "sig4d_test")
    try:
        c3 = wf.register_filter("sig3d_test", spec_with_default)
        c4 = wf.register_filter("sig4d_test", ext_with_default)
        force = np.array([[1.0, -2.0, 3.0]])
        _, hull, filt, _, torque = random_case(np.random.default_rng(2), 1)
        body, _, _, _, _ = random_case(np.random.default_rng(3), 1)
        for code in (c3, c4):
            res, b, h, f = to_jax(body, hull, filt, force, torque, [[code, -1, -1, -1]])
            f = f.replace(custom_params=jnp.asarray([[0.5, 0.0, 0.0, 0.0]]))
            out = jax.jit(jax.vmap(wf.apply_filters))(res, b, h, f)
            np.testing.assert_array_equal(np.asarray(out.force), [[2.5, -3.5, 6.5]])
            np.testing.assert_array_equal(np.asarray(out.torque), torque)
    finally:
        for nm in names:
            wf.unregister_filter(nm)

    for fn, n in ((two, 2), (five, 5)):
        name = f"bad{n}_test"
        try:
            with pytest.raises(ValueError) as ei:
                wf.register_filter(name, fn)
            msg = str(ei.value)
            assert f"filter {name!r} has {n} positional parameters without a default" in msg
            assert "3 positional parameters without a default, (result, body, params)" in msg
            assert "or 4, (result, body, hull, filt)" in msg
            assert name not in wf.registered_filters()  # refused: nothing registered
        finally:
            wf.unregister_filter(name)
    try:
        with pytest.raises(ValueError, match="required keyword-only parameters \\['extra'\\]"):
            wf.register_filter("kw_test", kw_only)
    finally:
        wf.unregister_filter("kw_test")


def test_filter_order_from_config():
    order, faults = wf.filter_order_from_config(["capsizing_prevention", "vertical_range"])
    assert faults == [] and order.tolist() == [0, 3, -1, -1]
    order, faults = wf.filter_order_from_config([1, "clamp_forces"])
    assert faults == [] and order.tolist() == [1, 1, -1, -1]
    _, faults = wf.filter_order_from_config(["nope"])
    assert faults and faults[0][0] == "filters[0]"
    _, faults = wf.filter_order_from_config(["scale_forces"] * 5)
    assert faults and "capacity" in faults[0][1]
    _, faults = wf.filter_order_from_config("scale_forces")
    assert faults and faults[0][0] == "filters"


def test_validate_filter_params():
    f = wf.FilterParams()
    assert wf.validate_filter_params(f) == []
    bad = f.replace(
        capsizing_min_angle=np.radians(50.0),
        capsizing_max_angle=np.radians(40.0),
        vertical_min_y=3.0,
        vertical_max_y=1.0,
        filter_order=(0, 77, -1, -1),
    )
    msgs = wf.validate_filter_params(bad)
    assert any(m.startswith("capsizing_min_angle") and "rule" in m for m in msgs)
    assert any(m.startswith("vertical_min_y") and "rule" in m for m in msgs)
    assert any(m.startswith("filters") and "77" in m for m in msgs)


def test_filters_gradients_finite_at_degenerate_poses():
    """Exactly upright / upside down, zero force: gradients finite (float32)."""
    rng = np.random.default_rng(1)
    body, hull, filt, force, torque = random_case(rng, 4)
    force[2] = 0.0
    torque[3] = 0.0
    order = np.tile([0, 1, 2, 3], (4, 1))
    res, b, h, f = to_jax(body, hull, filt, force, torque, order)
    res, b, h, f = jax.tree_util.tree_map(
        lambda x: x.astype(jnp.float32) if x.dtype == jnp.float64 else x, (res, b, h, f)
    )

    def loss(res, b, f):
        out = jax.vmap(wf.apply_filters)(res, b, h, f)
        return jnp.sum(out.force) + jnp.sum(out.torque)

    grads = jax.grad(loss, argnums=(0, 1, 2), allow_int=True)(res, b, f)
    for g in jax.tree_util.tree_leaves(grads):
        if jnp.issubdtype(g.dtype, jnp.floating):
            assert np.all(np.isfinite(np.asarray(g)))

"""The Gerstner sampler against a float64 NumPy reference written here from SPEC §3 (directional
and radial layers, multipliers, clamping, offset drift, iterations, both normal modes), and the
AnimationCurve against SPEC §2."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from wavejax import curves, waves

G = 9.81


def _np_layers(prof_layers, amp_mult=1.0, wl_mult=1.0, q_mult=1.0, clamp=True):
    wl = np.array([lay["wavelength"] for lay in prof_layers]) * wl_mult
    a = np.array([lay["amplitude"] for lay in prof_layers]) * amp_mult
    q = np.array([lay["steepness"] for lay in prof_layers]) * q_mult
    th = np.radians([lay["direction"] for lay in prof_layers])
    radial = np.array([lay.get("mode", 0) == 1 for lay in prof_layers])
    org = np.array([lay.get("origin", (0.0, 0.0)) for lay in prof_layers], float)
    k = 2 * np.pi / wl
    s = np.sum(q * k * a)
    if clamp and s > 0.95:
        q = q * 0.95 / s
    return dict(
        k=k,
        w=np.sqrt(G * k),
        a=a,
        qa=q * a,
        d=np.stack([np.sin(th), np.cos(th)], -1),
        radial=radial,
        o=org,
    )


def _np_disp(L, p, t):
    x = p.copy()
    y = np.zeros(p.shape[0])
    for i in range(len(L["k"])):
        if L["radial"][i]:
            rel = p - L["o"][i]
            r = np.linalg.norm(rel, axis=-1)
            d = rel / r[:, None]
            ph = L["k"][i] * r - L["w"][i] * t
        else:
            d = np.broadcast_to(L["d"][i], p.shape)
            ph = L["k"][i] * (p @ L["d"][i]) - L["w"][i] * t
        x = x + (L["qa"][i] * np.cos(ph))[:, None] * d
        y = y + L["a"][i] * np.sin(ph)
    return x, y


def _np_height(L, xz, t, iters, offset=(0.0, 0.0)):
    q = xz - np.asarray(offset)
    p = q.copy()
    for _ in range(iters):
        x, _ = _np_disp(L, p, t)
        p = q - (x - p)
    return _np_disp(L, p, t)[1]


LAYERS = [
    {"wavelength": 60.0, "amplitude": 2.0, "steepness": 0.5, "direction": 0.0},
    {"wavelength": 30.0, "amplitude": 1.0, "steepness": 0.7, "direction": 20.0},
    {"wavelength": 8.0, "amplitude": 0.25, "steepness": 0.5, "direction": 90.0},
    {
        "wavelength": 25.0,
        "amplitude": 0.4,
        "steepness": 0.6,
        "direction": 0.0,
        "mode": 1,
        "origin": (300.0, -200.0),
    },
]


def test_height_matches_numpy_reference_every_iteration_count(x64, rng):
    prof = waves.make_profile(
        LAYERS,
        amplitude_multiplier=1.3,
        wavelength_multiplier=0.9,
        steepness_multiplier=1.2,
        position_offset=(3.0, -2.0),
        offset_velocity=(0.5, 0.25),
    )
    lay = waves.effective_layers(prof)
    L = _np_layers(LAYERS, 1.3, 0.9, 1.2)
    xz = rng.uniform(-150, 150, (500, 2))
    t = 2.7
    off = np.array([3.0, -2.0]) + np.array([0.5, 0.25]) * t
    for iters in (0, 1, 3, 6):
        cfg = waves.SamplingConfig(height_iterations=iters)
        h = np.asarray(jax.jit(lambda x, cfg=cfg: waves.height(lay, x, t, cfg))(jnp.asarray(xz)))
        np.testing.assert_allclose(h, _np_height(L, xz, t, iters, off), atol=1e-9)


def test_fd_normal_and_velocity_match_reference(x64, rng):
    prof = waves.make_profile(LAYERS)
    lay = waves.effective_layers(prof)
    L = _np_layers(LAYERS)
    xz = rng.uniform(-80, 80, (200, 2))
    t, dt, d = 1.1, 0.02, 0.5
    cfg = waves.SamplingConfig(height_iterations=3, normal_sample_offset=d)
    s = jax.jit(lambda x: waves.sample(lay, x, t, cfg, dt))(jnp.asarray(xz))
    h0 = _np_height(L, xz, t, 3)
    hx = _np_height(L, xz + [d, 0.0], t, 3)
    hz = _np_height(L, xz + [0.0, d], t, 3)
    hp = _np_height(L, xz, t - dt, 3)
    n = np.stack([-(hx - h0) / d, np.ones_like(h0), -(hz - h0) / d], -1)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    np.testing.assert_allclose(np.asarray(s.height), h0, atol=1e-9)
    np.testing.assert_allclose(np.asarray(s.normal), n, atol=1e-8)
    np.testing.assert_allclose(np.asarray(s.vertical_velocity), (h0 - hp) / dt, atol=1e-6)


@pytest.mark.parametrize("rounds", [0, 3, 6])
def test_iterated_analytic_velocity_is_the_iterates_time_derivative(x64, rng, rounds):
    """normal_mode analytic, height_mode iterate: ``∂h/∂t`` is the derivative in ``t`` of the
    iterated height (SPEC §3.3's rounds), with a radial layer and a drifting offset: against
    the float64 NumPy iterate's central difference in ``t``."""
    off0, vel = np.array([3.0, -2.0]), np.array([0.7, -0.3])
    prof = waves.make_profile(LAYERS, position_offset=tuple(off0), offset_velocity=tuple(vel))
    lay = waves.effective_layers(prof)
    L = _np_layers(LAYERS)
    xz = rng.uniform(-80, 80, (300, 2))
    t, eps = 1.7, 1e-5
    cfg = waves.SamplingConfig(height_iterations=rounds, normal_mode=waves.NORMAL_ANALYTIC)
    s = jax.jit(lambda x: waves.sample(lay, x, t, cfg, 0.02))(jnp.asarray(xz))
    hp = _np_height(L, xz, t + eps, rounds, offset=off0 + vel * (t + eps))
    hm = _np_height(L, xz, t - eps, rounds, offset=off0 + vel * (t - eps))
    np.testing.assert_allclose(
        np.asarray(s.height), _np_height(L, xz, t, rounds, offset=off0 + vel * t), atol=1e-9
    )
    np.testing.assert_allclose(np.asarray(s.vertical_velocity), (hp - hm) / (2 * eps), atol=1e-7)


def test_exact_mode_and_analytic_normal_converge(x64, rng):
    lay = waves.effective_layers(waves.make_profile(LAYERS))
    xz = jnp.asarray(rng.uniform(-80, 80, (300, 2)))
    t = 0.8
    ex = waves.SamplingConfig(height_mode=waves.HEIGHT_EXACT, normal_mode=waves.NORMAL_ANALYTIC)
    s = waves.sample(lay, xz, t, ex, 0.02)
    # The exact root: X(p) = xz to rounding, and the height is Y(p).
    p = waves.surface_point(lay, xz, t, ex)
    x, y = waves.gerstner(lay, p, t)
    assert float(jnp.max(jnp.abs(x - xz))) < 1e-9
    np.testing.assert_allclose(np.asarray(s.height), np.asarray(y), atol=1e-12)
    # Finite-difference normals of the exact surface approach the analytic normal as δ shrinks.
    errs = []
    for d in (0.5, 0.05, 0.005):
        fd = waves.sample(
            lay,
            xz,
            t,
            waves.SamplingConfig(height_mode=waves.HEIGHT_EXACT, normal_sample_offset=d),
            1e-4,
        )
        errs.append(float(jnp.max(jnp.linalg.norm(fd.normal - s.normal, axis=-1))))
        if d == 0.005:
            np.testing.assert_allclose(
                np.asarray(fd.vertical_velocity), np.asarray(s.vertical_velocity), atol=2e-3
            )
    assert errs[0] > errs[1] > errs[2] and errs[2] < 2e-3


def test_exact_mode_velocity_is_the_implicit_derivative_at_the_root(x64, rng):
    # The exact mode's ∂h/∂t comes in closed form from the sums at the root (waves._exact_sample);
    # it must equal forward-mode AD in t through the implicit derivative of the exact height, and
    # a central difference of it, with the profile drifting (∂r/∂t = −offset_velocity) and a
    # radial layer on, whether the layers are constants or traced.
    prof = waves.make_profile(LAYERS, position_offset=(3.0, -2.0), offset_velocity=(0.7, -0.4))
    lay = waves.effective_layers(prof)
    xz = jnp.asarray(rng.uniform(-150, 150, (400, 2)))
    t = 2.3
    ex = waves.SamplingConfig(
        height_mode=waves.HEIGHT_EXACT, normal_mode=waves.NORMAL_ANALYTIC, exact_iterations=8
    )

    def h(tt):
        return waves.height(lay, xz, tt, ex)

    ad = np.asarray(jax.jvp(h, (jnp.asarray(t),), (jnp.asarray(1.0),))[1])
    eps = 1e-5
    cd = (np.asarray(h(t + eps)) - np.asarray(h(t - eps))) / (2 * eps)
    for s in (
        waves.sample(lay, xz, t, ex, 0.02),
        jax.jit(lambda ly: waves.sample(ly, xz, t, ex, 0.02))(lay),
    ):
        np.testing.assert_allclose(np.asarray(s.height), np.asarray(h(t)), atol=1e-12)
        np.testing.assert_allclose(np.asarray(s.vertical_velocity), ad, atol=1e-9)
        np.testing.assert_allclose(np.asarray(s.vertical_velocity), cd, atol=1e-7)
        np.testing.assert_allclose(
            np.asarray(s.normal), np.asarray(waves.normal(lay, xz, t, ex)), atol=1e-12
        )
    np.testing.assert_allclose(
        np.asarray(waves.vertical_velocity(lay, xz, t, 0.02, ex)), ad, atol=1e-9
    )
    assert float(np.max(np.abs(ad))) > 0.5  # the drift and the waves move the surface


def test_exact_sample_gradients_match_central_differences(x64):
    # Reverse mode through the exact mode's whole sample (height, normal, dh/dt from the root's
    # sums, the root from Newton with implicit derivatives, lax.platform_dependent under jit),
    # against central differences, with a drifting profile and a radial layer.
    prof = waves.make_profile(LAYERS, offset_velocity=(0.3, -0.2))
    ex = waves.SamplingConfig(height_mode=waves.HEIGHT_EXACT, normal_mode=waves.NORMAL_ANALYTIC)
    xz = jnp.asarray([[3.0, 7.0], [-20.0, 11.0], [150.0, -80.0]])

    def f(a, p):
        s = waves.sample(waves.effective_layers(prof.replace(amplitude=a)), p, 1.3, ex, 0.02)
        return (
            jnp.sum(s.height) + 3.0 * jnp.sum(s.normal[..., 0]) + 0.7 * jnp.sum(s.vertical_velocity)
        )

    eps = 1e-6
    a0 = prof.amplitude
    num_a = [
        (f(a0.at[i].add(eps), xz) - f(a0.at[i].add(-eps), xz)) / (2 * eps)
        for i in range(len(LAYERS))
    ]
    num_p = (f(a0, xz.at[1, 0].add(eps)) - f(a0, xz.at[1, 0].add(-eps))) / (2 * eps)
    for fn in (f, jax.jit(f)):
        ga, gp = jax.grad(fn, argnums=(0, 1))(a0, xz)
        assert np.all(np.isfinite(np.asarray(ga))) and np.all(np.isfinite(np.asarray(gp)))
        np.testing.assert_allclose(
            np.asarray(ga[: len(LAYERS)]), np.asarray(num_a), rtol=1e-6, atol=1e-8
        )
        np.testing.assert_allclose(float(gp[1, 0]), float(num_p), rtol=1e-6, atol=1e-8)
    assert abs(float(num_p)) > 1e-3 and min(abs(float(v)) for v in num_a) > 1e-2


def test_steepness_clamping_keeps_the_map_one_to_one():
    # Layer 0 alone has Q k A = 6 · (2π/60) · 2 ≈ 1.26 > 1: its crests loop where sin φ = 1.
    steep = [dict(LAYERS[0], steepness=6.0), dict(LAYERS[2], steepness=0.5)]
    unclamped = waves.effective_layers(waves.make_profile(steep, steepness_clamping=False))
    clamped = waves.effective_layers(waves.make_profile(steep, steepness_clamping=True))
    assert float(jnp.sum(unclamped.qa * unclamped.k)) > 0.95
    np.testing.assert_allclose(float(jnp.sum(clamped.qa * clamped.k)), 0.95, rtol=1e-5)
    g = jnp.stack(jnp.meshgrid(jnp.linspace(-60, 60, 121), jnp.linspace(-60, 60, 121)), -1)
    g = g.reshape(-1, 2)

    def det(lay):
        jac = jax.vmap(jax.jacfwd(lambda p: waves.gerstner(lay, p, 0.3)[0]))(g)
        return jnp.linalg.det(jac)

    assert float(jnp.min(det(unclamped))) < 0.0  # it would loop
    assert float(jnp.min(det(clamped))) > 0.0


def test_height_gradients_finite_and_match_fd(x64):
    prof = waves.make_profile(LAYERS)
    xz = jnp.asarray([[3.0, 7.0], [-20.0, 11.0]])
    for cfg in (
        waves.SamplingConfig(height_iterations=4),
        waves.SamplingConfig(height_mode=waves.HEIGHT_EXACT),
    ):

        def f(a, wl, q, th, cfg=cfg):
            p = prof.replace(amplitude=a, wavelength=wl, steepness=q, direction=th)
            return jnp.sum(waves.height(waves.effective_layers(p), xz, 1.3, cfg))

        args = (prof.amplitude, prof.wavelength, prof.steepness, prof.direction)
        grads = jax.grad(f, argnums=(0, 1, 2, 3))(*args)
        for i, gi in enumerate(grads):
            assert np.all(np.isfinite(np.asarray(gi)))
            for j in range(3):
                e = np.zeros(8)
                e[j] = 1e-6
                up = list(args)
                dn = list(args)
                up[i] = args[i] + e
                dn[i] = args[i] - e
                fd = (float(f(*up)) - float(f(*dn))) / 2e-6
                assert abs(float(gi[j]) - fd) <= 1e-5 * max(1.0, abs(fd)), (i, j)


def test_curves_hermite_clamp_padding_stepped(x64):
    c = curves.from_spec(
        [
            {"time": 0.0, "value": 0.0, "in": 0.0, "out": 2.0},
            {"time": 1.0, "value": 1.0, "in": -1.0, "out": 0.0},
            {"time": 3.0, "value": 0.0, "in": 0.0, "out": 0.0},
        ]
    )
    c = curves.Curve(jnp.asarray(curves.pad(c, 6).keys))
    x = np.linspace(-1, 4, 51)

    def ref(xx):
        if xx <= 0:
            return 0.0
        if xx >= 3:
            return 0.0
        (t0, v0, m0), (t1, v1, m1) = (
            ((0, 0, 2.0), (1, 1, -1.0)) if xx < 1 else ((1, 1, 0.0), (3, 0, 0.0))
        )
        h = t1 - t0
        u = (xx - t0) / h
        return (
            (2 * u**3 - 3 * u**2 + 1) * v0
            + (u**3 - 2 * u**2 + u) * h * m0
            + (-2 * u**3 + 3 * u**2) * v1
            + (u**3 - u**2) * h * m1
        )

    np.testing.assert_allclose(
        np.asarray(curves.evaluate(c, jnp.asarray(x))), [ref(v) for v in x], atol=1e-12
    )
    lin = curves.Curve(jnp.asarray(curves.from_spec([[0, 0], [1, 2], [2, 0]]).keys))
    np.testing.assert_allclose(curves.evaluate(lin, jnp.asarray([0.5, 1.5, 5.0])), [1, 1, 0])
    step = curves.Curve(jnp.asarray([[0.0, 1.0, 0.0, np.inf], [1.0, 5.0, np.inf, 0.0]]))
    np.testing.assert_allclose(curves.evaluate(step, jnp.asarray([0.5, 1.0])), [1.0, 5.0])
    g = jax.grad(lambda k: jnp.sum(curves.evaluate(curves.Curve(k), jnp.asarray(x))))(c.keys)
    assert np.all(np.isfinite(np.asarray(g)))

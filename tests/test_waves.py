"""The Gerstner sea and the WaterSampler (SPEC §3) against a float64 NumPy reference written here
from SPEC's formulas, plus the measured properties docs/waves.md reports: the iteration error
table, the far-field float32 error, Newton's convergence, one trace for a million points.

Most comparisons run eagerly (op by op): the sampler is a few thousand small operations, and
compiling each configuration would cost more than running it on a few hundred points.
"""

import os
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import yaml

from wavejax import waves

G = 9.81
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

# ----------------------------------------------------------------------------- the reference


def np_curve(spec, x):
    """The test profiles' curves are numbers or [time, value] pairs (exactly piecewise linear)."""
    if isinstance(spec, (int, float)):
        return np.full_like(x, float(spec))
    t, v = np.asarray(spec, float).T
    return np.interp(x, t, v)


def np_layers(
    layers,
    wavelength_multiplier=1.0,
    amplitude_multiplier=1.0,
    steepness_multiplier=1.0,
    wavelength_curve=1.0,
    amplitude_curve=1.0,
    steepness_curve=1.0,
    steepness_clamping=True,
    position_offset=(0.0, 0.0),
    offset_velocity=(0.0, 0.0),
    min_wavelength=0.0,
):
    """SPEC §3.1: effective L, A, Q per layer; disabled (or L ≤ 0) layers have A = 0; the clamp."""
    full = [dict({"enabled": True, "mode": 0, "origin": (0.0, 0.0)}, **lay) for lay in layers]
    full += [
        {
            "wavelength": 1.0,
            "amplitude": 0.0,
            "steepness": 0.0,
            "direction": 0.0,
            "enabled": False,
            "mode": 0,
            "origin": (0.0, 0.0),
        }
    ] * (8 - len(full))
    idx = np.arange(8) / 7.0
    col = lambda name: np.array([float(lay[name]) for lay in full])  # noqa: E731
    wl = col("wavelength") * wavelength_multiplier * np_curve(wavelength_curve, idx)
    a = col("amplitude") * amplitude_multiplier * np_curve(amplitude_curve, idx)
    q = col("steepness") * steepness_multiplier * np_curve(steepness_curve, idx)
    active = np.array([lay["enabled"] for lay in full]) & (wl > 0) & (wl >= min_wavelength)
    k = np.where(active, 2 * np.pi / np.where(active, wl, 1.0), 0.0)
    a, q = np.where(active, a, 0.0), np.where(active, q, 0.0)
    s = np.sum(q * k * a)
    if steepness_clamping and s > 0.95:
        q = q * 0.95 / s
    th = np.radians(col("direction"))
    return dict(
        k=k,
        w=np.sqrt(G * k),
        a=a,
        qa=q * a,
        d=np.stack([np.sin(th), np.cos(th)], -1),
        radial=np.array([lay["mode"] == 1 for lay in full]),
        o=np.array([lay["origin"] for lay in full], float),
        wl=np.where(active, wl, 0.0),
        off=np.asarray(position_offset, float),
        vel=np.asarray(offset_velocity, float),
    )


def np_from(lay: waves.Layers):
    """The same dict from a Layers' own (possibly float32) numbers, evaluated in float64."""
    f = lambda v: np.asarray(v, np.float64)  # noqa: E731
    return dict(
        k=f(lay.k),
        w=f(lay.omega),
        a=f(lay.amplitude),
        qa=f(lay.qa),
        d=f(lay.direction),
        radial=np.asarray(lay.radial),
        o=f(lay.origin),
        wl=f(lay.wavelength),
        off=f(lay.offset),
        vel=f(lay.offset_velocity),
    )


def np_terms(L, p, t):
    """SPEC §3.2 at rest points p [N, 2], times t [N]: X, Y, ∂X/∂p, ∇Y, ∂X/∂t, ∂Y/∂t."""
    n = p.shape[0]
    x, y = p.copy(), np.zeros(n)
    jac = np.tile(np.eye(2), (n, 1, 1))
    gy, vx, vy = np.zeros((n, 2)), np.zeros((n, 2)), np.zeros(n)
    for i in range(8):
        k, w, a, qa = L["k"][i], L["w"][i], L["a"][i], L["qa"][i]
        if L["radial"][i]:
            rel = p - L["o"][i]
            r = np.linalg.norm(rel, axis=-1)
            d = rel / r[:, None]
            ph = k * r - w * t
            dd = (np.eye(2) - d[:, :, None] * d[:, None, :]) / r[:, None, None]
        else:
            d = np.broadcast_to(L["d"][i], p.shape)
            ph = k * (p @ L["d"][i]) - w * t
            dd = 0.0
        c, s = np.cos(ph), np.sin(ph)
        x += (qa * c)[:, None] * d
        y += a * s
        jac += qa * (
            -(s * k)[:, None, None] * d[:, :, None] * d[:, None, :] + c[:, None, None] * dd
        )
        gy += (a * c * k)[:, None] * d
        vx += (qa * w * s)[:, None] * d
        vy += -a * w * c
    return x, y, jac, gy, vx, vy


def np_query(L, xz, t):
    return xz - L["off"] - L["vel"] * t[:, None]


def np_iterate(L, xz, t, n):
    """Fixed-point rounds and their forward-mode time derivative: (particle, height, ∂h/∂t)."""
    q = np_query(L, xz, t)
    qdot = -np.broadcast_to(L["vel"], q.shape)
    p, pdot = q.copy(), qdot.copy()
    for _ in range(n):
        x, _, jac, _, vx, _ = np_terms(L, p, t)
        jd = jac - np.eye(2)
        p, pdot = q - (x - p), qdot - (np.einsum("nij,nj->ni", jd, pdot) + vx)
    _, y, _, gy, _, vy = np_terms(L, p, t)
    return p, y, np.sum(gy * pdot, -1) + vy


def np_root(L, xz, t):
    """Newton to convergence from 10 fixed-point rounds; the implicit ∂h/∂t at the root."""
    q = np_query(L, xz, t)
    p = np_iterate(L, xz, t, 10)[0]
    for _ in range(40):
        x, _, jac, _, _, _ = np_terms(L, p, t)
        p = p - np.linalg.solve(jac, (x - q)[..., None])[..., 0]
    x, y, jac, gy, vx, vy = np_terms(L, p, t)
    pdot = np.linalg.solve(jac, (-L["vel"] - vx)[..., None])[..., 0]
    return p, y, np.sum(gy * pdot, -1) + vy, np.linalg.norm(x - q, axis=-1)


def np_normal_at(L, p, t):
    _, _, jac, gy, _, _ = np_terms(L, p, t)
    gh = np.linalg.solve(np.swapaxes(jac, -1, -2), gy[..., None])[..., 0]
    n = np.stack([-gh[:, 0], np.ones(len(p)), -gh[:, 1]], -1)
    return n / np.linalg.norm(n, axis=-1, keepdims=True)


def np_sample(L, xz, t, mode, iters, normal_mode, delta=0.5, dt=0.02):
    """SPEC §3.3: (height, normal, vertical velocity) in every mode."""

    def h(p, tt):
        return np_root(L, p, tt)[1] if mode == 1 else np_iterate(L, p, tt, iters)[1]

    part, h0, hdot = np_root(L, xz, t)[:3] if mode == 1 else np_iterate(L, xz, t, iters)
    if normal_mode == 1:
        return h0, np_normal_at(L, part, t), hdot
    hx, hz = h(xz + [delta, 0.0], t), h(xz + [0.0, delta], t)
    n = np.stack([-(hx - h0) / delta, np.ones_like(h0), -(hz - h0) / delta], -1)
    return h0, n / np.linalg.norm(n, axis=-1, keepdims=True), (h0 - h(xz, t - dt)) / dt


# ----------------------------------------------------------------------------- test seas

MIXED = [  # directional and radial layers, steep enough that the clamp acts
    {"wavelength": 45.0, "amplitude": 1.5, "steepness": 0.9, "direction": 10.0},
    {"wavelength": 23.0, "amplitude": 0.8, "steepness": 1.2, "direction": 75.0},
    {"wavelength": 11.0, "amplitude": 0.3, "steepness": 0.8, "direction": 200.0},
    {
        "wavelength": 30.0,
        "amplitude": 0.6,
        "steepness": 0.7,
        "direction": 0.0,
        "mode": 1,
        "origin": (60.0, -40.0),
    },
    {"wavelength": 7.0, "amplitude": 0.15, "steepness": 0.6, "direction": 300.0},
    {
        "wavelength": 17.0,
        "amplitude": 0.2,
        "steepness": 0.5,
        "direction": 0.0,
        "mode": 1,
        "origin": (-70.0, 90.0),
    },
    {"wavelength": 13.0, "amplitude": 0.4, "steepness": 0.5, "direction": 140.0, "enabled": False},
]
GLOBALS = dict(
    wavelength_multiplier=1.1,
    amplitude_multiplier=0.9,
    steepness_multiplier=1.7,
    wavelength_curve=[[0.0, 1.0], [1.0, 0.8]],
    amplitude_curve=[[0.0, 1.2], [1.0, 0.7]],
    steepness_curve=[[0.0, 0.9], [0.5, 1.1], [1.0, 1.0]],
    position_offset=(4.0, -3.0),
    offset_velocity=(0.6, -0.2),
)


def mixed_sea(**kw):
    g = dict(GLOBALS, **kw)
    return waves.effective_layers(waves.make_profile(MIXED, **g)), np_layers(MIXED, **g)


def away_from_radial_origins(L, xz, t, margin):
    """Points whose profile-frame query is farther than ``margin`` from every radial origin (near
    one, within about Q A, a radial layer folds: SPEC §3.1)."""
    q = np_query(L, xz, t)
    ok = np.ones(len(xz), bool)
    for i in np.flatnonzero(L["radial"] & (L["a"] > 0)):
        ok &= np.linalg.norm(q - L["o"][i], axis=-1) > margin
    return ok


def points(rng, n, r=120.0):
    return rng.uniform(-r, r, (n, 2)), rng.uniform(0.0, 40.0, n)


# ----------------------------------------------------------------------------- profiles


def test_effective_layers_match_reference(x64):
    for kw in ({}, {"steepness_clamping": False}, {"steepness_multiplier": 0.2}):
        lay, L = mixed_sea(**kw)
        for name, key in (
            ("k", "k"),
            ("omega", "w"),
            ("amplitude", "a"),
            ("qa", "qa"),
            ("direction", "d"),
            ("origin", "o"),
            ("wavelength", "wl"),
        ):
            np.testing.assert_allclose(
                np.asarray(getattr(lay, name)), L[key], rtol=1e-13, atol=1e-15, err_msg=name
            )
        np.testing.assert_array_equal(np.asarray(lay.radial), L["radial"])
    # Clamped: Σ Q k A is exactly the limit; unclamped it is above it; a weak sea is untouched.
    s = lambda lay: float(jnp.sum(lay.qa * lay.k))  # noqa: E731
    assert s(mixed_sea()[0]) == pytest.approx(0.95, rel=1e-12)
    assert s(mixed_sea(steepness_clamping=False)[0]) > 1.2
    ref = waves.effective_layers(waves.reference_profile())
    assert s(ref) < 0.95  # the reference sea (0.48) is never clamped
    # A layer with wavelength ≤ 0 counts as disabled; calm water has nothing at all.
    neg = waves.effective_layers(waves.make_profile([dict(MIXED[0], wavelength=-5.0)]))
    assert float(jnp.max(jnp.abs(neg.amplitude))) == 0.0 and float(jnp.max(neg.k)) == 0.0
    calm = waves.effective_layers(waves.calm_profile())
    xz = jnp.asarray([[1.0, 2.0], [300.0, -7.0]])
    s0 = waves.sample(calm, xz, 3.0, waves.SamplingConfig(normal_mode=1), 0.02)
    np.testing.assert_array_equal(np.asarray(s0.height), 0.0)
    np.testing.assert_array_equal(np.asarray(s0.normal), [[0.0, 1.0, 0.0]] * 2)
    np.testing.assert_array_equal(np.asarray(s0.vertical_velocity), 0.0)


def test_reference_yaml_is_the_reference_profile():
    path = os.path.join(ROOT, "configs", "waves", "reference.yaml")
    with open(path) as f:
        data = yaml.safe_load(f)
    got = [
        {k: lay[k] for k in ("wavelength", "amplitude", "steepness", "direction")}
        for lay in data["layers"]
    ]
    assert got == waves.REFERENCE_LAYERS
    assert all(lay["mode"] == "directional" and lay["enabled"] for lay in data["layers"])
    assert data["steepness_clamping"] is True and data["offset_velocity"] == [0.0, 0.0]
    from wavejax.io import config

    loaded = config.load_profile(path)
    for a, b in zip(
        jax.tree.leaves(loaded), jax.tree.leaves(waves.reference_profile()), strict=True
    ):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


# ----------------------------------------------------------------------------- every mode, float64


def test_height_iterate_matches_reference(x64, rng):
    lay, L = mixed_sea()
    xz, t = points(rng, 300)
    for n in range(7):
        cfg = waves.SamplingConfig(height_iterations=n)
        h = np.asarray(waves.height(lay, jnp.asarray(xz), jnp.asarray(t), cfg))
        # float64 with phases up to ~40 rad: rounding only.
        np.testing.assert_allclose(h, np_iterate(L, xz, t, n)[1], rtol=0, atol=1e-11)


def test_exact_matches_reference_root(x64, rng):
    lay, L = mixed_sea()
    xz, t = points(rng, 400)
    ok = away_from_radial_origins(L, xz, t, 3.0)
    cfg = waves.SamplingConfig(height_mode=waves.HEIGHT_EXACT)
    h = np.asarray(waves.height(lay, jnp.asarray(xz), jnp.asarray(t), cfg))
    p_ref, h_ref, _, res = np_root(L, xz, t)
    assert np.max(res[ok]) < 1e-12
    np.testing.assert_allclose(h[ok], h_ref[ok], rtol=0, atol=1e-10)
    p = np.asarray(waves.surface_point(lay, jnp.asarray(xz), jnp.asarray(t), cfg))
    np.testing.assert_allclose(p[ok], p_ref[ok], rtol=0, atol=1e-9)


@pytest.mark.parametrize("height_mode", [waves.HEIGHT_ITERATE, waves.HEIGHT_EXACT])
def test_sample_every_mode_matches_reference(x64, rng, height_mode):
    lay, L = mixed_sea()
    xz, t = points(rng, 150)
    ok = away_from_radial_origins(L, xz, t, 3.0)
    for normal_mode in (waves.NORMAL_FINITE_DIFFERENCE, waves.NORMAL_ANALYTIC):
        cfg = waves.SamplingConfig(
            height_mode=height_mode,
            height_iterations=3,
            normal_mode=normal_mode,
            normal_sample_offset=0.3,
        )
        s = waves.sample(lay, jnp.asarray(xz), jnp.asarray(t), cfg, 0.05)
        h, n, v = np_sample(L, xz, t, height_mode, 3, normal_mode, delta=0.3, dt=0.05)
        np.testing.assert_allclose(np.asarray(s.height)[ok], h[ok], atol=1e-10)
        # FD quantities divide height differences (rounding 1e-14) by δ = 0.3 or dt = 0.05.
        np.testing.assert_allclose(np.asarray(s.normal)[ok], n[ok], atol=1e-9)
        np.testing.assert_allclose(np.asarray(s.vertical_velocity)[ok], v[ok], atol=1e-8)
        # The single-purpose queries agree with sample.
        np.testing.assert_allclose(np.asarray(waves.normal(lay, xz, t, cfg)), s.normal, atol=1e-12)
        np.testing.assert_allclose(
            np.asarray(waves.vertical_velocity(lay, xz, t, 0.05, cfg)),
            s.vertical_velocity,
            atol=1e-12,
        )


def test_gerstner_and_velocity_match_reference(x64, rng):
    lay, L = mixed_sea()
    p, t = points(rng, 200)
    x, y = waves.gerstner(lay, jnp.asarray(p), jnp.asarray(t))
    vx, vy = waves.gerstner_velocity(lay, jnp.asarray(p), jnp.asarray(t))
    xr, yr, _, _, vxr, vyr = np_terms(L, p, t)
    for got, want in ((x, xr), (y, yr), (vx, vxr), (vy, vyr)):
        np.testing.assert_allclose(np.asarray(got), want, rtol=0, atol=1e-11)
    # The velocity is the time derivative of the displacement at a fixed rest point.
    jx, jy = jax.jvp(
        lambda tt: waves.gerstner(lay, jnp.asarray(p), tt), (jnp.asarray(t),), (jnp.ones(len(t)),)
    )[1]
    np.testing.assert_allclose(np.asarray(jx), xr * 0 + vxr, atol=1e-10)
    np.testing.assert_allclose(np.asarray(jy), vyr, atol=1e-10)


def test_min_wavelength_leaves_out_shorter_layers(x64, rng):
    lay, L = mixed_sea()
    xz, t = points(rng, 200)
    cfg = waves.SamplingConfig(height_iterations=3)
    for mw in (0.0, 12.0, 26.0, 1e6):
        cut = dict(
            L, a=np.where(L["wl"] >= mw, L["a"], 0.0), qa=np.where(L["wl"] >= mw, L["qa"], 0.0)
        )
        h = waves.height(lay, jnp.asarray(xz), jnp.asarray(t), cfg, min_wavelength=mw)
        np.testing.assert_allclose(np.asarray(h), np_iterate(cut, xz, t, 3)[1], atol=1e-11)
    # Per point (a small boat, a big one): the same as each threshold alone.
    mw = np.where(np.arange(len(xz)) % 2 == 0, 12.0, 26.0)
    h = np.asarray(waves.height(lay, jnp.asarray(xz), jnp.asarray(t), cfg, min_wavelength=mw))
    for m in (12.0, 26.0):
        sel = mw == m
        want = waves.height(lay, jnp.asarray(xz[sel]), jnp.asarray(t[sel]), cfg, min_wavelength=m)
        np.testing.assert_allclose(h[sel], np.asarray(want), atol=1e-13)
    assert float(jnp.max(jnp.abs(waves.height(lay, xz, t, cfg, min_wavelength=1e6)))) == 0.0


# ----------------------------------------------------------------------------- float32


def test_float32_matches_float64_reference(rng):
    lay, _ = mixed_sea()
    L = np_from(lay)  # float64 evaluation of the float32 numbers
    xz, t = points(rng, 300)
    xz, t = xz.astype(np.float32), t.astype(np.float32)
    ok = away_from_radial_origins(L, xz.astype(float), t.astype(float), 3.0)
    for hm, nm in ((0, 0), (0, 1), (1, 1)):
        cfg = waves.SamplingConfig(height_mode=hm, height_iterations=4, normal_mode=nm)
        s = waves.sample(lay, xz, t, cfg, 0.02)  # eager: no compile (jit: the tests below)
        assert s.height.dtype == jnp.float32
        h, n, v = np_sample(L, xz.astype(float), t.astype(float), hm, 4, nm, dt=0.02)
        # Heights: float32 rounding of ~3 m of waves and ~40 rad phases (~2e-6 m measured).
        np.testing.assert_allclose(np.asarray(s.height)[ok], h[ok], atol=2e-5)
        # Finite differences divide those errors by δ = 0.5 m or dt = 0.02 s; analytic ones don't.
        np.testing.assert_allclose(np.asarray(s.normal)[ok], n[ok], atol=1e-4 if nm == 0 else 2e-5)
        np.testing.assert_allclose(
            np.asarray(s.vertical_velocity)[ok], v[ok], atol=2e-3 if nm == 0 else 5e-5
        )


def test_far_field_float32_matches_float64_to_1e_4(rng):
    """Points up to 10 km out, t up to 100 s, a drifting offset: float32 heights against the
    float64 evaluation of the same float32 numbers. The naive phase loses ~1e-3 rad out there;
    the tiled phase keeps the error at the float32 rounding of numbers of a tile's size."""
    prof = waves.make_profile(
        waves.REFERENCE_LAYERS, position_offset=(123.4, -56.7), offset_velocity=(0.7, -0.3)
    )
    lay = waves.effective_layers(prof)
    L = np_from(lay)
    n = 5000
    r, th = 10_000.0 * np.sqrt(rng.uniform(0, 1, n)), rng.uniform(0, 2 * np.pi, n)
    xz = np.stack([r * np.sin(th), r * np.cos(th)], -1).astype(np.float32)
    t = rng.uniform(0.0, 100.0, n).astype(np.float32)
    for iters in (0, 4):
        cfg = waves.SamplingConfig(height_iterations=iters)
        if iters == 4:  # what the fleet runs: jitted
            h32 = np.asarray(
                jax.jit(lambda lay, x, t, cfg=cfg: waves.height(lay, x, t, cfg))(lay, xz, t)
            )
        else:
            h32 = np.asarray(waves.height(lay, xz, t, cfg))
        h64 = np_iterate(L, xz.astype(float), t.astype(float), iters)[1]
        err = np.abs(h32 - h64)
        assert err.max() < 1e-4, err.max()
        assert err.max() < 1e-5  # measured 2.6e-6 (docs/waves.md); 1e-4 is the requirement
    # The analytic normal and velocity keep their accuracy out there too.
    cfg = waves.SamplingConfig(normal_mode=waves.NORMAL_ANALYTIC)
    s = waves.sample(lay, xz[:500], t[:500], cfg, 0.02)
    _, n64, v64 = np_sample(L, xz[:500].astype(float), t[:500].astype(float), 0, 4, 1)
    assert np.max(np.abs(np.asarray(s.normal) - n64)) < 2e-5
    assert np.max(np.abs(np.asarray(s.vertical_velocity) - v64)) < 5e-5


def test_tile_phase_is_exact_out_to_the_diamond(rng):
    """The tile part of the phase (``waves._tile_phase``: one reduction of ``nx·sx + nz·sz``,
    the rest left to the sine) against float64 mod 2π, out to ``|nx| + |nz| = 2^15`` tiles
    (the sum's exact range): within float32 rounding of its few cycles (the time part adds up
    to 2 cycles at |nt| = 2^12)."""
    n_l = 64
    k = rng.uniform(0.01, 20.0, n_l).astype(np.float32)
    ang = rng.uniform(0, 2 * np.pi, n_l)
    kx = (k * np.sin(ang).astype(np.float32)).astype(np.float32)
    kz = (k * np.cos(ang).astype(np.float32)).astype(np.float32)
    w = -np.sqrt(9.81 * k).astype(np.float32)
    sx, sz, st = (
        jax.jit(waves._tile_step, static_argnums=1)(v, tile)
        for v, tile in ((kx, waves.TILE), (kz, waves.TILE), (w, waves.TIME_TILE))
    )
    m = 4000
    nx = rng.integers(-(2**15), 2**15 + 1, m)
    nz = (2**15 - np.abs(nx)) * rng.choice([-1, 1], m)  # on the diamond's edge
    near = np.arange(m) < m // 2  # half of them within 10 km
    nx[near], nz[near] = rng.integers(-625, 626, (2, m // 2))
    nt = rng.integers(-(2**12), 2**12, m)
    beta = jax.jit(jax.vmap(waves._tile_phase, in_axes=(0,) * 9 + (None,) * 3, out_axes=1))(
        kx,
        kz,
        w,
        sx[0],
        sx[1],
        sz[0],
        sz[1],
        st[0],
        st[1],
        nx.astype(np.float32),
        nz.astype(np.float32),
        nt.astype(np.float32),
    )
    exact = (
        kx.astype(float)[None] * (waves.TILE * nx[:, None])
        + kz.astype(float)[None] * (waves.TILE * nz[:, None])
        + w.astype(float)[None] * (waves.TIME_TILE * nt[:, None])
    )
    diff = np.asarray(beta, float) - exact
    diff = np.abs(diff - 2 * np.pi * np.round(diff / (2 * np.pi)))
    assert np.max(np.abs(np.asarray(beta))) < 2 * np.pi * 18  # a few cycles, never more
    assert diff[near].max() < 4e-6, diff[near].max()
    assert diff[~near].max() < 3e-5, diff[~near].max()


def test_tile_step_is_exact_to_double_float(rng):
    # The per-layer tile phase steps (cycles mod 1) against float64 from the same float32 rates.
    k = rng.uniform(0.01, 20.0, 64).astype(np.float32)
    d = np.sin(rng.uniform(0, 7, 64)).astype(np.float32)

    def steps(a, b):
        hi, lo = waves._two_prod(a, b)  # k d exactly, as the sampler does
        return waves._tile_step(hi, waves.TILE, lo)

    step, lo = jax.jit(steps)(k, d)
    exact = (k.astype(np.float64) * d.astype(np.float64)) * waves.TILE / (2 * np.pi)
    frac = exact - np.round(exact)
    got = np.asarray(step, np.float64) + np.asarray(lo, np.float64)
    # lo is a float32 number below 2^-11: its own rounding is 2^-35 cycles (6e-9 rad at 10 km).
    assert np.max(np.abs(got - frac)) < 2.0**-34
    assert np.all(np.asarray(step) * 2**10 == np.round(np.asarray(step) * 2**10))  # n·step exact


def test_sincos32_accuracy(rng):
    x = np.concatenate([rng.uniform(-300, 300, 100_000), np.arange(-400, 401) * np.pi / 4])
    x = x.astype(np.float32)
    s, c = jax.jit(waves._sincos32)(x)
    xd = x.astype(np.float64)
    # Reduction by π (|y| ≤ π/2): within ~2.5 float32 ulps of 1 over the phases a tile can
    # reach (y's own rounding is most of it); the sign from j's parity.
    assert np.max(np.abs(np.asarray(s, float) - np.sin(xd))) < 1.6e-7
    assert np.max(np.abs(np.asarray(c, float) - np.cos(xd))) < 1.6e-7
    k = np.arange(-400, 401)
    s_k, c_k = jax.jit(waves._sincos32)(np.float32(np.pi) * k.astype(np.float32))
    assert np.all(np.sign(np.asarray(c_k)) == np.where(k % 2 == 0, 1.0, -1.0))
    assert np.max(np.abs(np.asarray(s_k, float))) < 1e-4  # sin(kπ) of float32 kπ: its rounding


def test_coarse_sincos32_is_within_its_stated_bound(rng):
    """The exact mode's search passes use ``sincos32(coarse=True)``: 9e-7 from its polynomials
    plus π's dropped third part, ``1.5e-7 · |x| / π``, plus float32's rounding."""
    x = np.concatenate([rng.uniform(-300, 300, 100_000), np.arange(-400, 401) * np.pi / 4])
    x = x.astype(np.float32)
    s, c = jax.jit(lambda v: waves._sincos32(v, coarse=True))(x)
    xd = x.astype(np.float64)
    bound = 9e-7 + 1.6e-7 * np.abs(xd) / np.pi + 1.6e-7
    es = np.abs(np.asarray(s, float) - np.sin(xd))
    ec = np.abs(np.asarray(c, float) - np.cos(xd))
    assert np.all(es < bound) and np.all(ec < bound)
    near = np.abs(xd) < 20  # the phases of a search within a tile: a few 1e-6
    assert es[near].max() < 2.5e-6 and ec[near].max() < 2.5e-6
    assert es[near].max() > 1e-7  # coarser than the full form (1.6e-7): the cheaper one ran


def test_cheap_reciprocal_is_one_over_x(rng):
    """``waves._recip``: float32 ``1/x`` within 2 ulp over 60 decades, either sign; other dtypes
    divide (float16 here: no x64 needed)."""
    mag = 10.0 ** rng.uniform(-30, 30, 200_000)
    x = (mag * rng.choice([-1.0, 1.0], mag.shape)).astype(np.float32)
    got = np.asarray(jax.jit(waves._recip)(x), np.float64)
    want = 1.0 / x.astype(np.float64)
    assert np.max(np.abs(got / want - 1.0)) < 2.5e-7
    assert np.all(np.sign(got) == np.sign(x))
    h = jnp.asarray([3.0, -7.0], jnp.float16)
    assert np.array_equal(np.asarray(waves._recip(h)), np.asarray(1.0 / h))


def test_one_fusion_is_the_identity_and_one_cpu_fusion(rng):
    """``waves._one_fusion`` returns its inputs (values, JVP, vmap); on the CPU the exact mode's
    root pass comes out of one fusion with all four of its outputs."""
    a = jnp.asarray(rng.standard_normal((3, 5)), jnp.float32)
    b = jnp.asarray(rng.standard_normal((3, 5)), jnp.float32)
    out = jax.jit(waves._one_fusion)(a, b)
    assert np.array_equal(out[0], a) and np.array_equal(out[1], b)
    _, tan = jax.jvp(lambda u, v: waves._one_fusion(u * u, v), (a, b), (a, b))
    assert np.allclose(tan[0], 2 * a * a) and np.array_equal(tan[1], b)
    g = jax.grad(lambda u: jnp.sum(waves._one_fusion(u, 2 * u)[1]))(a)
    assert np.array_equal(g, np.full(a.shape, 2.0))
    vm = jax.vmap(lambda u, v: waves._one_fusion(u, v))(a, b)
    assert np.array_equal(vm[0], a) and np.array_equal(vm[1], b)

    n = 4096
    lay = waves.effective_layers(waves.reference_profile())
    xz = jnp.asarray(rng.uniform(-300, 300, (n, 2)), jnp.float32)
    cfg = waves.SamplingConfig(
        height_mode=waves.HEIGHT_EXACT, normal_mode=waves.NORMAL_ANALYTIC, exact_iterations=1
    )
    txt = (
        jax.jit(lambda ly, p, t: waves.sample(ly, p, t, cfg, 0.02))
        .lower(lay, xz, jnp.float32(3.0))
        .compile()
        .as_text()
    )
    four = rf"= \((?:f32\[{n}\]\{{0\}}, ){{3}}f32\[{n}\]\{{0\}}\) fusion\("
    # one in each branch of the radial/directional dispatch
    assert len(re.findall(four, txt)) == 2, "the root pass is not one fusion"


# ---------------------------------------------------------------------------- accuracy of the modes


def test_iteration_error_table(x64, rng, capsys):
    """docs/waves.md's table: |height(n rounds) − height(exact root)| on the reference sea."""
    lay = waves.effective_layers(waves.reference_profile())
    xz = jnp.asarray(rng.uniform(-500, 500, (12_000, 2)))
    t = jnp.asarray(rng.uniform(0, 100, 12_000))
    exact = waves.height(lay, xz, t, waves.SamplingConfig(height_mode=waves.HEIGHT_EXACT))
    rows = []
    for n in range(7):
        h = waves.height(lay, xz, t, waves.SamplingConfig(height_iterations=n))
        e = np.abs(np.asarray(h - exact))
        rows.append((n, e.max(), np.percentile(e, 99), np.mean(e)))
    with capsys.disabled():
        print("\n  rounds   max |err| m   p99 |err| m   mean |err| m")
        for n, mx, p99, mean in rows:
            print(f"  {n:6d}   {mx:11.2e}   {p99:11.2e}   {mean:12.2e}")
    mx = [r[1] for r in rows]
    assert all(a > b for a, b in zip(mx, mx[1:], strict=False))  # every round helps
    # The default (4 rounds): 2.4 mm at worst on the reference sea, 1.4 mm at p99 (measured).
    assert rows[4][1] < 5e-3 and rows[4][2] < 2e-3
    assert rows[0][1] > 0.3  # the naive Y(xz) most game code uses is off by tens of cm


def test_analytic_normals_and_velocities_agree_with_fd(x64, rng):
    lay, L = mixed_sea()
    xz, t = points(rng, 200)
    ok = away_from_radial_origins(L, xz, t, 3.0)
    ex = waves.SamplingConfig(height_mode=waves.HEIGHT_EXACT, normal_mode=waves.NORMAL_ANALYTIC)
    s = waves.sample(lay, jnp.asarray(xz), jnp.asarray(t), ex, 0.02)
    errs, verrs = [], []
    for d in (0.4, 0.04, 0.004, 0.0004):
        cfg = waves.SamplingConfig(height_mode=waves.HEIGHT_EXACT, normal_sample_offset=d)
        fd = waves.sample(lay, jnp.asarray(xz), jnp.asarray(t), cfg, d / 4)
        errs.append(np.max(np.linalg.norm(np.asarray(fd.normal - s.normal), axis=-1)[ok]))
        verrs.append(np.max(np.abs(np.asarray(fd.vertical_velocity - s.vertical_velocity))[ok]))
    # Forward differences: first order in δ and dt.
    for e in (errs, verrs):
        assert all(a > 5 * b for a, b in zip(e, e[1:], strict=False)), e
    assert errs[-1] < 1e-3 and verrs[-1] < 1e-3
    # In the iterate mode the analytic quantities follow the iteration: they approach the
    # exact ones as the rounds add up.
    diffs = []
    for n in (1, 3, 6):
        cfg = waves.SamplingConfig(height_iterations=n, normal_mode=waves.NORMAL_ANALYTIC)
        si = waves.sample(lay, jnp.asarray(xz), jnp.asarray(t), cfg, 0.02)
        diffs.append(np.max(np.abs(np.asarray(si.normal - s.normal))[ok]))
    assert diffs[0] > diffs[1] > diffs[2]


def test_clamping_keeps_the_horizontal_map_one_to_one(x64):
    # Unclamped Σ Q k A ≈ 2.9: every layer alone would loop (Q k A > 1 for layers 0 and 1).
    steep = [
        dict(MIXED[0], steepness=5.0),
        dict(MIXED[1], steepness=4.0),
        dict(MIXED[2], steepness=2.0),
        dict(MIXED[4], steepness=3.0),
    ]
    grid = np.stack(np.meshgrid(np.linspace(-60, 60, 241), np.linspace(-60, 60, 241)), -1)
    grid = jnp.asarray(grid.reshape(-1, 2))
    jac = jax.vmap(
        jax.jacfwd(lambda lay, p, t: waves.gerstner(lay, p, t)[0], argnums=1),
        in_axes=(None, 0, None),
    )

    def min_det(clamping, t):
        lay = waves.effective_layers(waves.make_profile(steep, steepness_clamping=clamping))
        return float(jnp.min(jnp.linalg.det(jac(lay, grid, t)))), lay

    for t in (0.0, 1.7, 5.3):
        d_unclamped, lay_u = min_det(False, t)
        d_clamped, lay_c = min_det(True, t)
        assert float(jnp.sum(lay_u.qa * lay_u.k)) > 2.5
        assert d_unclamped < 0.0  # crests would loop
        # det J ≥ 1 − Σ Q k A = 0.05 for directional layers.
        assert d_clamped > 0.05 - 1e-9


# ----------------------------------------------------------------------------- exact mode


def test_exact_newton_converges_in_both_precisions(rng):
    lay64_ref = None
    with jax.enable_x64(True):
        for sea in ("mixed", "steep"):
            if sea == "mixed":
                lay, L = mixed_sea()
            else:  # at the clamp limit, every direction
                steep = [dict(MIXED[i], steepness=4.0) for i in (0, 1, 2, 4)]
                lay = waves.effective_layers(waves.make_profile(steep))
                L = np_from(lay)
            xz, t = points(rng, 1000)
            ok = away_from_radial_origins(L, xz, t, 3.0)
            cfg = waves.SamplingConfig(height_mode=waves.HEIGHT_EXACT)
            p = np.asarray(waves.surface_point(lay, xz, t, cfg))
            res = np.linalg.norm(np_terms(L, p, t)[0] - np_query(L, xz, t), axis=-1)
            assert np.max(res[ok]) < 1e-9, np.max(res[ok])
            if sea == "mixed":
                lay64_ref = (L, xz, t, ok)
    # float32 (jitted: the fori_loop path): the same budget reaches float32 rounding. The
    # residual of the float32 particle, measured in float64, is a few ulp of the particle's
    # coordinates (which surface_point returns as float32 numbers of up to ~130 m here). Near
    # the origin, where those ulps are small, the layers' float32 cosines set it (3.0 ulp with
    # session 8's math.sincos32, a reduction by π/2; 6.1 with the reduction by π, at this seed).
    L, xz, t, ok = lay64_ref
    lay32, _ = mixed_sea()
    cfg = waves.SamplingConfig(height_mode=waves.HEIGHT_EXACT)
    x32, t32 = xz.astype(np.float32), t.astype(np.float32)
    p32 = np.asarray(
        jax.jit(lambda lay, x, t: waves.surface_point(lay, x, t, cfg))(lay32, x32, t32), np.float64
    )
    L32 = np_from(lay32)
    res32 = np.linalg.norm(
        np_terms(L32, p32, t32.astype(float))[0]
        - np_query(L32, x32.astype(float), t32.astype(float)),
        axis=-1,
    )
    ulp = np.spacing(np.max(np.abs(p32), axis=-1).astype(np.float32)).astype(float)
    assert np.max((res32 / ulp)[ok]) < 8.0, np.max((res32 / ulp)[ok])
    # ... and more rounds of Newton would not move it: compare with a float64 root.
    p64 = np_root(L32, x32.astype(float), t32.astype(float))[0]
    e64 = np.max((np.linalg.norm(p32 - p64, axis=-1) / ulp)[ok])
    assert e64 < 8.0, e64


@pytest.mark.parametrize("steps", [2, 6])
def test_directional_float32_root_is_at_rounding_after_coarse_search(rng, steps):
    """On a directional sea the search's passes use the coarse sine and cosine (error ~1e-6);
    with two or more steps the last one is the full form's, so the float32 root is still at
    float32 rounding: its residual, measured in float64, is a few ulp of its coordinates, and it
    is within a few ulp of the float64 root. (2 steps: the unrolled path; 6: the loop.) Near
    the origin, where an ulp (~1e-6 m) is below what the coarse form would leave."""
    lay = waves.effective_layers(waves.reference_profile())
    L = np_from(lay)
    xz, t = points(rng, 1000, r=12.0)
    x32, t32 = xz.astype(np.float32), t.astype(np.float32)
    cfg = waves.SamplingConfig(height_mode=waves.HEIGHT_EXACT, exact_iterations=steps)
    p32 = np.asarray(
        jax.jit(lambda ly, x, tt: waves.surface_point(ly, x, tt, cfg))(lay, x32, t32), np.float64
    )
    res = np.linalg.norm(
        np_terms(L, p32, t32.astype(float))[0] - np_query(L, x32.astype(float), t32.astype(float)),
        axis=-1,
    )
    ulp = np.spacing(np.max(np.abs(p32), axis=-1).astype(np.float32)).astype(float)
    assert np.max(res / ulp) < 8.0, np.max(res / ulp)
    p64 = np_root(L, x32.astype(float), t32.astype(float))[0]
    assert np.max(np.linalg.norm(p32 - p64, axis=-1) / ulp) < 8.0


def np_chebyshev(L, xz, t, steps):
    """SPEC §3.3's root by ``waves``' directional exact mode: one fixed-point round, then
    Chebyshev steps ``s ← s − J⁻¹ (F + ½ D''[u, u])``, ``u = J⁻¹ F``, ``F = X(s) − r``, with
    ``D''[u, u] = −Σ Q A k² cos φ (d·u)² d`` (directional layers only)."""
    q = np_query(L, xz, t)
    p = np_iterate(L, xz, t, 1)[0]
    for _ in range(steps):
        x, _, jac, _, _, _ = np_terms(L, p, t)
        f = x - q
        u = np.linalg.solve(jac, f[..., None])[..., 0]
        d2 = np.zeros_like(p)
        for i in range(8):
            d = L["d"][i]
            ph = L["k"][i] * (p @ d) - L["w"][i] * t
            d2 += (-L["qa"][i] * L["k"][i] ** 2 * np.cos(ph) * (u @ d) ** 2)[:, None] * d
        p = p - np.linalg.solve(jac, (f + 0.5 * d2)[..., None])[..., 0]
    return p


def test_exact_steps_are_chebyshev_on_directional_seas(x64, rng):
    """A directional sea's exact mode takes one fixed-point round, then third-order steps: the
    particle after 1 and 2 steps matches the NumPy form of the step, and the error against the
    root falls by at least its cube's order (e₂ ≤ 10 e₁³ / Σ|QA|², units of metres)."""
    steep = [dict(MIXED[i], steepness=1.5) for i in (0, 1, 2, 4)]  # clamped, every direction
    lay = waves.effective_layers(waves.make_profile(steep))
    L = np_from(lay)
    assert not np.any(np.asarray(L["radial"]))
    xz, t = points(rng, 500)
    root = np_root(L, xz, t)[0]
    errs = []
    for steps in (1, 2):
        cfg = waves.SamplingConfig(height_mode=waves.HEIGHT_EXACT, exact_iterations=steps)
        p = np.asarray(waves.surface_point(lay, xz, t, cfg))
        np.testing.assert_allclose(p, np_chebyshev(L, xz, t, steps), rtol=0, atol=1e-10)
        errs.append(np.linalg.norm(p - root, axis=-1))
    e1, e2 = errs
    scale = float(np.sum(np.abs(L["qa"])))
    assert np.max(e1) > 1e-5, np.max(e1)  # the test sea is not trivially solved by one step
    assert np.all(e2 <= 10.0 * e1**3 / scale**2 + 1e-12), np.max(e2 / (e1**3 + 1e-300))


# ----------------------------------------------------------------------------- gradients


@pytest.mark.parametrize("height_mode", [waves.HEIGHT_ITERATE, waves.HEIGHT_EXACT])
def test_height_gradients_every_parameter(x64, height_mode):
    """jax.grad of the height w.r.t. every profile parameter against central differences along
    random directions (a wrong component shows in any random combination). The exact mode's
    derivative is the implicit one (a custom JVP), the iterate mode's AD through the rounds."""
    prof = waves.make_profile(MIXED, **GLOBALS)
    xz = jnp.asarray([[3.0, 7.0], [-20.0, 11.0], [41.0, -33.0], [-5.0, -60.0]])
    t = jnp.asarray([0.4, 1.3, 2.9, 7.0])
    cfg = waves.SamplingConfig(height_mode=height_mode, height_iterations=4)
    names = [
        "wavelength",
        "amplitude",
        "steepness",
        "direction",
        "origin",
        "wavelength_multiplier",
        "amplitude_multiplier",
        "steepness_multiplier",
        "position_offset",
        "offset_velocity",
    ]

    def f(*vals):
        p = prof.replace(**dict(zip(names, vals, strict=True)))
        return jnp.sum(jnp.sin(waves.height(waves.effective_layers(p), xz, t, cfg)))

    args = [getattr(prof, n) for n in names]
    grads = jax.grad(f, argnums=tuple(range(len(names))))(*args)
    rng = np.random.default_rng(7)
    h = 1e-6
    for i, (name, a, g) in enumerate(zip(names, args, grads, strict=True)):
        assert np.all(np.isfinite(np.asarray(g))), name  # the disabled padding layer too
        v = rng.normal(size=np.shape(a))
        up, dn = list(args), list(args)
        up[i], dn[i] = a + h * v, a - h * v
        fd = (float(f(*up)) - float(f(*dn))) / (2 * h)
        # float64 central differences: truncation ~h^2 f''', rounding ~1e-16 / h.
        assert abs(float(np.sum(np.asarray(g) * v)) - fd) <= 1e-7 * max(1.0, abs(fd)), name
    # The clamp acts on this sea, so the steepness gradient goes through it.
    lay = waves.effective_layers(prof)
    assert float(jnp.sum(lay.qa * lay.k)) == pytest.approx(0.95)


def test_gradients_safe_at_a_radial_origin(x64):
    lay = waves.effective_layers(waves.make_profile(MIXED))
    o = np.asarray(lay.origin[3])
    # The query whose particle sits on the origin is hard to hit; the origin itself and the rest
    # point at the origin are not.
    x, y = waves.gerstner(lay, jnp.asarray(o), 0.0)
    assert np.all(np.isfinite(np.asarray(x))) and np.isfinite(float(y))
    # At the origin d = 0: the radial layer moves the particle by nothing (only the other
    # layers' displacement remains: the same point minus that layer's amplitude).
    lay0 = lay.replace(amplitude=lay.amplitude.at[3].set(0.0), qa=lay.qa.at[3].set(0.0))
    x0, _ = waves.gerstner(lay0, jnp.asarray(o), 0.0)
    np.testing.assert_allclose(np.asarray(x), np.asarray(x0), rtol=0, atol=1e-12)
    g = jax.grad(lambda p: waves.gerstner(lay, p, 0.0)[1])(jnp.asarray(o))
    assert np.all(np.isfinite(np.asarray(g)))
    cfg = waves.SamplingConfig(normal_mode=waves.NORMAL_ANALYTIC)
    s = waves.sample(lay, jnp.asarray(o), 0.0, cfg, 0.02)
    assert np.all(np.isfinite(np.asarray(s.normal))) and np.isfinite(float(s.height))


# ----------------------------------------------------------------------------- scale and tracing


def test_million_points_one_trace():
    n = 1_000_000
    traces = []

    @jax.jit
    def f(lay, xz, t):
        traces.append(1)
        return waves.height(lay, xz, t)

    rng = np.random.default_rng(1)
    xz = jnp.asarray(rng.uniform(-1000, 1000, (n, 2)).astype(np.float32))
    lay = waves.effective_layers(waves.reference_profile())
    h = f(lay, xz, jnp.float32(1.5))
    assert h.shape == (n,) and h.dtype == jnp.float32 and bool(jnp.all(jnp.isfinite(h)))
    # New times, new sea values (the wave manager's job every step): no new trace.
    lay2 = waves.effective_layers(
        waves.make_profile(waves.REFERENCE_LAYERS, amplitude_multiplier=0.5)
    )
    h2 = f(lay2, xz, jnp.float32(7.0))
    f(lay, xz, jnp.float32(2.0)).block_until_ready()
    assert len(traces) == 1
    # A point alone gives what it gives in the million.
    idx = np.array([0, 12345, n - 1])
    alone = waves.height(lay2, xz[idx], jnp.float32(7.0))
    np.testing.assert_allclose(np.asarray(h2)[idx], np.asarray(alone), atol=1e-6)


def test_vmap_over_boats_equals_batch(rng):
    lay = waves.effective_layers(waves.make_profile(MIXED))
    xz = rng.uniform(-50, 50, (16, 8, 2)).astype(np.float32)  # 16 boats × 8 probes
    t = np.float32(2.5)

    @jax.jit
    def per_boat(lay, xz, t):
        return jax.vmap(lambda p: waves.height(lay, p, t))(xz)

    a = np.asarray(per_boat(lay, xz, t))
    b = np.asarray(waves.height(lay, xz.reshape(-1, 2), t)).reshape(16, 8)
    # Fused (jit) and op-by-op float32 round differently: ~1e-6 m.
    np.testing.assert_allclose(a, b, atol=1e-5)

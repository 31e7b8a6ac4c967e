"""The exact mode with its root values extrapolated (``SamplingConfig.exact_root``): the ``jnp``
path and the GPU kernel (interpreted here; on an NVIDIA GPU also compiled, "auto") against a
float64 NumPy reference written from the formulas, against the converged exact surface (the
accuracy bar of issue 8), and the fallbacks, derivatives and errors."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from test_gerstner_kernel import DIRECTIONAL, MODES, RADIAL, _off_at, _profile
from test_waves_core import _np_layers

from wavejax import gerstner_kernel as gk
from wavejax import waves

OV = np.array([0.5, 0.25])


def _np_extrapolated(L, xz, t, steps, off):
    """float64: one fixed-point round, ``steps − 1`` Chebyshev steps, then from the sums at that
    point the last step Δ and the Taylor series of Y (3rd order), ∇Y and J (2nd), ∂X/∂t, ∂Y/∂t
    (1st) to s + Δ; the slopes ∇h = J⁻ᵀ ∇Y and ∂h/∂t = ∂Y/∂t − ∇h · (∂X/∂t + offset velocity)."""
    k, w, a, qa, d = L["k"], L["w"], L["a"], L["qa"], L["d"]
    r = xz - off
    dd = np.einsum("li,lj->lij", d, d)
    d3 = np.einsum("li,lj,lk->lijk", d, d, d)
    d4 = np.einsum("li,lj,lk,lm->lijkm", d, d, d, d)

    def phase(p):
        return k * (p @ d.T) - w * t

    p = r - (qa * np.cos(phase(r))) @ d
    for n in range(steps):
        ph = phase(p)
        c, s = np.cos(ph), np.sin(ph)
        F = p + (qa * c) @ d - r
        J = np.eye(2) - np.einsum("ml,lij->mij", qa * k * s, dd)
        T = -np.einsum("ml,lijk->mijk", qa * k * k * c, d3)
        u = np.linalg.solve(J, F[..., None])[..., 0]
        D = -np.linalg.solve(J, (F + 0.5 * np.einsum("mijk,mj,mk->mi", T, u, u))[..., None])[..., 0]
        if n < steps - 1:
            p = p + D
    Y, g = (a * s).sum(-1), (a * k * c) @ d
    HY = -np.einsum("ml,lij->mij", a * k * k * s, dd)
    TY = -np.einsum("ml,lijk->mijk", a * k**3 * c, d3)
    T4 = np.einsum("nl,lijkm->nijkm", qa * k**3 * s, d4)
    h = (
        Y
        + np.einsum("mi,mi->m", g, D)
        + 0.5 * np.einsum("mij,mi,mj->m", HY, D, D)
        + np.einsum("mijk,mi,mj,mk->m", TY, D, D, D) / 6
    )
    g2 = g + np.einsum("mij,mj->mi", HY, D) + 0.5 * np.einsum("mijk,mj,mk->mi", TY, D, D)
    J2 = J + np.einsum("mijk,mk->mij", T, D) + 0.5 * np.einsum("nijkl,nk,nl->nij", T4, D, D)
    vx = (qa * w * s) @ d + np.einsum("mij,mj->mi", np.einsum("ml,lij->mij", qa * w * k * c, dd), D)
    vy = -(a * w * c).sum(-1) + np.einsum("mi,mi->m", (a * w * k * s) @ d, D)
    grad = np.linalg.solve(np.transpose(J2, (0, 2, 1)), g2[..., None])[..., 0]
    n = np.stack([-grad[:, 0], np.ones(len(h)), -grad[:, 1]], -1)
    return h, n / np.linalg.norm(n, axis=-1, keepdims=True), vy - np.sum(grad * (vx + OV), -1)


def _cfg(steps=1, **kw):
    return waves.SamplingConfig(
        height_mode=waves.HEIGHT_EXACT,
        normal_mode=waves.NORMAL_ANALYTIC,
        exact_iterations=steps,
        exact_root="extrapolate",
        **kw,
    )


@pytest.mark.parametrize("mode", ["off", "interpret"])
def test_extrapolated_root_matches_the_float64_reference(x64, rng, mode):
    """The jnp path ("off") and the kernel, interpreted, compute the formulas: to 1e-9 m in
    float64, far from the origin too, for 1 to 3 steps."""
    lay = waves.effective_layers(_profile(DIRECTIONAL))
    L = _np_layers(DIRECTIONAL, 1.3, 0.9, 1.2)
    xz = np.concatenate([rng.uniform(-150, 150, (300, 2)), rng.uniform(5e3, 2e4, (100, 2))])
    t = 123.7
    run = jax.jit(lambda x, c: waves.sample(lay, x, t, c, 0.02), static_argnums=1)
    for steps in (1, 2, 3):
        s = run(jnp.asarray(xz), _cfg(steps, gpu_kernel=mode))
        h, n, vv = _np_extrapolated(L, xz, t, steps, _off_at(t))
        np.testing.assert_allclose(np.asarray(s.height), h, atol=1e-9)
        np.testing.assert_allclose(np.asarray(s.normal), n, atol=1e-9)
        np.testing.assert_allclose(np.asarray(s.vertical_velocity), vv, atol=1e-8)
        hh = waves.height(lay, jnp.asarray(xz), t, _cfg(steps, gpu_kernel=mode))
        np.testing.assert_allclose(np.asarray(hh), h, atol=1e-9)


def test_one_extrapolated_step_meets_the_accuracy_bar():
    """On the work unit's sea (float32, the accuracy sweep's points: r ≤ 300 m, t ≤ 100 s),
    against the converged float64 surface: one step is within issue 8's bar (2e-3 m, 0.2°),
    two reach float32's floor; evaluating at the root is more accurate still (one pass more)."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))
    import run as bench_run

    layers, xz, t, _ = bench_run.accuracy_setup(20000, jnp.float32)
    ref = bench_run.exact_surface(layers, np.asarray(xz, float), np.asarray(t, float))
    errs = {}
    for steps in (1, 2):
        for root in ("extrapolate", "evaluate"):
            c = _cfg(steps).replace(exact_root=root)
            s = jax.jit(lambda ly, p, tt, c=c: waves.sample(ly, p, tt, c, 0.02))(layers, xz, t)
            nn = np.asarray(s.normal, float)
            cos = np.sum(nn * ref[1], -1) / np.linalg.norm(nn, axis=-1)
            errs[steps, root] = (
                np.max(np.abs(np.asarray(s.height) - ref[0])),
                np.degrees(np.max(np.arccos(np.clip(cos, -1, 1)))),
                np.max(np.abs(np.asarray(s.vertical_velocity) - ref[2])),
            )
    h, n, v = errs[1, "extrapolate"]
    assert h < 2e-3 and n < 0.2 and v < 0.1, errs
    assert errs[2, "extrapolate"][0] < 1e-5 and errs[2, "extrapolate"][1] < 1e-3, errs
    assert errs[1, "evaluate"][0] < h and errs[1, "evaluate"][1] < n, errs


@pytest.fixture(autouse=True)
def _exact_kernel_on_auto(monkeypatch):
    """ "auto" on a GPU runs the exact kernel here (gerstner_kernel.EXACT_ON_AUTO)."""
    monkeypatch.setattr(gk, "EXACT_ON_AUTO", True)


@pytest.mark.parametrize("mode", MODES)
def test_exact_kernel_matches_the_jnp_path_in_float32(mode, rng):
    """float32: the kernel ("interpret": exact sin/cos; "auto" on a GPU: the hardware's) against
    the jnp path, near and far."""
    lay = waves.effective_layers(_profile(DIRECTIONAL))
    xz = jnp.asarray(
        np.concatenate([rng.uniform(-300, 300, (2000, 2)), rng.uniform(3e3, 1e4, (500, 2))]),
        jnp.float32,
    )
    run = jax.jit(lambda x, c: waves.sample(lay, x, 57.3, c, 0.02), static_argnums=1)
    ker, ref = run(xz, _cfg(gpu_kernel=mode)), run(xz, _cfg(gpu_kernel="off"))
    np.testing.assert_allclose(np.asarray(ker.height), np.asarray(ref.height), atol=2e-5)
    np.testing.assert_allclose(np.asarray(ker.normal), np.asarray(ref.normal), atol=2e-5)
    np.testing.assert_allclose(
        np.asarray(ker.vertical_velocity), np.asarray(ref.vertical_velocity), atol=1e-4
    )


@pytest.mark.parametrize("mode", MODES)
def test_exact_kernel_under_vmap_batched_layers_and_min_wavelength(mode, rng):
    """A fleet's vmap (one kernel over every boat's points), per-boat layers (the jnp form) and
    a per-boat minimum wavelength, against the jnp path; the filter acts."""
    prof = _profile(DIRECTIONAL)
    xz = jnp.asarray(rng.uniform(-100, 100, (6, 9, 2)), jnp.float32)
    mw = jnp.asarray([0.0, 5.0, 10.0, 40.0, 0.0, 100.0], jnp.float32)
    amps = jnp.asarray([1.0, 0.5, 1.2, 0.8, 1.0, 0.3], jnp.float32)

    def shared(c):
        lay = waves.effective_layers(prof)
        s = jax.vmap(lambda p, m: waves.sample(lay, p, 9.1, c, 0.02, m))(xz, mw)
        return s.height, s.vertical_velocity

    def per_boat(c):
        lay = jax.vmap(lambda a: waves.effective_layers(prof.replace(amplitude_multiplier=a)))(amps)
        s = jax.vmap(lambda ly, p, m: waves.sample(ly, p, 9.1, c, 0.02, m))(lay, xz, mw)
        return s.height, s.vertical_velocity

    for fn in (shared, per_boat):
        ker = jax.jit(fn, static_argnums=0)(_cfg(gpu_kernel=mode))
        ref = jax.jit(fn, static_argnums=0)(_cfg(gpu_kernel="off"))
        assert ker[0].shape == (6, 9)
        for a, b in zip(ker, ref, strict=True):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=1e-4)
    plain = waves.sample(waves.effective_layers(prof), xz[3], 9.1, _cfg(gpu_kernel=mode), 0.02)
    assert np.max(np.abs(np.asarray(plain.height) - np.asarray(ker[0])[3])) > 1e-2


def test_packed_term_coefficients_are_the_kernels_own_products(monkeypatch, rng):
    """The coefficients read from the packed constants (gerstner_kernel.EXACT_PACKED_TERMS) are
    the products the kernel would form itself: the interpreted kernel gives the same float32
    bits either way, with a minimum wavelength too; the packed rows hold every term in order."""
    lay = waves.effective_layers(_profile(DIRECTIONAL))
    xz = jnp.asarray(rng.uniform(-300, 300, (700, 2)), jnp.float32)
    mw = jnp.float32(12.0)
    out = {}
    for packed in (True, False):
        monkeypatch.setattr(gk, "EXACT_PACKED_TERMS", packed)
        s = jax.jit(lambda x: waves.sample(lay, x, 31.7, _cfg(gpu_kernel="interpret"), 0.02, mw))(
            xz
        )
        out[packed] = [np.asarray(v) for v in (s.height, s.normal, s.vertical_velocity)]
    for a, b in zip(out[True], out[False], strict=True):
        np.testing.assert_array_equal(a, b)
    # one layer's row against the closed forms: ∂³Y/∂p³'s xxx term −A k³ dx³ and ∂X/∂t's
    # x term Q A ω dx (on the sine)
    qa, amp, k, om, dx, dz = 0.3, 0.7, 0.25, 1.9, 0.6, -0.8
    coefs = dict(
        zip([t[0] for t in gk.TERMS], gk.term_coefficients(qa, amp, k, om, dx, dz), strict=True)
    )
    assert coefs["tyxxx"] == pytest.approx(-amp * k**3 * dx**3)
    assert coefs["vx"] == pytest.approx(qa * om * dx)
    assert dict((t[0], t[1]) for t in gk.TERMS)["vx"] is True
    assert [t[0] for t in gk.TERMS if t[2]] == [
        "dx",
        "dz",
        "jxx",
        "jxz",
        "jzz",
        "gx",
        "gz",
        "txxx",
        "txxz",
        "txzz",
        "tzzz",
    ]


def test_exact_kernel_derivatives_are_the_jnp_paths(rng):
    """Derivatives through the kernel's sample (points and profile, forward mode: the custom_jvp
    rule; reverse mode is JAX's transpose of it, as for the finite-difference kernel) are the
    jnp path's, and finite."""
    prof = _profile(DIRECTIONAL)
    xz = jnp.asarray(rng.uniform(-100, 100, (64, 2)), jnp.float32)
    tangents = (jnp.asarray(rng.normal(size=(64, 2)), jnp.float32), jnp.float32(0.5))

    def jvp(mode):
        def f(p, a):
            lay = waves.effective_layers(prof.replace(amplitude_multiplier=a))
            s = waves.sample(lay, p, 3.3, _cfg(gpu_kernel=mode), 0.02)
            return s.height, s.normal, s.vertical_velocity

        return jax.jit(lambda p, a: jax.jvp(f, (p, a), tangents)[1])(xz, jnp.float32(1.1))

    ker, ref = jvp("interpret"), jvp("off")
    for a, b in zip(ker, ref, strict=True):
        assert np.all(np.isfinite(np.asarray(a)))
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-5)
    assert np.max(np.abs(np.asarray(ker[0]))) > 0.1  # the tangents are not all zero


def test_a_radial_sea_evaluates_the_root(rng):
    """Where a radial layer is active the root's values are evaluated (its direction moves with
    the point): "extrapolate" gives the "evaluate" numbers exactly, with and without a kernel."""
    lay = waves.effective_layers(_profile(RADIAL))
    xz = jnp.asarray(rng.uniform(-100, 100, (128, 2)), jnp.float32)
    run = jax.jit(lambda p, c: waves.sample(lay, p, 2.0, c, 0.02).height, static_argnums=1)
    out = {
        (root, m): run(xz, _cfg(2, gpu_kernel=m).replace(exact_root=root))
        for root in ("extrapolate", "evaluate")
        for m in ("interpret", "off")
    }
    for v in out.values():
        np.testing.assert_array_equal(np.asarray(v), np.asarray(out["evaluate", "off"]))


def test_bad_exact_root_values_are_errors():
    """(The scenario key's fault: tests/test_scenario_errors.py.)"""
    lay = waves.effective_layers(_profile(DIRECTIONAL))
    with pytest.raises(ValueError, match="exact_root"):
        waves.sample(lay, jnp.zeros((3, 2)), 0.0, _cfg().replace(exact_root="taylor"), 0.02)


def test_the_exact_kernel_lowers_for_cuda_from_any_machine(monkeypatch):
    """Lowered for CUDA on a CPU-only machine (Pallas' Triton lowering runs): one kernel; with
    gerstner_kernel.EXACT_ON_AUTO off, "auto" lowers none."""
    from cuda_target import abstract_gpu

    monkeypatch.setattr(waves.jax, "default_backend", lambda: "gpu")
    lay = waves.effective_layers(waves.reference_profile())
    args = (lay, jnp.zeros((100, 2), jnp.float32), jnp.float32(1.0))
    for on, count in ((True, 1), (False, 0)):
        monkeypatch.setattr(gk, "EXACT_ON_AUTO", on)
        f = jax.jit(lambda ly, p, t: waves.sample(ly, p, t, _cfg(), 0.02))
        with abstract_gpu():  # jax 0.11 needs a target GPU to lower Triton for
            text = f.trace(*args).lower(lowering_platforms=("cuda",)).as_text()
        assert text.count("__gpu$xla.gpu.triton") == count

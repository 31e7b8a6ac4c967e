"""The finite-difference sampler's GPU kernel (wavejax.gerstner_kernel): interpreted on any device
(exact sin/cos), against the float64 NumPy reference of SPEC §3.3 and against the jnp path; on an
NVIDIA GPU also the compiled kernel with the hardware's approximate sin/cos ("auto")."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from test_waves_core import _np_height, _np_layers

from wavejax import gerstner_kernel as gk
from wavejax import waves

DIRECTIONAL = [
    {"wavelength": 60.0, "amplitude": 2.0, "steepness": 0.5, "direction": 0.0},
    {"wavelength": 30.0, "amplitude": 1.0, "steepness": 0.7, "direction": 20.0},
    {"wavelength": 8.0, "amplitude": 0.25, "steepness": 0.5, "direction": 90.0},
    {"wavelength": 3.0, "amplitude": 0.05, "steepness": 0.4, "direction": 200.0},
]
RADIAL = DIRECTIONAL + [
    {
        "wavelength": 25.0,
        "amplitude": 0.4,
        "steepness": 0.6,
        "direction": 0.0,
        "mode": 1,
        "origin": (300.0, -200.0),
    }
]
MODES = ["interpret"] + (["auto"] if jax.default_backend() == "gpu" else [])


def _profile(layers):
    return waves.make_profile(
        layers,
        amplitude_multiplier=1.3,
        wavelength_multiplier=0.9,
        steepness_multiplier=1.2,
        position_offset=(3.0, -2.0),
        offset_velocity=(0.5, 0.25),
    )


def _fd_reference(L, xz, t, dt, d, iters, off_at):
    h0 = _np_height(L, xz, t, iters, off_at(t))
    hx = _np_height(L, xz + [d, 0.0], t, iters, off_at(t))
    hz = _np_height(L, xz + [0.0, d], t, iters, off_at(t))
    hp = _np_height(L, xz, t - dt, iters, off_at(t - dt))
    n = np.stack([-(hx - h0) / d, np.ones_like(h0), -(hz - h0) / d], -1)
    return h0, n / np.linalg.norm(n, axis=-1, keepdims=True), (h0 - hp) / dt


def _off_at(t):
    return np.array([3.0, -2.0]) + np.array([0.5, 0.25]) * t


@pytest.mark.parametrize("shared", [False, True], ids=["own_phases", "shared_phases"])
def test_kernel_matches_the_float64_reference_in_float64(x64, rng, shared, monkeypatch):
    """The kernel's arithmetic (the packed constants, the tile split, the time's tile phases, the
    offset drift, the rounds) is SPEC §3.3's: interpreted in float64, to 1e-9 m, far out too;
    in both forms of the phases (gerstner_kernel.SHARE_PHASES)."""
    monkeypatch.setattr(gk, "SHARE_PHASES", shared)
    lay = waves.effective_layers(_profile(DIRECTIONAL))
    L = _np_layers(DIRECTIONAL, 1.3, 0.9, 1.2)
    xz = np.concatenate([rng.uniform(-150, 150, (300, 2)), rng.uniform(5e3, 2e4, (100, 2))])
    t, dt, d = 123.7, 0.02, 0.5
    for iters in (0, 1, 3):
        cfg = waves.SamplingConfig(
            height_iterations=iters, normal_sample_offset=d, gpu_kernel="interpret"
        )
        s = jax.jit(lambda x, cfg=cfg: waves.sample(lay, x, t, cfg, dt))(jnp.asarray(xz))
        h0, n, vv = _fd_reference(L, xz, t, dt, d, iters, _off_at)
        np.testing.assert_allclose(np.asarray(s.height), h0, atol=1e-9)
        np.testing.assert_allclose(np.asarray(s.normal), n, atol=1e-8)
        np.testing.assert_allclose(np.asarray(s.vertical_velocity), vv, atol=2e-7)


@pytest.mark.parametrize("shared", [False, True], ids=["own_phases", "shared_phases"])
@pytest.mark.parametrize("mode", MODES)
def test_kernel_matches_the_jnp_path_in_float32(mode, rng, shared, monkeypatch):
    """float32: the kernel ("interpret": exact sin/cos; "auto" on a GPU: the hardware's
    approximate ones) against the jnp path, and both against the float64 reference."""
    monkeypatch.setattr(gk, "SHARE_PHASES", shared)
    lay = waves.effective_layers(_profile(DIRECTIONAL))
    L = _np_layers(DIRECTIONAL, 1.3, 0.9, 1.2)
    xz = np.concatenate([rng.uniform(-300, 300, (2000, 2)), rng.uniform(3e3, 1e4, (500, 2))])
    # the reference at the float32 numbers themselves (1e4 m is 1e-3 m apart in float32)
    xz = xz.astype(np.float32).astype(np.float64)
    t, dt = float(np.float32(57.3)), float(np.float32(0.02))
    cfg = waves.SamplingConfig(height_iterations=3)
    run = jax.jit(lambda x, cfg: waves.sample(lay, x, t, cfg, dt), static_argnums=1)
    ker = run(jnp.asarray(xz, jnp.float32), cfg.replace(gpu_kernel=mode))
    ref = run(jnp.asarray(xz, jnp.float32), cfg.replace(gpu_kernel="off"))
    h0, n, _ = _fd_reference(L, xz, t, dt, 0.5, 3, _off_at)
    err = np.abs(np.asarray(ker.height, np.float64) - h0)
    err_jnp = np.abs(np.asarray(ref.height, np.float64) - h0)
    # float32 (the layers' float32 wavenumbers alone: 6e-8 of k · 300 m is 2e-5 rad, of
    # k · 1e4 m 5e-4 rad), and no worse than the jnp path's
    assert np.max(err[:2000]) < 1e-4, np.max(err[:2000])
    assert np.max(err) < 1.5 * np.max(err_jnp) + 1e-6, (np.max(err), np.max(err_jnp))
    np.testing.assert_allclose(np.asarray(ker.height), np.asarray(ref.height), atol=1e-5)
    np.testing.assert_allclose(np.asarray(ker.normal)[:2000], n[:2000], atol=1e-4)
    np.testing.assert_allclose(np.asarray(ker.normal), np.asarray(ref.normal), atol=1e-4)
    np.testing.assert_allclose(
        np.asarray(ker.vertical_velocity), np.asarray(ref.vertical_velocity), atol=1e-3
    )


@pytest.mark.parametrize("mode", MODES)
def test_kernel_under_vmap_batched_layers_and_min_wavelength(mode, rng):
    """A fleet's vmap over boats (one kernel over every boat's points, via custom_vmap), one set
    of layers per boat (the jnp form), and a per-boat minimum wavelength, against the jnp path."""
    prof = _profile(DIRECTIONAL)
    xz = jnp.asarray(rng.uniform(-100, 100, (6, 9, 2)), jnp.float32)
    mw = jnp.asarray([0.0, 5.0, 10.0, 40.0, 0.0, 100.0], jnp.float32)
    amps = jnp.asarray([1.0, 0.5, 1.2, 0.8, 1.0, 0.3], jnp.float32)
    t = 9.1
    cfg = waves.SamplingConfig(height_iterations=3)

    def shared(c):
        lay = waves.effective_layers(prof)
        return jax.vmap(lambda p, m: waves.sample(lay, p, t, c, 0.02, m).height)(xz, mw)

    def per_boat(c):
        lay = jax.vmap(lambda a: waves.effective_layers(prof.replace(amplitude_multiplier=a)))(amps)
        return jax.vmap(lambda ly, p, m: waves.sample(ly, p, t, c, 0.02, m).height)(lay, xz, mw)

    for fn in (shared, per_boat):
        ker = jax.jit(fn, static_argnums=0)(cfg.replace(gpu_kernel=mode))
        ref = jax.jit(fn, static_argnums=0)(cfg.replace(gpu_kernel="off"))
        assert ker.shape == (6, 9)
        np.testing.assert_allclose(np.asarray(ker), np.asarray(ref), atol=1e-5)
    # the filter acts: without it boat 3's height differs
    plain = jax.jit(
        lambda: (
            waves.sample(
                waves.effective_layers(prof), xz[3], t, cfg.replace(gpu_kernel=mode), 0.02
            ).height
        )
    )()
    assert np.max(np.abs(np.asarray(plain) - np.asarray(ker)[3])) > 1e-2


def test_kernel_derivatives_are_the_jnp_paths(rng):
    """Gradients through the kernel's sample (w.r.t. points and the profile) are exactly those
    of the jnp path (custom_jvp), and finite."""
    prof = _profile(DIRECTIONAL)
    xz = jnp.asarray(rng.uniform(-100, 100, (64, 2)), jnp.float32)

    def loss(p, a, mode):
        lay = waves.effective_layers(prof.replace(amplitude_multiplier=a))
        s = waves.sample(
            lay, p, 3.3, waves.SamplingConfig(height_iterations=3, gpu_kernel=mode), 0.02
        )
        return jnp.sum(s.height**2) + jnp.sum(s.normal[..., 0]) + jnp.sum(s.vertical_velocity)

    grads = {
        m: jax.jit(jax.grad(loss, argnums=(0, 1)), static_argnums=2)(xz, 1.1, m)
        for m in ("interpret", "off")
    }
    for a, b in zip(grads["interpret"], grads["off"], strict=True):
        assert np.all(np.isfinite(np.asarray(a)))
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-6, atol=1e-6)


def test_radial_seas_and_other_modes_take_the_jnp_path(rng):
    """Where the kernel does not apply (an active radial layer, the exact mode), "interpret"
    gives the jnp path's numbers exactly; "auto" on a CPU-only install is the jnp program."""
    xz = jnp.asarray(rng.uniform(-100, 100, (128, 2)), jnp.float32)
    lay_r = waves.effective_layers(_profile(RADIAL))
    lay_d = waves.effective_layers(_profile(DIRECTIONAL))
    for lay, kw in ((lay_r, {}), (lay_d, dict(height_mode=waves.HEIGHT_EXACT))):
        out = {
            m: jax.jit(
                lambda p, m=m, lay=lay, kw=kw: (
                    waves.sample(lay, p, 2.0, waves.SamplingConfig(gpu_kernel=m, **kw), 0.02).height
                )
            )(xz)
            for m in ("interpret", "off")
        }
        np.testing.assert_array_equal(np.asarray(out["interpret"]), np.asarray(out["off"]))
    if jax.default_backend() != "gpu":
        texts = {
            m: jax.jit(
                lambda p, m=m: (
                    waves.sample(lay_d, p, 2.0, waves.SamplingConfig(gpu_kernel=m), 0.02).height
                )
            )
            .lower(xz)
            .as_text()
            for m in ("auto", "off")
        }
        assert texts["auto"] == texts["off"]


def test_bad_gpu_kernel_values_are_errors():
    """(The scenario key's fault: tests/test_scenario_errors.py.)"""
    lay = waves.effective_layers(_profile(DIRECTIONAL))
    with pytest.raises(ValueError, match="gpu_kernel"):
        waves.sample(lay, jnp.zeros((3, 2)), 0.0, waves.SamplingConfig(gpu_kernel="on"), 0.02)


def test_kernel_pads_a_ragged_point_count(rng):
    """Point counts that are not a multiple of the block: padded, the padding dropped."""
    lay = waves.effective_layers(_profile(DIRECTIONAL))
    for m in (0, 1, gk.BLOCK - 1, gk.BLOCK + 3):
        xz = jnp.asarray(rng.uniform(-50, 50, (m, 2)), jnp.float32)
        cfg = waves.SamplingConfig(height_iterations=2)
        a = waves.sample(lay, xz, 1.0, cfg.replace(gpu_kernel="interpret"), 0.02).height
        b = waves.sample(lay, xz, 1.0, cfg.replace(gpu_kernel="off"), 0.02).height
        assert a.shape == (m,)
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=1e-5)


def test_the_kernel_lowers_for_cuda_from_any_machine(monkeypatch):
    """The sampler and a work-unit fleet lower for CUDA on a CPU-only machine with the kernel in
    (Pallas' Triton lowering runs then, so a primitive it lacks fails here, not on a GPU)."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))
    import run as bench_run
    from cuda_target import abstract_gpu

    from wavejax import fleet

    monkeypatch.setattr(waves.jax, "default_backend", lambda: "gpu")
    lay = waves.effective_layers(waves.reference_profile())
    f = jax.jit(lambda ly, p, t: waves.sample(ly, p, t, waves.SamplingConfig(), 0.02))
    args = (lay, jnp.zeros((100, 2), jnp.float32), jnp.float32(1.0))
    with abstract_gpu():  # jax 0.11 needs a target GPU to lower Triton for
        text = f.trace(*args).lower(lowering_platforms=("cuda",)).as_text()
    assert text.count("__gpu$xla.gpu.triton") == 1
    config, params, state, _ = bench_run.build_fleet("work_unit", 8, jnp.float32)
    g = jax.jit(lambda p, s: fleet.rollout(config, p, s, 2))
    with abstract_gpu():
        text = g.trace(params, state).lower(lowering_platforms=("cuda",)).as_text()
    assert text.count("__gpu$xla.gpu.triton") == 1

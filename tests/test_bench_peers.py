"""The benchmark peers compute what they claim (bench/numpy_peer.py, bench/mujoco_peer.py).

The NumPy peer is checked against ``wavejax.fleet.step`` from the same initial state (a small
work-unit fleet from the scenario loader), step by step in float32: positions, rotations,
velocities, forces, torques, submerged ratios and the NPC inputs. The tolerances follow from
float32 rounding: a boat's vertical force is a sum of ~1e4 N terms (rounding ~1e-3 N each), and a
height difference of ~1e-5 m between the tiled and the naive phase moves buoyancy by
19.62 · 1000 N/m · 1e-5 m / 8 probes ≈ 0.03 N per probe; the positions integrate those forces for
a few steps. In float64 the initial WaterForces (which the loader computes anyway) must agree to
round-off: the same formulas, rounded differently only where wavejax tiles the phases.
"""

import os
import sys

import jax
import numpy as np
import pytest

BENCH = os.path.join(os.path.dirname(__file__), "..", "bench")
if BENCH not in sys.path:
    sys.path.insert(0, BENCH)

import numpy_peer  # noqa: E402
import run as bench_run  # noqa: E402

from wavejax import fleet, waves  # noqa: E402
from wavejax.io import scenario  # noqa: E402

N_BOATS = 24
STEPS = 5


def _load(dtype):
    import jax.numpy as jnp

    return scenario.load(str(bench_run.WORK_UNIT), boats_override=N_BOATS, dtype=jnp.dtype(dtype))


@pytest.fixture(scope="module")
def loaded32():
    """The work unit with N_BOATS boats, float32 (loading compiles the initial ForceResult)."""
    return _load(np.float32)


def _initial_forces(loaded, dtype, tol):
    """The initial ForceResult (SPEC §8: WaterForces and the filters at the initial pose, at
    t = 0, nothing advanced) of the peer against the one the loader computed with wavejax."""
    config, params, state, _ = loaded
    p, s = numpy_peer.from_wavejax(config, params, state, dtype)
    lay = numpy_peer.effective_layers(p, s.amplitude)
    z = np.zeros_like(s.pos)
    f0, t0, sub0, _, _ = numpy_peer.water_forces(p, lay, s, 0.0, z, z)
    np.testing.assert_allclose(f0, np.asarray(state.last.force), atol=tol["force"], rtol=0)
    np.testing.assert_allclose(t0, np.asarray(state.last.torque), atol=tol["torque"], rtol=0)
    np.testing.assert_allclose(sub0, np.asarray(state.last.submerged_ratio), atol=tol["sub"])
    # not vacuous: the boats float (some probes wet, some dry) and the forces are large
    assert np.any((sub0 > 0) & (sub0 < 1))
    assert np.max(np.abs(f0)) > 1e3
    return p, s


def _compare(loaded, dtype, tol):
    import jax.numpy as jnp

    config, params, state, _ = loaded
    p, s = _initial_forces(loaded, dtype, tol)
    inputs = fleet.no_inputs(N_BOATS, jnp.dtype(dtype))
    moved = 0.0
    for i in range(STEPS):
        state, out = fleet.step_jit(config, params, state, inputs)
        s, o = numpy_peer.step(p, s)
        ctx = f"step {i}, {np.dtype(dtype).name}"
        np.testing.assert_allclose(
            o["throttle"], np.asarray(out["throttle"]), atol=tol["input"], err_msg=ctx
        )
        np.testing.assert_allclose(
            o["turning"], np.asarray(out["turning"]), atol=tol["input"], err_msg=ctx
        )
        np.testing.assert_allclose(
            o["force"], np.asarray(out["force"]), atol=tol["force"], rtol=0, err_msg=ctx
        )
        np.testing.assert_allclose(
            o["torque"], np.asarray(out["torque"]), atol=tol["torque"], rtol=0, err_msg=ctx
        )
        np.testing.assert_allclose(
            o["submerged_ratio"], np.asarray(out["submerged_ratio"]), atol=tol["sub"], err_msg=ctx
        )
        np.testing.assert_allclose(
            s.pos, np.asarray(state.body.position), atol=tol["pos"], rtol=0, err_msg=ctx
        )
        np.testing.assert_allclose(
            s.rot, np.asarray(state.body.rotation), atol=tol["rot"], rtol=0, err_msg=ctx
        )
        np.testing.assert_allclose(
            s.vel, np.asarray(state.body.velocity), atol=tol["vel"], rtol=0, err_msg=ctx
        )
        np.testing.assert_allclose(
            s.avel, np.asarray(state.body.angular_velocity), atol=tol["vel"], rtol=0, err_msg=ctx
        )
        np.testing.assert_allclose(
            s.push_f, np.asarray(state.forces.push_force), atol=tol["force"], rtol=0, err_msg=ctx
        )
        np.testing.assert_array_equal(s.waypoint, np.asarray(state.npc.waypoint), err_msg=ctx)
        moved = max(moved, float(np.max(np.abs(s.vel))))
    # the comparison is not vacuous: the boats move, some are wet and some dry, waves push
    assert moved > 0.05
    assert np.any(s.last_sub > 0) and np.any(s.last_sub < 1)
    assert np.max(np.abs(s.push_f)) > 1.0


def test_numpy_peer_matches_wavejax_float32(loaded32):
    """The whole step, STEPS steps, at float32 tolerance (see the module docstring)."""
    _compare(
        loaded32,
        np.float32,
        {
            "force": 1.0,
            "torque": 1.0,
            "input": 1e-5,
            "pos": 1e-5,
            "rot": 1e-6,
            "vel": 1e-4,
            "sub": 1e-6,
        },
    )


def test_numpy_peer_water_forces_float64(x64):
    """WaterForces in float64: the same formulas agree to round-off (the tiled phases round
    differently, ~1e-12 m). Only the initial ForceResult, which the loader computes anyway: a
    float64 step program would cost a second full-step compile (~30 s of CPU) for the same
    formulas the float32 rollout above already checks step by step."""
    _initial_forces(_load(np.float64), np.float64, {"force": 1e-6, "torque": 1e-6, "sub": 1e-12})


def test_numpy_peer_refuses_what_it_does_not_implement(loaded32):
    config, params, state, _ = loaded32
    with pytest.raises(ValueError, match="finite-difference"):
        numpy_peer.from_wavejax(
            config.replace(sampling=waves.SamplingConfig(normal_mode=1)), params, state
        )
    with pytest.raises(ValueError, match="LOD"):
        numpy_peer.from_wavejax(config.replace(lod=True), params, state)


def test_exact_surface_reference_matches_wavejax_exact_mode(x64):
    """The accuracy sweep's host reference agrees with wavejax's exact mode in float64."""
    import jax.numpy as jnp

    layers = waves.effective_layers(waves.reference_profile())
    rng = np.random.default_rng(3)
    xz = rng.uniform(-300, 300, (64, 2))
    t = rng.uniform(0, 50, 64)
    h, n, v = bench_run.exact_surface(layers, xz, t)
    cfg = waves.SamplingConfig(height_mode=1, normal_mode=1)
    s = jax.jit(lambda p, tt: waves.sample(layers, p, tt, cfg, 0.02))(
        jnp.asarray(xz), jnp.asarray(t)
    )
    np.testing.assert_allclose(h, np.asarray(s.height), atol=1e-8)
    np.testing.assert_allclose(n, np.asarray(s.normal), atol=1e-8)
    np.testing.assert_allclose(v, np.asarray(s.vertical_velocity), atol=1e-7)


def test_tiled_fleet_matches_the_loader(loaded32):
    """bench/run.py's tiled fleet has the loader's config and per-boat parameters, and its spawn
    the loader's distribution (a disk of radius 300 m)."""
    config, params, state, info = bench_run.build_fleet("work_unit", N_BOATS)
    l_config, l_params, l_state, _ = loaded32
    assert config == l_config
    for a, b in zip(
        jax.tree_util.tree_leaves(params), jax.tree_util.tree_leaves(l_params), strict=True
    ):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert jax.tree_util.tree_structure(state) == jax.tree_util.tree_structure(l_state)
    r = np.linalg.norm(np.asarray(state.body.position)[:, [0, 2]], axis=-1)
    assert np.all(r <= 300.0)
    pos, _ = bench_run.spawn("lod", 1000)
    d = np.linalg.norm(pos - pos[0], axis=-1)
    assert np.mean(d <= 100.0) == pytest.approx(0.1, abs=0.002)
    assert np.all((d <= 100.0) | (d > 260.0))


def test_mujoco_peer_steps_the_boxes():
    import mujoco_peer

    r = mujoco_peer.bench(10, steps=5, repeats=1, boxes_per_model=4)
    assert r["simulated_boxes"] == 12 and r["nbatch"] == 3
    assert r["finite"] and r["boat_steps_per_s"] > 0
    assert r["time_advanced_s"] == pytest.approx(5 * mujoco_peer.DT)


def test_trace_scopes_read_both_jax_op_name_forms():
    """harness.op_scope_of names a kernel's stage from its HLO op_name, in jax 0.10's
    ``closed_call`` form (this machine) and jax 0.11's ``eval_jaxpr`` form (the GPU image)."""
    import harness

    of = harness.op_scope_of
    assert (
        of("jit(run)/while/body/eval_jaxpr/physics/vmap(probe_sampling)/cond/branch_0_fun/add")
        == "physics/probe_sampling"
    )
    assert (
        of("jit(run)/while/body/closed_call/physics/vmap(probe_sampling)/mul")
        == "physics/probe_sampling"
    )
    assert of("jit(run)/while/body/eval_jaxpr/cheap_tiers/scatter-add") == "cheap_tiers"
    assert of("jit(run)/while/body/eval_jaxpr/physics/vmap()/mul") == "physics"
    assert of("jit(run)/while/body/add") is None


def test_both_branch_fusions_found_in_hlo_text():
    """harness.fusions_of_both_branches finds a fusion where XLA made a select of a lax.cond's
    two branches, not one that only nests a cond inside a branch; and the sampler's compiled
    program, layers traced, has none (its radial branch stays a branch)."""
    import harness
    import jax
    import jax.numpy as jnp

    from wavejax import waves

    op = 'metadata={{op_name="jit(run)/while/body/eval_jaxpr/cheap_tiers/vmap()/{}/mul"}}'
    both = (
        "%fused_add (p: f32[4]) -> f32[4] {\n  %a = f32[4] multiply(%p, %p), "
        + op.format("cond/branch_0_fun")
        + "\n  %b = f32[4] multiply(%a, %p), "
        + op.format("cond/branch_1_fun")
        + "\n}\n"
    )
    nested = (
        "%fused_mul (p: f32[4]) -> f32[4] {\n  %a = f32[4] multiply(%p, %p), "
        + op.format("cond/branch_1_fun")
        + "\n  %b = f32[4] multiply(%a, %p), "
        + op.format("cond/branch_1_fun/cond/branch_0_fun")
        + "\n}\n"
    )
    assert harness.fusions_of_both_branches(both + nested) == ["fused_add"]
    assert harness.fusions_of_both_branches(nested) == []
    lay = waves.effective_layers(waves.reference_profile())
    xz = jnp.zeros((64, 2), jnp.float32)
    txt = (
        jax.jit(lambda ly, p: jax.vmap(lambda q: waves.height(ly, q, 0.5))(p))
        .lower(lay, xz)
        .compile()
        .as_text()
    )
    assert " conditional(" in txt
    assert harness.fusions_of_both_branches(txt) == []

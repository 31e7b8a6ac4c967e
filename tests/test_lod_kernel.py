"""The cheap LOD tiers' GPU kernel (wavejax.lod_kernel), interpreted on any device: a fleet step
that runs it gives the states of the step's own ``jnp`` path, with every tier, every kind of
move (an NPC on its route, an idle NPC standing still, a boat without a driver coasting) and a
fleet whose size is not a multiple of the kernel's block. The sea's normals are analytic, so that
the sampler runs its ``jnp`` path in both runs (its own kernels are tested in
test_gerstner_kernel.py) and the LOD kernel is the one difference."""

import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from wavejax import fleet, lod_kernel
from wavejax.io import config as cfgio
from wavejax.io import scenario

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CONFIGS = os.path.join(ROOT, "configs")
STEPS = 30
# "auto" (the compiled kernel, the hardware's sine and cosine) only where a GPU runs the tests
MODES = ["interpret"] + (["auto"] if jax.default_backend() == "gpu" else [])

FLEET = """
dt: 0.02
seed: 7
sea: {{profile: {configs}/waves/reference.yaml, height_iterations: 3, normal_mode: analytic}}
boat_types: {{npc: {configs}/boats/npc.yaml}}
routes:
  loop: {{waypoints: [[-60, -60], [60, -60], [60, 60]], ping_pong: false}}
lod: {{reference: 0, distances: [30, 70], hysteresis: 5}}
boats:
  - type: npc
    position: [0, 0, 0]
    route: loop
  - type: npc
    count: 250
    spawn: {{center: [0, 0, 0], radius: 150}}
    route: loop
  - type: npc
    count: 20
    spawn: {{center: [0, 0, 0], radius: 150}}
    driver: npc
  - type: npc
    count: 20
    spawn: {{center: [0, 0, 0], radius: 150}}
    driver: none
"""


@pytest.fixture(scope="module")
def fleet_file(tmp_path_factory):
    p = tmp_path_factory.mktemp("lodk") / "fleet.yaml"
    p.write_text(FLEET.format(configs=CONFIGS))
    return str(p)


def _run(path, gpu_kernel, **lod):
    data = cfgio.read_yaml(path)
    data["lod"] = dict(data["lod"], **lod)
    data["sea"] = dict(data["sea"], gpu_kernel=gpu_kernel)
    config, params, state, _ = scenario.load_data(data, path)
    outputs = ("lod_tier", "lod_overflow", "npc_state")
    run = jax.jit(lambda p, s: fleet.rollout(config, p, s, STEPS, outputs=outputs))
    return config, params, state, run


def _cheap_inputs(state, rng, tri_rows=None):
    """Every input the cheap tiers read, drawn so that each case occurs: tilted rotations, a
    steering point near or far, each move, and triangle boats among the single-point ones (in
    the first ``tri_rows`` boats only, when given)."""
    from wavejax import math as wm

    n = state.tier.shape[0]
    f32 = lambda a: jnp.asarray(a, jnp.float32)  # noqa: E731
    pos = np.asarray(state.body.position) + rng.normal(0, 1, (n, 3))
    rot = wm.quat_from_euler_deg(
        f32(rng.uniform(-30, 30, n)), f32(rng.uniform(-180, 180, n)), f32(rng.uniform(-30, 30, n))
    )
    body = state.body.replace(
        position=f32(pos), rotation=rot, velocity=f32(rng.normal(0, 3, (n, 3)))
    )
    steer = pos[:, [0, 2]] + rng.normal(0, 1, (n, 2)) * rng.choice([0.01, 1.0, 30.0], (n, 1))
    kind = rng.integers(0, 3, n)  # 0: coast, 1: still, 2: moving
    tier = jnp.asarray(rng.integers(1, 3, n), jnp.int32)
    is_tri = (tier == 1) & jnp.asarray(rng.uniform(size=n) < 0.8)
    if tri_rows is not None:
        is_tri = is_tri & (jnp.arange(n) < tri_rows)
    return (
        body,
        f32(steer),
        jnp.asarray(kind == 2),
        jnp.asarray(kind >= 1),
        is_tri,
        tier,
    )


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize(
    "tri_cap,radial", [(0, False), (24, False), (1000, True)], ids=["masked", "buffer", "radial"]
)
def test_cheap_tiers_kernel_matches_the_jnp_path(fleet_file, rng, tri_cap, radial, mode):
    """One call of the cheap tiers, both ways: the kernel (interpreted, or compiled on a GPU)
    and the fleet step's own path, for random inputs of every case; with the triangle boats by
    selects over the fleet (no buffer; they are all in the kernel's first block, so that its
    second block takes the branch without the triangle's queries), in a buffer smaller than
    them (overflow counted), and in a large one with a radial layer active (the kernel's
    ``jnp`` branch)."""
    from test_gerstner_kernel import RADIAL, _profile

    from wavejax import waves

    data = cfgio.read_yaml(fleet_file)
    data["lod"] = dict(data["lod"], triangle_capacity=tri_cap)
    data["sea"] = dict(data["sea"], gpu_kernel=mode)
    config, params, state, _ = scenario.load_data(data, fleet_file)
    stats, s_axis = fleet._boat_axis(params.stats, state.tier.shape[0])
    assert s_axis is None
    layers, l_axis = fleet._layers_for(config, params, state.sea, state.body.position)
    if radial:
        layers = waves.effective_layers(_profile(RADIAL))
        assert bool(waves._any_radial(layers))
    step = jnp.asarray(37, jnp.int32)
    t = step.astype(jnp.float32) * config.dt
    tri_rows = lod_kernel.BLOCK if tri_cap == 0 else None
    x = fleet.CheapInputs(step, t, *_cheap_inputs(state, rng, tri_rows))
    assert fleet._lod_kernel_mode(config, None, None, jnp.float32) == mode
    n_tri = np.asarray(x.is_tri)
    assert n_tri.sum() > 0 and (tri_rows is None or not n_tri[tri_rows:].any())

    def both(stats, layers, x):
        return (
            fleet._cheap_tiers_kernel(mode, config, stats, layers, x),
            fleet._cheap_tiers(config, stats, None, layers, None, x),
        )

    got, want = jax.jit(both)(stats, layers, x)
    (gb, go), (wb, wo) = jax.device_get((got, want))
    assert int(go) == int(wo)
    if tri_cap == 24:
        assert int(wo) > 0
    for name in ("position", "rotation", "velocity", "angular_velocity"):
        np.testing.assert_allclose(
            getattr(gb, name), getattr(wb, name), rtol=0, atol=2e-5, err_msg=name
        )


def test_kernel_gives_the_jnp_path_states(fleet_file):
    """A rollout with the kernel, as the benchmark's LOD fleet has it (both buffers), keeps
    the states of one without."""
    caps = {"capacity": 40, "triangle_capacity": 40}
    config, params, state, run_k = _run(fleet_file, "interpret", **caps)
    n = state.tier.shape[0]
    assert n % lod_kernel.BLOCK != 0  # a partial last block
    # The kernel path is the one taken: shared stats and sea, the iterated height mode.
    assert fleet._lod_kernel_mode(config, None, None, jnp.float32) == "interpret"
    jaxpr = str(
        jax.make_jaxpr(lambda p, s: fleet.step(config, p, s, fleet.no_inputs(n)))(params, state)
    )
    assert jaxpr.count("pallas_call") == 1  # the LOD kernel (the sampler's analytic: jnp)
    fk, ok = jax.device_get(run_k(params, state))
    _, _, _, run_j = _run(fleet_file, "off", **caps)
    fj, oj = jax.device_get(run_j(params, state))

    tiers = np.asarray(oj["lod_tier"])
    assert {0, 1, 2} <= set(np.unique(tiers).tolist())
    states = np.asarray(oj["npc_state"])
    assert len(np.unique(states[-1])) >= 2  # moving and idle NPCs
    np.testing.assert_array_equal(np.asarray(ok["lod_tier"]), tiers)
    np.testing.assert_array_equal(np.asarray(ok["lod_overflow"]), np.asarray(oj["lod_overflow"]))
    for a, b in zip(jax.tree_util.tree_leaves(fj), jax.tree_util.tree_leaves(fk), strict=True):
        a, b = np.asarray(a), np.asarray(b)
        if np.issubdtype(a.dtype, np.floating):
            np.testing.assert_allclose(b, a, rtol=1e-4, atol=1e-4)
        else:
            np.testing.assert_array_equal(b, a)
    # The cheap boats moved: the comparison is not of boats at rest.
    cheap = tiers[-1] != 0
    moved = np.linalg.norm(
        fj.body.position[cheap] - np.asarray(state.body.position)[cheap], axis=-1
    )
    assert np.median(moved) > 0.5


def test_gradients_through_the_kernel_are_the_jnp_paths(fleet_file, rng):
    """The kernel has no derivatives of its own: differentiated, the cheap tiers give the
    ``jnp`` path's gradients (what the tuner needs), with the kernel's values."""
    data = cfgio.read_yaml(fleet_file)
    data["lod"] = dict(data["lod"], triangle_capacity=24)
    data["sea"] = dict(data["sea"], gpu_kernel="interpret")
    config, params, state, _ = scenario.load_data(data, fleet_file)
    stats, _ = fleet._boat_axis(params.stats, state.tier.shape[0])
    layers, _ = fleet._layers_for(config, params, state.sea, state.body.position)
    step = jnp.asarray(37, jnp.int32)
    t = step.astype(jnp.float32) * config.dt
    x = fleet.CheapInputs(step, t, *_cheap_inputs(state, rng))
    w = jnp.asarray(rng.normal(size=x.body.position.shape), jnp.float32)

    def loss(fn, speed, position):
        st = stats.replace(lod=stats.lod.replace(align_speed=speed))
        out, _ = fn(st, x.replace(body=x.body.replace(position=position)))
        return jnp.sum(w * out.position) + jnp.sum(out.rotation[:, 1:])

    def fast(st, xx):
        return fleet._cheap_tiers_fast("interpret", config, st, layers, xx)

    def ref(st, xx):
        return fleet._cheap_tiers(config, st, None, layers, None, xx)

    args = (stats.lod.align_speed, x.body.position)
    (vk, gk), (vj, gj) = jax.jit(
        lambda *a: (
            jax.value_and_grad(lambda *b: loss(fast, *b), argnums=(0, 1))(*a),
            jax.value_and_grad(lambda *b: loss(ref, *b), argnums=(0, 1))(*a),
        )
    )(*args)
    np.testing.assert_allclose(float(vk), float(vj), rtol=1e-5)
    for a, b in zip(gk, gj, strict=True):
        assert np.all(np.isfinite(np.asarray(a)))
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-6)
    assert float(np.abs(np.asarray(gk[0])).max()) > 0  # the smoothing speed moves the poses

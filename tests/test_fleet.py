"""The fleet step (SPEC §12): one program, traced once for a mixed fleet, whose carry keeps its
tree, shapes and dtypes. The long rollout, save and resume and the trajectory file are in
test_fleet_long.py."""

import functools
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from wavejax import fleet
from wavejax.io import scenario

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CONFIGS = os.path.join(ROOT, "configs")

SMALL = """
dt: 0.02
steps: 100
seed: 3
sea: {{profile: {configs}/waves/reference.yaml, height_iterations: 3}}
boat_types: {{player: {configs}/boats/player.yaml, npc: {configs}/boats/npc.yaml}}
routes:
  loop: {{waypoints: [[-40, -40], [40, -40], [40, 40]], ping_pong: false}}
obstacles:
  - {{shape: sphere, center: [0, 0, 60], radius: 6}}
collisions: true
lod: {{reference: 0, distances: [40, 80], hysteresis: 5}}
player: 0
boats:
  - type: player
    position: [0, 0, 0]
    inputs: {{throttle: [[0, 1.0]], turning: [[0, 0.0], [0.5, 0.5]]}}
  - type: npc
    count: 11
    spawn: {{center: [0, 0, 0], radius: 60}}
    route: loop
    chase_target: 0
  - type: npc
    position: [20, 0, 20]
    overrides: {{mass: 700}}
    route: loop
"""


@pytest.fixture(scope="module")
def small_scenario(tmp_path_factory):
    d = tmp_path_factory.mktemp("scn")
    p = d / "small.yaml"
    p.write_text(SMALL.format(configs=CONFIGS))
    return str(p)


@pytest.fixture(scope="module")
def small_step(small_scenario):
    """The small scenario loaded once and its step jitted once, with a count of its traces: the
    tests that step this config (the trace check, the masked LOD run) share one compiled program
    (each compile of the fleet step is ~30 s of the suite's CPU)."""
    config, params, state, _ = scenario.load(small_scenario)
    traces = {"n": 0}

    def f(p, s, i):
        traces["n"] += 1
        return fleet.step(config, p, s, i)

    return config, params, state, jax.jit(f), traces


def test_mixed_fleet_step_traced_once(small_step):
    config, params, state, jf, traces = small_step
    # A mixed fleet: per-boat stats with a leading axis of N (three kinds: player, npc, npc+mass).
    assert params.stats.hull.mass.shape == (13,)
    assert len(set(np.asarray(params.stats.hull.mass).tolist())) == 3
    # The count covers every call of the shared step in this module (the masked LOD run's too,
    # when it ran first, with other param values): one trace in all.
    inp = fleet.no_inputs(13)
    s1, out1 = jf(params, state, inp)
    s2, _ = jf(params, s1, inp)
    heavier = params.replace(
        stats=params.stats.replace(
            hull=params.stats.hull.replace(mass=params.stats.hull.mass * 1.1)
        )
    )
    s3, out3 = jf(heavier, s2, inp)
    jax.block_until_ready(s3)
    assert traces["n"] == 1
    # The carry keeps its tree, shapes and dtypes from step to step.
    assert jax.tree_util.tree_structure(s1) == jax.tree_util.tree_structure(state)
    for a, b in zip(jax.tree_util.tree_leaves(s1), jax.tree_util.tree_leaves(state), strict=True):
        assert a.shape == b.shape and a.dtype == b.dtype
    assert int(s3.step) == 3
    assert np.all(np.isfinite(np.asarray(out3["position"])))


# `--boats` rescaling is checked through the command line in test_fleet_long.py (the 13-boat
# rescale of the NPC fleet), which needs no extra compile of its own.


def _with_lod(path, **lod):
    from wavejax.io import config as cfgio

    data = cfgio.read_yaml(path)
    data["lod"] = dict(data["lod"], **lod)
    config, params, state, _ = scenario.load_data(data, path)
    return config, params, state


def test_compacted_lod_equals_masked_lod(small_scenario, small_step):
    """The compacted buffers (``lod.capacity``, ``lod.triangle_capacity``) change the cost, not
    the result: the same fleet with every tier present gives the masked run's states, and a
    buffer too small counts its overflow instead of failing."""
    steps = 60
    small_config, _, _, shared_step, traces = small_step
    inp = fleet.no_inputs(13)  # what fleet.rollout feeds every step when given no inputs
    # Distances [20, 45] over a 60 m spawn disk: all three tiers at once.
    runs = {}
    for name, caps in {
        "masked": {},
        "compact": {"capacity": 8, "triangle_capacity": 8},
        "tiny": {"capacity": 1, "triangle_capacity": 1},
    }.items():
        config, params, state = _with_lod(small_scenario, distances=[20, 45], **caps)
        if not caps:
            # The distances are per-boat params: the masked run is the small scenario's own
            # config, so it steps through the shared compiled step (no compile of its own).
            assert config == small_config
            one = shared_step
        else:
            one = functools.partial(fleet.step_jit, config)
        # ``steps`` calls of one jitted step: what fleet.rollout scans, kept per step.
        rows = []
        for _ in range(steps):
            state, out = one(params, state, inp)
            rows.append({k: out[k] for k in ("lod_tier", "lod_overflow", "position")})
        stacked = jax.tree_util.tree_map(lambda *x: np.stack(x), *jax.device_get(rows))
        runs[name] = jax.device_get(state), stacked
    assert traces["n"] == 1  # the new distances are values: the shared step did not retrace
    (fm, om), (fc, oc), (ft, ot) = runs["masked"], runs["compact"], runs["tiny"]
    tiers = np.asarray(om["lod_tier"])
    assert {0, 1, 2} <= set(np.unique(tiers).tolist())
    np.testing.assert_array_equal(tiers, np.asarray(oc["lod_tier"]))
    assert int(np.max(oc["lod_overflow"])) == 0
    for a, b in zip(jax.tree_util.tree_leaves(fm), jax.tree_util.tree_leaves(fc), strict=True):
        if np.issubdtype(np.asarray(a).dtype, np.floating):
            np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=2e-4, atol=2e-4)
        else:
            np.testing.assert_array_equal(np.asarray(b), np.asarray(a))
    # One slot per buffer for ~4 full and ~4 triangle boats: overflow counted, nothing breaks.
    # Each boat that ran a cheaper path than its tier is counted once: the full-physics boats
    # beyond the one slot, and the tier-1 boats that missed the triangle slot (at most all of
    # them, at least all but one).
    over = np.asarray(ot["lod_overflow"])
    t_tiny = np.asarray(ot["lod_tier"])
    n_full, n_tri = np.sum(t_tiny == 0, axis=1), np.sum(t_tiny == 1, axis=1)
    base = np.maximum(n_full - 1, 0)
    assert np.all(over >= base + np.maximum(n_tri - 1, 0)) and np.all(over <= base + n_tri)
    assert np.max(over) > 0
    assert np.all(np.isfinite(np.asarray(ft.body.position)))


CHEAP = """
dt: 0.02
steps: 30
seed: 0
sea: {{profile: {configs}/waves/reference.yaml}}
boat_types: {{player: {configs}/boats/player.yaml, npc: {configs}/boats/npc.yaml}}
routes: {{loop: {{waypoints: [[0, 0], [200, 0], [200, 200]], ping_pong: false}}}}
lod: {{reference: 0, distances: [100, 250], hysteresis: 10}}
boats:
  - {{type: player, position: [0, 0, 0], driver: none}}
  - {{type: npc, position: [400, 0, 400], chase_target: 0}}
  - {{type: npc, position: [-400, 0, 400], route: loop}}
  - {{type: npc, position: [-400, 0, -400], route: loop}}
  - {{type: player, position: [150, 0, 0], driver: none}}
"""


@pytest.fixture(scope="module")
def cheap_fleet(tmp_path_factory):
    p = tmp_path_factory.mktemp("cheap") / "cheap.yaml"
    p.write_text(CHEAP.format(configs=CONFIGS))
    return scenario.load(str(p))[:3]


def test_idle_and_anchored_npcs_stand_still_in_a_cheap_tier(cheap_fleet):
    """SPEC §9: idle and anchor feed zero input, so with physics off (LOD) their fallback move
    stands still, while an NPC on its route moves toward its waypoint at
    ``fallback_move_speed``. An anchor dropped in a cheap tier is down (at the boat's position)
    when physics resumes."""
    config, params, state = cheap_fleet
    n = 5
    anchor_boat_2 = fleet.no_inputs(n).replace(npc_command=np.array([0, 0, 1, 0, 0], np.int32))
    s, out = fleet.step_jit(config, params, state, anchor_boat_2)
    np.testing.assert_array_equal(np.asarray(out["lod_tier"])[1:4], [2, 2, 2])
    np.testing.assert_array_equal(np.asarray(out["npc_state"])[:4], [0, 0, 3, 1])
    assert bool(s.dynamics.anchored[2]) and not bool(s.dynamics.anchored[3])
    p0 = np.asarray(state.body.position, np.float64)
    np.testing.assert_allclose(np.asarray(s.dynamics.anchor_point[2]), p0[2], atol=1e-4)
    for _ in range(29):
        s, out = fleet.step_jit(config, params, s, fleet.no_inputs(n))
    xz = np.asarray(out["position"], np.float64)[:, [0, 2]]
    np.testing.assert_array_equal(xz[1:3], p0[1:3][:, [0, 2]])  # idle, anchored: not a mm
    speed = float(np.asarray(params.stats.npc.fallback_move_speed).reshape(-1)[3])
    moved = np.linalg.norm(xz[3] - p0[3][[0, 2]])
    np.testing.assert_allclose(moved, speed * 30 * 0.02, rtol=1e-4)
    assert bool(s.dynamics.anchored[2])


def test_a_tilted_cheap_boat_keeps_its_yaw(cheap_fleet):
    """SPEC §11, SimpleWaterAlign in triangle mode: the rotation follows the plane's up with the
    yaw kept (swing-twist). Boat 4 (no driver, 150 m out: triangle tier) does not turn, so its
    twist about +Y stays 0 while the waves tilt it. (Taking the heading angle for the twist
    turned it by −74° in these 150 steps: on a tilted boat the two differ, and the error fed
    back every step.)"""
    config, params, s = cheap_fleet
    twist, tilt = [], []
    for _ in range(150):
        s, out = fleet.step_jit(config, params, s, fleet.no_inputs(5))
        q = np.asarray(out["rotation"], np.float64)[4]
        twist.append(2.0 * np.arctan2(q[2], q[0]))
        tilt.append(np.degrees(np.arccos(np.clip(1 - 2 * (q[1] ** 2 + q[3] ** 2), -1, 1))))
    assert int(np.asarray(out["lod_tier"])[4]) == 1
    assert max(tilt) > 2.0  # the waves do tilt it
    np.testing.assert_allclose(np.asarray(twist), 0.0, atol=1e-5)


def test_rollout_takes_specs_argument_order(small_step, monkeypatch):
    """SPEC §12 writes ``rollout(params, state, inputs, n)``; the code's ``(…, n, inputs)`` and
    that order trace to the same program (so give the same run), and a step count that is not an
    int is refused. One order is compiled and run; the others are compared as jaxprs (tracing
    only: three compiles of the rollout were a minute and a half of the suite)."""
    config, params, state, _, _ = small_step
    base = fleet.no_inputs(13)
    inp = base.replace(override=jnp.ones((13,), bool), throttle=jnp.full((13,), 0.5))
    # The step under a jit of its own inside the scan: its jaxpr, with the same argument types in
    # all three orders, is traced once and reused (a trace of the 13-boat step is ~5 s), and the
    # compared texts still hold it whole (a call's jaxpr prints inline). The scan, its length,
    # how the inputs reach the step (a [T] axis or a constant) are each order's own trace.
    monkeypatch.setattr(fleet, "step", jax.jit(fleet.step, static_argnums=0))

    def run(*order):
        return lambda p, s: fleet.rollout(config, p, s, *order, ("position",))

    traced = jax.jit(run(5, inp)).trace(params, state)
    a = traced.lower().compile()(params, state)
    pa = np.asarray(a[1]["position"])
    assert pa.shape == (5, 13, 3)
    assert np.all(np.isfinite(pa)) and np.any(pa[-1] != np.asarray(state.body.position))
    want = str(traced.jaxpr)
    assert "scan" in want and "length=5" in want and "13,3" in want.replace(" ", "")
    for order in ((inp, 5), (np.int64(5), inp)):  # SPEC's order; a NumPy count is a count
        assert str(jax.make_jaxpr(run(*order))(params, state)) == want, order
    with pytest.raises(TypeError, match="step count must be an int"):
        fleet.rollout(config, params, state, 5.0)


def test_rollout_upto_runs_any_count_through_one_program(monkeypatch):
    """``rollout_upto`` (``wavejax run``'s chunks): one executable for every step count up to
    its length, the step traced once; 3 steps then 2 from there give the 5-step call's rows and
    state bit for bit,
    the rows past the count are zeros, and 5 steps equal ``fleet.rollout``'s (the quickstart's
    boat, with inputs that change every step: a ``[5]`` time axis)."""
    config, params, state, _ = scenario.load(os.path.join(CONFIGS, "scenarios", "quickstart.yaml"))
    keys = ("position", "throttle")
    inp = fleet.no_inputs(1)
    inp = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (5,) + x.shape), inp).replace(
        override=jnp.ones((5, 1), bool),
        throttle=jnp.linspace(0.2, 1.0, 5)[:, None],
        turning=jnp.linspace(-0.5, 0.5, 5)[:, None],
    )
    later = jax.tree_util.tree_map(lambda x: jnp.roll(x, -3, axis=0), inp)  # steps 3, 4 first
    traces, step = [], fleet.step

    def counted_step(*args):
        traces.append("step")
        return step(*args)

    monkeypatch.setattr(fleet, "step", counted_step)

    def f(p, s, n, i):
        traces.append("rollout")
        return fleet.rollout_upto(config, p, s, 5, n, inputs=i, outputs=keys)

    run = jax.jit(f)
    s5, o5 = jax.device_get(run(params, state, 5, inp))
    s3, o3 = jax.device_get(run(params, state, 3, inp))
    s2, o2 = jax.device_get(run(params, s3, 2, later))
    assert traces == ["rollout", "step"]  # the buffers' shapes cost no second trace
    assert o5["position"].shape == (5, 1, 3)
    assert not np.any(o3["position"][3:]) and not np.any(o2["position"][2:])
    for k in keys:
        np.testing.assert_array_equal(np.concatenate([o3[k][:3], o2[k][:2]]), o5[k])
    for a, b in zip(jax.tree_util.tree_leaves(s2), jax.tree_util.tree_leaves(s5), strict=True):
        np.testing.assert_array_equal(a, b)
    assert int(s5.step) == 5 and np.all(np.diff(o5["throttle"][:, 0]) > 0)
    ref_state, ref = jax.jit(lambda p, s: fleet.rollout(config, p, s, 5, inp, outputs=keys))(
        params, state
    )
    for k in keys:
        np.testing.assert_allclose(o5[k], np.asarray(ref[k]), rtol=0, atol=1e-6)
    np.testing.assert_allclose(
        s5.body.velocity, np.asarray(ref_state.body.velocity), rtol=0, atol=1e-6
    )


PROPS = """
dt: 0.02
steps: 40
seed: 0
sea: {{profile: {configs}/waves/reference.yaml, height_iterations: 4}}
boat_types: {{npc: {configs}/boats/npc.yaml}}
lod: {{reference: 0, distances: [100, 250], hysteresis: 10}}
boats:
  - {{type: npc, position: [0, 0, 0], yaw: 0, driver: input, velocity: [0, 0, 4.0],
     inputs: {{throttle: [[0, 1.0]], turning: [[0, 0.3]]}},
     overrides: {{props: [{{input: speed, mode: target_angle, max_angle: 40, angle_speed: 3}},
                         {{input: horizontal_speed, mode: target_angle, max_angle: 40,
                           angle_speed: 3}}]}}}}
  - {{type: npc, position: [150, 0.3, 20], yaw: 30, driver: none, velocity: [1.0, 0.0, 2.0],
     overrides: {{props: [{{input: speed, mode: target_angle, max_angle: 40, angle_speed: 3}},
                         {{input: horizontal_speed, mode: target_angle, max_angle: 40,
                           angle_speed: 3}}]}}}}
"""


def test_props_read_the_steps_resulting_speed(tmp_path, x64):
    """BoatProp runs in LateUpdate, after all physics (the design document): a target-angle prop
    on ``speed`` / ``horizontal_speed`` moves toward ``|v| / max_speed · max_angle`` with ``v``
    the velocity the step ends with, for a full-physics boat (after the applier) and for a
    cheap-tier one (its fallback velocity)."""
    import math

    p = tmp_path / "props.yaml"
    p.write_text(PROPS.format(configs=CONFIGS))
    config, params, state, _ = scenario.load(str(p), dtype=jnp.float64)
    inputs = scenario.default_inputs(config, params, state)
    # max_speed per boat kind ([1] here: both boats are one kind), as the fleet step takes it
    vmax = np.broadcast_to(np.asarray(jax.vmap(fleet._max_speed)(params.stats)), (2,))
    a, max_angle = 1.0 - math.exp(-3.0 * 0.02), math.radians(40.0)
    step = jax.jit(fleet.step, static_argnums=0)
    gap_before = 0.0
    for _ in range(30):
        new, _ = step(config, params, state, inputs)
        used = (np.asarray(new.props.angle) - np.asarray(state.props.angle) * (1 - a)) / (
            a * max_angle
        )  # [N, 2]: the speed inputs the props moved toward
        v_new, v_old = np.asarray(new.body.velocity), np.asarray(state.body.velocity)
        want = (
            np.stack(
                [np.linalg.norm(v_new, axis=-1), np.linalg.norm(v_new[:, [0, 2]], axis=-1)], -1
            )
            / vmax[:, None]
        )
        np.testing.assert_allclose(used, want, atol=1e-9)
        gap_before = max(
            gap_before, float(np.max(np.abs(used[0, 0] - np.linalg.norm(v_old[0]) / vmax[0])))
        )
        state = new
    assert np.asarray(state.tier).tolist() == [0, 1]
    assert gap_before > 1e-4  # the test tells the step's result from the velocity before it


def test_init_state_refuses_a_ring_shorter_than_the_smoothing(small_scenario):
    """A ring buffer shorter than a boat's wave_push_smoothing_frames would average fewer frames
    than asked (audit, session 18): fleet.init_state refuses it, naming the rule."""
    from wavejax import forces

    config, params, state, info = scenario.load(small_scenario)
    need = forces.ring_size_for(params.stats.forces)
    assert need >= 2
    with pytest.raises(ValueError, match=r"ring_size >= every boat's wave_push_smoothing_frames"):
        fleet.init_state(config, params, state.body, state.sea.reference, ring_size=need - 1)

"""The dynamic applier on MuJoCo MJX (SPEC §7 "dynamic"): the generated model, MJX against a
float64 NumPy reference of MuJoCo's Euler step, agreement with the manual applier on calm water
and in waves, re-sync and inactive boats, and a scenario with `applier: dynamic` driving boats
into a wall at their top speed.

Cost: MJX programs are slow to compile on a CPU, so the file compiles exactly two: the
two-applier harness below (no obstacles) and the scenario's fleet rollout (with a wall). Both
are compiled with XLA's backend optimisation level 0, which halves compile time here and does
not change float32 results beyond rounding.
"""

import os

import jax
import jax.numpy as jnp
import mujoco  # the mjx extra (the test command installs every extra)
import numpy as np
import pytest
from np_reference import np_qmul

from wavejax import applier as A
from wavejax import boats, collisions, fleet, forces, struct, waves
from wavejax import math as wm
from wavejax import mjx_applier as M
from wavejax.body import BodyState, Pending
from wavejax.io import scenario
from wavejax.io.config import ConfigError

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CONFIGS = os.path.join(ROOT, "configs")
DT = 0.02
STEPS = 250  # 5 s
FAST_COMPILE = {"xla_backend_optimization_level": 0}


def _npc():
    return boats.load_boat(os.path.join(CONFIGS, "boats", "npc.yaml"))


# ----------------------------------------------------------------------------- no compile


def test_options_are_validated():
    assert M.options_from_dict(None) == M.MJXOptions()
    o = M.options_from_dict({"substeps": 2, "iterations": 6, "max_depenetration_velocity": 5})
    assert (o.substeps, o.iterations, o.max_depenetration_velocity) == (2, 6, 5.0)
    with pytest.raises(ValueError) as err:
        M.options_from_dict(
            {"substeps": 0, "iterations": 2.5, "colour": 1, "solimp": [0.9, 1.5, 0.001, 0.5, 2]}
        )
    msg = str(err.value)
    for key in ("mjx.substeps", "mjx.iterations", "mjx.colour", "mjx.solimp"):
        assert key in msg


def test_scenario_applier_key_is_validated(tmp_path):
    """``applier: manual | dynamic`` per scenario; anything else is refused with the file, the
    key and the rule (before any boat is built)."""
    path = tmp_path / "bad.yaml"
    data = {
        "boat_types": {"npc": os.path.join(CONFIGS, "boats", "npc.yaml")},
        "applier": "rigidbody",
        "boats": [{"type": "npc"}],
    }
    with pytest.raises(ConfigError) as err:
        scenario.load_data(data, str(path))
    msg = str(err.value)
    assert "bad.yaml" in msg and "applier" in msg and "manual or dynamic" in msg, msg


def test_bounciness_maps_to_a_damping_ratio():
    # e = exp(-ζπ/sqrt(1-ζ²)) inverted; 0 is critically damped.
    for e in (0.1, 0.5, 0.9):
        z = M.restitution_damping_ratio(e)
        assert np.isclose(np.exp(-z * np.pi / np.sqrt(1 - z * z)), e, rtol=1e-12)
    assert M.restitution_damping_ratio(0.0) == 1.0
    k, b = M.contact_solref(0.5, 0.02, 0.5)
    w = 0.5 / 0.02
    assert np.isclose(-k, w * w) and np.isclose(-b, 2 * M.restitution_damping_ratio(0.5) * w)


def test_generated_model_has_the_hull_and_the_obstacles():
    npc = _npc()
    hull = npc.hull.replace(center_of_mass=(0.1, -0.2, 0.3))
    obstacles = [
        {"shape": "sphere", "center": [5.0, 0.0, 1.0], "radius": 2.0},
        {
            "shape": "box",
            "center": [0.0, 0.0, 30.0],
            "half_extents": [4.0, 3.0, 1.0],
            "rotation": [np.cos(0.3), 0.0, np.sin(0.3), 0.0],
        },
        {"shape": "capsule", "a": [-5.0, 0.0, 0.0], "b": [-5.0, 0.0, 10.0], "radius": 1.5},
    ]
    m = mujoco.MjModel.from_xml_string(
        M.model_xml(hull, obstacles, dt=DT, friction=0.1, bounciness=0.5)
    )
    boat = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "boat")
    g = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "hull")
    mass = float(np.asarray(hull.mass))
    assert np.isclose(m.body_mass[boat], mass)
    np.testing.assert_allclose(m.body_inertia[boat], np.asarray(hull.inertia) * mass, rtol=1e-6)
    np.testing.assert_allclose(m.body_ipos[boat], 0.0, atol=1e-12)  # the body frame is the com
    np.testing.assert_allclose(m.geom_pos[g], [-0.1, 0.2, -0.3], atol=1e-12)
    np.testing.assert_allclose(m.geom_size[g], 0.5 * np.asarray(hull.size), rtol=1e-12)
    np.testing.assert_allclose(m.opt.gravity, 0.0)
    assert np.isclose(m.opt.timestep, DT)
    assert m.ngeom == 4 and m.nbody == 2 and m.njnt == 1
    types = [mujoco.mjtGeom(t) for t in m.geom_type[:3]]
    assert types == [
        mujoco.mjtGeom.mjGEOM_SPHERE,
        mujoco.mjtGeom.mjGEOM_BOX,
        mujoco.mjtGeom.mjGEOM_CAPSULE,
    ]
    np.testing.assert_allclose(m.geom_quat[1], [np.cos(0.3), 0, np.sin(0.3), 0], atol=1e-7)
    np.testing.assert_allclose(m.geom_friction[:, 0], 0.1)
    np.testing.assert_allclose(m.geom_solref[g], M.contact_solref(0.5, DT, 0.5), rtol=1e-6)


def test_mixed_kinds_stack_only_the_fields_that_differ():
    npc = _npc()
    light = npc.replace(hull=npc.hull.replace(mass=700.0, size=(2.4, 1.0, 5.0)))
    n = 3
    bodies = BodyState(
        position=jnp.zeros((n, 3)),
        rotation=jnp.tile(wm.quat_identity(), (n, 1)),
        velocity=jnp.zeros((n, 3)),
        angular_velocity=jnp.zeros((n, 3)),
    )
    static, state = M.build([npc, light], [0, 1, 0], bodies, [], collisions.CollisionParams(), DT)
    axes = jax.tree_util.tree_flatten(static.model_axes, is_leaf=lambda x: x is None)[0]
    assert static.model.body_mass.shape == (2, 2)  # [kinds, bodies]
    np.testing.assert_allclose(static.model.body_mass[:, 1], [1000.0, 700.0])
    assert static.model.geom_size.shape[0] == 2
    assert 0 < sum(a == 0 for a in axes) < len(axes) // 4  # most fields are shared
    np.testing.assert_array_equal(static.kind_index, [0, 1, 0])
    assert {static: 1}[static] == 1 and static != M.build(  # hashed by identity
        [npc], [0] * n, bodies, [], collisions.CollisionParams(), DT
    )[0]
    assert state.qpos.shape == (n, 7) and state.qvel.shape == (n, 6)


# ----------------------------------------------------------------------------- the harness
# One program: WaterForces for 2N bodies (N on the manual applier, N on MJX), the document's
# manual integrator, the momentum-conserving manual integrator and MJX, scanned for 5 s.

WAVE_OF = np.array([0, 0, 1, 1, 1])  # calm, calm, waves, waves, waves


def _harness():
    npc = _npc()
    stats = boats.fleet_stats([npc], [0])
    st1 = jax.tree_util.tree_map(lambda x: x[0], stats)
    calm = waves.effective_layers(struct.to_arrays(waves.calm_profile()))
    ref = waves.effective_layers(struct.to_arrays(waves.reference_profile()))
    layers = jax.tree_util.tree_map(lambda a, b: jnp.stack([a, b])[jnp.asarray(WAVE_OF)], calm, ref)
    n = len(WAVE_OF)
    rot = wm.quat_from_yaw(jnp.asarray([0.0, 0.5, 0.3, 2.0, -1.0]))
    rot = rot.at[1].set(wm.quat_normalize(jnp.asarray([1.0, 0.1, 0.2, -0.05])))
    bodies = BodyState(
        position=jnp.asarray([[0, 0.5, 0], [5, -0.3, 5], [0, 0, 0], [30, 0, -20], [-50, 0, 70.0]]),
        rotation=rot,
        velocity=jnp.zeros((n, 3)).at[3].set(jnp.asarray([1.0, 0.0, 2.0])),
        angular_velocity=jnp.zeros((n, 3)).at[1].set(jnp.asarray([0.3, 0.1, -0.2])),
    )
    static, mst = M.build(
        [npc], [0] * n, bodies, [], collisions.CollisionParams(), DT, collisions=False
    )
    features = forces.features_for(stats.forces)
    fs0 = jax.tree_util.tree_map(
        lambda x: jnp.broadcast_to(x, (3 * n,) + x.shape),
        forces.init_force_state(forces.DEFAULT_RING_SIZE),
    )
    lay3 = jax.tree_util.tree_map(lambda x: jnp.concatenate([x, x, x]), layers)

    def cf(b, lay, fs, t):
        return forces.compute_forces(
            st1.hull,
            st1.forces,
            st1.filters,
            b,
            lay,
            t,
            fs,
            Pending.zeros(()),
            DT,
            waves.SamplingConfig(),
            None,
            features,
        )

    def integ(conserve):
        return jax.vmap(
            lambda b, f, tq: A.integrate(
                st1.hull, st1.applier, b, f, tq, DT, conserve_angular_momentum=conserve
            )
        )

    def rollout(b_manual, b_mjx, mjx_state, active):
        def step(c, i):
            bm, bc, bj, fs, ms = c
            t = i.astype(bm.position.dtype) * DT
            b3 = jax.tree_util.tree_map(lambda a, b, d: jnp.concatenate([a, b, d]), bm, bc, bj)
            res, fs = jax.vmap(cf, in_axes=(0, 0, 0, None))(b3, lay3, fs, t)
            part = [
                jax.tree_util.tree_map(lambda x, k=k: x[k * n : (k + 1) * n], res) for k in range(3)
            ]
            bm = integ(False)(bm, part[0].force, part[0].torque)
            bc = integ(True)(bc, part[1].force, part[1].torque)
            bj, ms = M.fleet_step(static, st1, None, ms, bj, part[2], active, DT)
            return (bm, bc, bj, fs, ms), (bm, bc, bj, part[2].force, part[2].torque)

        init = (b_manual, b_manual, b_mjx, fs0, mjx_state)
        return jax.lax.scan(step, init, jnp.arange(STEPS))

    args = (bodies, bodies, mst, jnp.ones((n,), bool))
    compiled = jax.jit(rollout).lower(*args).compile(FAST_COMPILE)
    return {
        "compiled": compiled,
        "bodies": bodies,
        "mst": mst,
        "static": static,
        "stats": st1,
        "n": n,
        "out": compiled(*args),
    }


@pytest.fixture(scope="module")
def harness():
    return _harness()


def _tilt_deg(qa, qb):
    ua, ub = np.asarray(wm.up(jnp.asarray(qa))), np.asarray(wm.up(jnp.asarray(qb)))
    return np.degrees(np.arccos(np.clip(np.sum(ua * ub, -1), -1.0, 1.0)))


def _heading_deg(qa, qb):
    ha = np.asarray(wm.heading(jnp.asarray(qa)))
    hb = np.asarray(wm.heading(jnp.asarray(qb)))
    return np.degrees(np.arccos(np.clip(np.sum(ha * hb, -1), -1.0, 1.0)))


def _np_mat(q):
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def _np_mujoco_euler(com, q, v, w_world, f, tau, mass, moments, k, dt):
    """MuJoCo's Euler step of a free body whose frame is its centre of mass, in float64 (written
    from MuJoCo's documentation): body-frame angular velocity with the gyroscopic bias,
    ``v += F/m dt``, ``ω_b += I⁻¹ (τ_b − ω_b × I ω_b) dt``, then the position with the new
    velocities, ``q ← q ⊗ exp(ω_b dt)``; then wavejax's damping factor ``k``."""
    wb = _np_mat(q).T @ w_world
    out = []
    for fi, ti in zip(f, tau, strict=True):
        tb = _np_mat(q).T @ ti
        v = v + fi / mass * dt
        wb = wb + (tb - np.cross(wb, moments * wb)) / moments * dt
        com = com + v * dt
        th = np.linalg.norm(wb * dt)
        dq = (
            np.array([1.0, 0, 0, 0])
            if th == 0
            else np.concatenate([[np.cos(th / 2)], np.sin(th / 2) * wb * dt / th])
        )
        q = np_qmul(q, dq)
        q = q / np.linalg.norm(q)
        v, wb = v * k, wb * k
        out.append((com.copy(), q.copy(), v.copy(), _np_mat(q) @ wb))
    return out


def test_mjx_integrates_as_mujoco_euler(harness):
    """Open loop: the forces MJX was given, integrated in float64 by MuJoCo's Euler step.
    The reference is the exact same arithmetic in float64, so the gap is float32 rounding of 250
    steps (MJX runs float32): measured here at most 2.7e-5 m (centre of mass), 5.5e-6
    (quaternion), 2.1e-6 m/s and 1.5e-5 rad/s over 5 s, with speeds up to 6.4 m/s and 3.3 rad/s;
    the tolerances are about 10x those."""
    _, (_, _, bj, f, tau) = harness["out"]
    st = harness["stats"]
    mass = float(st.hull.mass)
    moments = np.asarray(st.hull.inertia, float) * mass
    k = float(A.damping_factor(st.applier, DT))
    com_off = np.asarray(st.hull.center_of_mass, float)
    b0 = harness["bodies"]
    for i in range(harness["n"]):
        q0 = np.asarray(b0.rotation[i], float)
        ref = _np_mujoco_euler(
            np.asarray(b0.position[i], float) + _np_mat(q0) @ com_off,
            q0,
            np.asarray(b0.velocity[i], float),
            np.asarray(b0.angular_velocity[i], float),
            np.asarray(f[:, i], float),
            np.asarray(tau[:, i], float),
            mass,
            moments,
            k,
            DT,
        )
        pos = np.asarray(bj.position[:, i], float)
        rot = np.asarray(bj.rotation[:, i], float)
        com = pos + np.einsum("tij,j->ti", np.stack([_np_mat(q) for q in rot]), com_off)
        np.testing.assert_allclose(com, np.stack([r[0] for r in ref]), atol=3e-4)
        np.testing.assert_allclose(rot, np.stack([r[1] for r in ref]), atol=1e-4)
        np.testing.assert_allclose(
            np.asarray(bj.velocity[:, i]), np.stack([r[2] for r in ref]), atol=1e-4
        )
        np.testing.assert_allclose(
            np.asarray(bj.angular_velocity[:, i]), np.stack([r[3] for r in ref]), atol=2e-4
        )


def test_mjx_agrees_with_the_manual_applier(harness):
    """Closed loop over 5 s, WaterForces driving each applier from its own poses.

    - Calm water, boat dropped level (boat 0): no rotation, so MuJoCo's Euler and the manual
      semi-implicit Euler are the same arithmetic: 1e-4 m.
    - Against the momentum-conserving manual integrator (``conserve_angular_momentum``), which
      has the same rigid-body physics as MuJoCo (the gyroscopic term ω × Iω): the integrators
      differ only in how that term is discretised (explicit midpoint vs Euler, O(dt)), amplified
      by the waves. Measured 1.6 cm heave, 0.8° tilt, 0.3° heading at most: tolerance 5 cm,
      3°, 2°.
    - Against the document's integrator (no gyroscopic term): in waves the boats roll and pitch
      at up to 3 rad/s, where ω × Iω reaches ~10 kN·m against the water's torques, so the
      trajectories part. Buoyancy restores heave and tilt (measured 4.6 cm, 5°: tolerance
      15 cm, 12°); heading has no restoring force and drifts (measured 20°: bounded at 45°).
    """
    _, (bm, bc, bj, _, _) = harness["out"]
    pm, pc, pj = (np.asarray(b.position) for b in (bm, bc, bj))
    qm, qc, qj = (np.asarray(b.rotation) for b in (bm, bc, bj))
    np.testing.assert_allclose(pj[:, 0], pm[:, 0], atol=1e-4)
    np.testing.assert_allclose(qj[:, 0], qm[:, 0], atol=1e-5)
    # the calm boat settles: the same rest height for both
    assert abs(pj[-1, 0, 1] - pm[-1, 0, 1]) < 1e-4

    assert np.abs(pj - pc).max() < 0.05
    assert _tilt_deg(qj, qc).max() < 3.0
    assert _heading_deg(qj, qc).max() < 2.0

    assert np.abs(pj[..., 1] - pm[..., 1]).max() < 0.15
    assert np.linalg.norm((pj - pm)[..., [0, 2]], axis=-1).max() < 0.3
    assert _tilt_deg(qj, qm).max() < 12.0
    assert _heading_deg(qj, qm).max() < 45.0
    # the waves move the boats (the comparison is not vacuous)
    assert np.ptp(pj[:, 2:, 1], axis=0).min() > 1.0


def test_teleported_bodies_resync_and_inactive_boats_hold(harness):
    """MJX's qpos/qvel carry between steps; bodies that differ from what MJX returned last are
    re-synced (teleport, impulse, LOD hand-over); inactive boats are returned as given. The
    same compiled program runs with new values (no recompilation)."""
    c, b0, n = harness["compiled"], harness["bodies"], harness["n"]
    _, (_, _, bj_ref, _, _) = harness["out"]
    # an MJX state built for other poses: the first step must re-sync from the bodies
    elsewhere = b0.replace(
        position=b0.position + jnp.asarray([10.0, 1.0, -3.0]), velocity=b0.velocity + 1.0
    )
    _, stale = M.build(
        [_npc()], [0] * n, elsewhere, [], collisions.CollisionParams(), DT, collisions=False
    )
    _, (_, _, bj, _, _) = c(b0, b0, stale, jnp.ones((n,), bool))
    np.testing.assert_allclose(np.asarray(bj.position), np.asarray(bj_ref.position), atol=1e-4)
    np.testing.assert_allclose(np.asarray(bj.rotation), np.asarray(bj_ref.rotation), atol=1e-5)
    # boat 1 inactive: it holds its pose (its body is never changed by the loop), others as before
    active = jnp.ones((n,), bool).at[1].set(False)
    (_, _, _, _, ms), (_, _, bj, _, _) = c(b0, b0, harness["mst"], active)
    held = jax.tree_util.tree_leaves(jax.tree_util.tree_map(lambda x: x[:, 1], bj))
    given = jax.tree_util.tree_leaves(jax.tree_util.tree_map(lambda x: x[1], b0))
    for leaf, leaf0 in zip(held, given, strict=True):
        np.testing.assert_array_equal(np.asarray(leaf), np.broadcast_to(leaf0, leaf.shape))
    keep = np.asarray([0, 2, 3, 4])
    np.testing.assert_allclose(
        np.asarray(bj.position)[:, keep], np.asarray(bj_ref.position)[:, keep], atol=1e-6
    )
    assert int(ms.contacts.max()) == 0  # no obstacles in this model


# ----------------------------------------------------------------------------- a scenario

SCENARIO = """
dt: 0.02
steps: 150
seed: 0
sea: {{profile: {configs}/waves/reference.yaml, height_iterations: 3,
       ocean_max_amplitude: 0.25, amplitude_blend_speed: 50}}
boat_types: {{npc: {configs}/boats/npc.yaml}}
obstacles:
  - {{shape: box, center: [0, 0, 30], size: [80, 8, 2]}}
applier: dynamic
collisions: true
boats:
  - {{type: npc, position: [0, 0, 10], velocity: [0, 0, 12], driver: input,
     inputs: {{throttle: [[0, 1.0]]}}}}
  - {{type: npc, position: [-20, 0, 9], yaw: 30, velocity: [6, 0, 10.4], driver: input,
     inputs: {{throttle: [[0, 1.0]]}}}}
  - {{type: npc, position: [20, 0, 10], velocity: [0, 0, 12], driver: input,
     inputs: {{throttle: [[0, 1.0]]}}, overrides: {{mass: 700, size: [2.4, 1.0, 5.0]}}}}
  - {{type: npc, position: [0, 0, -60], driver: none}}
  - {{type: npc, position: [30, 0, 30.5], driver: none}}
"""
WALL_FACE, WALL_BACK = 29.0, 31.0
WALL_BOATS = [0, 1, 2]


@pytest.fixture(scope="module")
def wall_run(tmp_path_factory):
    d = tmp_path_factory.mktemp("mjx")
    path = d / "wall.yaml"
    path.write_text(SCENARIO.format(configs=CONFIGS))
    config, params, state, info = scenario.load(str(path))
    steps = info["steps"]
    fn = jax.jit(fleet.rollout, static_argnums=(0, 3))
    compiled = fn.lower(config, params, state, steps).compile(FAST_COMPILE)
    final, out = compiled(params, state)
    return {"config": config, "params": params, "state": state, "final": final, "out": out}


def test_dynamic_scenario_loads_and_rolls_out_without_nan(wall_run):
    config, state, final, out = (wall_run[k] for k in ("config", "state", "final", "out"))
    assert config.applier == "dynamic"
    assert isinstance(config.mjx, M.MJXStatic) and config.mjx.collisions
    assert config.mjx.kind_index is not None  # two kinds (the override is a kind)
    assert isinstance(state.mjx, M.MJXState)
    for k, v in out.items():
        assert np.all(np.isfinite(np.asarray(v))), k
    for leaf in jax.tree_util.tree_leaves(final):
        if jnp.issubdtype(leaf.dtype, jnp.floating):
            assert np.all(np.isfinite(np.asarray(leaf)))
    assert int(final.step) == out["position"].shape[0] == 150
    # the free boat floats: it stays near the surface and never touches anything
    assert np.abs(np.asarray(out["position"])[:, 3, 1]).max() < 2.0  # crests reach 0.9 m
    assert int(final.mjx.contacts[3]) == 0


def _hull_corners(pos, rot, size):
    h = 0.5 * np.asarray(size)
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    local = signs * h
    return pos[..., None, :] + np.asarray(
        wm.rotate(jnp.asarray(rot)[..., None, :], jnp.asarray(local))
    )


def test_boats_driven_into_a_wall_stop_and_do_not_tunnel(wall_run):
    """Three boats at full throttle, starting at their top speed of 12 m/s (head-on, 30°
    oblique, and a lighter, longer kind) on the reference sea at a quarter of its amplitude,
    against a 2 m thick wall. Within 0.2 s of touching it each boat has stopped (no speed into
    the wall; measured 3-4 steps) and bounces back with restitution near the bounciness 0.5
    (measured 0.53-0.56); the penetration, measured 0.28-0.37 m (a soft contact with one
    MuJoCo step per fleet step, see docs/appliers.md), is bounded at 0.6 m; no hull corner ever
    reaches the far face."""
    out, params = wall_run["out"], wall_run["params"]
    pos, rot, vel = (np.asarray(out[k]) for k in ("position", "rotation", "velocity"))
    sizes = np.broadcast_to(np.asarray(params.stats.hull.size), (pos.shape[1], 3))
    for i in WALL_BOATS:
        corners = np.asarray(_hull_corners(pos[:, i], rot[:, i], sizes[i]))
        front = corners[..., 2].max(-1)
        hits = np.nonzero(front > WALL_FACE - 0.05)[0]
        assert hits.size, f"boat {i} never reached the wall"
        t_hit = hits[0]
        v_in = vel[t_hit - 1, i, 2]
        assert v_in > 8.0, f"boat {i} arrived at {v_in} m/s"
        assert vel[t_hit : t_hit + 10, i, 2].min() <= 0.0, f"boat {i} did not stop"
        e = -vel[t_hit:, i, 2].min() / v_in
        stop = int(np.argmax(vel[t_hit:, i, 2] <= 0.0))
        print(
            f"\nboat {i}: arrived at {v_in:.2f} m/s, stopped after {stop} steps, restitution "
            f"{e:.3f}, penetration {front.max() - WALL_FACE:.3f} m"
        )
        assert 0.3 < e < 0.75, f"boat {i} bounced back at {e} of its speed (bounciness 0.5)"
        assert front.max() - WALL_FACE < 0.6, f"boat {i} penetrated {front.max() - WALL_FACE}"
        assert corners[..., 2].max() < WALL_BACK
        assert pos[:, i, 2].max() < WALL_FACE
    assert np.max(vel[:30, WALL_BOATS, 2]) > 11.0  # they run at the scenario speed


def test_a_boat_inside_an_obstacle_leaves_at_the_depenetration_cap(wall_run):
    """Boat 4 starts inside the wall. An uncapped soft contact would throw it out at ~200 m/s
    (penetrations of metres); the cap lets it leave at most at max_depenetration_velocity
    (10 m/s; its contact-free speed is far below), and it ends clear of the wall."""
    out, params, final = wall_run["out"], wall_run["params"], wall_run["final"]
    pos, rot, vel = (np.asarray(out[k]) for k in ("position", "rotation", "velocity"))
    speed = np.linalg.norm(vel[:, 4], axis=-1)
    print(f"\nboat 4: max speed {speed.max():.4f} m/s (cap 10)")
    # measured 9.9998: the limit plus float32 rounding (a cap slack that compounds per substep
    # showed here as 10.1 in the first step, 10.4 after 15)
    assert speed.max() <= 10.0 + 0.01
    assert speed[:10].max() > 5.0  # it was pushed out
    size = np.broadcast_to(np.asarray(params.stats.hull.size), (pos.shape[1], 3))[4]
    z = np.asarray(_hull_corners(pos[-1, 4], rot[-1, 4], size))[:, 2]
    assert z.max() < WALL_FACE or z.min() > WALL_BACK
    assert int(final.mjx.contacts[4]) == 0

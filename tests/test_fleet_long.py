"""The NPC fleet scenario over long runs (issue 6, SPEC §11-§13).

- ``rollout`` of 1,000 boats for 1,000 steps on CPU: no NaN anywhere in the outputs or the final
  state. The only non-finite numbers the state may hold are the chase distance fields' ``inf``
  (blocked or unreachable cells, by design: docs of ``wavejax.navigation``), checked cell by cell
  against a float64 Dijkstra written here.
- ``wavejax run --save-state`` at step 500 then ``--resume`` for 500 more gives the final state of
  the straight 1,000-step run to the bit, through the real command line, on a 13-boat ``--boats``
  rescale of the same scenario (one compiled chunk runner serves all three runs).
- The trajectory file has every SPEC §13 array with its shape, and the arrays obey SPEC: time,
  unit quaternions, the LOD hysteresis rule (a float64 reference from the written positions),
  the cheap tiers' zero forces and finite-difference velocities.
"""

import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from test_navigation import dijkstra  # the float64 reference of the distance fields

from wavejax import cli, drivers, fleet
from wavejax.boats import SPECIAL_KEYS
from wavejax.io import scenario, trajectory

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
NPC_FLEET = os.path.join(ROOT, "configs", "scenarios", "npc_fleet.yaml")


def test_rollout_1000_boats_1000_steps_no_nan():
    config, params, state, info = scenario.load(NPC_FLEET, boats_override=1000)
    assert state.tier.shape == (1000,)
    assert state.chase is not None and config.navigation and config.collisions and config.lod
    run = jax.jit(
        lambda p, s: fleet.rollout(
            config,
            p,
            s,
            1000,
            outputs=("position", "rotation", "velocity", "lod_tier", "npc_state"),
        )
    )
    final, out = run(params, state)
    pos = np.asarray(out["position"], np.float64)
    assert pos.shape == (1000, 1000, 3)
    for k in ("position", "rotation", "velocity"):
        assert np.all(np.isfinite(np.asarray(out[k]))), k
    np.testing.assert_allclose(
        np.linalg.norm(np.asarray(out["rotation"], np.float64), axis=-1), 1.0, atol=1e-5
    )
    # Every floating leaf of the final state: no NaN; finite except the chase fields.
    chase_fields = final.chase.fields
    for path, leaf in jax.tree_util.tree_leaves_with_path(final):
        if not jnp.issubdtype(leaf.dtype, jnp.floating):
            continue
        x = np.asarray(leaf)
        assert not np.any(np.isnan(x)), jax.tree_util.keystr(path)
        if leaf is not chase_fields:
            assert np.all(np.isfinite(x)), jax.tree_util.keystr(path)
    # The chase field is the shortest path to the goal of its last refresh: inf exactly on the
    # blocked and unreachable cells, the float64 Dijkstra length elsewhere (float32 sums of a
    # few hundred 4 m edges: 1e-4 relative).
    grid = params.nav_grid
    blocked = np.asarray(grid.blocked)
    cell = float(grid.cell)
    goal = np.asarray(final.chase.goal[0], np.float64)
    rel = (goal - np.asarray(grid.origin, np.float64)) / cell
    gij = (
        int(np.clip(np.floor(rel[1]), 0, blocked.shape[0] - 1)),
        int(np.clip(np.floor(rel[0]), 0, blocked.shape[1] - 1)),
    )
    ref = dijkstra(blocked, gij, cell)
    got = np.asarray(chase_fields[0], np.float64)
    assert np.array_equal(np.isinf(got), np.isinf(ref))
    assert np.isinf(ref).any() and np.isfinite(ref).sum() > 0.5 * ref.size
    fin = np.isfinite(ref)
    np.testing.assert_allclose(got[fin], ref[fin], rtol=1e-4, atol=1e-3)
    # The fleet actually did things: boats moved, LOD tiers and NPC states vary.
    moved = np.linalg.norm(pos[-1][:, [0, 2]] - pos[0][:, [0, 2]], axis=-1)
    assert np.median(moved) > 20.0
    assert len(np.unique(np.asarray(out["lod_tier"]))) >= 2
    assert set(np.unique(np.asarray(out["npc_state"])).tolist()) >= {drivers.FOLLOW_PATH}


# ----------------------------------------------------------------------------- save / resume


def _ref_tier(tier, d, d1, d2, h):
    """SPEC §11 hysteresis, float64: 0→1 above d1+h, 1→0 below d1−h, 1→2 above d2+h, 2→1 below
    d2−h, both bands in one step on a jump."""
    out = tier.copy()
    out = np.where(tier == 0, np.where(d > d2 + h, 2, np.where(d > d1 + h, 1, 0)), out)
    out = np.where(tier == 1, np.where(d > d2 + h, 2, np.where(d < d1 - h, 0, 1)), out)
    out = np.where(tier == 2, np.where(d < d1 - h, 0, np.where(d < d2 - h, 1, 2)), out)
    return out


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """A straight 1,000-step run and a 500 + 500 saved-and-resumed run of the 13-boat rescale,
    all through ``wavejax run`` (``cli.main``) in one process."""
    d = tmp_path_factory.mktemp("runs")
    f = {
        k: str(d / k)
        for k in (
            "full.npz",
            "full_state.npz",
            "half.npz",
            "half_state.npz",
            "res.npz",
            "res_state.npz",
        )
    }
    base = ["run", NPC_FLEET, "--boats", "13", "--chunk", "100", "--no-progress"]
    assert (
        cli.main(
            base + ["--steps", "1000", "--out", f["full.npz"], "--save-state", f["full_state.npz"]]
        )
        == 0
    )
    assert (
        cli.main(
            base + ["--steps", "500", "--out", f["half.npz"], "--save-state", f["half_state.npz"]]
        )
        == 0
    )
    assert (
        cli.main(
            base
            + [
                "--steps",
                "500",
                "--resume",
                f["half_state.npz"],
                "--out",
                f["res.npz"],
                "--save-state",
                f["res_state.npz"],
            ]
        )
        == 0
    )
    return f


def test_save_at_500_and_resume_is_bit_exact(runs):
    a, b = np.load(runs["full_state.npz"]), np.load(runs["res_state.npz"])
    leaves = sorted(k for k in a.files if k.startswith("leaf_"))
    assert len(leaves) > 50 and leaves == sorted(k for k in b.files if k.startswith("leaf_"))
    for k in leaves:
        assert a[k].dtype == b[k].dtype and a[k].shape == b[k].shape, k
        assert np.array_equal(a[k], b[k], equal_nan=True), k
    assert str(a["treedef"]) == str(b["treedef"])
    assert '"step": 1000' in str(a["meta"]) and '"step": 1000' in str(b["meta"])
    # The trajectories agree row for row too: the half run is the first 500 rows, the resumed
    # run the last 500, bit for bit.
    full, _ = trajectory.load_trajectory(runs["full.npz"])
    half, _ = trajectory.load_trajectory(runs["half.npz"])
    res, cfg = trajectory.load_trajectory(runs["res.npz"])
    assert cfg["resolved"]["start_step"] == 500
    for k in trajectory.REQUIRED:
        assert np.array_equal(full[k][:500], half[k]), k
        assert np.array_equal(full[k][500:], res[k]), k


def test_trajectory_has_every_spec_array(runs):
    arrays, cfg = trajectory.load_trajectory(runs["full.npz"])
    t, n = 1000, 13
    shapes = {
        "time": (t,),
        "position": (t, n, 3),
        "rotation": (t, n, 4),
        "velocity": (t, n, 3),
        "angular_velocity": (t, n, 3),
        "submerged_ratio": (t, n),
        "force": (t, n, 3),
        "torque": (t, n, 3),
        "throttle": (t, n),
        "turning": (t, n),
        "npc_state": (t, n),
        "lod_tier": (t, n),
    }
    for k, shp in shapes.items():
        assert arrays[k].shape == shp, k
        assert np.all(np.isfinite(arrays[k])), k
    assert cfg["resolved"]["boats"] == n and cfg["resolved"]["steps"] == t
    assert cfg["name"] == "npc_fleet" and cfg["dt"] == 0.02
    # The resolved config (SPEC §13): the entries' counts after --boats, every boat kind's stats
    # in file units with the boat file's values, the routes and the switches.
    res = cfg["resolved"]
    assert [e["count"] for e in res["boat_entries"]] == [1, 5, 4, 3]
    assert [e["kind"] for e in res["boat_entries"]] == [0, 1, 1, 1]
    assert [e["route"] for e in res["boat_entries"]] == [None, "loop", "west", "east"]
    import yaml

    for kind, name in ((0, "player"), (1, "npc")):
        with open(os.path.join(ROOT, "configs", "boats", f"{name}.yaml")) as fh:
            filed = yaml.safe_load(fh)
        scalars = {
            k: v
            for k, v in filed.items()
            if isinstance(v, (int, float)) and not isinstance(v, bool) and k not in SPECIAL_KEYS
        }
        assert len(scalars) > 5
        for k, v in scalars.items():
            assert res["boat_kinds"][kind][k] == pytest.approx(v, rel=1e-6), (name, k)
    assert res["routes"]["west"] == {
        "waypoints": [[-260.0, -200.0], [-260.0, 200.0]],
        "ping_pong": True,
    }
    assert (
        res["lod_capacity"] == 350
        and res["collisions"]
        and res["sampling"]["height_iterations"] == 3
        and res["sea"]["ocean_influence_radius"] == 60.0
    )
    dt = 0.02
    # `--boats 13` keeps the explicit player and rescales the counts 400 / 300 / 299 to 12 boats
    # in proportion (5, 4, 3): after one step each boat is still in its entry's spawn disk.
    p0 = arrays["position"][0].astype(np.float64)[:, [0, 2]]
    disks = [
        ((0.0, 40.0), 260.0, range(1, 6)),
        ((-260.0, 0.0), 120.0, range(6, 10)),
        ((240.0, 0.0), 140.0, range(10, 13)),
    ]
    for centre, radius, boats in disks:
        r = np.linalg.norm(p0[list(boats)] - np.asarray(centre), axis=-1)
        assert np.all(r <= radius + 1.0), (centre, r)
    # T rows, no row for the initial state: row k is the state after step k + 1.
    np.testing.assert_allclose(arrays["time"], dt * np.arange(1, t + 1), rtol=1e-6)
    res, _ = trajectory.load_trajectory(runs["res.npz"])
    np.testing.assert_allclose(res["time"], dt * np.arange(501, 1001), rtol=1e-6)
    q = arrays["rotation"].astype(np.float64)
    np.testing.assert_allclose(np.linalg.norm(q, axis=-1), 1.0, atol=1e-5)
    assert np.all(np.abs(arrays["throttle"]) <= 1.0) and np.all(np.abs(arrays["turning"]) <= 1.0)
    assert set(np.unique(arrays["npc_state"]).tolist()) <= {
        drivers.IDLE,
        drivers.FOLLOW_PATH,
        drivers.CHASE,
        drivers.ANCHOR,
    }
    assert np.all(arrays["npc_state"][:, 1:] != drivers.IDLE)  # every NPC has a route

    # LOD tiers follow SPEC §11 from the distances to boat 0 the step read (the previous row;
    # the scenario's lod: distances [120, 300], hysteresis 10), starting all full physics.
    tier = arrays["lod_tier"].astype(np.int64)
    pos = arrays["position"].astype(np.float64)
    d = np.linalg.norm(pos - pos[:, :1], axis=-1)
    ref = _ref_tier(tier[:-1], d[:-1], 120.0, 300.0, 10.0)
    edges = np.array([110.0, 130.0, 290.0, 310.0])
    near_edge = np.min(np.abs(d[:-1, :, None] - edges), axis=-1) < 1e-3  # float32 distances
    assert np.array_equal(tier[1:][~near_edge], ref[~near_edge])
    assert tier[0, 0] == 0 and len(np.unique(tier)) >= 2

    # Cheap tiers: no WaterForces (zero force, torque, submerged ratio), and the velocity is the
    # fallback move's finite difference of the position.
    cheap = tier > 0
    assert cheap.any() and (~cheap).any()
    for k in ("force", "torque"):
        assert np.all(arrays[k][cheap] == 0.0), k
    assert np.all(arrays["submerged_ratio"][cheap] == 0.0)
    sub = arrays["submerged_ratio"][~cheap]
    assert np.all((sub >= 0.0) & (sub <= 1.0)) and np.mean(sub > 0) > 0.9
    assert np.mean(np.linalg.norm(arrays["force"][~cheap], axis=-1) > 0) > 0.9
    fd = (pos[1:] - pos[:-1]) / dt
    c = cheap[1:]
    np.testing.assert_allclose(arrays["velocity"][1:][c], fd[c], atol=5e-3)


# ----------------------------------------------------------------------------- LOD buffers


def test_boats_rescale_grows_lod_buffers():
    """``--boats N`` above the file's 1,000 boats scales the buffers (350 and 800) by N / 1,000,
    rounded up; below it they keep the file's sizes."""
    for n, cap, tri in ((None, 350, 800), (2999, 1050, 2400), (13, 350, 800)):
        config, _, state, _ = scenario.load(NPC_FLEET, boats_override=n)
        assert state.tier.shape[0] == (n or 1000)
        assert (config.lod_capacity, config.lod_triangle_capacity) == (cap, tri), n


def test_run_summary_counts_lod_overflow(tmp_path, capsys):
    """A physics buffer of 2 in a 60-boat fleet: the run's ``lod_overflow`` is, step by step, the
    tier-0 boats beyond the first 2 (the triangle buffer holds the whole fleet, so nothing else
    overflows), read back from the written tiers."""
    import yaml

    data = yaml.safe_load(open(NPC_FLEET))
    data["lod"].update(capacity=2, triangle_capacity=60)
    configs = os.path.dirname(os.path.dirname(NPC_FLEET))
    data["sea"]["profile"] = os.path.join(configs, data["sea"]["profile"])
    data["boat_types"] = {k: os.path.join(configs, v) for k, v in data["boat_types"].items()}
    path = tmp_path / "npc_fleet_small_buffer.yaml"
    path.write_text(yaml.safe_dump(data))
    summary = cli.run_scenario(
        str(path), steps=30, boats=60, out=str(tmp_path / "t.npz"), progress=False, quiet=False
    )
    arrays, _ = trajectory.load_trajectory(str(tmp_path / "t.npz"))
    tier0 = np.sum(arrays["lod_tier"] == 0, axis=1)
    want = int(np.sum(np.maximum(tier0 - 2, 0)))
    assert want > 0 and summary["lod_overflow"] == want
    assert "cheaper path than their LOD tier" in capsys.readouterr().err

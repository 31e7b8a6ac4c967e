"""The fleet axis sharded over devices (SPEC §12, ``wavejax.shard``), on 8 forced CPU devices.

``XLA_FLAGS=--xla_force_host_platform_device_count=8`` only takes effect before JAX starts, so
the sharded run lives in one subprocess (started once for the module); it prints a JSON report
and the tests below read it. The fleet (13 boats of two types, padded to 16 = 8 shards of 2) is
laid out so that every cross-shard path of the step is used: three colliding pairs whose boats
sit in different shards, two chasers in shards 0 and 1 chasing the player boat in shard 6, the
wave manager's reference boat and the LOD reference boat in shard 6, a boat beyond the LOD
distances and a ``lod.capacity`` compaction. The reference is the plain single-device
``fleet.rollout`` of the unpadded 13-boat fleet, so the check also shows the inert boats inert.
"""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

CODE = r"""
import json, os, sys
import jax, jax.numpy as jnp, numpy as np
from jax.sharding import PartitionSpec as P
from wavejax import collisions as coll
from wavejax import drivers, fleet, shard
from wavejax.io import scenario

C = os.path.join(sys.argv[1], "configs")
K = 3  # steps compared

def npc(pos, yaw=0, **kw):
    return dict(type="npc", position=pos, yaw=yaw, **kw)

# Shard s holds boats 2s and 2s+1 (16 boats after padding, 8 devices).
boats = [
    npc([30, 0, 10], route="loop", chase_target=12),      # 0  chaser, shard 0
    npc([100, 0, 100], driver="none"),                    # 1  pair A, shard 0
    npc([101.0, 0, 101.5], yaw=30, driver="none"),        # 2  pair A, shard 1
    npc([-15, 0, 25], route="loop", chase_target=12),     # 3  chaser, shard 1
    npc([-80, 0, -80], route="loop"),                     # 4
    npc([-100, 0, 100], driver="none"),                   # 5  pair B, shard 2
    npc([-99.2, 0, 102.8], yaw=-20, driver="none"),       # 6  pair B, shard 3
    npc([80, 0, -80], route="loop"),                      # 7
    npc([150, 0, -20], driver="none"),                    # 8  pair C, shard 4
    npc([-80, 0, 40], route="loop"),                      # 9
    npc([600, 0, 0], route="loop"),                       # 10 beyond the LOD distances
    npc([151.5, 0, -18.0], yaw=60, driver="none"),        # 11 pair C, shard 5
    {"type": "player", "position": [-25, 0, 0],           # 12 the chase target, shard 6
     "inputs": {"throttle": [[0, 0.5]]}},
]
PAIRS = [(1, 2), (5, 6), (8, 11)]
CHASERS, TARGET = [0, 3], 12
data = {
    "dt": 0.02, "seed": 0,
    "sea": {"profile": f"{C}/waves/reference.yaml", "height_iterations": 2},
    "boat_types": {"npc": f"{C}/boats/npc.yaml", "player": f"{C}/boats/player.yaml"},
    "routes": {"loop": {"waypoints": [[-60, -60], [60, -60], [60, 60]], "ping_pong": False}},
    "obstacles": [{"shape": "sphere", "center": [0, 0, -150], "radius": 6}],
    "navigation": False,
    "collisions": True,
    "lod": {"reference": 12, "distances": [300, 500], "hysteresis": 5, "capacity": 12},
    "player": 12, "boats": boats,
}
config, params, state, _ = scenario.load_data(data, f"{C}/scenarios/shard_test.yaml")
n = 13
rep = {"devices": jax.device_count(), "n": n}
mesh = shard.fleet_mesh()
try:
    shard.shard_fleet(config, params, state, mesh)
    rep["refused"] = ""
except ValueError as e:
    rep["refused"] = str(e)
sp, ss = shard.shard_fleet(config, params, state, mesh, pad=True)
rep["padded_n"] = shard.num_boats(ss)
spec = lambda x: list(x.sharding.spec)
rep["specs"] = {
    "body.position": spec(ss.body.position),
    "forces.push_buffer_force": spec(ss.forces.push_buffer_force),
    "step": spec(ss.step),
    "sea.amplitude": spec(ss.sea.amplitude),
    "stats.hull.mass": spec(sp.stats.hull.mass),
    "chase_boats": spec(sp.chase_boats),
    "obstacles.sphere_center": spec(sp.obstacles.sphere_center),
}
rep["shard_rows"] = sorted({s.data.shape[0] for s in ss.body.position.addressable_shards})

def compare(ref, got):
    # max over leaves of |a - b| / max(1, max |a|) (equal non-finite values count as equal)
    worst = {}
    pairs = zip(jax.tree_util.tree_leaves_with_path(ref), jax.tree_util.tree_leaves(got))
    for (path, a), b in pairs:
        a, b = np.asarray(a), np.asarray(b)
        assert a.shape == b.shape and a.dtype == b.dtype, (path, a.shape, b.shape)
        if a.size == 0:
            continue
        if not np.issubdtype(a.dtype, np.floating):
            worst[jax.tree_util.keystr(path)] = float(np.sum(a != b))
            continue
        same = (a == b) | (np.isnan(a) & np.isnan(b))
        fin = np.isfinite(a)
        scale = max(1.0, float(np.max(np.abs(a[fin])))) if fin.any() else 1.0
        d = np.where(same, 0.0, np.abs(a.astype(float) - b.astype(float)))
        worst[jax.tree_util.keystr(path)] = float(np.max(d)) / scale
    return worst

def run_both(st_ref, st_sh):
    ref_final, ref_out = fleet.rollout_jit(config, params, st_ref, K)
    fin, out = shard.sharded_rollout(config, sp, st_sh, K, mesh=mesh)
    return ref_final, ref_out, fin, out

ref_final, ref_out, fin, out = run_both(state, ss)
rep["out_spec_position"] = spec(out["position"])
rep["out_spec_time"] = spec(out["time"])
rep["final_spec_position"] = spec(fin.body.position)
rep["diff_outputs"] = compare(ref_out, shard.unpad(out, n, axis=1))
rep["diff_state"] = compare(ref_final, shard.unpad(fin, n))

half = 0.5 * np.asarray(params.stats.hull.size)
def depth(pos, rot, i, j):
    return float(coll.box_box(pos[i], half[i], rot[i], pos[j], half[j], rot[j])[1])
p0, q0 = np.asarray(state.body.position), np.asarray(state.body.rotation)
p1, q1 = np.asarray(out["position"][0]), np.asarray(out["rotation"][0])
rep["pair_depth_before"] = [depth(p0, q0, i, j) for i, j in PAIRS]
rep["pair_depth_after"] = [depth(p1, q1, i, j) for i, j in PAIRS]
rep["pair_shards"] = [[i // 2, j // 2] for i, j in PAIRS]
rep["chaser_state"] = np.asarray(out["npc_state"][:, CHASERS]).tolist()
rep["chase_code"] = drivers.CHASE
rep["tiers_last"] = np.asarray(out["lod_tier"][-1]).tolist()
rep["lod_overflow"] = int(np.max(np.asarray(out["lod_overflow"])))
rep["collision_overflow"] = int(np.max(np.asarray(out["collision_overflow"])))
inert = np.asarray(fin.body.position)[n:]
inert0 = np.asarray(ss.body.position)[n:]
rep["inert_moved"] = float(np.max(np.linalg.norm((inert - inert0)[:, [0, 2]], axis=-1)))
rep["inert_min_distance"] = float(np.min(np.linalg.norm(
    inert0[:, None, [0, 2]] - p0[None, :, [0, 2]], axis=-1)))

# The chase target moved (in its shard) from the chasers' left (both face +z) to their right:
# the chasers (in other shards) turn the other way, and the sharded run still matches the
# reference. Same shapes: neither program compiles again.
moved = np.asarray(state.body.position).copy()
moved[TARGET] = [40.0, 0.0, 10.0]
st2 = state.replace(body=state.body.replace(position=jnp.asarray(moved)))
_, ss2 = shard.shard_fleet(config, params, st2, mesh, pad=True)
r2f, r2o, f2, o2 = run_both(st2, ss2)
rep["diff_outputs_moved"] = compare(r2o, shard.unpad(o2, n, axis=1))
rep["chaser_turning"] = np.asarray(out["turning"][-1, CHASERS]).tolist()
rep["chaser_turning_moved"] = np.asarray(o2["turning"][-1, CHASERS]).tolist()
rep["compiles"] = {"sharded_rollout": shard.sharded_rollout._cache_size(),
                   "reference": fleet.rollout_jit._cache_size()}
print("REPORT " + json.dumps(rep))
"""


@pytest.fixture(scope="module")
def report():
    # Optimisation level 0 of XLA's CPU backend: the two full-step programs (reference and
    # partitioned) compile ~20 % faster, and the check is of equality, not speed.
    env = dict(
        os.environ,
        JAX_PLATFORMS="cpu",
        XLA_FLAGS=os.environ.get("XLA_FLAGS", "")  # the suite's own (tests/conftest.py)
        + " --xla_force_host_platform_device_count=8 --xla_backend_optimization_level=0",
        PYTHONPATH=ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""),
    )
    env.pop("JAX_ENABLE_X64", None)
    proc = subprocess.run(
        [sys.executable, "-c", CODE, ROOT], env=env, capture_output=True, text=True, timeout=1800
    )
    assert proc.returncode == 0, proc.stderr[-4000:]
    line = [x for x in proc.stdout.splitlines() if x.startswith("REPORT ")][-1]
    return json.loads(line[len("REPORT ") :])


def test_placement_and_padding(report):
    assert report["devices"] == 8
    # 13 boats do not divide over 8 devices: refused with the way out named ...
    assert "13 boats" in report["refused"] and "pad=True" in report["refused"]
    # ... or padded with 3 inert boats, 2 rows per device.
    assert report["padded_n"] == 16
    assert report["shard_rows"] == [2]
    sp = report["specs"]
    assert sp["body.position"] == sp["forces.push_buffer_force"] == ["boats"]
    assert sp["stats.hull.mass"] == ["boats"]  # two boat types: per-boat stats, split
    for k in ("step", "sea.amplitude", "chase_boats", "obstacles.sphere_center"):
        assert sp[k] == [], k  # shared: replicated
    assert report["out_spec_position"] == [None, "boats"]  # stacked [T, N, 3]
    assert report["out_spec_time"] == []
    assert report["final_spec_position"] == ["boats"]


# The partitioned program computes every boat's terms as the single-device one does, but sums
# some in another order (the collision pushes are scatter-adds across shards, reductions are
# split): float32 results agree to a few ulps per step. 1e-5 of each array's scale (at least 1)
# over 3 steps leaves a wide margin above that (seen: ~1e-7) and far below any real fault (a
# missed contact or a wrong chase target moves a boat by centimetres to metres).
TOL = 1e-5


def test_sharded_rollout_matches_single_device(report):
    for name in ("diff_outputs", "diff_state", "diff_outputs_moved"):
        bad = {k: v for k, v in report[name].items() if v > TOL}
        assert not bad, (name, bad)


def test_collisions_across_shard_boundaries(report):
    # Every pair straddles two shards, overlapped at the start and is separated after one step.
    assert all(a != b for a, b in report["pair_shards"])
    assert all(d > 0.1 for d in report["pair_depth_before"]), report["pair_depth_before"]
    assert all(d < 1e-3 for d in report["pair_depth_after"]), report["pair_depth_after"]
    assert report["collision_overflow"] == 0


def test_chase_target_in_another_shard(report):
    # The chasers (shards 0 and 1) detect the target (shard 6) and chase it ...
    assert all(s == report["chase_code"] for row in report["chaser_state"] for s in row)
    # ... and steer by where it is: from their left to their right, they turn the other way.
    a = np.asarray(report["chaser_turning"])
    b = np.asarray(report["chaser_turning_moved"])
    assert np.all(a < -1e-3) and np.all(b > 1e-3), (a, b)


def test_lod_and_inert_boats(report):
    tiers = report["tiers_last"]
    assert tiers[10] == 2 and tiers[13:] == [2, 2, 2]  # beyond the LOD distances: cheap tier
    assert sum(t == 0 for t in tiers) == 12 and report["lod_overflow"] == 0
    assert report["inert_min_distance"] > 1000.0
    assert report["inert_moved"] < 1e-3
    # New state values, same shapes: neither program compiled a second time.
    assert report["compiles"] == {"sharded_rollout": 1, "reference": 1}


def test_inputs_specs_and_padding():
    # In this process (one device): the placement rules of the inputs; nothing is compiled.
    import jax
    from jax.sharding import PartitionSpec as P

    from wavejax import fleet, shard

    def specs(tree):
        return jax.tree_util.tree_leaves(tree, is_leaf=lambda s: isinstance(s, P))

    padded = shard.pad_inputs(fleet.no_inputs(13), 16)
    assert padded.throttle.shape == (16,) and padded.commands.teleport_position.shape == (16, 3)
    assert not np.any(np.asarray(padded.override)[13:])
    spec = shard.inputs_specs(padded, 16)
    assert spec.throttle == P("boats") and spec.external.force == P("boats")
    assert all(s == P() for s in specs(spec.sea))
    series = jax.tree_util.tree_map(lambda x: np.broadcast_to(x, (5,) + x.shape), padded)
    sspec = shard.inputs_specs(series, 16)
    assert sspec.throttle == P(None, "boats") and all(s == P() for s in specs(sspec.sea))
    out = shard.unpad({"position": np.zeros((5, 16, 3)), "time": np.zeros(5)}, 13, axis=1)
    assert out["position"].shape == (5, 13, 3) and out["time"].shape == (5,)
    with pytest.raises(ValueError, match="cannot be padded"):
        shard.pad_inputs(padded, 8)


def test_a_partitioned_program_samples_without_the_gpu_kernel():
    # The sampler's Pallas kernel has no GSPMD rule: on several devices "auto" becomes "off";
    # on one, and an explicit choice, stay as they are.
    from wavejax import fleet, shard, waves

    cfg = fleet.FleetConfig(sampling=waves.SamplingConfig())
    assert shard.partitionable(cfg, 8).sampling.gpu_kernel == "off"
    assert shard.partitionable(cfg, 1).sampling.gpu_kernel == "auto"
    cfg_i = cfg.replace(sampling=waves.SamplingConfig(gpu_kernel="interpret"))
    assert shard.partitionable(cfg_i, 8).sampling.gpu_kernel == "interpret"
    assert shard.partitionable(cfg, 8).sampling.height_iterations == cfg.sampling.height_iterations


# ----------------------------------------------------------------------------- wavejax run


RUN_SCENARIO = """
dt: 0.02
steps: 10
seed: 1
sea: {{profile: {configs}/waves/reference.yaml, height_iterations: 2}}
boat_types: {{npc: {configs}/boats/npc.yaml}}
routes: {{loop: {{waypoints: [[-30, -30], [30, -30], [30, 30]], ping_pong: false}}}}
boats:
  - {{type: npc, count: 5, spawn: {{center: [0, 0, 0], radius: 40}}, route: loop}}
"""


def test_wavejax_run_shards_over_every_device(tmp_path):
    """SPEC §12: with more than one device present ``wavejax run`` shards the fleet axis. On 2
    forced CPU devices the 5-boat fleet is padded to 6; the trajectory and the saved state hold
    the 5 real boats and equal the single-device run's (float32, to a few ulps)."""
    from wavejax import cli
    from wavejax.io import trajectory

    scn = tmp_path / "five.yaml"
    scn.write_text(RUN_SCENARIO.format(configs=os.path.join(ROOT, "configs")))
    env = dict(
        os.environ,
        XLA_FLAGS=os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2",
        JAX_PLATFORMS="cpu",
        PYTHONPATH=ROOT,
    )
    two, state2 = str(tmp_path / "two.npz"), str(tmp_path / "two_state.npz")
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "wavejax",
            "run",
            str(scn),
            "--out",
            two,
            "--save-state",
            state2,
            "--no-progress",
        ],
        env=env,
        cwd=str(tmp_path),
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    assert summary["devices"] == 2 and summary["boats"] == 5
    one = str(tmp_path / "one.npz")
    assert cli.run_scenario(str(scn), out=one, progress=False, quiet=True)["devices"] == 1
    a, _ = trajectory.load_trajectory(one)
    b, _ = trajectory.load_trajectory(two)
    for k in ("position", "rotation", "velocity", "force", "npc_state", "lod_tier", "time"):
        assert a[k].shape == b[k].shape, k
        scale = max(1.0, float(np.max(np.abs(a[k]))))
        assert np.max(np.abs(a[k].astype(np.float64) - b[k])) <= 1e-5 * scale, k
    st = np.load(state2)
    lead = [st[f].shape[:1] for f in st.files if f.startswith("leaf_")]
    assert (5,) in lead and (6,) not in lead  # the padding boat is not saved

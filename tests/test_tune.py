"""Tuning BoatStats by gradient (wavejax.tune, issue 7).

Most tests here share ONE compiled gradient program (the module fixture ``problem``): a tune file
with all ten target kinds, six free keys (thrust_force, forward_drag, rudder_torque,
buoyancy_force, mass and the throttle_curve's two key values) and four candidate boats, in
float64. Building the program (trace + XLA compile of the fleet step's gradient) dominates this
file's time; every later use (other target values, weights, starts, the CLI on an identical tune
file) reuses it. The lanes are short (3 s) so that a gradient call stays around a second.

Ground truth: candidate 0 is ``configs/boats/npc.yaml`` itself; the recorded trajectory and every
target value are what it produces, so the truth has loss 0 and the three other candidates are
deliberately wrong starts.
"""

from __future__ import annotations

import json
import math
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import yaml

from wavejax import boats, cli, tune
from wavejax.io import config as cfgio

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CONFIGS = os.path.join(ROOT, "configs")
NPC = os.path.join(CONFIGS, "boats", "npc.yaml")

TRUTH = {"thrust_force": 6000.0, "forward_drag": 0.5, "rudder_torque": 2.5, "buoyancy_force": 19.62}
WRONG = [
    {"thrust_force": 4300.0, "forward_drag": 0.64, "rudder_torque": 3.4, "buoyancy_force": 15.5},
    {"thrust_force": 7800.0, "forward_drag": 0.38, "rudder_torque": 1.7, "buoyancy_force": 25.0},
    {"thrust_force": 5000.0, "forward_drag": 0.42, "rudder_torque": 3.1, "buoyancy_force": 23.5},
]
KINDS = [
    "top_speed",
    "time_to_90",
    "planing_pitch",
    "turning_radius",
    "heel_angle",
    "resting_draft",
    "settling_time",
    "heave_rms",
    "pitch_rms",
    "trajectory",
]
T_REC = 150  # recorded rows (3 s)
# |AD − FD| / max |FD| per target and point. The rollout is piecewise smooth (a probe crossing
# the surface switches its vertical drag on; slamming and ramps switch too), so a difference
# quotient 2h wide may straddle a switch the exact derivative does not see. In the sea lanes
# (waves move the surface under every probe) such switches are dense, which we take to be why
# their figures are ~1e-3 rather than ~1e-9 (not proven). Measured worst figures are printed by
# the test and listed in docs/tune.md.
FD_RTOL = 1e-6  # calm-water lanes (measured ~1e-9)
FD_RTOL_SEA = 1e-2  # sea lanes (measured ~1e-3 at h = 1e-5)


def _tune_yaml(
    npz: str, values: list[float] | None = None, steps: int = 20, out: str = "out"
) -> dict:
    v = values or [1.0] * 9
    lane = {"duration": 3.0}
    return {
        "boat": NPC,
        "dtype": "float64",
        "dt": 0.02,
        "sampling": {"height_iterations": 1, "normal_mode": "analytic"},
        "candidates": [{}] + WRONG,
        "free": {
            "thrust_force": {"min": 2000, "max": 12000},
            "forward_drag": {"min": 0.1, "max": 1.5},
            "rudder_torque": {"min": 0.5, "max": 6.0},
            "buoyancy_force": {"min": 10.0, "max": 40.0},
            "mass": {"min": 500, "max": 2000},
            "throttle_curve": {"min": 0.0, "max": 1.5},
        },
        "bounds": "project",
        "targets": [
            dict(lane, kind="top_speed", value=v[0], window=0.5),
            dict(lane, kind="time_to_90", value=v[1], window=0.5),
            dict(lane, kind="planing_pitch", value=v[2], window=0.5),
            dict(lane, kind="turning_radius", value=v[3], window=1.0),
            dict(lane, kind="heel_angle", value=v[4], window=1.0),
            dict(lane, kind="resting_draft", value=v[5], window=1.0),
            dict(lane, kind="settling_time", value=v[6], window=1.0, band=0.05),
            dict(lane, kind="heave_rms", value=v[7], warmup=1.0, seas=2),
            dict(lane, kind="pitch_rms", value=v[8], warmup=1.0, seas=2),
            {"kind": "trajectory", "file": npz, "rotation_weight": 1.0},
        ],
        "optimizer": {"name": "lbfgs", "learning_rate": 0.05},
        "steps": steps,
        "output": {"dir": out},
    }


def _inputs(n: int):
    """The recorded run's input schedule: throttle ramps up then eases, turning changes sides."""
    t = np.arange(n) * 0.02
    throttle = np.clip(t / 1.0, 0.0, 1.0) * np.where(t > 2.0, 0.7, 1.0)
    turning = np.where(t < 0.8, 0.0, np.where(t < 2.0, 0.6, -0.4))
    return throttle, turning


def _write_npz(path: str, position=None, rotation=None) -> None:
    th, tu = _inputs(T_REC)
    pos = np.zeros((T_REC, 1, 3)) if position is None else position[:, None]
    rot = np.tile([1.0, 0, 0, 0], (T_REC, 1, 1)) if rotation is None else rotation[:, None]
    init = {
        "position": np.zeros((1, 3)),
        "rotation": np.array([[1.0, 0, 0, 0]]),
        "velocity": np.zeros((1, 3)),
        "angular_velocity": np.zeros((1, 3)),
    }
    tune.save_recorded(path, pos, rot, th[:, None], tu[:, None], initial=init)


@pytest.fixture(scope="module")
def x64_module():
    with jax.enable_x64(True):
        yield


@pytest.fixture(scope="module")
def problem(tmp_path_factory, x64_module):
    """The shared problem, with the truth's own figures as targets (one compile for the module).

    Its ``value_and_grad`` is first called with a placeholder recording to simulate the truth's
    trajectory and target values; the problem is then rebuilt from the final tune file (same
    structure: no recompile)."""
    d = tmp_path_factory.mktemp("tune")
    npz = str(d / "recorded.npz")
    _write_npz(npz)
    path = str(d / "tune.yaml")
    with open(path, "w") as fh:
        yaml.safe_dump(_tune_yaml(npz), fh)
    job = tune.load_tune_file(path)
    (_, aux), _ = job.problem.value_and_grad()
    m = np.asarray(aux["metrics"])[:, 0]
    traj = aux["extra"][KINDS.index("trajectory")]
    _write_npz(npz, np.asarray(traj["position"])[:, 0], np.asarray(traj["rotation"])[:, 0])
    with open(path, "w") as fh:
        yaml.safe_dump(_tune_yaml(npz, m[:9].tolist()), fh)
    job = tune.load_tune_file(path)
    assert job.problem.structure.num_candidates == 4
    return {"job": job, "path": path, "dir": d, "truth_metrics": m[:9]}


# ----------------------------------------------------------------------------- cheap tests


def test_scan_checkpointed_matches_plain_scan(x64):
    """Chunked and checkpointed scans give the plain scan's values and gradients (a padded last
    chunk, xs given or not), here on a damped oscillator; the step is traced once however the
    chunks fall (a separate scan for the remainder traced and compiled it twice)."""
    traces = []

    def make(chunk):
        def run(k, x0, xs):
            def f(c, x):
                traces.append(chunk)
                pos, vel = c
                acc = -k * pos - 0.3 * vel + (0.0 if x is None else x)
                vel = vel + 0.05 * acc
                pos = pos + 0.05 * vel
                return (pos, vel), pos * pos

            if chunk == "plain":
                (p, _), ys = jax.lax.scan(f, (x0, 0.0 * x0), xs, length=37)
            else:
                (p, _), ys = tune.scan_checkpointed(f, (x0, 0.0 * x0), xs, 37, chunk)
            return p + jnp.sum(ys)

        return run

    xs = jnp.sin(jnp.arange(37.0))
    for x in (None, xs):
        ref = jax.value_and_grad(make("plain"), argnums=(0, 1))(2.0, 1.0, x)
        for chunk in (None, 5, 37, 100, -1):
            traces.clear()
            got = jax.value_and_grad(make(chunk), argnums=(0, 1))(2.0, 1.0, x)
            assert len(traces) == 1, (chunk, len(traces))
            np.testing.assert_allclose(got[0], ref[0], rtol=1e-13)
            np.testing.assert_allclose(got[1], ref[1], rtol=1e-12)
    # 37 steps: chunks of 3 (13 chunks, 2 padded steps); 150: chunks of 10, none padded
    assert [tune.default_chunk(n) for n in (1, 37, 150, 151, 1000)] == [1, 3, 10, 8, 25]


def test_checkpointing_a_1000_step_rollout(x64):
    """A 1,000-step scan's gradient: checkpointed chunks (default 25, and 10) give the
    plain scan's value and gradient, and XLA's temporary memory of the compiled gradient drops
    from O(T) carries (the plain scan keeps every step's 256-float carry: ≥ 1000 × 256 × 8 B) to
    under a tenth of that. The fleet-step figures are in the benchmark (bench_tune.py --memory)."""

    def make(chunk):
        def loss(k, x0):
            def f(c, _):
                c = c + 0.01 * jnp.tanh(k * c[::-1]) - 0.001 * c**3
                return c, jnp.sum(c * c)

            if chunk == "plain":
                c, ys = jax.lax.scan(f, x0, None, length=1000)
            else:
                c, ys = tune.scan_checkpointed(f, x0, None, 1000, chunk)
            return jnp.sum(ys) + jnp.sum(c)

        return jax.jit(jax.value_and_grad(loss, argnums=(0, 1))).lower(1.3, X0_1000).compile()

    plain = make("plain")
    ref = plain(1.3, X0_1000)
    mem_plain = plain.memory_analysis().temp_size_in_bytes
    assert mem_plain >= 1000 * 256 * 8
    for chunk in (None, 10):
        c = make(chunk)
        got = c(1.3, X0_1000)
        np.testing.assert_allclose(got[0], ref[0], rtol=1e-13)
        np.testing.assert_allclose(got[1][0], ref[1][0], rtol=1e-12)
        np.testing.assert_allclose(got[1][1], ref[1][1], rtol=1e-12, atol=1e-14)
        assert c.memory_analysis().temp_size_in_bytes < 0.1 * mem_plain


X0_1000 = np.linspace(-1.0, 1.0, 256)


def test_tune_step_equals_fleet_step(x64):
    """The tuner's lean step (sea + physics stages only) moves a tuning world's boats exactly as
    fleet.step does: two different boats (npc and the default stats with a heavier hull), a
    reference sea, 40 steps of changing override inputs, float64; every pose, velocity, force
    state and the smoothed inputs agree to rounding."""
    from wavejax import fleet, waves
    from wavejax.body import BodyState

    st = boats.load_boat(NPC)
    st2 = tune.set_value(st, "mass", 1400.0)
    st2 = tune.set_value(st2, "rudder_torque", 3.5)
    fs = boats.stack_types([st, st2], jnp.float64)
    config, params = tune.make_world(
        fs, 2, 0.02, waves.SamplingConfig(height_iterations=2), jnp.float64
    )
    z = jnp.zeros((2, 3))
    bodies = BodyState(
        position=jnp.asarray([[0.0, 0.3, 0.0], [5.0, -0.1, 2.0]]),
        rotation=jnp.tile(jnp.asarray([1.0, 0, 0, 0]), (2, 1)),
        velocity=z,
        angular_velocity=z,
    )
    prof = jax.tree_util.tree_map(
        lambda a: (
            jnp.asarray(a, jnp.float64)
            if jnp.issubdtype(jnp.asarray(a).dtype, jnp.floating)
            else jnp.asarray(a)
        ),
        waves.reference_profile(),
    )
    s0 = fleet.init_state(config, params, bodies, prof)
    t = np.arange(40) * 0.02
    th = jnp.asarray(np.stack([np.clip(t * 2, 0, 1), 0.5 * np.ones(40)], 1))
    tu = jnp.asarray(np.stack([np.sin(3 * t), -np.ones(40)], 1))

    @jax.jit
    def both(s0):
        def a(s, x):
            s, out = tune.tune_step(config, params, s, x[0], x[1])
            return s, out

        base = fleet.no_inputs(2, jnp.float64).replace(override=jnp.ones((2,), bool))

        def b(s, x):
            s, out = fleet.step(config, params, s, base.replace(throttle=x[0], turning=x[1]))
            return s, {k: out[k] for k in tune.OUT_KEYS}

        return jax.lax.scan(a, s0, (th, tu)), jax.lax.scan(b, s0, (th, tu))

    (sa, ya), (sb, yb) = both(s0)
    for k in tune.OUT_KEYS:
        np.testing.assert_allclose(ya[k], yb[k], rtol=1e-12, atol=1e-12, err_msg=k)
    for x, y in zip(
        jax.tree_util.tree_leaves((sa.body, sa.forces, sa.last, sa.dynamics, sa.sea)),
        jax.tree_util.tree_leaves((sb.body, sb.forces, sb.last, sb.dynamics, sb.sea)),
        strict=True,
    ):
        np.testing.assert_allclose(
            np.asarray(x, float), np.asarray(y, float), rtol=1e-12, atol=1e-12
        )
    assert float(jnp.max(jnp.abs(ya["velocity"]))) > 0.1  # the boats did move


def test_soft_stay_time_tends_to_the_crossing(x64):
    """time-to-fraction of 1 − exp(−t/τ) is τ ln 10 at 90 %; settling of e^(−t/2) cos(3t)
    within 0.05 is its last exit. The smooth times match within a few widths (plus the rows'
    half-step offset), and their gradients are finite and of the right sign."""
    dt = 0.004
    t = jnp.asarray((np.arange(2000) + 1) * dt)
    rise = 1.0 - jnp.exp(-t / 1.5)
    osc = jnp.abs(jnp.exp(-t / 2.0) * jnp.cos(3.0 * t))

    @jax.jit
    def all_four(s):
        reach = lambda s: tune.soft_stay_time(rise**s, 0.9, 0.002, dt, above=True)  # noqa: E731
        settle = lambda s: tune.soft_stay_time(osc * s, 0.05, 0.0005, dt, above=False)  # noqa
        return reach(s), settle(s), jax.grad(reach)(s), jax.grad(settle)(s)

    reach, settle, g_reach, g_settle = (float(x) for x in all_four(1.0))
    assert abs(reach - 1.5 * math.log(10.0)) < 5e-3
    e = np.asarray(osc)
    last_exit = float(t[np.nonzero(e > 0.05)[0][-1]])
    assert abs(settle - last_exit) < 0.02
    assert np.isfinite(g_reach) and g_reach > 0  # a slower rise (v ** s, s > 1) is later
    assert np.isfinite(g_settle) and g_settle > 0  # a larger oscillation settles later


def test_param_space_bounds_units_curves(x64):
    """Bounds intersect the key's rule; project clips, sigmoid maps into the open range; degrees
    are converted; a piecewise-linear curve's tangents follow its values; bad keys are refused."""
    st = boats.load_boat(NPC)
    tg = [tune.Target("resting_draft", 0.5, options={"duration": 1.0})]
    free = {
        "thrust_force": {"max": 9000},
        "capsizing_min_angle": {"min": 10, "max": 40},
        "throttle_curve": {"min": 0.0, "max": 1.2},
        "size": {},
    }
    pb = tune.build_problem(st, free, tg, num_candidates=2, dtype=jnp.float64)
    fp = {p.key: p for p in pb.structure.free}
    assert fp["thrust_force"].lower == 0.0 and fp["thrust_force"].upper == 9000.0  # rule >= 0
    assert fp["size"].lower > 0 and math.isinf(fp["size"].upper)  # rule > 0, open above
    assert fp["throttle_curve"].curve_keys == 2 and fp["throttle_curve"].curve_linear
    vals = pb.file_values(pb.u0)
    np.testing.assert_allclose(vals["capsizing_min_angle"], [25.0, 25.0])  # degrees in files
    np.testing.assert_allclose(vals["thrust_force"], [6000.0, 6000.0])
    far = {k: v + 50.0 for k, v in pb.u0.items()}
    clipped = pb.file_values(pb.project(far))
    np.testing.assert_allclose(clipped["thrust_force"], 9000.0)
    np.testing.assert_allclose(clipped["capsizing_min_angle"], 40.0)
    x = pb.decode(pb.project(far))
    assert np.all(np.asarray(x["size"]) > 0)
    stats = pb.stats(pb.u0)
    np.testing.assert_allclose(np.asarray(stats.filters.capsizing_min_angle), math.radians(25))
    # the curve follows its values: halve the end value, the tangents become the new slope
    u = dict(pb.u0, throttle_curve=pb.u0["throttle_curve"] * 0.5)
    keys = np.asarray(pb.stats(u).dynamics.throttle_curve.keys)[0]
    # u is a fraction of [0, 1.2]; the fleet pads curves to 3 keys by repeating the last one
    np.testing.assert_allclose(keys[:, 1], [0.0, 0.5, 0.5])
    np.testing.assert_allclose(keys[:, 2:], 0.5)
    # sigmoid bounds: any u maps strictly inside the range
    pbs = tune.build_problem(
        st, {"thrust_force": {"min": 1000, "max": 9000}}, tg, bounds="sigmoid", dtype=jnp.float64
    )
    assert pbs.structure.free[0].transform == "sigmoid"
    for big in (-40.0, 0.0, 40.0):
        xv = float(pbs.file_values({"thrust_force": jnp.asarray([big])})["thrust_force"][0])
        assert 1000.0 <= xv <= 9000.0
    np.testing.assert_allclose(pbs.file_values(pbs.u0)["thrust_force"], [6000.0], rtol=1e-9)
    with pytest.raises(ValueError, match="cannot be tuned"):
        tune.build_problem(st, ["drag_mode"], tg)
    with pytest.raises(KeyError):
        tune.build_problem(st, ["no_such_key"], tg)
    # the partition helpers
    free_d, frozen = tune.split(st, ["mass", "thrust_force"])
    assert free_d == {"mass": 1000.0, "thrust_force": 6000.0}
    st2 = tune.merge({"mass": 900.0}, frozen)
    assert st2.hull.mass == 900.0 and st.hull.mass == 1000.0
    mask = tune.free_mask(struct_arrays(st), ["mass", "throttle_curve"])
    assert mask.hull.mass is True and mask.hull.draft is False
    assert mask.dynamics.throttle_curve.keys is True


def struct_arrays(st):
    from wavejax import struct

    return struct.to_arrays(st)


def test_tuned_yaml_round_trips(tmp_path):
    """The written boat file (props included) loads back to the same stats."""
    st = boats.load_boat(NPC)
    p = tmp_path / "b.yaml"
    p.write_text(yaml.safe_dump(tune.stats_to_yaml_dict(st), sort_keys=False))
    st2 = boats.load_boat(str(p))
    a, b = jax.tree_util.tree_leaves(st), jax.tree_util.tree_leaves(st2)
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_allclose(np.asarray(x, float), np.asarray(y, float), rtol=1e-12)


def test_recorded_trajectories(tmp_path):
    """save_recorded / load_recorded: with initial_* arrays every row is a target row; without
    them the first row is the start and the rest are compared."""
    t = 5
    pos = np.arange(t * 2 * 3, dtype=float).reshape(t, 2, 3)
    rot = np.tile([1.0, 0, 0, 0], (t, 2, 1))
    th, tu = np.linspace(0, 1, t)[:, None].repeat(2, 1), np.zeros((t, 2))
    init = {
        "position": np.ones((2, 3)),
        "rotation": np.tile([1.0, 0, 0, 0], (2, 1)),
        "velocity": np.zeros((2, 3)),
        "angular_velocity": np.zeros((2, 3)),
    }
    a = str(tmp_path / "a.npz")
    tune.save_recorded(a, pos, rot, th, tu, initial=init)
    rec = tune.load_recorded(a, boat=1)
    np.testing.assert_array_equal(rec["position"], pos[:, 1])
    np.testing.assert_array_equal(rec["initial"]["position"], [1.0, 1.0, 1.0])
    b = str(tmp_path / "b.npz")
    tune.save_recorded(b, pos, rot, th, tu)
    rec = tune.load_recorded(b, boat=1, steps=3)
    np.testing.assert_array_equal(rec["position"], pos[1:4, 1])
    np.testing.assert_array_equal(rec["initial"]["position"], pos[0, 1])
    assert rec["initial"]["throttle"] == th[0, 1] and rec["throttle"].shape == (3,)


def test_tune_file_faults_are_collected(tmp_path):
    bad = {
        "boat": NPC,
        "free": {"thrust_force": {"min": 9, "max": 1}, "drag": {}},
        "targets": [
            {"kind": "top_speed"},
            {"kind": "warp_speed", "value": 1},
            {"kind": "turning_radius", "value": 10, "colour": "red"},
        ],
        "optimizer": {"name": "newton", "learning_rate": -1},
        "stepz": 3,
    }
    p = tmp_path / "bad.yaml"
    p.write_text(yaml.safe_dump(bad))
    with pytest.raises(cfgio.ConfigError) as ei:
        tune.load_tune_file(str(p))
    msg = str(ei.value)
    for part in (
        "stepz: unknown key",
        "free.thrust_force: min must not exceed max",
        "free.drag",
        "targets[0].value: a match target needs a value",
        "targets[1].kind",
        "targets[2].colour: unknown key",
        "optimizer.name",
        "optimizer.learning_rate",
    ):
        assert part in msg, part
    assert str(p) in msg


# ----------------------------------------------------------------------------- the shared problem


def _call(job, u, j=None):
    """metrics [M, N] and, with ``j``, the gradient of target j's value for every candidate."""
    data = job.problem.data
    m = data.value.shape[0]
    if j is not None:
        data = data.replace(
            linear=jnp.zeros(m).at[j].set(1.0), quadratic=jnp.zeros(m), scale=jnp.ones(m)
        )
    (_, aux), g = job.problem.value_and_grad(u, data)
    return np.asarray(aux["metrics"]), {k: np.asarray(v) for k, v in g.items()}, aux


def test_gradients_match_central_differences(problem):
    """For every target kind, d(target)/d(free coordinates) by reverse-mode AD through the
    checkpointed 150-step rollouts equals central finite differences (h = 1e-5 in the normalised
    coordinates, float64) at three parameter points (the truth and two wrong starts; at the truth
    the trajectory error is at its minimum, where both vanish), with h = 1e-5 and 1e-4.
    Tolerance at h = 1e-5: |AD − FD| ≤ rtol × the largest |FD| entry of that target at that
    point, rtol = FD_RTOL (1e-6) for the calm-water targets and FD_RTOL_SEA (1e-2) for heave/pitch
    RMS in a sea (see the constants); at h = 1e-4, 1e-2 for all. The measured worst ratio per
    target and h is printed."""
    job = problem["job"]
    u0 = {k: np.asarray(v) for k, v in job.problem.u0.items()}
    flat = [(k, i) for k in u0 for i in range(int(np.prod(u0[k].shape[1:])) or 1)]
    pairs = [(pt, kv) for pt in (0, 1, 2) for kv in flat]
    fd = {}  # (h, point, (key, index)) -> d metrics [M]
    for h in (1e-5, 1e-4):
        for c in range(0, len(pairs), 2):
            chunk = pairs[c : c + 2]
            u = {k: v.copy() for k, v in u0.items()}
            for s, (pt, (k, i)) in enumerate(chunk):
                for lane, sign in ((2 * s, 1.0), (2 * s + 1, -1.0)):
                    for kk in u:  # every key at this point, then the one coordinate moved
                        u[kk].reshape(4, -1)[lane] = u0[kk].reshape(4, -1)[pt]
                    u[k].reshape(4, -1)[lane, i] += sign * h
            m, _, _ = _call(job, {k: jnp.asarray(v) for k, v in u.items()})
            for s, key in enumerate(chunk):
                fd[(h, *key)] = (m[:, 2 * s] - m[:, 2 * s + 1]) / (2 * h)
    worst, fails = {}, []
    for j, kind in enumerate(KINDS):
        _, g, _ = _call(job, job.problem.u0, j)
        tol = FD_RTOL_SEA if kind in ("heave_rms", "pitch_rms") else FD_RTOL
        for pt in (0, 1, 2):
            a = np.array([g[k].reshape(4, -1)[pt, i] for k, i in flat])
            assert np.all(np.isfinite(a))
            for h in (1e-5, 1e-4):
                f = np.array([fd[(h, pt, kv)][j] for kv in flat])
                if kind == "trajectory" and pt == 0:
                    # the truth is the trajectory error's minimum: the exact gradient vanishes
                    # there, a central difference leaves its O(h²) third-order term
                    assert np.max(np.abs(a)) < 1e-12 and np.max(np.abs(f)) < 1e3 * h * h, (a, f)
                    continue
                ref = np.max(np.abs(f))
                assert ref > 0, (kind, pt)
                err = float(np.max(np.abs(a - f)) / ref)
                worst[(kind, h)] = max(worst.get((kind, h), 0.0), err)
                # h = 1e-5 is the check; at h = 1e-4 the difference's O(h²) truncation is 100×
                # larger (measured up to 1.6e-5 on heel_angle), so it only has to agree to 1e-2
                if err > (tol if h == 1e-5 else FD_RTOL_SEA):
                    fails.append((kind, pt, h, err, a.tolist(), f.tolist()))
    print(
        "max |AD - FD| / max|FD| per target over 3 points, h = 1e-5 | 1e-4:",
        json.dumps({k: f"{worst[(k, 1e-5)]:.1e} | {worst[(k, 1e-4)]:.1e}" for k in KINDS}),
    )
    assert not fails, fails


def test_truth_has_zero_loss_and_finite_gradients(problem):
    """At the truth every target error is ~0, the trajectory error is ~0, and every gradient of
    every candidate is finite (no NaN from norms at rest, abs, sqrt or the smooth times)."""
    job = problem["job"]
    (loss, aux), g = job.problem.value_and_grad()
    per = np.asarray(aux["loss"])
    assert per[0] < 1e-12  # rounding: 1 - (q . q_ref)^2 of unit quaternions
    assert np.all(per[1:] > 1e-3)
    for v in g.values():
        assert np.all(np.isfinite(np.asarray(v)))
    traj = aux["extra"][KINDS.index("trajectory")]
    assert float(np.asarray(traj["position_rms"])[0]) < 1e-9
    # expectation over random seas: each sea-lane target is the mean of its per-sea figures, and
    # the two seas (two random_profile draws of the reference) are different seas
    for kind in ("heave_rms", "pitch_rms"):
        j = KINDS.index(kind)
        per = np.asarray(aux["extra"][j]["per_sea"])
        assert per.shape == (2, 4)
        np.testing.assert_allclose(np.asarray(aux["metrics"])[j], per.mean(axis=0), rtol=1e-14)
        assert np.all(np.abs(per[0] - per[1]) > 1e-6 * np.abs(per[0]))
    spec = job.problem.structure.metrics[KINDS.index("heave_rms")]
    amps = np.asarray(job.problem.data.lanes.profile.amplitude)[list(spec.lanes)]
    assert not np.allclose(amps[0], amps[1])


def test_candidates_are_independent(problem):
    """Batch tuning: the candidates ride on one fleet (a vmap over boats) and do not interact:
    moving candidates 1-3 leaves candidate 0's every target and its gradient bitwise alone."""
    job = problem["job"]
    u0 = job.problem.u0
    m0, g0, _ = _call(job, u0)
    moved = {k: v.at[1:].set(v[1:] * 0.9 + 0.05) for k, v in u0.items()}
    m1, g1, _ = _call(job, moved)
    np.testing.assert_array_equal(m1[:, 0], m0[:, 0])
    for k in g0:
        np.testing.assert_array_equal(g1[k][0], g0[k][0])
    assert np.all(np.any(np.abs(m1[:9, 1:] - m0[:9, 1:]) > 0, axis=0))  # they did move


def test_tuning_recovers_known_stats(problem):
    """Batch tuning: three deliberately wrong starts (16–36 % off on four keys; mass and the
    throttle curve left at the truth via ``frozen``) tuned at once, 20 gradient calls of the
    per-candidate L-BFGS, recover the truth's stats. Tolerances: every recovered key within
    0.1 % of the truth, every target within 0.1 % of its value, the trajectory's position RMS
    under 1 mm, the loss down by 1e-6 (measured: all at rounding level); the truth stays put.
    Every trial point stays within the bounds."""
    job = problem["job"]
    pb = job.problem
    bounds_seen = []

    def cb(i, loss, u):
        x = pb.file_values(u)
        for p in pb.structure.free:
            bounds_seen.append(
                bool(np.all(x[p.key] >= p.lower - 1e-9) and np.all(x[p.key] <= p.upper + 1e-9))
            )

    res = tune.tune(
        pb, job.optimizer, job.steps, frozen=("mass", "throttle_curve"), progress=False, callback=cb
    )
    assert all(bounds_seen)
    before, after = res.values_before, res.values_after
    lines = []
    for k, truth in TRUTH.items():
        e0 = np.abs(before[k] / truth - 1.0)
        e1 = np.abs(after[k] / truth - 1.0)
        lines.append(
            f"{k}: error {np.array2string(100 * e0, precision=1)} % -> "
            f"{np.array2string(100 * e1, precision=3)} %"
        )
        assert np.all(e1[1:] <= 1e-3), (k, after[k])
        assert e1[0] <= 1e-6
    np.testing.assert_allclose(after["mass"], 1000.0)
    m0, m1 = res.metrics_before, res.metrics_after
    truth_m = problem["truth_metrics"]
    rel0 = np.abs(m0[:9] / truth_m[:, None] - 1.0)
    rel1 = np.abs(m1[:9] / truth_m[:, None] - 1.0)
    for j in range(9):
        lines.append(
            f"{KINDS[j]}: error {np.array2string(100 * rel0[j], precision=1)} % -> "
            f"{np.array2string(100 * rel1[j], precision=3)} %"
        )
    traj = res.extra_after[KINDS.index("trajectory")]
    pos_rms = np.asarray(traj["position_rms"])
    lines.append(
        f"trajectory position RMS: {np.asarray(res.extra_before[9]['position_rms'])} -> {pos_rms} m"
    )
    print("\n".join(lines))
    assert np.all(rel1 <= 1e-3)
    assert np.all(pos_rms <= 1e-3)
    assert np.all(res.loss_after[1:] < 1e-6 * res.loss_before[1:])


def test_cli_tune_writes_boat_report_and_plot(problem, tmp_path):
    """``wavejax tune FILE`` on the shared tune file (same structure: no recompile) writes the
    tuned boat YAML (loadable, within bounds), report.md / report.json and the loss PNG."""
    out = tmp_path / "out"
    rc = cli.main(["tune", problem["path"], "--steps", "2", "--out", str(out), "--no-progress"])
    assert rc == 0
    rep = json.loads((out / "report.json").read_text())
    assert [t["kind"] for t in rep["targets"]] == KINDS
    assert len(rep["history"]) == 3
    assert all(p["within_bounds"] for p in rep["params"])
    assert rep["best_candidate"] == 0 and rep["loss_after"] < 1e-12
    st = boats.load_boat(str(out / "tuned_boat.yaml"))
    assert abs(st.dynamics.thrust_force - 6000.0) < 1e-6
    assert (out / "loss.png").read_bytes()[:4] == b"\x89PNG"
    md = (out / "report.md").read_text()
    assert "| top_speed |" in md and "| thrust_force |" in md

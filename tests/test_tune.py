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
KINDS = ["top_speed", "time_to_90", "planing_pitch", "turning_radius", "heel_angle",
         "resting_draft", "settling_time", "heave_rms", "pitch_rms", "trajectory"]
T_REC = 150  # recorded rows (3 s)


def _tune_yaml(npz: str, values: list[float] | None = None, steps: int = 30,
               out: str = "out") -> dict:
    v = values or [1.0] * 9
    lane = {"duration": 3.0}
    return {
        "boat": NPC,
        "dtype": "float64",
        "dt": 0.02,
        "sampling": {"height_iterations": 1, "normal_mode": "analytic"},
        "candidates": [{}] + WRONG,
        "free": {"thrust_force": {"min": 2000, "max": 12000},
                 "forward_drag": {"min": 0.1, "max": 1.5},
                 "rudder_torque": {"min": 0.5, "max": 6.0},
                 "buoyancy_force": {"min": 10.0, "max": 40.0},
                 "mass": {"min": 500, "max": 2000},
                 "throttle_curve": {"min": 0.0, "max": 1.5}},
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
        "optimizer": {"name": "adam", "learning_rate": 0.05, "schedule": "cosine",
                      "final_fraction": 0.05},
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
    init = {"position": np.zeros((1, 3)), "rotation": np.array([[1.0, 0, 0, 0]]),
            "velocity": np.zeros((1, 3)), "angular_velocity": np.zeros((1, 3))}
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
    """Chunked and checkpointed scans give the plain scan's values and gradients (a remainder
    chunk, xs given or not), here on a damped oscillator."""

    def make(chunk):
        def run(k, x0, xs):
            def f(c, x):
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
            got = jax.value_and_grad(make(chunk), argnums=(0, 1))(2.0, 1.0, x)
            np.testing.assert_allclose(got[0], ref[0], rtol=1e-13)
            np.testing.assert_allclose(got[1], ref[1], rtol=1e-12)


def test_soft_stay_time_tends_to_the_crossing(x64):
    """time-to-fraction of 1 − exp(−t/τ) is τ ln 10 at 90 %; settling of e^(−t/2) cos(3t)
    within 0.05 is its last exit. The smooth times match within a few widths."""
    dt = 0.001
    t = (np.arange(8000) + 1) * dt
    v = 1.0 - np.exp(-t / 1.5)
    got = float(tune.soft_stay_time(jnp.asarray(v), 0.9, 0.002, dt, above=True))
    assert abs(got - 1.5 * math.log(10.0)) < 5e-3
    e = np.abs(np.exp(-t / 2.0) * np.cos(3.0 * t))
    last_exit = t[np.nonzero(e > 0.05)[0][-1]]
    got = float(tune.soft_stay_time(jnp.asarray(e), 0.05, 0.0005, dt, above=False))
    assert abs(got - last_exit) < 0.02
    g = jax.grad(lambda s: tune.soft_stay_time(jnp.asarray(e) * s, 0.05, 0.005, dt,
                                               above=False))(1.0)
    assert np.isfinite(g) and g > 0  # a larger oscillation settles later


def test_param_space_bounds_units_curves(x64):
    """Bounds intersect the key's rule; project clips, sigmoid maps into the open range; degrees
    are converted; a piecewise-linear curve's tangents follow its values; bad keys are refused."""
    st = boats.load_boat(NPC)
    tg = [tune.Target("resting_draft", 0.5, options={"duration": 1.0})]
    free = {"thrust_force": {"max": 9000}, "capsizing_min_angle": {"min": 10, "max": 40},
            "throttle_curve": {"min": 0.0, "max": 1.2}, "size": {}}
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
    np.testing.assert_allclose(keys[:, 1], [0.0, 0.6])  # u is a fraction of [0, 1.2]
    np.testing.assert_allclose(keys[:, 2:], 0.6)
    # sigmoid bounds: any u maps strictly inside the range
    pbs = tune.build_problem(st, {"thrust_force": {"min": 1000, "max": 9000}}, tg,
                             bounds="sigmoid", dtype=jnp.float64)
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
    for x, y in zip(a, b):
        np.testing.assert_allclose(np.asarray(x, float), np.asarray(y, float), rtol=1e-12)


def test_tune_file_faults_are_collected(tmp_path):
    bad = {"boat": NPC, "free": {"thrust_force": {"min": 9, "max": 1}, "drag": {}},
           "targets": [{"kind": "top_speed"}, {"kind": "warp_speed", "value": 1},
                       {"kind": "turning_radius", "value": 10, "colour": "red"}],
           "optimizer": {"name": "lbfgs", "learning_rate": -1}, "stepz": 3}
    p = tmp_path / "bad.yaml"
    p.write_text(yaml.safe_dump(bad))
    with pytest.raises(cfgio.ConfigError) as ei:
        tune.load_tune_file(str(p))
    msg = str(ei.value)
    for part in ("stepz: unknown key", "free.thrust_force: min must not exceed max",
                 "free.drag", "targets[0].value: a match target needs a value",
                 "targets[1].kind", "targets[2].colour: unknown key", "optimizer.name",
                 "optimizer.learning_rate"):
        assert part in msg, part
    assert str(p) in msg


# ----------------------------------------------------------------------------- the shared problem


def _call(job, u, j=None):
    """metrics [M, N] and, with ``j``, the gradient of target j's value for every candidate."""
    data = job.problem.data
    m = data.value.shape[0]
    if j is not None:
        data = data.replace(linear=jnp.zeros(m).at[j].set(1.0), quadratic=jnp.zeros(m),
                            scale=jnp.ones(m))
    (_, aux), g = job.problem.value_and_grad(u, data)
    return np.asarray(aux["metrics"]), {k: np.asarray(v) for k, v in g.items()}, aux


def test_gradients_match_central_differences(problem):
    """For every target kind, d(target)/d(free coordinates) by reverse-mode AD through the
    checkpointed 150-step rollouts equals central finite differences (h = 1e-5 in the normalised
    coordinates, float64) at three parameter points (the truth and two wrong starts). Tolerance:
    |AD − FD| ≤ 1e-5 × the largest |FD| entry of that target at that point (+1e-10); measured
    here ≤ 1e-6 (the FD truncation error is O(h²) ≈ 1e-10 relative; what is left is the
    rollout's sensitivity to rounding)."""
    job = problem["job"]
    u0 = {k: np.asarray(v) for k, v in job.problem.u0.items()}
    flat = [(k, i) for k in u0 for i in range(int(np.prod(u0[k].shape[1:])) or 1)]
    h = 1e-5
    pairs = [(pt, kv) for pt in (0, 1, 2) for kv in flat]
    fd = {}
    for c in range(0, len(pairs), 2):
        chunk = pairs[c:c + 2]
        u = {k: v.copy() for k, v in u0.items()}
        for s, (pt, (k, i)) in enumerate(chunk):
            for lane, sign in ((2 * s, 1.0), (2 * s + 1, -1.0)):
                flat_u = u[k].reshape(4, -1)
                flat_u[lane] = u0[k].reshape(4, -1)[pt]
                flat_u[lane, i] += sign * h
                for kk in u:  # the other keys at this point too
                    if kk != k:
                        u[kk].reshape(4, -1)[lane] = u0[kk].reshape(4, -1)[pt]
        m, _, _ = _call(job, {k: jnp.asarray(v) for k, v in u.items()})
        for s, key in enumerate(chunk):
            fd[key] = (m[:, 2 * s] - m[:, 2 * s + 1]) / (2 * h)
    worst = {}
    for j, kind in enumerate(KINDS):
        _, g, _ = _call(job, job.problem.u0, j)
        for pt in (0, 1, 2):
            f = np.array([fd[(pt, kv)][j] for kv in flat])
            a = np.array([g[k].reshape(4, -1)[pt, i] for k, i in flat])
            assert np.all(np.isfinite(a))
            ref = np.max(np.abs(f))
            assert ref > 0, (kind, pt)
            err = np.abs(a - f) / ref
            worst[kind] = max(worst.get(kind, 0.0), float(np.max(err)))
            assert np.all(np.abs(a - f) <= 1e-5 * ref + 1e-10), (kind, pt, a, f)
    print("max |AD - FD| / max|FD| per target:", json.dumps(
        {k: f"{v:.1e}" for k, v in worst.items()}))


def test_truth_has_zero_loss_and_finite_gradients(problem):
    """At the truth every target error is ~0, the trajectory error is ~0, and every gradient of
    every candidate is finite (no NaN from norms at rest, abs, sqrt or the smooth times)."""
    job = problem["job"]
    (loss, aux), g = job.problem.value_and_grad()
    per = np.asarray(aux["loss"])
    assert per[0] < 1e-16
    assert np.all(per[1:] > 1e-3)
    for v in g.values():
        assert np.all(np.isfinite(np.asarray(v)))
    traj = aux["extra"][KINDS.index("trajectory")]
    assert float(np.asarray(traj["position_rms"])[0]) < 1e-9


def test_tuning_recovers_known_stats(problem):
    """Batch tuning: three deliberately wrong starts (±20–40 % on four keys; mass and the
    throttle curve left at the truth via ``frozen``) tuned at once recover the truth's stats.
    Tolerances: every recovered key within 2 % of the truth, every target within 1 % (of its
    value) and the trajectory's position RMS under 2 cm; the truth itself stays put."""
    job = problem["job"]
    pb = job.problem
    bounds_seen = []

    def cb(i, loss, u):
        x = pb.file_values(u)
        for p in pb.structure.free:
            bounds_seen.append(bool(np.all(x[p.key] >= p.lower - 1e-9)
                                    and np.all(x[p.key] <= p.upper + 1e-9)))

    res = tune.tune(pb, job.optimizer, job.steps, frozen=("mass", "throttle_curve"),
                    progress=False, callback=cb)
    assert all(bounds_seen)
    before, after = res.values_before, res.values_after
    lines = []
    for k, truth in TRUTH.items():
        e0 = np.abs(before[k] / truth - 1.0)
        e1 = np.abs(after[k] / truth - 1.0)
        lines.append(f"{k}: error {np.array2string(100 * e0, precision=1)} % -> "
                     f"{np.array2string(100 * e1, precision=3)} %")
        assert np.all(e1[1:] <= 0.02), (k, after[k])
        assert e1[0] <= 1e-6
    np.testing.assert_allclose(after["mass"], 1000.0)
    m0, m1 = res.metrics_before, res.metrics_after
    truth_m = problem["truth_metrics"]
    rel0 = np.abs(m0[:9] / truth_m[:, None] - 1.0)
    rel1 = np.abs(m1[:9] / truth_m[:, None] - 1.0)
    for j in range(9):
        lines.append(f"{KINDS[j]}: error {np.array2string(100 * rel0[j], precision=1)} % -> "
                     f"{np.array2string(100 * rel1[j], precision=3)} %")
    traj = res.extra_after[KINDS.index("trajectory")]
    pos_rms = np.asarray(traj["position_rms"])
    lines.append(f"trajectory position RMS: "
                 f"{np.asarray(res.extra_before[9]['position_rms'])} -> {pos_rms} m")
    print("\n".join(lines))
    assert np.all(rel1 <= 0.01)
    assert np.all(pos_rms <= 0.02)
    assert np.all(res.loss_after[1:] < 1e-3 * res.loss_before[1:])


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

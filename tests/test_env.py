"""wavejax.env (issue 9): a Brax environment over the fleet, Brax's PPO, learned drivers in a fleet.

- Brax's expectations: an ``Env`` subclass, jit reset/step, ``brax.envs.training.wrap`` (Vmap over
  128 envs, Episode, AutoReset), traced once.
- Determinism for a key, and random starts (position, yaw, sea phase) from the key.
- Observation and rewards against hand computations (float64 NumPy from the formulas in
  ``policy_driver`` and ``env.Rewards``; the water heights come from ``waves.height``, tested in
  ``test_sea``). Tolerances: the env runs in float32; 1e-4 absolute covers its rounding on
  distances of tens of metres and unit-scale observation entries.
- A CI-size PPO run (``configs/env/ci.yaml``, about 2 CPU-minutes) improves the waypoint task's
  return over the untrained network by at least ``MARGIN``; the policy file it writes drives a
  boat inside a mixed fleet (DRIVER_POLICY next to a PD NPC) exactly as the same actions fed
  through ``FleetInputs.override`` do.
"""

import contextlib
import dataclasses
import io
import json
import math
import os
import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.envs import Env as BraxEnv
from np_reference import np_rotate

from wavejax import cli, drivers, fleet, policy_driver, waves
from wavejax import env as wenv
from wavejax.io import config as cfgio
from wavejax.io import scenario

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CI_FILE = os.path.join(ROOT, "configs", "env", "ci.yaml")
B = 128  # envs in the batch; also the CI file's evaluation episodes, so both share one compile
MARGIN = 4.0  # return gained over the untrained policy (0.1 per metre of progress, 1 per waypoint)
TOL = 1e-4


def _tree_equal(a, b) -> bool:
    la, lb = jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)
    return len(la) == len(lb) and all(
        np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(la, lb, strict=True)
    )


def _take(tree, i):
    return jax.tree_util.tree_map(lambda x: np.asarray(x)[i], tree)


def _take_j(tree, i):
    return jax.tree_util.tree_map(lambda x: x[i], tree)


@pytest.fixture(scope="module")
def env():
    return wenv.load(CI_FILE)


@pytest.fixture(scope="module")
def batch(env):
    """The env wrapped by Brax's ``training.wrap`` (Vmap, Episode of the spec's episode length,
    AutoReset; ``wenv.wrapped`` caches the jitted pair, which the evaluation of the PPO test
    reuses): 128 envs stepped one episode + 1 step with fixed random actions."""
    w, reset, step = wenv.wrapped(env)
    assert w.episode_length == env.spec.episode_length
    keys = jax.random.split(jax.random.PRNGKey(0), B)
    actions = jax.random.uniform(jax.random.PRNGKey(1), (B, 2), minval=-1.0, maxval=1.0)
    states = [reset(keys)]
    for _ in range(env.spec.episode_length + 1):
        states.append(step(states[-1], actions))
    return {"reset": reset, "step": step, "keys": keys, "actions": actions, "states": states}


def test_brax_interface_vmap_and_auto_reset(env, batch):
    assert isinstance(env, BraxEnv)
    assert env.observation_size == wenv.OBS_SIZE == len(wenv.OBS_NAMES) == 23
    assert env.action_size == 2
    sub = env.spec.substeps
    EPISODE = env.spec.episode_length
    states = batch["states"]
    s0 = states[0]
    assert s0.obs.shape == (B, wenv.OBS_SIZE) and s0.reward.shape == (B,)
    for s in states:
        assert np.all(np.isfinite(np.asarray(s.obs)))
        assert np.all(np.isfinite(np.asarray(s.reward)))
    for k in range(1, EPISODE):
        assert np.all(np.asarray(states[k].done) == 0)
        assert np.all(np.asarray(states[k].pipeline_state.step) == k * sub)
    # The episode ends at EPISODE steps and AutoReset restores the cached first state.
    end = states[EPISODE]
    assert np.all(np.asarray(end.done) == 1)
    assert _tree_equal(end.pipeline_state, end.info["first_pipeline_state"])
    assert _tree_equal(end.pipeline_state, s0.pipeline_state)
    assert np.array_equal(np.asarray(end.obs), np.asarray(s0.obs))
    # ... and the next step starts the new episode (counters zeroed, reached zeroed).
    nxt = states[EPISODE + 1]
    assert np.all(np.asarray(nxt.pipeline_state.step) == sub)
    assert np.all(np.asarray(nxt.info["steps"]) == 1)
    assert _tree_equal(nxt.pipeline_state, states[1].pipeline_state)
    assert np.array_equal(np.asarray(nxt.info["reached"]), np.asarray(states[1].info["reached"]))
    # Traced once: every step call above reused one compilation.
    assert batch["step"]._cache_size() == 1


def test_deterministic_for_a_key_and_random_starts(env, batch):
    again = batch["reset"](batch["keys"])
    assert _tree_equal(again, batch["states"][0])
    assert _tree_equal(batch["step"](again, batch["actions"]), batch["states"][1])
    fs = batch["states"][0].pipeline_state
    pos = np.asarray(fs.body.position)[:, 0]
    c = np.asarray(env.spec.spawn_center)
    r = np.hypot(pos[:, 0] - c[0], pos[:, 2] - c[2])
    assert np.all(r <= env.spec.spawn_radius + 1e-5)
    assert len(np.unique(np.round(pos[:, [0, 2]], 5), axis=0)) == B  # every start differs
    yaw = np.asarray(
        jax.vmap(
            lambda q: jnp.arctan2(2 * (q[0] * q[2] + q[1] * q[3]), 1 - 2 * (q[2] ** 2 + q[1] ** 2))
        )(fs.body.rotation[:, 0])
    )
    assert np.all(np.abs(yaw - env.spec.spawn_yaw) <= env.spec.yaw_jitter + 1e-5)
    assert np.ptp(yaw) > 0.5 * env.spec.yaw_jitter
    off = np.asarray(fs.sea.active.position_offset)
    assert np.all((off >= 0) & (off < env.spec.sea_offset)) and len(np.unique(off[:, 0])) == B
    # Starts on the surface: the height of the water at the spawn point at t = 0.
    layers = waves.effective_layers(_take(fs.sea.active, 3))
    h = waves.height(layers, jnp.asarray(pos[3, [0, 2]]), 0.0, env.fleet_config.sampling)
    assert abs(float(h) + c[1] - pos[3, 1]) < TOL
    other = batch["reset"](jax.random.split(jax.random.PRNGKey(7), B))
    assert not np.allclose(np.asarray(other.pipeline_state.body.position), fs.body.position)


def test_pd_flag_ignores_the_action(env, batch):
    """``info["pd"]`` (the evaluation's PD baseline) runs the learner's own NPC driver in the
    same compiled step: for the flagged envs the action has no effect, for the others it does."""
    pd = np.arange(B) % 2 == 1
    s0 = wenv.WaveEnv.with_pd(batch["states"][0], pd)
    a = batch["step"](s0, batch["actions"])
    b = batch["step"](s0, -batch["actions"])
    pa, pb = np.asarray(a.pipeline_state.body.position), np.asarray(b.pipeline_state.body.position)
    assert np.array_equal(pa[pd], pb[pd])
    # (From rest one step in, a few envs see no difference: reverse throttle against zero
    # speed, say. Most do.)
    assert np.mean(np.abs(pa[~pd] - pb[~pd]).max(axis=(1, 2)) > 1e-6) > 0.9
    assert np.array_equal(np.asarray(a.info["pd"]), pd)  # carried through Brax's wrappers
    # The flagged envs follow their NPC driver: full throttle ramping up toward waypoint 0.
    assert np.all(np.asarray(a.pipeline_state.dynamics.throttle)[pd] > 0)
    assert batch["step"]._cache_size() == 1


def test_evaluate_matches_the_batch_rollout(env, batch):
    """``evaluate`` (the train-env comparison) with the fixture's fixed actions and keys sums
    exactly what the batch rollout saw: one episode each, up to the Episode wrapper's limit."""
    acts = batch["actions"]
    res = wenv.evaluate(env, lambda obs: acts, batch["keys"])
    L = env.spec.episode_length
    states = batch["states"][1 : L + 1]
    assert all(np.all(np.asarray(s.done) == 0) for s in states[:-1])
    ret = np.sum([np.asarray(s.reward, np.float64) for s in states], axis=0)
    np.testing.assert_allclose(res["return"], ret, rtol=1e-5, atol=1e-5)
    hits = np.sum([np.asarray(s.metrics["hits"]) for s in states], axis=0)
    np.testing.assert_array_equal(res["hits"], hits)
    dist = np.mean([np.asarray(s.metrics["distance"], np.float64) for s in states], axis=0)
    np.testing.assert_allclose(res["mean_distance"], dist, rtol=1e-5)
    np.testing.assert_array_equal(res["steps"], np.full(B, L))
    np.testing.assert_allclose(res["episode_time"], L * env.dt)
    assert np.all(np.isnan(res["lap_time"])) and not res["failed"].any()
    assert batch["step"]._cache_size() == 1


def _obs_by_hand(env, fs) -> np.ndarray:
    """The observation of policy_driver's table, in float64 from the state of one env."""
    sp = env.spec.obs
    b = env.spec.boat
    p = np.asarray(fs.body.position[b], np.float64)
    v = np.asarray(fs.body.velocity[b], np.float64)
    w = np.asarray(fs.body.angular_velocity[b], np.float64)
    q = np.asarray(fs.body.rotation[b], np.float64)
    f3 = np_rotate(q, [0, 0, 1])
    fwd = np.array([f3[0], f3[2]]) / np.hypot(f3[0], f3[2])
    right = np.array([fwd[1], -fwd[0]])
    xz = p[[0, 2]]
    wps = np.asarray(env.params.route.waypoints[b], np.float64)
    wi = int(fs.npc.waypoint[b])
    goal, after = wps[wi], wps[(wi + 1) % int(env.params.route.count[b])]

    def bearing(to):
        d = np.linalg.norm(to)
        return to @ right / d, to @ fwd / d, d

    sg, cg, dg = bearing(goal - xz)
    sa, ca, da = bearing(after - xz)
    r = sp.probe_radius
    pts = np.stack([xz, xz + r * fwd, xz - r * fwd, xz + r * right, xz - r * right])
    layers = waves.effective_layers(fs.sea.active)
    t = float(fs.step) * env.fleet_config.dt
    h = np.asarray(
        waves.height(layers, jnp.asarray(pts, jnp.float32), t, env.fleet_config.sampling),
        np.float64,
    )
    up = np_rotate(q, [0, 1, 0])
    oc = np.array([15.0, 45.0])  # the CI file's rock: a sphere of radius 4
    sd = np.linalg.norm(oc - xz) - 4.0
    so, co, _ = bearing(oc - xz)
    vh = v[[0, 2]]
    return np.array(
        [
            vh @ fwd / sp.speed_scale,
            vh @ right / sp.speed_scale,
            v[1] / sp.speed_scale,
            w[1] / sp.yaw_rate_scale,
            float(fs.dynamics.throttle[b]),
            float(fs.dynamics.turning[b]),
            sg,
            cg,
            dg / (dg + sp.distance_scale),
            sa,
            ca,
            da / (da + sp.distance_scale),
            0.0,
            0.0,
            h[0] / sp.wave_scale,
            (p[1] - h[0]) / sp.wave_scale,
            (h[1] - h[2]) / (2 * r),
            (h[3] - h[4]) / (2 * r),
            up[[0, 2]] @ fwd,
            up[[0, 2]] @ right,
            sd / (sd + sp.obstacle_scale),
            so,
            co,
        ]
    )


def test_observation_by_hand(env, batch):
    s = batch["states"][2]
    for i in (0, 17, 101):
        fs = _take(s.pipeline_state, i)
        want = _obs_by_hand(env, fs)
        got = np.asarray(s.obs[i], np.float64)
        np.testing.assert_allclose(
            got,
            want,
            atol=TOL,
            rtol=1e-4,
            err_msg=str(dict(zip(wenv.OBS_NAMES, got - want, strict=True))),
        )
    # The boats move (speed, throttle and turning ramps are not all zero by now).
    assert np.any(np.abs(np.asarray(s.obs[:, :6])) > 1e-3)


def test_waypoint_reward_by_hand(env, batch):
    """No waypoint is reached and nothing is hit in these steps: the reward is the progress
    weight times the distance gained on the current waypoint (time weight 0 in the CI file)."""
    rw = env.spec.rewards
    s1, s2 = batch["states"][1], batch["states"][2]
    g = np.asarray(env.params.route.waypoints[0, 0], np.float64)
    p1 = np.asarray(s1.pipeline_state.body.position[:, 0], np.float64)[:, [0, 2]]
    p2 = np.asarray(s2.pipeline_state.body.position[:, 0], np.float64)[:, [0, 2]]
    d1, d2 = np.linalg.norm(g - p1, axis=1), np.linalg.norm(g - p2, axis=1)
    assert np.all(np.asarray(s2.metrics["waypoints"]) == 0)
    assert np.all(np.asarray(s2.metrics["hits"]) == 0)
    np.testing.assert_allclose(np.asarray(s2.reward), rw.progress * (d1 - d2) - rw.time, atol=TOL)
    np.testing.assert_allclose(np.asarray(s2.metrics["distance"]), d2, atol=1e-3)
    assert np.ptp(d1 - d2) > 0.01  # the actions differ, so do the rewards


def _moved(fs, b, xz=None, step=None, rotation=None, boat_xz=None):
    """``fs`` with boat ``b`` moved to ``xz`` (kept height), another step count or rotation."""
    pos = fs.body.position
    if xz is not None:
        pos = pos.at[b, 0].set(xz[0]).at[b, 2].set(xz[1])
    if boat_xz is not None:
        for i, p in boat_xz.items():
            pos = pos.at[i, 0].set(p[0]).at[i, 2].set(p[1])
    body = fs.body.replace(position=pos)
    if rotation is not None:
        body = body.replace(rotation=body.rotation.at[b].set(jnp.asarray(rotation, pos.dtype)))
    return fs.replace(body=body, step=fs.step if step is None else jnp.asarray(step, jnp.int32))


def test_task_outcomes_by_hand(env, batch):
    rw = env.spec.rewards
    fs = _take_j(batch["states"][0].pipeline_state, 3)
    out = jax.jit(env.outcome)
    z = jnp.zeros((2,))
    i0 = jnp.asarray(0, jnp.int32)
    f = lambda x: float(np.asarray(x))  # noqa: E731
    # Progress only: 5 m gained; 15 m left to waypoint 0 at (0, 40).
    a, b = _moved(fs, 0, (0.0, 20.0), 5), _moved(fs, 0, (0.0, 25.0), 10)
    r, done, m, reached = out(a, b, z, jnp.asarray(5.0), i0, i0)
    assert abs(f(r) - rw.progress * 5.0) < TOL and f(done) == 0 and abs(f(m["distance"]) - 15) < TOL
    # The last waypoint of the lap: + waypoint + lap, done; a fresh episode ignores old counts.
    r, done, m, reached = out(
        a, b, z, jnp.asarray(5.0), jnp.asarray(1, jnp.int32), jnp.asarray(2, jnp.int32)
    )
    assert abs(f(r) - (rw.progress * 5 + rw.waypoint + rw.lap)) < TOL and f(done) == 1
    assert int(reached) == 3 and f(m["lap"]) == 1
    _, done, _, reached = out(
        _moved(a, 0, step=0),
        b,
        z,
        jnp.asarray(0.0),
        jnp.asarray(1, jnp.int32),
        jnp.asarray(2, jnp.int32),
    )
    assert int(reached) == 1 and f(done) == 0
    # A new contact with the rock (centre (15, 45), radius 4) costs `hit`; staying in it does not.
    on_rock = _moved(fs, 0, (15.0, 41.5), 10)
    r, _, m, _ = out(a, on_rock, z, jnp.asarray(0.0), i0, i0)
    assert f(m["hits"]) == 1 and abs(f(r) + rw.hit) < TOL
    _, _, m, _ = out(on_rock, on_rock, z, jnp.asarray(0.0), i0, i0)
    assert f(m["hits"]) == 0
    # Failures: out of the arena, capsized.
    far = _moved(fs, 0, (0.0, env.spec.arena_radius + 10.0), 10)
    r, done, m, _ = out(a, far, z, jnp.asarray(0.0), i0, i0)
    assert f(m["failed"]) == 1 and f(done) == 1 and abs(f(r) + rw.fail) < TOL
    flipped = _moved(b, 0, rotation=[0.0, 0.0, 0.0, 1.0])  # 180° about +Z
    assert f(out(a, flipped, z, jnp.asarray(0.0), i0, i0)[2]["failed"]) == 1
    # Station keeping: exp(−d / station_scale) at d = 5 m from the station (route waypoint 0),
    # minus the action cost.
    st = wenv.WaveEnv(
        env.fleet_config,
        env.params,
        env.template,
        dataclasses.replace(
            env.spec,
            task="station",
            station_scale=5.0,
            rewards=wenv.Rewards(station=1.0, action=0.1),
        ),
    )
    a_ = jnp.asarray([0.5, -1.0])
    r, done, m, _ = jax.jit(st.outcome)(
        a, _moved(fs, 0, (3.0, 44.0), 10), a_, jnp.asarray(0.0), i0, i0
    )
    assert abs(f(r) - (math.exp(-1.0) - 0.1 * 1.25)) < TOL and f(done) == 0


def test_chase_outcome_by_hand():
    data = cfgio.read_yaml(os.path.join(ROOT, "configs", "env", "chase.yaml"))
    # The outcome reads positions only: a cheap hull and sea keep the load's compile short.
    data["sea"] = dict(data["sea"], height_iterations=1)
    cheap = {"probe_preset": "cross", "wave_push_mode": "off", "filters": []}
    data["boats"] = [dict(b, overrides={**b.get("overrides", {}), **cheap}) for b in data["boats"]]
    chase = wenv.from_data(data, os.path.join(ROOT, "configs", "env", "chase.yaml"))
    assert chase.target == 1 and chase.spec.task == "chase"
    rw = chase.spec.rewards
    fs = chase.template
    out = jax.jit(chase.outcome)
    z, i0 = jnp.zeros((2,)), jnp.asarray(0, jnp.int32)
    a = _moved(fs, 0, (0.0, 0.0), 5, boat_xz={1: (0.0, 30.0)})
    b = _moved(fs, 0, (0.0, 10.0), 10, boat_xz={1: (0.0, 30.0)})
    r, done, m, _ = out(a, b, z, jnp.asarray(0.0), i0, i0)
    assert abs(float(r) - (rw.progress * 10.0 - rw.time)) < TOL and float(done) == 0
    assert abs(float(m["distance"]) - 20.0) < TOL
    c = _moved(fs, 0, (0.0, 25.0), 10, boat_xz={1: (3.0, 29.0)})  # 5 m: within catch_radius
    r, done, m, _ = out(a, c, z, jnp.asarray(0.0), i0, i0)
    assert float(m["caught"]) == 1 and float(done) == 1
    assert abs(float(r) - (rw.progress * 25.0 + rw.catch - rw.time)) < TOL
    # The observation's goal is the player, its "after" point lead_time seconds ahead.
    goal, after, gvel = chase.targets(
        b.replace(
            body=b.body.replace(velocity=b.body.velocity.at[1].set(jnp.asarray([1.0, 0.0, 2.0])))
        )
    )
    np.testing.assert_allclose(np.asarray(goal), [0.0, 30.0], atol=TOL)
    np.testing.assert_allclose(np.asarray(after), [2.0, 34.0], atol=TOL)
    np.testing.assert_allclose(np.asarray(gvel), [1.0, 2.0], atol=TOL)


@pytest.fixture(scope="module")
def trained(tmp_path_factory, env):
    """``wavejax train-env configs/env/ci.yaml`` (PPO, then the evaluation against the PD
    driver); returns its summary and CPU time."""
    out = str(tmp_path_factory.mktemp("train_env"))
    c0 = time.process_time()
    bar = io.StringIO()
    with contextlib.redirect_stderr(bar):  # the tqdm bar writes to sys.stderr
        summary = wenv.train_file(CI_FILE, out=out, progress=True, quiet=True, env=env)
    summary["cpu_seconds"] = time.process_time() - c0
    summary["out"] = out
    summary["bar"] = bar.getvalue()
    return summary


def test_ppo_improves_waypoint_return(env, batch, trained):
    comp = trained["comparison"]
    before, after, pd = comp["untrained"], comp["policy"], comp["pd"]
    print(
        f"\nPPO {trained['timesteps']} env steps: train {trained['train_cpu_seconds']:.0f} "
        f"CPU-s, eval {trained['eval_cpu_seconds']:.0f} CPU-s, total "
        f"{trained['cpu_seconds']:.0f} CPU-s; return untrained {before['return']:.2f}, "
        f"trained {after['return']:.2f}, PD {pd['return']:.2f}; waypoints "
        f"{before['waypoints']:.2f} / {after['waypoints']:.2f} / {pd['waypoints']:.2f}"
    )
    assert after["return"] >= before["return"] + MARGIN
    assert after["waypoints"] >= 1.0  # it drives to the first waypoint (40 m away) and beyond
    assert after["failed_rate"] == 0.0
    # The progress bar reached the last env step (tqdm's "n/total" at the end).
    n = trained["trained_steps"]
    assert n >= trained["timesteps"]
    assert "ppo waypoint" in trained["bar"] and f"{n}/{n}" in trained["bar"]
    for name in ("policy.pkl", "report.json", "report.md"):
        assert os.path.exists(os.path.join(trained["out"], name))
    with open(os.path.join(trained["out"], "report.json")) as fh:
        report = json.load(fh)
    assert report["comparison"]["pd"]["episodes"] == B and report["history"]
    # The evaluation of the three drivers ran on the batch fixture's compiled step (PPO's params
    # carry a mesh sharding: unless stripped, each driver recompiled it).
    assert batch["step"] is wenv.wrapped(env)[2] and batch["step"]._cache_size() == 1


def test_policy_drives_inside_a_mixed_fleet(trained):
    """Boat 0 keeps the PD NPC driver, boat 1 is driven by the trained policy (driver: policy).
    One fleet step equals the same step with boat 1's inputs given through the override, the
    inputs computed by hand from its observation; over 3 s the policy boat closes on its
    waypoint."""
    data = cfgio.read_yaml(CI_FILE)
    for k in ("task", "env", "train", "eval"):
        data.pop(k)
    data["sea"] = dict(data["sea"], ocean_max_amplitude=1.0)  # the sea step keeps the amplitude
    boat = data["boats"][0]
    data["boats"] = [
        dict(boat, position=[-10, 0, 0], driver="npc"),
        dict(boat, position=[10, 0, 0], driver="policy"),
    ]
    config, params, state, _ = scenario.load_data(data, CI_FILE)
    assert np.asarray(params.driver).tolist() == [fleet.DRIVER_NPC, fleet.DRIVER_POLICY]
    pol = wenv.load_policy(os.path.join(trained["out"], "policy.pkl"))
    cfg_a, par_a = wenv.attach_policy(config, params, pol)
    step = jax.jit(fleet.step, static_argnums=0)
    inp = fleet.no_inputs(2)
    s_a, _ = step(cfg_a, par_a, state, inp)

    def policy_input(state):
        """Boat 1's observation from policy_driver's functions, and the policy's action."""
        goal, after, gvel = policy_driver.targets(
            pol.spec,
            _take_j(state.npc, 1),
            _take_j(params.route, 1),
            state.body.position[1],
            jnp.zeros(3),
            jnp.zeros(3),
        )
        obs = policy_driver.observe(
            pol.spec,
            _take_j(state.body, 1),
            state.dynamics.throttle[1],
            state.dynamics.turning[1],
            goal,
            after,
            gvel,
            waves.effective_layers(state.sea.active),
            jnp.zeros(()),
            config.sampling,
            params.obstacles,
        )
        return pol.act(obs)

    # Jitted, as the fleet and the env compute it (one small program, not op-by-op dispatch).
    act = np.clip(np.asarray(jax.jit(policy_input)(state)), -1, 1)
    assert np.all(np.isfinite(act)) and np.any(np.abs(act) > 1e-3)
    # The same config (policy attached, one compilation), boat 1 back on the NPC driver with
    # the policy's inputs given through the override.
    par_b = par_a.replace(driver=par_a.driver.at[1].set(fleet.DRIVER_NPC))
    inp_b = inp.replace(
        override=jnp.asarray([False, True]),
        throttle=jnp.asarray([0.0, act[0]]),
        turning=jnp.asarray([0.0, act[1]]),
    )
    s_b, _ = step(cfg_a, par_b, state, inp_b)
    for x, y in zip(jax.tree_util.tree_leaves(s_a), jax.tree_util.tree_leaves(s_b), strict=True):
        np.testing.assert_allclose(
            np.asarray(x, np.float64), np.asarray(y, np.float64), atol=1e-5, rtol=1e-5
        )

    s = state
    for _ in range(150):
        s, out = step(cfg_a, par_a, s, inp)
    assert np.all(np.isfinite(np.asarray(out["position"])))
    g = np.asarray(params.route.waypoints[1, 0])
    d0 = np.linalg.norm(np.asarray(state.body.position[1])[[0, 2]] - g)
    d1 = np.linalg.norm(np.asarray(s.body.position[1])[[0, 2]] - g)
    assert d1 < d0 - 5.0
    assert int(s.npc.state[1]) == drivers.FOLLOW_PATH


@pytest.mark.parametrize("name", ["ci", "waypoint", "waypoint_cpu", "chase", "station"])
def test_shipped_env_files_are_valid(name):
    """Every shipped env file's task, env, train and eval sections pass the loader's checks (the
    scenario part is SPEC §13's loader, tested in test_fleet; loading it here would compile)."""
    path = os.path.join(ROOT, "configs", "env", f"{name}.yaml")
    data = cfgio.read_yaml(path)
    assert data["task"] in wenv.TASKS
    faults = cfgio.Faults(path)
    spec = wenv._spec_from_dict(data["env"], data["task"], faults)
    faults.raise_if_any()
    assert set(data["train"]) <= wenv.TRAIN_KEYS and set(data["eval"]) <= wenv.EVAL_KEYS
    assert spec.episode_length >= 1 and spec.substeps >= 1
    tr = data["train"]  # Brax PPO's own divisibility rule for its minibatches
    assert tr["batch_size"] * tr["num_minibatches"] % tr["num_envs"] == 0


def test_train_env_command_refuses_bad_files(tmp_path, capsys):
    assert cli.main(["train-env", str(tmp_path / "missing.yaml")]) == 2
    bad = tmp_path / "bad.yaml"
    bad.write_text("task: racing\nenv: {substeps: 0, wobble: 1}\nboats: []\n")
    assert cli.main(["train-env", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "task" in err and "env.substeps" in err and "env.wobble" in err


def test_jax_shim_for_brax_ppo():
    """``install_jax_shim`` (jax 0.10 removed ``device_put_replicated``, Brax 0.14's PPO calls
    it): a stack of copies, one per device, sharded on a mesh axis named like Brax's pmap axis
    (``"i"``); the PPO test above is the end-to-end check that Brax trains with it."""
    wenv.install_jax_shim()
    wenv.install_jax_shim()  # idempotent
    devs = jax.local_devices()
    tree = {"w": jnp.arange(6.0).reshape(2, 3), "n": jnp.asarray(3, jnp.int32)}
    rep = jax.device_put_replicated(tree, devs)
    assert rep["w"].shape == (len(devs), 2, 3) and rep["n"].shape == (len(devs),)
    np.testing.assert_array_equal(np.asarray(rep["w"][0]), np.asarray(tree["w"]))
    assert int(rep["n"][-1]) == 3
    # The shim is in place exactly when this jax lacks the function (removed in 0.10).
    shim = jax.device_put_replicated.__module__ == wenv.__name__
    old_jax = tuple(int(x) for x in jax.__version__.split(".")[:2]) < (0, 10)
    assert shim != old_jax
    if shim:
        assert rep["w"].sharding.mesh.axis_names == ("i",)

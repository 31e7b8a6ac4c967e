"""Reinforcement-learning environments on the wavejax fleet, as ``brax.envs.Env`` (issue 9).

An adapter at the top of the stack (docs/architecture.md): the core never imports it, it imports
the core and Brax. One environment is one small fleet (``pipeline_state`` is a
:class:`wavejax.fleet.FleetState`): the learner boat (``env.boat``) and, for the chase task, the
player boat it chases. Batch it with Brax's own wrappers (``brax.envs.training.wrap``: Vmap,
Episode, AutoReset), train it with Brax's PPO (:func:`train`).

Tasks (``task:`` in the env file; details and reward formulas in docs/env.md):

- ``waypoint``: race the learner's route (its ``route`` in the scenario) for ``laps`` laps; the
  episode ends when the lap is done.
- ``chase``: catch the player boat (the learner's ``chase_target``), which drives a recorded
  input track; the episode ends on the catch (within ``catch_radius``).
- ``station``: hold the learner's route's first waypoint in the waves.

Actions: ``[throttle, turning]`` in [−1, 1] (clipped), held for ``substeps`` fleet steps, fed
through ``FleetInputs.override``. Observations: :mod:`wavejax.policy_driver` (the same vector a
learned driver sees inside a fleet). Every episode starts from the key: the learner's position in
a disk, its yaw jittered, the sea's phase (``position_offset``) shifted and, with
``sea_random``, the sea rotated and its amplitudes jittered (``sea.random_profile``).

Sharp bits: Brax's AutoReset restores the episode's *cached* first state (the start drawn at
``reset``), not a fresh random one; use ``num_resets_per_eval`` in training to draw new starts.
Per-episode counters live in ``state.info`` and are zeroed at the first step of an episode
(``pipeline_state.step == 0``), so they survive AutoReset correctly.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import os
import pickle
import time
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from wavejax import collisions as coll
from wavejax import drivers, fleet, policy_driver, sea, waves
from wavejax import math as wm
from wavejax.body import BodyState
from wavejax.io import config as cfgio
from wavejax.io import scenario as scn
from wavejax.policy_driver import ACTION_SIZE, OBS_NAMES, OBS_SIZE, ObsSpec

try:  # the optional extra: wavejax[brax]
    from brax.envs.base import Env as _BraxEnv
    from brax.envs.base import State
except ImportError:  # pragma: no cover - only without brax
    _BraxEnv = object
    State = None

Array = jnp.ndarray

TASKS = ("waypoint", "chase", "station")
POLICY_FORMAT = "wavejax-policy-1"

__all__ = [
    "TASKS",
    "Rewards",
    "EnvSpec",
    "WaveEnv",
    "load",
    "from_data",
    "install_jax_shim",
    "train",
    "BraxPolicy",
    "save_policy",
    "load_policy",
    "attach_policy",
    "wrapped",
    "evaluate",
    "summarize",
    "compare",
    "train_file",
    "report_table",
    "OBS_NAMES",
    "OBS_SIZE",
    "ACTION_SIZE",
]


# ============================================================================ specification


@dataclasses.dataclass(frozen=True)
class Rewards:
    """Reward weights (docs/env.md). Per env step:

    waypoint: ``progress·Δd + waypoint·n_reached + lap·[lap done] − time − hit·[new hit]
    − fail·[failed] − action·|a|²``, Δd (m) the distance gained on the current waypoint summed
    over the substeps; chase: ``progress·(d_before − d_after) + catch·[caught] − time − hit − fail
    − action·|a|²``; station: ``station·exp(−d / station_scale) − hit − fail − action·|a|²``."""

    progress: float = 0.1
    waypoint: float = 1.0
    lap: float = 5.0
    catch: float = 10.0
    station: float = 1.0
    time: float = 0.0
    hit: float = 1.0
    fail: float = 5.0
    action: float = 0.0


@dataclasses.dataclass(frozen=True)
class EnvSpec:
    """The static description of an environment (hashable; units SI, angles in radians).

    ``task``; ``boat`` (the learner's index); ``substeps`` (fleet steps per env step, the
    action held); ``episode_length`` (env steps, used by training and evaluation); ``laps``;
    ``spawn_center`` (x, y, z m; default the learner's scenario position), ``spawn_radius`` (m),
    ``spawn_yaw`` (rad; default the scenario's), ``yaw_jitter`` (rad, ±); ``sea_offset`` (m:
    the sea's ``position_offset`` gets a uniform shift in ``[0, sea_offset)²``); ``sea_random``
    (bool); ``surface_spawn`` (start on the water surface at the spawn point, plus the spawn y);
    ``arena_radius`` (m from ``spawn_center``: beyond it the episode fails); ``capsize_angle``
    (rad: tilt beyond it fails); ``catch_radius`` (m); ``station_scale`` (m); ``hit_margin``
    (m: a boat box within skin + margin of an obstacle touches it); ``rewards``; ``obs``."""

    task: str = "waypoint"
    boat: int = 0
    substeps: int = 5
    episode_length: int = 300
    laps: int = 1
    spawn_center: tuple[float, float, float] | None = None
    spawn_radius: float = 0.0
    spawn_yaw: float | None = None
    yaw_jitter: float = 0.0
    sea_offset: float = 0.0
    sea_random: bool = False
    surface_spawn: bool = True
    arena_radius: float = 500.0
    capsize_angle: float = math.radians(80.0)
    catch_radius: float = 8.0
    station_scale: float = 5.0
    hit_margin: float = 0.05
    rewards: Rewards = Rewards()
    obs: ObsSpec = ObsSpec()


ENV_KEYS = {
    "boat",
    "substeps",
    "episode_length",
    "laps",
    "spawn",
    "sea_offset",
    "sea_random",
    "surface_spawn",
    "arena_radius",
    "capsize_angle",
    "catch_radius",
    "station_scale",
    "hit_margin",
    "reward",
    "observation",
}
SPAWN_KEYS = {"center", "radius", "yaw", "yaw_jitter"}
TRAIN_KEYS = {
    "num_timesteps",
    "num_envs",
    "unroll_length",
    "batch_size",
    "num_minibatches",
    "num_updates_per_batch",
    "learning_rate",
    "entropy_cost",
    "discounting",
    "reward_scaling",
    "normalize_observations",
    "num_evals",
    "num_eval_envs",
    "num_resets_per_eval",
    "clipping_epsilon",
    "gae_lambda",
    "max_grad_norm",
    "seed",
    "policy_hidden_layer_sizes",
    "value_hidden_layer_sizes",
    "deterministic_eval",
    "run_evals",
}
EVAL_KEYS = {"episodes", "seed"}


def _spec_from_dict(raw: dict, task: str, faults: cfgio.Faults) -> EnvSpec:
    """The ``env:`` section (angles in degrees) into an :class:`EnvSpec`."""
    if not isinstance(raw, dict):
        faults.add("env", "must be a map")
        raw = {}
    for k in sorted(set(raw) - ENV_KEYS):
        faults.add(f"env.{k}", f"unknown key (known: {', '.join(sorted(ENV_KEYS))})")
    kw: dict[str, Any] = {"task": task}

    def num(key, v, rule="", whole=False):
        return scn._num(faults, key, v, rule, allow_int_only=whole)

    for k, rule, whole in (
        ("boat", ">=0", True),
        ("substeps", ">=1", True),
        ("episode_length", ">=1", True),
        ("laps", ">=1", True),
        ("sea_offset", ">=0", False),
        ("arena_radius", ">0", False),
        ("catch_radius", ">0", False),
        ("station_scale", ">0", False),
        ("hit_margin", ">=0", False),
    ):
        if k in raw:
            v = num(f"env.{k}", raw[k], rule, whole)
            if v is not None:
                kw[k] = int(v) if whole else float(v)
    if "capsize_angle" in raw:
        v = num("env.capsize_angle", raw["capsize_angle"], "(0,180]")
        if v is not None:
            kw["capsize_angle"] = math.radians(float(v))
    for k in ("sea_random", "surface_spawn"):
        if k in raw:
            if not isinstance(raw[k], bool):
                faults.add(f"env.{k}", "must be true or false")
            else:
                kw[k] = raw[k]
    sp = raw.get("spawn", {}) or {}
    if not isinstance(sp, dict):
        faults.add("env.spawn", "must be a map {center, radius, yaw, yaw_jitter}")
        sp = {}
    for k in sorted(set(sp) - SPAWN_KEYS):
        faults.add(f"env.spawn.{k}", f"unknown key (known: {', '.join(sorted(SPAWN_KEYS))})")
    if "center" in sp:
        c = scn._vec(faults, "env.spawn.center", sp["center"], 3)
        if c is not None:
            kw["spawn_center"] = tuple(c)
    if "radius" in sp:
        v = num("env.spawn.radius", sp["radius"], ">=0")
        if v is not None:
            kw["spawn_radius"] = float(v)
    if "yaw" in sp:
        v = num("env.spawn.yaw", sp["yaw"])
        if v is not None:
            kw["spawn_yaw"] = math.radians(float(v))
    if "yaw_jitter" in sp:
        v = num("env.spawn.yaw_jitter", sp["yaw_jitter"], "[0,180]")
        if v is not None:
            kw["yaw_jitter"] = math.radians(float(v))
    rw = raw.get("reward", {}) or {}
    known_r = {f.name for f in dataclasses.fields(Rewards)}
    if not isinstance(rw, dict):
        faults.add("env.reward", "must be a map of weights")
        rw = {}
    for k in sorted(set(rw) - known_r):
        faults.add(f"env.reward.{k}", f"unknown weight (known: {', '.join(sorted(known_r))})")
    rkw = {k: num(f"env.reward.{k}", v) for k, v in rw.items() if k in known_r}
    kw["rewards"] = Rewards(**{k: float(v) for k, v in rkw.items() if v is not None})
    ob = raw.get("observation", {}) or {}
    known_o = {f.name for f in dataclasses.fields(ObsSpec)}
    if not isinstance(ob, dict):
        faults.add("env.observation", "must be a map of scales")
        ob = {}
    for k in sorted(set(ob) - known_o):
        faults.add(f"env.observation.{k}", f"unknown scale (known: {', '.join(sorted(known_o))})")
    okw = {k: num(f"env.observation.{k}", v, ">0") for k, v in ob.items() if k in known_o}
    kw["obs"] = ObsSpec(**{k: float(v) for k, v in okw.items() if v is not None})
    return EnvSpec(**kw)


def load(path: str, dtype=None, **env_overrides) -> WaveEnv:
    """Read an env file (``configs/env/*.yaml``): a scenario (SPEC §13 keys) plus ``task:``,
    ``env:``, ``train:`` and ``eval:`` sections. ``env_overrides`` replace EnvSpec fields."""
    return from_data(cfgio.read_yaml(str(path)), str(path), dtype=dtype, **env_overrides)


def from_data(data: dict, path: str, dtype=None, **env_overrides) -> WaveEnv:
    """:func:`load` for a mapping already read (``path`` names it in errors, anchors paths)."""
    data = dict(data)
    faults = cfgio.Faults(path)
    task = data.pop("task", "waypoint")
    if task not in TASKS:
        faults.add("task", f"must be one of {', '.join(TASKS)}, got {task!r}")
        task = "waypoint"
    env_raw = data.pop("env", {}) or {}
    train_raw = data.pop("train", {}) or {}
    eval_raw = data.pop("eval", {}) or {}
    for sec, raw, known in (("train", train_raw, TRAIN_KEYS), ("eval", eval_raw, EVAL_KEYS)):
        if not isinstance(raw, dict):
            faults.add(sec, "must be a map")
            continue
        for k in sorted(set(raw) - known):
            faults.add(f"{sec}.{k}", f"unknown key (known: {', '.join(sorted(known))})")
    spec = _spec_from_dict(env_raw, task, faults)
    faults.raise_if_any()
    config, params, state, info = scn.load_data(data, path, dtype=dtype)
    if env_overrides:
        spec = dataclasses.replace(spec, **env_overrides)
    try:
        env = WaveEnv(config, params, state, spec, path=path)
    except ValueError as exc:
        faults.add("env", str(exc))
        faults.raise_if_any()
    env.train_config = dict(train_raw) if isinstance(train_raw, dict) else {}
    env.eval_config = dict(eval_raw) if isinstance(eval_raw, dict) else {}
    env.scenario_info = info
    return env


# ============================================================================ the environment


def _xz(v: Array) -> Array:
    return jnp.stack([v[..., 0], v[..., 2]], axis=-1)


def _take(tree, i: int):
    return jax.tree_util.tree_map(lambda x: x[i], tree)


class WaveEnv(_BraxEnv):
    """A ``brax.envs.Env`` over a wavejax fleet (module docstring).

    ``WaveEnv(config, params, state, spec)``: ``config``/``params``/``state`` as
    ``wavejax.io.scenario.load`` returns them (``state`` is the template the starts are drawn
    around); the learner boat is driven as an NPC (``params.driver`` is set to npc for it) whose
    inputs the action overrides, so the PD baseline (:meth:`pd_step`) is the same environment
    with the override off.
    """

    def __init__(
        self,
        config: fleet.FleetConfig,
        params: fleet.FleetParams,
        state: fleet.FleetState,
        spec: EnvSpec,
        path: str | None = None,
    ):
        n = int(state.tier.shape[0])
        b = spec.boat
        if not 0 <= b < n:
            raise ValueError(f"env.boat {b} is not a boat index (the fleet has {n} boats)")
        params = params.replace(driver=params.driver.at[b].set(fleet.DRIVER_NPC))
        route_count = int(np.asarray(params.route.count)[b])
        if spec.task in ("waypoint", "station") and route_count < 1:
            raise ValueError(f"task {spec.task!r}: the learner boat {b} needs a route")
        slot = int(np.asarray(params.chase_slot)[b])
        self.target = int(np.asarray(params.chase_boats)[slot]) if slot >= 0 else -1
        if spec.task == "chase" and (self.target < 0 or self.target == b):
            raise ValueError("task 'chase': the learner boat needs a chase_target (another boat)")
        pos0 = np.asarray(state.body.position)[b]
        if spec.spawn_center is None:
            spec = dataclasses.replace(spec, spawn_center=tuple(float(x) for x in pos0))
        if spec.spawn_yaw is None:
            yaw0 = float(np.asarray(wm.yaw_of(state.body.rotation[b])))
            spec = dataclasses.replace(spec, spawn_yaw=yaw0)
        self.fleet_config = config
        self.params = params
        self.template = state
        self.spec = spec
        self.path = path
        self.num_boats = n
        self.train_config: dict = {}
        self.eval_config: dict = {}
        self.scenario_info: dict = {}
        stats_b = jax.tree_util.tree_map(lambda x: x[b] if x.shape[0] == n else x[0], params.stats)
        self._half = 0.5 * stats_b.hull.size
        self._skin = jnp.asarray(params.collision.skin_width).reshape(-1)[0]
        self._route = _take(params.route, b)
        self._ring = int(state.forces.push_buffer_force.shape[1])

    # ---- brax.envs.Env interface
    @property
    def observation_size(self) -> int:
        return OBS_SIZE

    @property
    def action_size(self) -> int:
        return ACTION_SIZE

    @property
    def backend(self) -> str:
        return "wavejax"

    @property
    def dt(self) -> float:
        """Seconds per env step."""
        return self.spec.substeps * self.fleet_config.dt

    @property
    def unwrapped(self) -> WaveEnv:
        return self

    # ---- reset
    def start(self, rng: Array) -> fleet.FleetState:
        """The episode's first FleetState, drawn from ``rng`` (deterministic for a key)."""
        sp = self.spec
        b = self.spec.boat
        tmpl = self.template
        fdt = tmpl.body.position.dtype
        k_r, k_th, k_yaw, k_off, k_sea = jax.random.split(rng, 5)
        r = sp.spawn_radius * jnp.sqrt(jax.random.uniform(k_r, (), fdt))
        th = jax.random.uniform(k_th, (), fdt, 0.0, 2.0 * math.pi)
        yaw = sp.spawn_yaw + jax.random.uniform(k_yaw, (), fdt, -1.0, 1.0) * sp.yaw_jitter
        c = jnp.asarray(sp.spawn_center, fdt)
        ref = tmpl.sea.reference
        if sp.sea_offset > 0:
            off = jax.random.uniform(k_off, (2,), fdt, 0.0, sp.sea_offset)
            ref = ref.replace(position_offset=(ref.position_offset + off).astype(fdt))
        if sp.sea_random:
            ref = sea.random_profile(k_sea, ref, self.params.sea)
        xz = jnp.stack([c[0] + r * jnp.cos(th), c[2] + r * jnp.sin(th)])
        y = c[1]
        if sp.surface_spawn:
            lay = waves.effective_layers(sea.init_sea(ref, self.params.sea).active)
            y = y + waves.height(lay, xz, jnp.zeros((), fdt), self.fleet_config.sampling)
        pos = jnp.stack([xz[0], y, xz[1]]).astype(fdt)
        body = tmpl.body
        bodies = BodyState(
            position=body.position.at[b].set(pos),
            rotation=body.rotation.at[b].set(wm.quat_from_yaw(yaw).astype(fdt)),
            velocity=body.velocity.at[b].set(jnp.zeros((3,), fdt)),
            angular_velocity=body.angular_velocity.at[b].set(jnp.zeros((3,), fdt)),
        )
        return fleet.init_state(
            self.fleet_config,
            self.params,
            bodies,
            ref,
            ring_size=self._ring,
            chase=tmpl.chase,
            mjx_state=tmpl.mjx,
        )

    def reset(self, rng: Array) -> State:
        fs = self.start(rng)
        fdt = fs.body.position.dtype
        z = jnp.zeros((), fdt)
        metrics = {
            k: z for k in ("progress", "waypoints", "hits", "distance", "lap", "caught", "failed")
        }
        metrics["distance"] = self._goal_distance(fs)
        # "pd": drive the learner with its own PD NPC driver (the action is ignored). A traced
        # flag in the state, so one compiled (wrapped, batched) step serves policy and baseline.
        info = {"reached": jnp.zeros((), jnp.int32), "pd": jnp.zeros((), bool)}
        return State(
            pipeline_state=fs, obs=self.observe(fs), reward=z, done=z, metrics=metrics, info=info
        )

    # ---- observation
    def targets(self, fs: fleet.FleetState) -> tuple[Array, Array, Array]:
        """``(goal, after, goal_velocity)`` (x, z) of the learner in ``fs`` for the task."""
        b = self.spec.boat
        npc = _take(fs.npc, b)
        pos = fs.body.position[b]
        if self.spec.task == "chase":
            npc = npc.replace(state=jnp.asarray(drivers.CHASE, jnp.int32))
            tp, tv = fs.body.position[self.target], fs.body.velocity[self.target]
        else:
            npc = npc.replace(state=jnp.asarray(drivers.FOLLOW_PATH, jnp.int32))
            tp, tv = pos, jnp.zeros_like(pos)
        return policy_driver.targets(self.spec.obs, npc, self._route, pos, tp, tv)

    def observe(self, fs: fleet.FleetState) -> Array:
        """The learner's observation ``[OBS_SIZE]`` (``policy_driver.observe``; non-finite
        values read as 0, the rest clipped to ±10)."""
        b = self.spec.boat
        cfg = self.fleet_config
        fdt = fs.body.position.dtype
        layers, l_axis = fleet._layers_for(cfg, self.params, fs.sea, fs.body.position)
        if l_axis is not None:
            layers = _take(layers, b)
        t = fs.step.astype(fdt) * jnp.asarray(cfg.dt, fdt)
        goal, after, gvel = self.targets(fs)
        obs = policy_driver.observe(
            self.spec.obs,
            _take(fs.body, b),
            fs.dynamics.throttle[b],
            fs.dynamics.turning[b],
            goal,
            after,
            gvel,
            layers,
            t,
            cfg.sampling,
            self.params.obstacles,
        )
        return jnp.clip(jnp.nan_to_num(obs, nan=0.0, posinf=0.0, neginf=0.0), -10.0, 10.0)

    def _goal_distance(self, fs: fleet.FleetState) -> Array:
        goal, _, _ = self.targets(fs)
        return wm.safe_norm(goal - _xz(fs.body.position[self.spec.boat]))

    # ---- contacts and failure
    def contact(self, fs: fleet.FleetState) -> Array:
        """Whether the learner's hull box touches an obstacle (within skin + hit_margin)."""
        b = self.spec.boat
        pos, rot = fs.body.position[b], fs.body.rotation[b]
        o = self.params.obstacles
        half = self._half
        _, ds = jax.vmap(coll.box_sphere, in_axes=(None, None, None, 0, 0))(
            pos, half, rot, o.sphere_center, o.sphere_radius
        )
        _, db = jax.vmap(coll.box_box, in_axes=(None, None, None, 0, 0, 0))(
            pos, half, rot, o.box_center, o.box_half_extents, o.box_rotation
        )
        _, dc = jax.vmap(coll.box_capsule, in_axes=(None, None, None, 0, 0, 0))(
            pos, half, rot, o.capsule_a, o.capsule_b, o.capsule_radius
        )
        d = jnp.concatenate(
            [
                jnp.where(o.sphere_mask, ds, -jnp.inf),
                jnp.where(o.box_mask, db, -jnp.inf),
                jnp.where(o.capsule_mask, dc, -jnp.inf),
            ]
        )
        return jnp.max(d) + self._skin + self.spec.hit_margin > 0.0

    def failed(self, fs: fleet.FleetState) -> Array:
        """Non-finite state, capsized beyond ``capsize_angle`` or out of the arena."""
        b = self.spec.boat
        body = _take(fs.body, b)
        leaves = jax.tree_util.tree_leaves(body)
        finite = jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in leaves]))
        up_y = wm.up(body.rotation)[1]
        c = jnp.asarray(self.spec.spawn_center, body.position.dtype)
        far = wm.safe_norm(_xz(body.position) - _xz(c)) > self.spec.arena_radius
        return (~finite) | (up_y < math.cos(self.spec.capsize_angle)) | far

    # ---- step
    def _inputs(self, action: Array, override, fdt) -> fleet.FleetInputs:
        b, n = self.spec.boat, self.num_boats
        inp = fleet.no_inputs(n, fdt)
        return inp.replace(
            override=jnp.zeros((n,), bool).at[b].set(jnp.asarray(override, bool)),
            throttle=jnp.zeros((n,), fdt).at[b].set(action[0]),
            turning=jnp.zeros((n,), fdt).at[b].set(action[1]),
        )

    def step(self, state: State, action: Array) -> State:
        """One env step: the action held for ``substeps`` fleet steps (the learner's PD NPC
        driver instead when ``state.info["pd"]`` is true)."""
        pd = state.info.get("pd", None)
        return self._step(state, action, True if pd is None else ~jnp.asarray(pd, bool))

    def pd_step(self, state: State, action: Array | None = None) -> State:
        """One env step driven by the learner's own PD NPC driver (the action is ignored)."""
        fdt = state.pipeline_state.body.position.dtype
        return self._step(state, jnp.zeros((ACTION_SIZE,), fdt), False)

    @staticmethod
    def with_pd(state: State, pd) -> State:
        """``state`` with its ``info["pd"]`` flag set (a bool, or ``[B]`` for a batch): from
        then on :meth:`step` drives with the PD NPC driver where it is true. Brax's wrappers
        carry the flag through (AutoReset keeps it)."""
        pd = jnp.broadcast_to(jnp.asarray(pd, bool), state.reward.shape)
        return state.replace(info={**state.info, "pd": pd})

    def _step(self, state: State, action: Array, override) -> State:
        sp = self.spec
        b = sp.boat
        cfg, params = self.fleet_config, self.params
        fs0 = state.pipeline_state
        fdt = fs0.body.position.dtype
        a = jnp.clip(jnp.nan_to_num(jnp.asarray(action, fdt)), -1.0, 1.0)
        inputs = self._inputs(a, override, fdt)
        route = self._route

        def sub(carry, _):
            fs, prog, adv = carry
            fs2, _ = fleet.step(cfg, params, fs, inputs)
            g = route.waypoints[jnp.clip(fs2.npc.waypoint[b], 0, route.waypoints.shape[0] - 1)]
            p0, p1 = _xz(fs.body.position[b]), _xz(fs2.body.position[b])
            prog = prog + wm.safe_norm(g - p0) - wm.safe_norm(g - p1)
            adv = adv + (fs2.npc.waypoint[b] != fs.npc.waypoint[b]).astype(jnp.int32)
            return (fs2, prog, adv), None

        zero = jnp.zeros((), fdt)
        (fs, prog, adv), _ = jax.lax.scan(
            sub, (fs0, zero, jnp.zeros((), jnp.int32)), None, length=sp.substeps
        )
        reward, done, metrics, reached = self.outcome(fs0, fs, a, prog, adv, state.info["reached"])
        metrics = {**state.metrics, **metrics}  # keep keys wrappers add (EvalWrapper's 'reward')
        info = dict(state.info)
        info["reached"] = reached
        return state.replace(
            pipeline_state=fs,
            obs=self.observe(fs),
            reward=reward,
            done=done,
            metrics=metrics,
            info=info,
        )

    def outcome(
        self,
        fs0: fleet.FleetState,
        fs: fleet.FleetState,
        action: Array,
        progress_sum: Array,
        advances: Array,
        reached: Array,
    ):
        """The task's ``(reward, done, metrics, reached)`` for one env step from ``fs0`` to
        ``fs`` (Rewards' formulas). ``progress_sum`` (m): the distance gained on the current
        waypoint summed over the substeps; ``advances``: waypoint advances in the step;
        ``reached``: the episode's waypoints so far (zeroed here when ``fs0`` is an episode's
        first state)."""
        sp, rw = self.spec, self.spec.rewards
        fdt = fs.body.position.dtype
        a = jnp.asarray(action, fdt)
        fresh = fs0.step == 0
        reached = (jnp.where(fresh, 0, reached) + advances).astype(jnp.int32)
        hit = self.contact(fs) & ~self.contact(fs0)
        fail = self.failed(fs)
        d_new = self._goal_distance(fs)
        lap = jnp.zeros((), bool)
        caught = jnp.zeros((), bool)
        if sp.task == "waypoint":
            lap = reached >= sp.laps * self._route.count
            progress = progress_sum
            reward = (
                rw.progress * progress_sum
                + rw.waypoint * advances.astype(fdt)
                + rw.lap * lap.astype(fdt)
                - rw.time
            )
        elif sp.task == "chase":
            progress = self._goal_distance(fs0) - d_new
            caught = d_new <= sp.catch_radius
            reward = rw.progress * progress + rw.catch * caught.astype(fdt) - rw.time
        else:
            progress = -d_new
            reward = rw.station * jnp.exp(-d_new / sp.station_scale)
        reward = (
            reward
            - rw.hit * hit.astype(fdt)
            - rw.fail * fail.astype(fdt)
            - rw.action * jnp.sum(a * a)
        )
        reward = jnp.nan_to_num(reward.astype(fdt), nan=-rw.fail, posinf=0.0, neginf=-rw.fail)
        done = (fail | lap | caught).astype(fdt)
        metrics = {
            "progress": jnp.nan_to_num(progress).astype(fdt),
            "waypoints": advances.astype(fdt),
            "hits": hit.astype(fdt),
            "distance": jnp.nan_to_num(d_new).astype(fdt),
            "lap": lap.astype(fdt),
            "caught": caught.astype(fdt),
            "failed": fail.astype(fdt),
        }
        return reward, done, metrics, reached


# ============================================================================ evaluation


def wrapped(env: WaveEnv, episode_length: int | None = None):
    """``(wrapped_env, reset, step)``: ``env`` wrapped by Brax (``brax.envs.training.wrap``:
    Vmap, Episode of ``episode_length`` (default the spec's), AutoReset) and its jitted
    ``reset(keys [B, 2])`` and ``step(state, actions [B, 2])``. Cached on the env, so every
    caller (the evaluation, tests, notebooks) shares one compilation per batch size."""
    from brax.envs import training as brax_training

    length = int(episode_length or env.spec.episode_length)
    cache = env.__dict__.setdefault("_wrapped", {})
    if length not in cache:
        w = brax_training.wrap(env, episode_length=length)
        cache[length] = (w, jax.jit(w.reset), jax.jit(w.step))
    return cache[length]


def _policy_fn(env: WaveEnv, policy: Callable, with_params: bool):
    """A jitted ``(params, obs [B, D]) -> action [B, 2]`` for ``policy``, cached on the env
    (a BraxPolicy hashes by value, a function by identity)."""
    cache = env.__dict__.setdefault("_policy_fns", {})
    key = (policy, with_params)
    if key not in cache:
        if with_params:
            cache[key] = jax.jit(lambda p, o: policy(p, o))
        else:
            cache[key] = jax.jit(lambda p, o: policy(o))
    return cache[key]


def _plain(tree):
    """``tree`` with every array copied to a default (single-device) array."""
    return jax.tree_util.tree_map(lambda x: jnp.asarray(np.asarray(x)), tree)


def evaluate(
    env: WaveEnv,
    policy: Callable | None,
    keys: Array,
    episode_length: int | None = None,
    params: Any = None,
) -> dict[str, np.ndarray]:
    """Per-episode results, one episode per key (the start and the sea come from the key):
    ``return``, ``waypoints`` (reached), ``hits`` (new obstacle contacts), ``lap_time`` (s, NaN
    when the lap was not done), ``catch_time`` (s, NaN when not caught), ``failed``,
    ``mean_distance`` (m, to the goal, averaged over the episode's steps), ``steps``,
    ``episode_time`` (s).

    ``policy``: ``None`` (the learner's own PD NPC driver: ``info["pd"]`` set), a function
    ``obs [B, D] -> action [B, 2]``, or with ``params`` an ``apply(params, obs)`` such as a
    :class:`BraxPolicy`. The episodes run through :func:`wrapped`'s compiled step (shared by
    every driver and every params value: one compilation per batch size), each counted up to
    its first ``done`` (the Episode wrapper's time limit included)."""
    length = int(episode_length or env.spec.episode_length)
    _, reset, step = wrapped(env, length)
    keys = jnp.asarray(keys)
    n = int(keys.shape[0])
    st = WaveEnv.with_pd(reset(keys), policy is None)
    act_fn = None if policy is None else _policy_fn(env, policy, params is not None)
    # Plain single-device copies: PPO's params carry a sharding on its one-device "i" mesh,
    # which the actions would inherit, and a step input with another sharding recompiles the
    # step (measured: about 30 CPU-s per driver for the CI env).
    params = _plain(params)
    zeros = jnp.zeros((n, ACTION_SIZE), st.reward.dtype)
    acc = {k: np.zeros(n) for k in ("return", "waypoints", "hits", "distance_sum", "steps")}
    acc["lap_time"] = np.full(n, np.nan)
    acc["catch_time"] = np.full(n, np.nan)
    acc["failed"] = np.zeros(n, bool)
    active = np.ones(n, bool)
    for _ in range(length):
        st = step(st, zeros if act_fn is None else act_fn(params, st.obs))
        m, done, rew, steps = jax.device_get((st.metrics, st.done, st.reward, st.info["steps"]))
        t = np.asarray(steps, np.float64) * env.dt  # env steps of this episode so far, in s
        for k, v in (
            ("return", rew),
            ("waypoints", m["waypoints"]),
            ("hits", m["hits"]),
            ("distance_sum", m["distance"]),
            ("steps", 1.0),
        ):
            acc[k] = np.where(active, acc[k] + v, acc[k])
        acc["lap_time"] = np.where(active & (m["lap"] > 0), t, acc["lap_time"])
        acc["catch_time"] = np.where(active & (m["caught"] > 0), t, acc["catch_time"])
        acc["failed"] = acc["failed"] | (active & (m["failed"] > 0))
        active = active & ~(np.asarray(done) > 0)
        if not active.any():
            break
    acc["mean_distance"] = acc.pop("distance_sum") / np.maximum(acc["steps"], 1.0)
    acc["episode_time"] = acc["steps"] * env.dt
    return acc


def summarize(results: dict[str, np.ndarray]) -> dict[str, float]:
    """Means over episodes (lap and catch times over the episodes that finished)."""
    out: dict[str, float] = {"episodes": int(results["return"].shape[0])}
    for k in ("return", "waypoints", "hits", "mean_distance", "episode_time"):
        out[k] = float(np.mean(results[k]))
    out["failed_rate"] = float(np.mean(results["failed"]))
    for k in ("lap_time", "catch_time"):
        v = results[k]
        done = np.isfinite(v)
        out[k.replace("_time", "_rate")] = float(np.mean(done))
        out[k] = float(np.mean(v[done])) if done.any() else float("nan")
    return out


def compare(
    env: WaveEnv,
    policy: Callable,
    params: Any = None,
    episodes: int = 32,
    seed: int = 0,
    episode_length: int | None = None,
    initial_params: Any = None,
) -> dict[str, dict[str, float]]:
    """The learned policy and the PD NPC driver on the same starts and seas (the same keys);
    with ``initial_params`` also the untrained policy. Returns ``{name: summary}``."""
    keys = jax.random.split(jax.random.PRNGKey(seed), episodes)
    out = {"policy": summarize(evaluate(env, policy, keys, episode_length, params))}
    if initial_params is not None:
        out["untrained"] = summarize(evaluate(env, policy, keys, episode_length, initial_params))
    out["pd"] = summarize(evaluate(env, None, keys, episode_length))
    return out


# ============================================================================ Brax PPO


def install_jax_shim() -> None:
    """Define ``jax.device_put_replicated`` when this jax lacks it (removed in jax 0.10; Brax
    0.14's PPO still calls it: google/brax issue 671). A stack of copies on a 1-D mesh, as JAX's
    migration notes suggest. The mesh axis is named ``"i"``, Brax's pmap axis name: pmap outputs
    carry a sharding on a mesh of that name, and an input sharding that differs (another axis
    name, or a single-device array) makes the training epoch compile a second time on its second
    call (measured: about 40 s of CPU for the CI environment). Idempotent; does nothing on a jax
    that has the function."""
    if hasattr(jax, "device_put_replicated"):
        return
    from jax.sharding import Mesh, NamedSharding
    from jax.sharding import PartitionSpec as P

    def device_put_replicated(x, devices):
        sharding = NamedSharding(Mesh(np.array(devices), ("i",)), P("i"))
        return jax.tree_util.tree_map(
            lambda y: jax.device_put(jnp.stack([jnp.asarray(y)] * len(devices)), sharding), x
        )

    jax.device_put_replicated = device_put_replicated


@dataclasses.dataclass(frozen=True)
class BraxPolicy:
    """A Brax PPO policy network as a hashable ``apply(params, obs) -> action`` (deterministic:
    the tanh of the Gaussian's mean). ``params = (normalizer_params, policy_params)``. Hashed by
    value, so reloading a policy of the same shape does not recompile a fleet."""

    observation_size: int = OBS_SIZE
    action_size: int = ACTION_SIZE
    policy_hidden_layer_sizes: tuple[int, ...] = (32, 32, 32, 32)
    normalize_observations: bool = True

    def networks(self):
        return _networks(self)

    def __call__(self, params, obs: Array) -> Array:
        from brax.training.agents.ppo import networks as ppo_networks

        make = ppo_networks.make_inference_fn(self.networks())
        pol = make((params[0], params[1]), deterministic=True)
        return pol(obs, jax.random.PRNGKey(0))[0]


@functools.lru_cache(maxsize=None)
def _networks(p: BraxPolicy, value_hidden_layer_sizes: tuple[int, ...] = (64, 64, 64)):
    from brax.training.acme import running_statistics
    from brax.training.agents.ppo import networks as ppo_networks
    from brax.training.types import identity_observation_preprocessor

    pre = (
        running_statistics.normalize
        if p.normalize_observations
        else identity_observation_preprocessor
    )
    return ppo_networks.make_ppo_networks(
        p.observation_size,
        p.action_size,
        preprocess_observations_fn=pre,
        policy_hidden_layer_sizes=p.policy_hidden_layer_sizes,
        value_hidden_layer_sizes=value_hidden_layer_sizes,
    )


TRAIN_DEFAULTS = dict(
    num_timesteps=200_000,
    num_envs=64,
    unroll_length=10,
    batch_size=64,
    num_minibatches=4,
    num_updates_per_batch=4,
    learning_rate=3e-4,
    entropy_cost=1e-3,
    discounting=0.97,
    reward_scaling=1.0,
    normalize_observations=True,
    num_evals=5,
    num_eval_envs=32,
    deterministic_eval=True,
    seed=0,
    policy_hidden_layer_sizes=(32, 32),
    value_hidden_layer_sizes=(64, 64),
)


@dataclasses.dataclass
class TrainResult:
    """``policy``: the BraxPolicy; ``params`` ``(normalizer, policy, value)`` after training,
    ``initial_params`` before it (the untrained network, for comparisons); ``make_policy``
    (Brax's); ``history``: ``[(env steps, metrics)]`` from every ``progress_fn`` call;
    ``seconds`` (wall) and ``cpu_seconds`` (process CPU time) of the training call; ``config``:
    the settings used."""

    policy: BraxPolicy
    params: Any
    initial_params: Any
    make_policy: Callable
    history: list
    seconds: float
    cpu_seconds: float
    config: dict

    def act(self, obs: Array) -> Array:
        """The deterministic action for observations ``[..., D]``."""
        return self.policy((self.params[0], self.params[1]), obs)


def train(env: WaveEnv, progress: bool | Callable = True, **overrides) -> TrainResult:
    """Train ``env`` with ``brax.training.agents.ppo.train`` (the environment is wrapped by Brax:
    Vmap, Episode of ``env.spec.episode_length``, AutoReset). Settings: :data:`TRAIN_DEFAULTS`,
    then the env file's ``train:`` section, then ``overrides`` (any ``ppo.train`` keyword, plus
    ``policy_hidden_layer_sizes`` and ``value_hidden_layer_sizes``). ``progress``: a tqdm bar
    (True), none (False) or a callable ``(step, metrics)``."""
    install_jax_shim()
    from brax.training.agents.ppo import train as ppo

    cfg = dict(TRAIN_DEFAULTS)
    cfg.update(getattr(env, "train_config", {}) or {})
    cfg.update(overrides)
    pol = BraxPolicy(
        policy_hidden_layer_sizes=tuple(cfg.pop("policy_hidden_layer_sizes")),
        normalize_observations=bool(cfg["normalize_observations"]),
    )
    vh = tuple(cfg.pop("value_hidden_layer_sizes"))
    factory = functools.partial(_factory, policy=pol, value_hidden_layer_sizes=vh)
    history: list = []
    bar = None
    if progress is True:
        from tqdm import tqdm

        bar = tqdm(total=int(cfg["num_timesteps"]), unit="step", desc=f"ppo {env.spec.task}")

    def progress_fn(step, metrics):
        history.append((int(step), {k: float(np.asarray(v)) for k, v in metrics.items()}))
        if bar is not None:
            if int(step) > bar.total:  # PPO rounds the steps up to whole training epochs
                bar.total = int(step)
            bar.update(int(step) - bar.n)
            r = metrics.get("eval/episode_reward", metrics.get("episode/sum_reward"))
            if r is not None:
                bar.set_postfix(eval_return=f"{float(r):.2f}")
        elif callable(progress):
            progress(step, metrics)

    snapshots: list = []

    def params_fn(step, make_policy, params):
        if not snapshots:
            snapshots.append(jax.tree_util.tree_map(jnp.array, params))

    t0, c0 = time.perf_counter(), time.process_time()
    try:
        make_policy, params, _ = ppo.train(
            environment=env,
            episode_length=env.spec.episode_length,
            network_factory=factory,
            progress_fn=progress_fn,
            policy_params_fn=params_fn,
            **cfg,
        )
    finally:
        if bar is not None:
            bar.close()
    seconds, cpu = time.perf_counter() - t0, time.process_time() - c0
    full = dict(
        cfg,
        policy_hidden_layer_sizes=list(pol.policy_hidden_layer_sizes),
        value_hidden_layer_sizes=list(vh),
    )
    return TrainResult(
        policy=pol,
        params=_plain(params),
        initial_params=_plain(snapshots[0]) if snapshots else None,
        make_policy=make_policy,
        history=history,
        seconds=seconds,
        cpu_seconds=cpu,
        config=full,
    )


def _factory(
    observation_size,
    action_size,
    preprocess_observations_fn,
    policy: BraxPolicy,
    value_hidden_layer_sizes,
    **kw,
):
    from brax.training.agents.ppo import networks as ppo_networks

    return ppo_networks.make_ppo_networks(
        observation_size,
        action_size,
        preprocess_observations_fn=preprocess_observations_fn,
        policy_hidden_layer_sizes=policy.policy_hidden_layer_sizes,
        value_hidden_layer_sizes=value_hidden_layer_sizes,
        **kw,
    )


# ============================================================================ policy files


def save_policy(
    path: str, result: TrainResult, env: WaveEnv | None = None, extra: dict | None = None
) -> str:
    """Write a policy file (a pickle of plain NumPy arrays and Python values): the network
    description, ``params = (normalizer, policy)`` as NumPy pytrees, the observation scales,
    the task and the training settings. Read it back with :func:`load_policy`."""
    to_np = lambda t: jax.tree_util.tree_map(np.asarray, t)  # noqa: E731
    blob = {
        "format": POLICY_FORMAT,
        "network": dataclasses.asdict(result.policy),
        "params": (to_np(result.params[0]), to_np(result.params[1])),
        "value_params": to_np(result.params[2]) if len(result.params) > 2 else None,
        "obs_names": list(OBS_NAMES),
        "obs_spec": dataclasses.asdict(env.spec.obs) if env is not None else None,
        "task": env.spec.task if env is not None else None,
        "env_file": env.path if env is not None else None,
        "train": result.config,
        "history": result.history,
        "extra": extra or {},
    }
    d = os.path.dirname(os.path.abspath(path))
    os.makedirs(d, exist_ok=True)
    with open(path, "wb") as f:
        pickle.dump(blob, f)
    return path


@dataclasses.dataclass
class LoadedPolicy:
    """A policy file read back: ``policy`` (BraxPolicy), ``params`` ``(normalizer, policy)``,
    ``spec`` (the ObsSpec it was trained with), ``meta`` (the rest of the file)."""

    policy: BraxPolicy
    params: Any
    spec: ObsSpec
    meta: dict

    def act(self, obs: Array) -> Array:
        return self.policy(self.params, obs)

    def driver(self) -> policy_driver.PolicyDriver:
        return policy_driver.PolicyDriver(apply=self.policy, spec=self.spec)


def load_policy(path: str) -> LoadedPolicy:
    """Read a policy file written by :func:`save_policy` (or ``wavejax train-env``)."""
    with open(path, "rb") as f:
        blob = pickle.load(f)
    if not isinstance(blob, dict) or blob.get("format") != POLICY_FORMAT:
        raise ValueError(f"{path}: not a wavejax policy file ({POLICY_FORMAT})")
    if list(blob["obs_names"]) != list(OBS_NAMES):
        raise ValueError(f"{path}: trained on another observation layout")
    net = dict(blob["network"])
    net["policy_hidden_layer_sizes"] = tuple(net["policy_hidden_layer_sizes"])
    pol = BraxPolicy(**net)
    params = jax.tree_util.tree_map(jnp.asarray, blob["params"])
    spec = ObsSpec(**blob["obs_spec"]) if blob.get("obs_spec") else ObsSpec()
    return LoadedPolicy(policy=pol, params=params, spec=spec, meta=blob)


def attach_policy(
    config: fleet.FleetConfig, params: fleet.FleetParams, policy: LoadedPolicy, boats=None
) -> tuple[fleet.FleetConfig, fleet.FleetParams]:
    """Let the learned policy drive boats of a fleet (driver code DRIVER_POLICY): ``boats``
    (indices; default: the boats whose driver is already ``policy``) switch to it; the rest keep
    their drivers, so PD and learned boats mix in one fleet."""
    drv = params.driver
    if boats is not None:
        drv = drv.at[jnp.asarray(list(boats), jnp.int32)].set(fleet.DRIVER_POLICY)
    return (
        config.replace(policy=policy.driver()),
        params.replace(driver=drv, policy=policy.params),
    )


# ============================================================================ wavejax train-env


def _json_safe(x):
    if isinstance(x, dict):
        return {str(k): _json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_json_safe(v) for v in x]
    if isinstance(x, (float, np.floating)):
        return float(x) if np.isfinite(x) else None
    if isinstance(x, (np.integer,)):
        return int(x)
    return x


def report_table(comparison: dict[str, dict[str, float]]) -> str:
    """A Markdown table of :func:`compare`'s summaries (one column per driver)."""
    rows = [
        ("return", "mean return"),
        ("waypoints", "waypoints reached"),
        ("lap_rate", "laps completed"),
        ("lap_time", "lap time (s)"),
        ("catch_rate", "caught"),
        ("catch_time", "time to catch (s)"),
        ("mean_distance", "mean distance to goal (m)"),
        ("hits", "obstacle hits / episode"),
        ("failed_rate", "failed (capsized, left the arena)"),
    ]
    names = list(comparison)
    out = ["| | " + " | ".join(names) + " |", "|---|" + "---|" * len(names)]
    for key, label in rows:
        vals = []
        for n in names:
            v = comparison[n].get(key, float("nan"))
            vals.append("–" if v is None or not np.isfinite(v) else f"{v:.3g}")
        out.append(f"| {label} | " + " | ".join(vals) + " |")
    return "\n".join(out) + "\n"


def train_file(
    path: str,
    timesteps: int | None = None,
    num_envs: int | None = None,
    seed: int | None = None,
    out: str | None = None,
    eval_episodes: int | None = None,
    progress: bool = True,
    quiet: bool = False,
    env: WaveEnv | None = None,
) -> dict:
    """``wavejax train-env ENV.yaml``: train with Brax PPO (progress bar), save the policy, then
    evaluate it, the untrained network and the PD NPC driver on the same starts and seas.
    Writes ``OUT/policy.pkl``, ``OUT/report.json`` and ``OUT/report.md``; prints and returns a
    JSON summary. ``out`` defaults to ``runs/<file name>``. ``env``: the environment already
    loaded from ``path`` (its compiled evaluation step is reused)."""
    import json

    env = load(path) if env is None else env
    over: dict[str, Any] = {}
    if timesteps is not None:
        over["num_timesteps"] = int(timesteps)
    if num_envs is not None:
        over["num_envs"] = int(num_envs)
    if seed is not None:
        over["seed"] = int(seed)
    res = train(env, progress=progress, **over)
    out = out or os.path.join("runs", os.path.splitext(os.path.basename(path))[0])
    os.makedirs(out, exist_ok=True)
    pol_path = save_policy(os.path.join(out, "policy.pkl"), res, env)
    ev = env.eval_config or {}
    episodes = int(eval_episodes if eval_episodes is not None else ev.get("episodes", 32))
    c0, t0 = time.process_time(), time.perf_counter()
    comparison = {}
    if episodes > 0:
        comparison = compare(
            env,
            res.policy,
            (res.params[0], res.params[1]),
            episodes=episodes,
            seed=int(ev.get("seed", 0)),
            initial_params=(res.initial_params[0], res.initial_params[1])
            if res.initial_params is not None
            else None,
        )
    eval_cpu, eval_s = time.process_time() - c0, time.perf_counter() - t0
    summary = {
        "env": path,
        "task": env.spec.task,
        "timesteps": res.config["num_timesteps"],
        "trained_steps": res.history[-1][0] if res.history else 0,
        "train_seconds": round(res.seconds, 2),
        "train_cpu_seconds": round(res.cpu_seconds, 2),
        "eval_seconds": round(eval_s, 2),
        "eval_cpu_seconds": round(eval_cpu, 2),
        "device": jax.devices()[0].device_kind,
        "policy": pol_path,
        "comparison": comparison,
    }
    report = dict(
        summary,
        train=res.config,
        history=res.history[-5:],
        episode_length=env.spec.episode_length,
        env_dt=env.dt,
    )
    with open(os.path.join(out, "report.json"), "w") as f:
        json.dump(_json_safe(report), f, indent=1)
    with open(os.path.join(out, "report.md"), "w") as f:
        f.write(
            f"# {env.spec.task}: {path}\n\n{res.config['num_timesteps']} env steps, "
            f"{res.seconds:.0f} s ({jax.devices()[0].device_kind}); {episodes} evaluation "
            f"episodes of {env.spec.episode_length * env.dt:.0f} s, same starts and seas for "
            "every driver.\n\n" + (report_table(comparison) if comparison else "")
        )
    summary["report"] = os.path.join(out, "report.json")
    if not quiet:
        print(json.dumps(_json_safe(summary)))
    return summary

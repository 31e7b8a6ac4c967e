"""A learned driver: the observation a learned boat sees, and the fleet hook that runs a policy per
boat (driver code ``fleet.DRIVER_POLICY = 3``).

This module is part of the core: it imports no RL library. The policy itself is an opaque,
hashable ``apply(policy_params, obs [OBS_SIZE]) -> action [2]`` (throttle, turning in [−1, 1])
held in :class:`PolicyDriver`, which sits static in ``FleetConfig.policy``; its parameters go in
``FleetParams.policy`` (traced: new weights never recompile). ``wavejax.env`` trains such a policy
with Brax's PPO and builds the ``apply`` function; the environment computes its observations with
the same :func:`observe`, so a policy sees the same vector in training and inside the fleet.

The observation (one boat, ``OBS_SIZE = 23``; "heading frame": forward = ``heading(q)``, right =
its horizontal right, + to the right; ``α``: the signed angle from the heading to a point, + to
the right, as the NPC driver's):

====  =========================  ===============================================================
 idx  name                       value
====  =========================  ===============================================================
 0    speed_forward              ``v · forward / speed_scale``
 1    speed_right                ``v · right / speed_scale``
 2    speed_up                   ``v.y / speed_scale``
 3    yaw_rate                   ``ω.y / yaw_rate_scale`` (+: turning right)
 4    throttle                   the smoothed throttle BoatDynamics applies (ramps), [−1, 1]
 5    turning                    the smoothed turning, [−1, 1]
 6-7  goal_sin, goal_cos         ``sin α, cos α`` to the goal (0, 1 when on it)
 8    goal_distance              ``d / (d + distance_scale)``, d = horizontal distance (m)
 9-11 after_sin/cos/distance     the same for the point after the goal (next waypoint; for a
                                 moving target its position ``lead_time`` s ahead)
 12   goal_velocity_forward      the goal's velocity · forward / speed_scale
 13   goal_velocity_right        the goal's velocity · right / speed_scale
 14   wave_height                ``h(centre) / wave_scale`` (the water height under the origin)
 15   freeboard                  ``(y − h(centre)) / wave_scale``
 16   wave_slope_forward         ``(h(bow) − h(stern)) / (2 r)``, points ``r = probe_radius``
                                 ahead of and behind the origin
 17   wave_slope_right           ``(h(starboard) − h(port)) / (2 r)``
 18   tilt_forward               ``up(q) · forward`` (> 0: bow down)
 19   tilt_right                 ``up(q) · right`` (> 0: rolled to starboard, right side down)
 20   obstacle_clearance         ``c / (c + obstacle_scale)``, c = horizontal signed distance to
                                 the obstacles' footprints clamped at 0 (1 when there are none)
 21-22 obstacle_sin, _cos        ``sin α, cos α`` toward the nearest obstacle point (0, 0 when
                                 there are none)
====  =========================  ===============================================================

Targets (:func:`targets`): an NPC-like boat in ``follow_path`` aims at its route's current
waypoint (after the NPC state machine's advance for this step), with the following waypoint as
"after"; in ``chase`` at the chase target, "after" its position ``lead_time`` s ahead and its
velocity as the goal velocity; idle and anchored boats aim at their own position (and are fed 0
input by the fleet, as NPCs are).
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable

import jax
import jax.numpy as jnp

from wavejax import drivers, shapes, waves
from wavejax import math as wm
from wavejax.body import BodyState

Array = jnp.ndarray

OBS_NAMES = (
    "speed_forward",
    "speed_right",
    "speed_up",
    "yaw_rate",
    "throttle",
    "turning",
    "goal_sin",
    "goal_cos",
    "goal_distance",
    "after_sin",
    "after_cos",
    "after_distance",
    "goal_velocity_forward",
    "goal_velocity_right",
    "wave_height",
    "freeboard",
    "wave_slope_forward",
    "wave_slope_right",
    "tilt_forward",
    "tilt_right",
    "obstacle_clearance",
    "obstacle_sin",
    "obstacle_cos",
)
OBS_SIZE = len(OBS_NAMES)
ACTION_SIZE = 2  # throttle, turning

__all__ = [
    "ObsSpec",
    "PolicyDriver",
    "OBS_NAMES",
    "OBS_SIZE",
    "ACTION_SIZE",
    "observe",
    "targets",
    "fleet_actions",
    "heading_frame",
]


@dataclasses.dataclass(frozen=True)
class ObsSpec:
    """Scales of the observation (static: hashed, a change recompiles). Units: m/s, rad/s, m."""

    speed_scale: float = 10.0
    yaw_rate_scale: float = 1.0
    distance_scale: float = 20.0
    wave_scale: float = 2.0
    probe_radius: float = 3.0
    obstacle_scale: float = 20.0
    lead_time: float = 2.0


@dataclasses.dataclass(frozen=True)
class PolicyDriver:
    """The static half of a learned driver (goes in ``FleetConfig.policy``).

    ``apply(policy_params, obs [OBS_SIZE]) -> action [2]`` for ONE boat (the fleet vmaps it);
    it must be hashable (a module-level function, or an object hashed by identity) and pure.
    ``spec``: the observation scales the policy was trained with."""

    apply: Callable[[Any, Array], Array]
    spec: ObsSpec = ObsSpec()


def heading_frame(q: Array) -> tuple[Array, Array]:
    """``(forward [2], right [2])`` in (x, z): the horizontal heading and its right."""
    hd = wm.heading(q)
    fwd = jnp.stack([hd[0], hd[2]])
    right = jnp.stack([hd[2], -hd[0]])
    return fwd, right


def _bearing(fwd: Array, right: Array, to: Array) -> tuple[Array, Array, Array]:
    """``(sin α, cos α, |to|)`` of the horizontal vector ``to [2]`` in the heading frame."""
    d = wm.safe_norm(to)
    u = wm.safe_normalize(to, fallback=fwd)
    return wm.dot(u, right), wm.dot(u, fwd), d


def observe(
    spec: ObsSpec,
    body: BodyState,
    throttle: Array,
    turning: Array,
    goal: Array,
    after: Array,
    goal_velocity: Array,
    layers: waves.Layers,
    t: Array,
    sampling: waves.SamplingConfig,
    obstacles: shapes.Shapes | None,
) -> Array:
    """The observation ``[OBS_SIZE]`` of one boat (module docstring). ``goal``, ``after``,
    ``goal_velocity``: (x, z) ``[2]`` (m, m/s); ``throttle``/``turning``: the smoothed inputs
    (``DynamicsState``); ``layers`` and ``t`` (s): the sea this boat samples."""
    fdt = body.position.dtype
    pos = jnp.stack([body.position[0], body.position[2]])
    fwd, right = heading_frame(body.rotation)
    v = body.velocity
    vh = jnp.stack([v[0], v[2]])
    s_goal, c_goal, d_goal = _bearing(fwd, right, goal - pos)
    s_after, c_after, d_after = _bearing(fwd, right, after - pos)
    ds = spec.distance_scale

    r = spec.probe_radius
    pts = jnp.stack([pos, pos + r * fwd, pos - r * fwd, pos + r * right, pos - r * right])
    h = waves.height(layers, pts, t, sampling)
    up = wm.up(body.rotation)
    up_h = jnp.stack([up[0], up[2]])

    if obstacles is None:
        clear, s_obs, c_obs = jnp.ones((), fdt), jnp.zeros((), fdt), jnp.zeros((), fdt)
    else:
        sd_fn = lambda p: shapes.signed_distance_xz(obstacles, p)  # noqa: E731
        sd, grad = jax.value_and_grad(sd_fn)(pos)
        some = jnp.isfinite(sd)
        c = jnp.maximum(jnp.where(some, sd, 0.0), 0.0)
        s_o, c_o, _ = _bearing(fwd, right, -jnp.where(some, grad, 0.0))
        clear = jnp.where(some, c / (c + spec.obstacle_scale), 1.0)
        s_obs = jnp.where(some, s_o, 0.0)
        c_obs = jnp.where(some, c_o, 0.0)

    obs = jnp.stack(
        [
            wm.dot(vh, fwd) / spec.speed_scale,
            wm.dot(vh, right) / spec.speed_scale,
            v[1] / spec.speed_scale,
            body.angular_velocity[1] / spec.yaw_rate_scale,
            throttle,
            turning,
            s_goal,
            c_goal,
            d_goal / (d_goal + ds),
            s_after,
            c_after,
            d_after / (d_after + ds),
            wm.dot(goal_velocity, fwd) / spec.speed_scale,
            wm.dot(goal_velocity, right) / spec.speed_scale,
            h[0] / spec.wave_scale,
            (body.position[1] - h[0]) / spec.wave_scale,
            (h[1] - h[2]) / (2.0 * r),
            (h[3] - h[4]) / (2.0 * r),
            wm.dot(up_h, fwd),
            wm.dot(up_h, right),
            clear,
            s_obs,
            c_obs,
        ]
    ).astype(fdt)
    return obs


def targets(
    spec: ObsSpec,
    npc: drivers.NPCState,
    route: drivers.Route,
    position: Array,
    target_position: Array,
    target_velocity: Array,
) -> tuple[Array, Array, Array]:
    """``(goal [2], after [2], goal_velocity [2])`` of one NPC-like boat from its NPC state
    (module docstring). ``position``, ``target_*``: ``[3]`` world (the chase target's)."""
    xz = lambda v: jnp.stack([v[0], v[2]])  # noqa: E731
    last = jnp.maximum(route.count - 1, 0)
    wi = jnp.clip(npc.waypoint, 0, last)
    nxt, _ = drivers.next_waypoint(wi, npc.direction, route)
    wp, wp2 = route.waypoints[wi], route.waypoints[nxt]
    tp, tv = xz(target_position), xz(target_velocity)
    chasing = npc.state == drivers.CHASE
    on_path = npc.state == drivers.FOLLOW_PATH
    here = xz(position)
    goal = jnp.where(chasing, tp, jnp.where(on_path, wp, here))
    after = jnp.where(chasing, tp + spec.lead_time * tv, jnp.where(on_path, wp2, here))
    gvel = jnp.where(chasing, tv, jnp.zeros_like(tv))
    return goal, after, gvel


def fleet_actions(
    driver: PolicyDriver,
    policy_params: Any,
    body: BodyState,
    throttle: Array,
    turning: Array,
    npc: drivers.NPCState,
    route: drivers.Route,
    target_position: Array,
    target_velocity: Array,
    layers: waves.Layers,
    layers_axis: int | None,
    t: Array,
    sampling: waves.SamplingConfig,
    obstacles: shapes.Shapes | None,
) -> tuple[Array, Array]:
    """The policy's ``(throttle [N], turning [N])`` for every boat of a fleet (the fleet masks
    them to the DRIVER_POLICY boats). Arguments carry a leading ``N`` axis, except ``layers``
    (``layers_axis``: None when shared), ``t``, ``policy_params`` and ``obstacles``."""
    spec = driver.spec
    goal, after, gvel = jax.vmap(lambda n, r, p, tp, tv: targets(spec, n, r, p, tp, tv))(
        npc, route, body.position, target_position, target_velocity
    )
    obs = jax.vmap(observe, in_axes=(None, 0, 0, 0, 0, 0, 0, layers_axis, None, None, None))(
        spec, body, throttle, turning, goal, after, gvel, layers, t, sampling, obstacles
    )
    act = jax.vmap(driver.apply, in_axes=(None, 0))(policy_params, obs)
    act = jnp.clip(jnp.nan_to_num(act.astype(body.position.dtype)), -1.0, 1.0)
    return act[:, 0], act[:, 1]

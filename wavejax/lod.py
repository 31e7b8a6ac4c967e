"""BoatLOD tiers and SimpleWaterAlign (SPEC §11), written for ONE boat; the fleet step vmaps them.

Tiers: ``full_physics=0`` (WaterForces, dynamics, applier), ``triangle_sample=1``
(SimpleWaterAlign on 3 points + the NPC fallback move), ``single_point=2`` (SimpleWaterAlign on
one point + a procedural bob). :func:`update_tier` moves between them by the 3-D distance to the
LOD reference point with hysteresis; :func:`simple_water_align` gives a cheap-tier boat its
height and tilt from the water, keeping its yaw.
"""

from __future__ import annotations

import jax.numpy as jnp

from wavejax import math as wm
from wavejax import struct, waves
from wavejax.struct import param

Array = jnp.ndarray

__all__ = [
    "FULL_PHYSICS",
    "TRIANGLE_SAMPLE",
    "SINGLE_POINT",
    "ALIGN_TRIANGLE",
    "ALIGN_SINGLE",
    "LODParams",
    "AlignState",
    "update_tier",
    "align_mode",
    "init_align",
    "simple_water_align",
    "align_targets",
    "single_target",
    "triangle_target",
    "triangle_world_points",
    "triangle_plane",
    "follow_targets",
]

FULL_PHYSICS, TRIANGLE_SAMPLE, SINGLE_POINT = 0, 1, 2
ALIGN_TRIANGLE, ALIGN_SINGLE = 0, 1


@struct.dataclass
class LODParams:
    """SPEC §14 "LOD and alignment".

    ``lod_distances [2]`` (m: d1 between tiers 0 and 1, d2 between 1 and 2), ``lod_hysteresis``
    (m), ``align_speed`` (1/s: height and rotation follow their targets by
    ``1 − exp(−align_speed · dt)``), ``bob_amplitude`` (m), ``bob_frequency`` (Hz), ``bob_phase``
    (rad inside, degrees in files).
    """

    lod_distances: Array = param((100.0, 250.0), kind="vec2", unit="m", rule=">=0")
    lod_hysteresis: Array = param(10.0, unit="m", rule=">=0")
    align_speed: Array = param(5.0, unit="1/s", rule=">=0")
    bob_amplitude: Array = param(0.1, unit="m", rule=">=0")
    bob_frequency: Array = param(0.5, unit="Hz", rule=">=0")
    bob_phase: Array = param(0.0, unit="deg")


@struct.dataclass
class AlignState:
    """``height`` (m, the smoothed height of the boat's origin), ``rotation [4]`` (w, x, y, z)."""

    height: Array
    rotation: Array


def update_tier(tier: Array, distance: Array, params: LODParams) -> Array:
    """The tier after this step for a boat at ``distance`` (m) from the LOD reference point.

    0→1 when d > d1 + h, 1→0 when d < d1 − h, 1→2 when d > d2 + h, 2→1 when d < d2 − h; a jump
    crosses both bands in one step (0→2 when d > d2 + h, 2→0 when d < d1 − h). Inside a band the
    tier is kept, so a distance oscillating within ±h of a threshold never flickers.
    """
    tier = jnp.asarray(tier)
    d1, d2 = params.lod_distances[..., 0], params.lod_distances[..., 1]
    h = params.lod_hysteresis
    up2 = distance > d2 + h
    up1 = distance > d1 + h
    down0 = distance < d1 - h
    down1 = distance < d2 - h
    from0 = jnp.where(up2, SINGLE_POINT, jnp.where(up1, TRIANGLE_SAMPLE, FULL_PHYSICS))
    from1 = jnp.where(up2, SINGLE_POINT, jnp.where(down0, FULL_PHYSICS, TRIANGLE_SAMPLE))
    from2 = jnp.where(down0, FULL_PHYSICS, jnp.where(down1, TRIANGLE_SAMPLE, SINGLE_POINT))
    out = jnp.where(tier == FULL_PHYSICS, from0, jnp.where(tier == TRIANGLE_SAMPLE, from1, from2))
    return out.astype(tier.dtype)


def align_mode(tier: Array) -> Array:
    """The SimpleWaterAlign mode of a tier: triangle for 0 and 1, single for 2."""
    return jnp.where(jnp.asarray(tier) == SINGLE_POINT, ALIGN_SINGLE, ALIGN_TRIANGLE)


def init_align(position: Array, rotation: Array) -> AlignState:
    """Start the alignment from a pose (the boat's current one when it leaves full physics)."""
    position = jnp.asarray(position)
    return AlignState(height=position[..., 1], rotation=jnp.asarray(rotation, position.dtype))


def single_target(
    params: LODParams, position: Array, layers: waves.Layers, t: Array, cfg: waves.SamplingConfig
) -> Array:
    """The single-point target height (m): the water height at the origin's (x, z) plus
    ``bob_amplitude · sin(2π bob_frequency t + bob_phase)``; its target swing is the identity.
    One height query."""
    position = jnp.asarray(position)
    h = waves.height(layers, position[jnp.asarray([0, 2])], t, cfg)
    bob = params.bob_amplitude * jnp.sin(2.0 * jnp.pi * params.bob_frequency * t + params.bob_phase)
    return (h + bob).astype(position.dtype)


def triangle_world_points(position: Array, yaw: Array, triangle_points: Array) -> Array:
    """The three ``triangle_points [3, 3]`` (boat frame) placed by the yaw alone:
    ``position + rotate(yaw, p)``, ``[3, 3]`` (m; only x, z are read)."""
    position = jnp.asarray(position)
    q_yaw = wm.quat_from_yaw(jnp.asarray(yaw, position.dtype))
    return position + wm.rotate(q_yaw, jnp.asarray(triangle_points, position.dtype))


def triangle_plane(position: Array, points: Array, heights: Array) -> tuple[Array, Array]:
    """``(height, swing [4])`` of the plane through the water points ``(points.x, heights,
    points.z)`` (``points [3, 3]``, ``heights [3]``): its height above the origin's (x, z) and
    the shortest-arc rotation from +Y to its upward normal (upright, at the mean height, for a
    degenerate or vertical plane)."""
    position = jnp.asarray(position)
    dtype = position.dtype
    p = jnp.stack([points[:, 0], heights, points[:, 2]], axis=-1)  # the water points, [3, 3]
    n = jnp.cross(p[1] - p[0], p[2] - p[0])
    n = jnp.where(n[1] < 0, -n, n)
    up = jnp.asarray(wm.UP, dtype)
    n = wm.safe_normalize(n, fallback=up)
    ny = jnp.where(n[1] > 1e-6, n[1], 1.0)
    plane_h = p[0, 1] - (n[0] * (position[0] - p[0, 0]) + n[2] * (position[2] - p[0, 2])) / ny
    plane_h = jnp.where(n[1] > 1e-6, plane_h, jnp.mean(heights))
    return plane_h.astype(dtype), wm.rotation_between(up, n).astype(dtype)


def triangle_target(
    position: Array,
    yaw: Array,
    layers: waves.Layers,
    t: Array,
    triangle_points: Array,
    cfg: waves.SamplingConfig,
) -> tuple[Array, Array]:
    """The triangle targets ``(height, swing [4])``: the water heights at the
    :func:`triangle_world_points` give a plane (:func:`triangle_plane`): the target height is
    the plane's height above the origin's (x, z) and the target swing the shortest-arc rotation
    from +Y to the plane's upward normal. Three height queries."""
    pts = triangle_world_points(position, yaw, triangle_points)
    h = waves.height(layers, pts[:, jnp.asarray([0, 2])], t, cfg)  # [3]
    return triangle_plane(position, pts, h)


def align_targets(
    params: LODParams,
    mode: Array,
    position: Array,
    yaw: Array,
    layers: waves.Layers,
    t: Array,
    triangle_points: Array,
    cfg: waves.SamplingConfig,
) -> tuple[Array, Array]:
    """The unsmoothed targets ``(height, swing [4])`` of :func:`simple_water_align`: those of
    :func:`triangle_target` (mode triangle) or of :func:`single_target` with an identity swing
    (mode single; upright). Both are computed and ``mode`` selects; the fleet step instead
    computes the triangle only for the boats that need it."""
    position = jnp.asarray(position)
    dtype = position.dtype
    tri_h, tri_swing = triangle_target(position, yaw, layers, t, triangle_points, cfg)
    one_h = single_target(params, position, layers, t, cfg)
    single = jnp.asarray(mode) == ALIGN_SINGLE
    target_h = jnp.where(single, one_h, tri_h)
    target_swing = jnp.where(single, wm.quat_identity(dtype=dtype), tri_swing)
    return target_h.astype(dtype), target_swing.astype(dtype)


def follow_targets(
    params: LODParams,
    align_state: AlignState,
    target_h: Array,
    target_swing: Array,
    yaw: Array,
    dt: Array,
) -> AlignState:
    """The smoothing of :func:`simple_water_align`: the height follows ``target_h`` by
    ``a = 1 − exp(−align_speed · dt)``, the rotation's swing (split about +Y) slerps toward
    ``target_swing`` by ``a`` and the twist is replaced by ``yaw`` (rad)."""
    target_h = jnp.asarray(target_h)
    dtype = target_h.dtype
    a = wm.exp_blend(jnp.asarray(dt, dtype), params.align_speed)
    height = align_state.height + (target_h - align_state.height) * a
    swing_cur = wm.swing_about_up(jnp.asarray(align_state.rotation, dtype))
    swing = wm.slerp(swing_cur, target_swing, a)
    rotation = wm.quat_normalize(wm.quat_mul(swing, wm.quat_from_yaw(jnp.asarray(yaw, dtype))))
    return AlignState(height=height.astype(dtype), rotation=rotation.astype(dtype))


def simple_water_align(
    params: LODParams,
    mode: Array,
    align_state: AlignState,
    position: Array,
    yaw: Array,
    layers: waves.Layers,
    t: Array,
    triangle_points: Array,
    cfg: waves.SamplingConfig,
    dt: Array,
) -> AlignState:
    """One step of SimpleWaterAlign for one boat (``mode``: triangle 0, single 1).

    ``position [3]`` (m, the origin; only x, z are read), ``yaw`` (rad, the heading to keep),
    ``layers`` the sea's effective layers, ``t`` (s) the step's time, ``triangle_points [3, 3]``
    (the triangle probe preset, boat frame). The smoothed height follows the target by
    ``a = 1 − exp(−align_speed · dt)``; the rotation's swing (its tilt, from a swing-twist split
    about +Y) slerps toward the target swing by ``a`` and the twist is replaced by ``yaw``, so the
    result's twist about +Y is exactly the given yaw.
    """
    target_h, target_swing = align_targets(
        params, mode, position, yaw, layers, t, triangle_points, cfg
    )
    return follow_targets(params, align_state, target_h, target_swing, yaw, dt)

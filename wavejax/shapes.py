"""Static shapes: spheres, oriented boxes and capsules, padded to static counts with masks.

Used by collisions (obstacles), navigation (the occupancy grid) and the wave manager (influence
areas). Shapes: ``S`` spheres, ``B`` boxes, ``C`` capsules; each kind has a ``*_mask`` so a scene
with fewer shapes pads with inert ones (``mask = False``).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from wavejax import math as wm
from wavejax import struct

Array = jnp.ndarray

SPHERE, BOX, CAPSULE = 0, 1, 2


@struct.dataclass
class Shapes:
    """``sphere_center [S, 3]``, ``sphere_radius [S]``, ``sphere_mask [S]``;
    ``box_center [B, 3]``, ``box_half_extents [B, 3]``, ``box_rotation [B, 4]`` (w, x, y, z),
    ``box_mask [B]``; ``capsule_a [C, 3]``, ``capsule_b [C, 3]`` (segment ends), ``capsule_radius
    [C]``, ``capsule_mask [C]``; ``value [S + B + C]``: a per-shape number in the order spheres,
    boxes, capsules (an influence area's ``target_amplitude``; unused for obstacles)."""

    sphere_center: Array
    sphere_radius: Array
    sphere_mask: Array
    box_center: Array
    box_half_extents: Array
    box_rotation: Array
    box_mask: Array
    capsule_a: Array
    capsule_b: Array
    capsule_radius: Array
    capsule_mask: Array
    value: Array

    @property
    def counts(self) -> tuple[int, int, int]:
        return (
            self.sphere_radius.shape[-1],
            self.box_mask.shape[-1],
            self.capsule_radius.shape[-1],
        )


def make_shapes(items: list[dict], min_counts: tuple[int, int, int] = (1, 1, 1)) -> Shapes:
    """Build padded shapes from dicts (already validated, SI units, rotations as quaternions).

    Item keys: ``shape`` (``sphere`` | ``box`` | ``capsule``); sphere: ``center``, ``radius``;
    box: ``center``, ``half_extents``, ``rotation`` (w, x, y, z; default identity); capsule:
    ``a``, ``b``, ``radius``; optional ``value``. Each kind is padded to at least ``min_counts``
    so that arrays are never empty.
    """
    sph = [it for it in items if it["shape"] == "sphere"]
    box = [it for it in items if it["shape"] == "box"]
    cap = [it for it in items if it["shape"] == "capsule"]
    ns, nb, nc = (
        max(len(sph), min_counts[0]),
        max(len(box), min_counts[1]),
        max(len(cap), min_counts[2]),
    )
    f = np.float64
    sc, sr, sm = np.zeros((ns, 3), f), np.ones(ns, f), np.zeros(ns, bool)
    bc, bh, bq, bm = (
        np.zeros((nb, 3), f),
        np.ones((nb, 3), f),
        np.tile([1.0, 0, 0, 0], (nb, 1)),
        np.zeros(nb, bool),
    )
    ca, cb, cr, cm = np.zeros((nc, 3), f), np.zeros((nc, 3), f), np.ones(nc, f), np.zeros(nc, bool)
    val = np.zeros(ns + nb + nc, f)
    for i, it in enumerate(sph):
        sc[i], sr[i], sm[i] = it["center"], it["radius"], True
        val[i] = it.get("value", 0.0)
    for i, it in enumerate(box):
        bc[i], bh[i], bm[i] = it["center"], it["half_extents"], True
        bq[i] = it.get("rotation", (1.0, 0.0, 0.0, 0.0))
        val[ns + i] = it.get("value", 0.0)
    for i, it in enumerate(cap):
        ca[i], cb[i], cr[i], cm[i] = it["a"], it["b"], it["radius"], True
        val[ns + nb + i] = it.get("value", 0.0)
    return struct.to_arrays(Shapes(sc, sr, sm, bc, bh, bq, bm, ca, cb, cr, cm, val))


def empty_shapes() -> Shapes:
    return make_shapes([])


def closest_point_sphere(center: Array, radius: Array, p: Array) -> Array:
    """Closest point of a solid sphere to ``p`` (``p`` itself when inside)."""
    d = p - center
    n = wm.safe_norm(d, keepdims=True)
    outside = n > radius[..., None]
    return jnp.where(outside, center + d * wm.safe_div(radius[..., None], n), p)


def closest_point_box(center: Array, half: Array, rot: Array, p: Array) -> Array:
    """Closest point of a solid oriented box to ``p`` (``p`` itself when inside)."""
    local = wm.rotate_inv(rot, p - center)
    clamped = jnp.clip(local, -half, half)
    return center + wm.rotate(rot, clamped)


def closest_point_segment(a: Array, b: Array, p: Array) -> Array:
    ab = b - a
    t = wm.safe_div(jnp.sum((p - a) * ab, -1), jnp.sum(ab * ab, -1), 0.0)
    t = jnp.clip(t, 0.0, 1.0)
    return a + t[..., None] * ab


def closest_point_capsule(a: Array, b: Array, radius: Array, p: Array) -> Array:
    c = closest_point_segment(a, b, p)
    return closest_point_sphere(c, radius, p)


def distances(shapes: Shapes, p: Array) -> Array:
    """Distance from the point ``p [3]`` to every shape's closest point, ``[S + B + C]`` (0 inside;
    ``inf`` for padding shapes)."""
    pe = p[None, :]
    cs = closest_point_sphere(shapes.sphere_center, shapes.sphere_radius, pe)
    cb = closest_point_box(shapes.box_center, shapes.box_half_extents, shapes.box_rotation, pe)
    cc = closest_point_capsule(shapes.capsule_a, shapes.capsule_b, shapes.capsule_radius, pe)
    pts = jnp.concatenate([cs, cb, cc], axis=0)
    mask = jnp.concatenate([shapes.sphere_mask, shapes.box_mask, shapes.capsule_mask])
    d = wm.safe_norm(pts - pe)
    return jnp.where(mask, d, jnp.inf)


def signed_distance_xz(shapes: Shapes, xz: Array) -> Array:
    """Horizontal signed distance (m, negative inside) from points ``xz [..., 2]`` to the union of
    the shapes' footprints (each shape projected on the water plane y = 0 is treated as the
    2-D disk / rectangle / stadium it covers). ``inf`` when there are no shapes."""
    p = xz[..., None, :]
    # spheres: disks
    ds = wm.safe_norm(p - shapes.sphere_center[:, [0, 2]]) - shapes.sphere_radius
    ds = jnp.where(shapes.sphere_mask, ds, jnp.inf)
    # boxes: the yaw-rotated rectangle of the box's x/z half extents
    yaw = wm.yaw_of(shapes.box_rotation)
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    rel = p - shapes.box_center[:, [0, 2]]
    lx = c * rel[..., 0] - s * rel[..., 1]
    lz = s * rel[..., 0] + c * rel[..., 1]
    qx = jnp.abs(lx) - shapes.box_half_extents[:, 0]
    qz = jnp.abs(lz) - shapes.box_half_extents[:, 2]
    q = jnp.stack([jnp.maximum(qx, 0.0), jnp.maximum(qz, 0.0)], -1)
    db = wm.safe_norm(q) + jnp.minimum(jnp.maximum(qx, qz), 0.0)
    db = jnp.where(shapes.box_mask, db, jnp.inf)
    # capsules: stadiums of the segment's footprint
    a2, b2 = shapes.capsule_a[:, [0, 2]], shapes.capsule_b[:, [0, 2]]
    ab = b2 - a2
    t = jnp.clip(wm.safe_div(jnp.sum((p - a2) * ab, -1), jnp.sum(ab * ab, -1), 0.0), 0.0, 1.0)
    dc = wm.safe_norm(p - (a2 + t[..., None] * ab)) - shapes.capsule_radius
    dc = jnp.where(shapes.capsule_mask, dc, jnp.inf)
    return jnp.minimum(jnp.minimum(ds.min(-1), db.min(-1)), dc.min(-1))

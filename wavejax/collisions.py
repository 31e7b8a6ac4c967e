"""Overlap depenetration of the manual applier (SPEC §7 "Collision of the manual applier").

Each boat is an oriented box: centred on its origin (``BodyState.position``), rotated by its
rotation, with half extents ``size / 2``. Per pass (``max_collision_iterations`` of them) the
boats are pushed out of one another and out of the static obstacles (spheres, oriented boxes,
capsules, :class:`wavejax.shapes.Shapes`) along the exact minimum separation vector (MSV) plus
``skin_width``, and the velocity into each contact is removed ``(1 + bounciness)`` times, with
Coulomb friction on the tangential velocity. The document does this with Unity's
``Physics.OverlapBox`` + ``Physics.ComputePenetration``; here it is closed-form geometry.

Geometry (pure, one pair, no fleet axis): :func:`box_sphere`, :func:`box_box` (separating axis
theorem, 15 axes), :func:`box_capsule`. Each returns ``(normal [3], depth)``: ``normal`` is the
unit direction in which the *box* (the first shape) must move to leave the other shape and
``depth`` the distance it must move (m): ``depth > 0`` iff the shapes overlap, and moving the box
by ``depth · normal`` leaves them exactly touching; no shorter translation in any direction
separates them. When they are apart ``depth`` is negative: ``−distance`` for box–sphere and
box–capsule; for box–box the largest gap along the 15 axes (a lower bound of the distance).

Contact rule of :func:`resolve`: a boat is in contact when ``depth > −skin_width`` (overlapping,
or nearer than the skin); it is then moved by ``depth + skin_width`` along the normal, so it ends
exactly ``skin_width`` away. (Pushing only true overlaps out by an extra skin would lift a boat
held against a wall by a constant force a skin's width every time: a bounce that never dies.)

Broad phase (boat–boat): a uniform grid on the water plane (x, z), built by sorting the boats by
cell; each boat reads at most ``cell_capacity`` boats from each of the 9 cells around it, keeps
the candidates whose bounding spheres touch, and keeps at most ``max_neighbors`` of them (in cell
order; sorted by index). The pairs (each once) are compacted into ``max_pairs`` slots for the
narrow phase. Every candidate that does not fit a capacity is counted in
``CollisionStats.overflow``: nothing is dropped silently. :func:`broad_phase_all_pairs` is the
O(N²) reference with the same output. Shapes are static everywhere (masks, no boolean indexing).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from wavejax import math as wm
from wavejax import struct
from wavejax.body import BodyState
from wavejax.shapes import Shapes
from wavejax.struct import param

Array = jnp.ndarray

__all__ = [
    "CollisionParams",
    "BroadPhaseConfig",
    "CollisionStats",
    "box_sphere",
    "box_box",
    "box_capsule",
    "segment_box_closest",
    "broad_phase",
    "broad_phase_grid",
    "broad_phase_all_pairs",
    "pair_list",
    "resolve",
]


@struct.dataclass
class CollisionParams:
    """Depenetration settings. Traced fields are scalars, or ``[N]`` per boat (a boat–boat contact
    uses the larger skin, the larger bounciness (Unity's bounce combine "Max") and the smaller
    friction (friction combine "Min")).

    ``skin_width`` (m): extra distance a boat is moved beyond the exact separation;
    ``bounciness``: restitution ``e`` (normal velocity after = −e × before); ``friction``: the
    Coulomb coefficient ``μ`` (tangential velocity change ≤ μ × normal velocity change);
    ``max_collision_iterations`` (static int): passes per step.
    """

    skin_width: Array = param(0.01, unit="m", rule=">=0", doc="gap left after depenetration")
    bounciness: Array = param(0.5, rule="[0,1]", doc="restitution, as the BoatMaterial")
    friction: Array = param(0.1, rule=">=0", doc="Coulomb friction, as the BoatMaterial")
    max_collision_iterations: int = struct.field(static=True, default=4)


@struct.dataclass
class BroadPhaseConfig:
    """Static settings of the boat–boat broad phase (changing one recompiles).

    ``cell_size`` (m): grid cell edge on the water plane; it must be at least the largest
    bounding-sphere diameter ``2 |half_extents|`` (a larger boat is counted in
    ``CollisionStats.oversize`` and may miss pairs). ``cell_capacity``: boats read per cell and
    query (9 queries per boat). ``max_neighbors``: candidate boats kept per boat. ``max_pairs``:
    candidate pairs (bounding spheres touching, each pair once) the narrow phase examines per
    pass (``None``: ``2 N``); the narrow phase costs ``max_pairs`` box–box tests. ``method``:
    ``"grid"`` or ``"all_pairs"`` (O(N²) reference, chunked by ``all_pairs_block`` rows).
    Everything that does not fit one of the capacities is counted in ``CollisionStats.overflow``.
    """

    cell_size: float = struct.field(static=True, default=10.0)
    cell_capacity: int = struct.field(static=True, default=8)
    max_neighbors: int = struct.field(static=True, default=8)
    max_pairs: int | None = struct.field(static=True, default=None)
    method: str = struct.field(static=True, default="grid")
    all_pairs_block: int = struct.field(static=True, default=256)


@struct.dataclass
class CollisionStats:
    """``overflow`` (int32): candidates that were not examined because a cell held more than
    ``cell_capacity`` boats, a boat had more than ``max_neighbors`` touching bounding spheres or
    the fleet more than ``max_pairs`` candidate pairs (the largest count of any pass; 0 means no
    pair can have been missed); ``contacts`` (int32): contacts (overlaps, or nearer than the
    skin) found in the first pass: boat–obstacle contacts plus boat–boat pairs, each pair once;
    ``oversize`` (int32): active boats whose bounding sphere is wider than ``cell_size``."""

    overflow: Array
    contacts: Array
    oversize: Array


# ------------------------------------------------------------------------------ geometry


def _sum3(x: Array) -> Array:
    """Sum over a trailing axis of length 3 as two adds. (XLA on CPU hands ``reduce`` over tiny
    axes to a library fusion that runs these kernels about 5× slower under vmap.)"""
    return x[..., 0] + x[..., 1] + x[..., 2]


def _dot3(a: Array, b: Array) -> Array:
    return _sum3(a * b)


def _norm3(x: Array) -> Array:
    s = _dot3(x, x)
    ok = s > 0.0
    return jnp.where(ok, jnp.sqrt(jnp.where(ok, s, 1.0)), 0.0)


def _normalize3(x: Array) -> Array:
    s = _dot3(x, x)
    ok = s > 0.0
    return x * jnp.where(ok, jax.lax.rsqrt(jnp.where(ok, s, 1.0)), 0.0)[..., None]


def _axis_eps(dtype) -> float:
    return float(jnp.finfo(dtype).eps) * 100.0


def box_sphere(
    center: Array, half: Array, rot: Array, sphere_center: Array, radius: Array
) -> tuple[Array, Array]:
    """MSV of an oriented box (``center [3]``, ``half [3]``, ``rot [4]``) against a sphere.

    Outside the box the sphere's centre is ``d`` from its closest point and ``depth = r − d``
    along the line between them; inside, the box leaves through the face nearest to the centre:
    ``depth = r + (distance of the centre to that face)``.
    """
    p = wm.rotate_inv(rot, sphere_center - center)
    q = jnp.clip(p, -half, half)
    delta = p - q
    dist = _norm3(delta)
    inside = jnp.all(jnp.abs(p) <= half) | (dist <= 0.0)
    # outside: move the box away from the sphere centre
    n_out = -_normalize3(delta)
    # inside: the nearest face
    face_gap = half - jnp.abs(p)
    k = jnp.argmin(face_gap)
    s = jnp.where(p[k] >= 0.0, 1.0, -1.0)
    n_in = -s * jax.nn.one_hot(k, 3, dtype=p.dtype)
    n_local = jnp.where(inside, n_in, n_out)
    depth = jnp.where(inside, radius + face_gap[k], radius - dist)
    return wm.rotate(rot, n_local), depth


def _sat(
    axes: Array, valid: Array, lo_a: Array, hi_a: Array, lo_b: Array, hi_b: Array
) -> tuple[Array, Array]:
    """Smallest overlap of two sets of projection intervals ``[lo, hi]`` on unit ``axes [K, 3]``.

    Returns ``(normal, depth)``: moving A by ``depth`` along ``normal`` separates the intervals on
    that axis; invalid (degenerate) axes never win.
    """
    move_pos = hi_b - lo_a  # translate A along +axis by this to clear B
    move_neg = hi_a - lo_b  # ... along −axis
    pos = move_pos <= move_neg
    overlap = jnp.where(pos, move_pos, move_neg)
    big = jnp.asarray(jnp.finfo(overlap.dtype).max, overlap.dtype)
    overlap = jnp.where(valid, overlap, big)
    k = jnp.argmin(overlap)
    sign = jnp.where(pos[k], 1.0, -1.0).astype(axes.dtype)
    return sign * axes[k], overlap[k]


def _normalize_axes(raw: Array) -> tuple[Array, Array]:
    s = _dot3(raw, raw)
    valid = s > _axis_eps(raw.dtype)
    inv = jnp.where(valid, 1.0 / jnp.sqrt(jnp.where(valid, s, 1.0)), 0.0)
    return raw * inv[:, None], valid


def box_box(
    ca: Array, ha: Array, qa: Array, cb: Array, hb: Array, qb: Array
) -> tuple[Array, Array]:
    """MSV of oriented box A against oriented box B by the separating axis theorem.

    The 15 axes (3 face normals of each box, 9 edge–edge cross products) are exactly the facet
    normals of the Minkowski difference of two boxes, so the smallest projection overlap over them
    is the penetration depth and its axis the direction. Edge axes of (nearly) parallel edges are
    skipped: their direction is a face normal's.
    """
    a_ax = wm.quat_to_matrix(qa).swapaxes(-1, -2)  # rows: A's axes in world
    b_ax = wm.quat_to_matrix(qb).swapaxes(-1, -2)
    cross = jnp.cross(a_ax[:, None, :], b_ax[None, :, :]).reshape(9, 3)
    raw = jnp.concatenate([a_ax, b_ax, cross], axis=0)  # [15, 3]
    axes, valid = _normalize_axes(raw)
    valid = valid.at[:6].set(True)
    rad_a = _sum3(ha * jnp.abs(_sum3(axes[:, None, :] * a_ax[None, :, :])))
    rad_b = _sum3(hb * jnp.abs(_sum3(axes[:, None, :] * b_ax[None, :, :])))
    t = _dot3(axes, ca - cb)  # A's centre relative to B's, on each axis
    overlap = rad_a + rad_b - jnp.abs(t)
    big = jnp.asarray(jnp.finfo(overlap.dtype).max, overlap.dtype)
    overlap = jnp.where(valid, overlap, big)
    k = jnp.argmin(overlap)
    sign = jnp.where(t[k] >= 0.0, 1.0, -1.0).astype(axes.dtype)
    return sign * axes[k], overlap[k]


def segment_box_closest(a: Array, b: Array, half: Array) -> tuple[Array, Array]:
    """Closest points of the segment ``a→b`` and the axis-aligned box ``[−half, half]`` (local
    frame). Returns ``(t, squared distance)`` with ``a + t (b − a)`` the closest segment point.

    Exact and sort-free: the squared distance ``f(t)`` along the segment is convex, continuously
    differentiable and quadratic between the knots where the segment crosses a slab plane
    ``x_k = ±h_k`` (and the ends 0, 1). The minimiser lies between the last knot where
    ``f' ≤ 0`` and the first where ``f' ≥ 0``; no knot lies between them, so ``f`` is one
    quadratic there and its minimiser is closed-form.
    """
    d = b - a
    dtype = a.dtype

    def resid(t):
        p = a + t[..., None] * d
        return p - jnp.clip(p, -half, half)

    brk = jnp.concatenate([wm.safe_div(-half - a, d, 0.0), wm.safe_div(half - a, d, 0.0)])
    knots = jnp.concatenate([jnp.asarray([0.0, 1.0], dtype), jnp.clip(brk, 0.0, 1.0)])  # [8]
    slope = _dot3(resid(knots), d)  # f'(t) / 2 at each knot
    t_lo = jnp.max(jnp.where(slope <= 0.0, knots, 0.0))
    t_hi = jnp.min(jnp.where(slope >= 0.0, knots, 1.0))
    lo, hi = jnp.minimum(t_lo, t_hi), jnp.maximum(t_lo, t_hi)
    pm = a + 0.5 * (lo + hi) * d
    out = (pm > half) | (pm < -half)
    c = jnp.where(pm > half, half, -half)
    num = -_sum3(jnp.where(out, (a - c) * d, 0.0))
    den = _sum3(jnp.where(out, d * d, 0.0))
    t = jnp.clip(wm.safe_div(num, den, 0.0), lo, hi)
    t = jnp.where(den > 0.0, t, lo)
    e = resid(t)
    return t, _dot3(e, e)


def box_capsule(
    center: Array, half: Array, rot: Array, cap_a: Array, cap_b: Array, radius: Array
) -> tuple[Array, Array]:
    """MSV of an oriented box against a capsule (segment ``cap_a→cap_b`` of radius ``radius``).

    When the segment meets the box, the separating axes of box and segment (3 face normals, 3
    edge × segment cross products) give the exact depth (plus the radius); otherwise the exact
    segment–box distance ``d`` gives ``depth = r − d`` along the line of the closest points.
    """
    a = wm.rotate_inv(rot, cap_a - center)
    b = wm.rotate_inv(rot, cap_b - center)
    s = b - a
    eye = jnp.eye(3, dtype=a.dtype)
    raw = jnp.concatenate([eye, jnp.cross(eye, s[None, :])], axis=0)  # [6, 3] local
    axes, valid = _normalize_axes(raw)
    valid = valid.at[:3].set(True)
    rad_box = _sum3(half[None, :] * jnp.abs(axes))
    pa, pb = _dot3(axes, a), _dot3(axes, b)
    seg_lo, seg_hi = jnp.minimum(pa, pb), jnp.maximum(pa, pb)
    n_sat, d_sat = _sat(axes, valid, -rad_box, rad_box, seg_lo, seg_hi)  # segment only
    t, d2 = segment_box_closest(a, b, half)
    ps = a + t * s
    qb = jnp.clip(ps, -half, half)
    dist = _norm3(qb - ps)
    n_out = _normalize3(qb - ps)
    meets = (d_sat > 0.0) | (d2 <= 0.0)
    n_local = jnp.where(meets, n_sat, n_out)
    depth = jnp.where(meets, d_sat + radius, radius - dist)
    return wm.rotate(rot, n_local), depth


# ------------------------------------------------------------------------------ broad phase

_CELL_LIMIT = 32766  # cell coordinates are clipped to ±this (16 bits each in the packed key)


def _cells(xz: Array, cell_size: float) -> Array:
    f = jnp.clip(jnp.floor(xz / cell_size), -_CELL_LIMIT, _CELL_LIMIT)
    return f.astype(jnp.int32)


def _pack(ix: Array, iz: Array) -> Array:
    ux = (ix + 32768).astype(jnp.uint32)
    uz = (iz + 32768).astype(jnp.uint32)
    return (ux << 16) | uz


def _touching(ci: Array, ri: Array, cj: Array, rj: Array) -> Array:
    d = ci - cj
    rr = ri + rj
    return _dot3(d, d) <= rr * rr


def _compact(idx: Array, mask: Array, k: int, n: int) -> tuple[Array, Array]:
    """Per row, the first ``k`` masked entries of ``idx`` (in row order), sorted ascending and
    padded with ``n``; and how many masked entries did not fit.

    Sort-free selection: the r-th masked entry is where the running count first reaches r
    (a binary search in the row's cumulative count); only the ``k`` kept values are sorted.
    """
    m = idx.shape[-1]
    cs = jnp.cumsum(mask, axis=-1, dtype=jnp.int32)
    ranks = jnp.arange(1, k + 1, dtype=jnp.int32)
    pos = jax.vmap(lambda c: jnp.searchsorted(c, ranks, side="left"))(cs).astype(jnp.int32)
    nbr = jnp.where(pos < m, jnp.take_along_axis(idx, jnp.minimum(pos, m - 1), -1), n)
    nbr = jnp.sort(nbr.astype(jnp.int32), axis=-1)
    return nbr, jnp.maximum(cs[:, -1] - k, 0).astype(jnp.int32)


def broad_phase_grid(
    centers: Array, radii: Array, grid: BroadPhaseConfig, active: Array | None = None
) -> tuple[Array, Array, Array]:
    """Boat pairs whose bounding spheres touch (``|c_i − c_j| ≤ r_i + r_j``), by a sorted grid.

    ``centers [N, 3]`` (m), ``radii [N]`` (m), ``active [N]`` (bool; inactive boats neither find
    nor are found). Returns ``(neighbors [N, K] int32`` (ascending, padded with ``N``),
    ``overflow`` (candidates not examined or not kept), ``oversize`` (active boats with ``2 r >
    cell_size``)). Cell coordinates are clipped to ±32766 cells (boats beyond share the edge
    cells: still found, at the cost of capacity).
    """
    n = centers.shape[0]
    cap, k = grid.cell_capacity, grid.max_neighbors
    if active is None:
        active = jnp.ones((n,), bool)
    cell = _cells(centers[:, jnp.array([0, 2])], grid.cell_size)
    key = jnp.where(active, _pack(cell[:, 0], cell[:, 1]), jnp.uint32(0))  # 0: never queried
    order = jnp.argsort(key).astype(jnp.int32)
    skey = key[order]
    offs = jnp.asarray([(dx, dz) for dx in (-1, 0, 1) for dz in (-1, 0, 1)], jnp.int32)  # [9, 2]
    qcell = cell[:, None, :] + offs[None, :, :]  # [N, 9, 2]
    qkey = _pack(qcell[..., 0], qcell[..., 1]).reshape(-1)
    start = jnp.searchsorted(skey, qkey, side="left").reshape(n, 9).astype(jnp.int32)
    end = jnp.searchsorted(skey, qkey, side="right").reshape(n, 9).astype(jnp.int32)
    count = end - start
    slot = start[:, :, None] + jnp.arange(cap, dtype=jnp.int32)[None, None, :]  # [N, 9, cap]
    in_cell = jnp.arange(cap)[None, None, :] < count[:, :, None]
    slot = jnp.clip(slot, 0, n - 1).reshape(n, 9 * cap)
    in_cell = in_cell.reshape(n, 9 * cap)
    j = order[slot]
    # read the candidates' spheres from arrays in sorted order: a cell's boats are contiguous
    sc, sr = centers[order], radii[order]
    i = jnp.arange(n, dtype=jnp.int32)[:, None]
    mask = in_cell & (j != i) & active[:, None]
    mask = mask & _touching(centers[:, None, :], radii[:, None], sc[slot], sr[slot])
    cell_over = jnp.sum(jnp.where(active[:, None], jnp.maximum(count - cap, 0), 0), axis=-1)
    nbr, nbr_over = _compact(j, mask, k, n)
    overflow = jnp.sum(cell_over + nbr_over).astype(jnp.int32)
    oversize = jnp.sum(active & (2.0 * radii > grid.cell_size)).astype(jnp.int32)
    return nbr, overflow, oversize


def broad_phase_all_pairs(
    centers: Array, radii: Array, grid: BroadPhaseConfig, active: Array | None = None
) -> tuple[Array, Array, Array]:
    """The O(N²) reference of :func:`broad_phase_grid` (same outputs; ``oversize`` is 0 and only
    ``max_neighbors`` can overflow). Rows are processed in blocks of ``all_pairs_block``."""
    n = centers.shape[0]
    k = grid.max_neighbors
    if active is None:
        active = jnp.ones((n,), bool)
    blk = max(1, min(grid.all_pairs_block, n))
    nb = -(-n // blk)
    pad = nb * blk - n
    rows = jnp.arange(nb * blk, dtype=jnp.int32).reshape(nb, blk)
    cpad = jnp.concatenate([centers, jnp.zeros((pad, 3), centers.dtype)])
    rpad = jnp.concatenate([radii, jnp.zeros((pad,), radii.dtype)])
    apad = jnp.concatenate([active, jnp.zeros((pad,), bool)])
    jall = jnp.arange(n, dtype=jnp.int32)

    def block(r):
        m = _touching(cpad[r][:, None, :], rpad[r][:, None], centers[None, :, :], radii[None, :])
        m = m & (jall[None, :] != r[:, None]) & apad[r][:, None] & active[None, :]
        return _compact(jnp.broadcast_to(jall, m.shape), m, k, n)  # the k lowest indices

    nbr, over = jax.lax.map(block, rows)
    nbr = nbr.reshape(nb * blk, k)[:n]
    over = over.reshape(-1)[:n]
    return nbr, jnp.sum(over).astype(jnp.int32), jnp.zeros((), jnp.int32)


def broad_phase(
    centers: Array, radii: Array, grid: BroadPhaseConfig, active: Array | None = None
) -> tuple[Array, Array, Array]:
    """Dispatch on ``grid.method`` (``"grid"`` or ``"all_pairs"``)."""
    if grid.method == "grid":
        return broad_phase_grid(centers, radii, grid, active)
    if grid.method == "all_pairs":
        return broad_phase_all_pairs(centers, radii, grid, active)
    raise ValueError(f"unknown broad phase method {grid.method!r}")


# ------------------------------------------------------------------------------ response


def _static_response(v: Array, n: Array, e: Array, mu: Array) -> Array:
    """Velocity after a contact with a static obstacle (``n``: unit, away from it)."""
    vn = _dot3(v, n)
    into = vn < 0.0
    jn = jnp.where(into, -(1.0 + e) * vn, 0.0)  # normal velocity change (≥ 0)
    vt = v - vn * n
    x = jnp.minimum(mu * jn, _norm3(vt))  # Coulomb: never reverses the sliding
    return v + jn * n - _normalize3(vt) * x


def _resolve_static_one(
    pos: Array,
    vel: Array,
    rot: Array,
    half: Array,
    obstacles: Shapes,
    skin: Array,
    e: Array,
    mu: Array,
    active: Array,
):
    """One pass of one boat against every static obstacle, in turn (Gauss–Seidel, as the
    document's loop over the colliders that OverlapBox returns)."""

    def push(carry, n, depth, mask):
        p, v, c = carry
        hit = mask & active & (depth + skin > 0.0)
        p = p + jnp.where(hit, depth + skin, 0.0) * n
        v = jnp.where(hit, _static_response(v, n, e, mu), v)
        return (p, v, c + hit.astype(jnp.int32))

    def sph(carry, x):
        c, r, m = x
        n, d = box_sphere(carry[0], half, rot, c, r)
        return push(carry, n, d, m), None

    def box(carry, x):
        c, h, q, m = x
        n, d = box_box(carry[0], half, rot, c, h, q)
        return push(carry, n, d, m), None

    def cap(carry, x):
        a, b, r, m = x
        n, d = box_capsule(carry[0], half, rot, a, b, r)
        return push(carry, n, d, m), None

    carry = (pos, vel, jnp.zeros((), jnp.int32))
    o = obstacles
    carry, _ = jax.lax.scan(sph, carry, (o.sphere_center, o.sphere_radius, o.sphere_mask))
    carry, _ = jax.lax.scan(
        box, carry, (o.box_center, o.box_half_extents, o.box_rotation, o.box_mask)
    )
    carry, _ = jax.lax.scan(
        cap, carry, (o.capsule_a, o.capsule_b, o.capsule_radius, o.capsule_mask)
    )
    return carry


def pair_list(nbr: Array, max_pairs: int) -> tuple[Array, Array, Array, Array]:
    """The boat pairs ``(i, j)``, ``i < j``, of the neighbour lists ``nbr [N, K]``, compacted
    into ``max_pairs`` slots: ``(i [M], j [M], valid [M], overflow)`` (pairs beyond ``M``)."""
    n, k = nbr.shape
    ii = jnp.broadcast_to(jnp.arange(n, dtype=jnp.int32)[:, None], nbr.shape)
    mask = ((nbr < n) & (ii < nbr)).reshape(-1)
    cs = jnp.cumsum(mask, dtype=jnp.int32)
    pos = jnp.searchsorted(cs, jnp.arange(1, max_pairs + 1, dtype=jnp.int32), side="left")
    valid = pos < n * k
    pos = jnp.minimum(pos, n * k - 1).astype(jnp.int32)
    i = jnp.where(valid, pos // k, 0).astype(jnp.int32)
    j = jnp.where(valid, nbr.reshape(-1)[pos], 0).astype(jnp.int32)
    return i, j, valid, jnp.maximum(cs[-1] - max_pairs, 0).astype(jnp.int32)


def _resolve_boats(pos, vel, rot, half, mass, pi, pj, valid, skin, e, mu):
    """One Jacobi pass over the boat pairs ``(pi, pj)`` (``pi < pj``), all at once.

    Each pair is evaluated once, lower index first, so both boats see the same normal and depth:
    the pushes split ``depth + skin`` by the mass ratio (``m_j / (m_i + m_j)`` for boat i) and the
    impulses are equal and opposite. Per-boat sums are scatter-adds.
    """
    nrm, depth = jax.vmap(box_box)(pos[pi], half[pi], rot[pi], pos[pj], half[pj], rot[pj])
    sk = jnp.maximum(skin[pi], skin[pj])
    hit = valid & (depth + sk > 0.0)
    mi, mj = mass[pi], mass[pj]
    share_i = mj / (mi + mj)
    share_j = mi / (mi + mj)
    ee = jnp.maximum(e[pi], e[pj])
    mm = jnp.minimum(mu[pi], mu[pj])
    push = jnp.where(hit, depth + sk, 0.0)[:, None] * nrm  # total separation, along i's normal
    vrel = vel[pi] - vel[pj]
    vn = _dot3(vrel, nrm)
    into = hit & (vn < 0.0)
    jn = jnp.where(into, -(1.0 + ee) * vn, 0.0)  # change of the relative normal velocity
    vt = vrel - vn[:, None] * nrm
    x = jnp.minimum(mm * jn, _norm3(vt))
    dv_rel = jn[:, None] * nrm - _normalize3(vt) * x[:, None]
    dpos = jnp.zeros_like(pos).at[pi].add(share_i[:, None] * push)
    dpos = dpos.at[pj].add(-share_j[:, None] * push)
    dvel = jnp.zeros_like(vel).at[pi].add(share_i[:, None] * dv_rel)
    dvel = dvel.at[pj].add(-share_j[:, None] * dv_rel)
    return pos + dpos, vel + dvel, jnp.sum(hit).astype(jnp.int32)


def resolve(
    bodies: BodyState,
    half_extents: Array,
    masses: Array,
    centers_of_mass: Array,
    obstacles: Shapes | None,
    params: CollisionParams,
    grid: BroadPhaseConfig,
    active: Array | None = None,
) -> tuple[BodyState, CollisionStats]:
    """Depenetrate a fleet: ``max_collision_iterations`` passes of boat–boat then boat–obstacle.

    ``bodies``: BodyState with a leading ``N`` axis; ``half_extents [N, 3]`` (m), ``masses [N]``
    (kg), ``centers_of_mass [N, 3]`` (m, body frame; the response is on the centre-of-mass
    velocity and a translation moves origin and centre of mass alike, so it is not needed by the
    current model and kept for an angular response); ``obstacles``: static shapes or ``None``;
    ``active [N]`` (bool, default all): inactive boats are left alone and are invisible to others.

    Per pass: the broad phase on the current positions; every boat–boat pair in contact
    (``depth > −skin``) pushed apart along its MSV by ``depth + skin`` shared by mass (Jacobi: all
    pairs at once), with the relative normal velocity into the contact removed ``(1 + e)`` times
    and Coulomb friction; then each boat against the obstacles in turn (Gauss–Seidel), the
    obstacle being immovable. Rotations and angular velocities are not changed. Returns the
    bodies (new ``position`` and ``velocity``) and :class:`CollisionStats`.
    """
    del centers_of_mass
    n = bodies.position.shape[0]
    dtype = bodies.position.dtype
    if active is None:
        active = jnp.ones((n,), bool)
    skin = jnp.broadcast_to(jnp.asarray(params.skin_width, dtype), (n,))
    e = jnp.broadcast_to(jnp.asarray(params.bounciness, dtype), (n,))
    mu = jnp.broadcast_to(jnp.asarray(params.friction, dtype), (n,))
    half = jnp.asarray(half_extents, dtype)
    mass = jnp.asarray(masses, dtype)
    radii = _norm3(half)
    max_pairs = grid.max_pairs if grid.max_pairs is not None else 2 * n
    max_pairs = max(1, min(max_pairs, n * grid.max_neighbors))
    rot = bodies.rotation
    static_pass = jax.vmap(_resolve_static_one, in_axes=(0, 0, 0, 0, None, 0, 0, 0, 0))

    def one_pass(it, carry):
        pos, vel, overflow, contacts, oversize = carry
        nbr, ovf, osz = broad_phase(pos, radii, grid, active)
        pi, pj, pvalid, povf = pair_list(nbr, max_pairs)
        pos, vel, pairs = _resolve_boats(pos, vel, rot, half, mass, pi, pj, pvalid, skin, e, mu)
        ovf = ovf + povf
        pos = jnp.where(active[:, None], pos, bodies.position)
        vel = jnp.where(active[:, None], vel, bodies.velocity)
        nst = jnp.zeros((), jnp.int32)
        if obstacles is not None:
            pos, vel, cnt = static_pass(pos, vel, rot, half, obstacles, skin, e, mu, active)
            nst = jnp.sum(cnt).astype(jnp.int32)
        contacts = jnp.where(it == 0, pairs + nst, contacts)
        return pos, vel, jnp.maximum(overflow, ovf), contacts, jnp.maximum(oversize, osz)

    z = jnp.zeros((), jnp.int32)
    pos, vel, overflow, contacts, oversize = jax.lax.fori_loop(
        0, params.max_collision_iterations, one_pass, (bodies.position, bodies.velocity, z, z, z)
    )
    out = bodies.replace(position=pos, velocity=vel)
    return out, CollisionStats(overflow=overflow, contacts=contacts, oversize=oversize)

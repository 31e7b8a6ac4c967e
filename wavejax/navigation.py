"""Navigation: the NavMesh replacement (SPEC §9 "Navigation").

An occupancy grid of the static obstacles' footprints (:func:`build_grid`, on the host: its shape
``[H, W]`` is static), distance fields to goals computed inside jit by min-plus relaxation
(:func:`distance_field`: no Python graph search), and a steer point found by walking a field's
descent ``look_ahead`` metres from the boat (:func:`steer_point`).

Grid layout: row ``i`` runs along +Z, column ``j`` along +X; cell ``(i, j)`` covers
``origin + [j, j + 1) · cell`` in x and ``origin + [i, i + 1) · cell`` in z, its centre at
``origin + ((j + ½) cell, (i + ½) cell)``. A cell is blocked when its centre lies within
``inflate`` metres of an obstacle footprint (``shapes.signed_distance_xz ≤ inflate``).

Graph: 8-neighbour moves, ``cell`` straight and ``cell · √2`` diagonal, between free cells; a
diagonal move needs both cells it passes between to be free (no corner cutting). The field is the
exact shortest-path length on that graph (tested against Dijkstra); blocked and unreachable
cells hold ``inf``. The goal's cell is seeded with 0 even when it is blocked.

Fleet use: the fields of every route waypoint are built once (:func:`route_fields`, vmapped); the
chase fields (one per chase target, not per chaser, so 1,000 boats chasing the player share one)
are rebuilt every ``interval`` seconds by :func:`update_chase_fields`, which must run at the fleet
level (outside the boat ``vmap``: its ``lax.cond`` then really skips the work between refreshes).
A boat reads them through a :class:`NavView` of the shared arrays plus its own indices.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from wavejax import shapes as wshapes
from wavejax import struct

Array = jnp.ndarray

__all__ = [
    "NavGrid",
    "ChaseFields",
    "NavView",
    "build_grid",
    "make_grid",
    "cell_index",
    "cell_center",
    "distance_field",
    "escape_field",
    "route_fields",
    "init_chase_fields",
    "update_chase_fields",
    "steer_point",
    "walk",
    "nav_view",
    "nav_in_axes",
]

SQRT2 = math.sqrt(2.0)
# (di, dj) of the 8 neighbours: 4 straight then 4 diagonal.
_NEIGHBOURS = ((1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (1, -1), (-1, 1), (-1, -1))


@struct.dataclass
class NavGrid:
    """``blocked [H, W]`` (bool), ``origin [2]`` (m, x and z of the grid's low corner), ``cell``
    (m, the cell size), ``escape [H, W]`` (m, :func:`escape_field`) and ``corner_ok [H, W, 8]``
    (the moves the no-corner-cutting rule allows out of each cell), both made by
    :func:`make_grid` (``None`` in a grid built by hand: a walk from a blocked cell with no free
    neighbour then stays put, and the corner rule is recomputed per walk).

    Static: ``max_iterations`` (the cap on relaxations; the loop stops at convergence, after
    about the longest path in cells), ``max_steer_steps`` (the most cells a steer walk takes:
    ``look_ahead`` is capped at about that many cells), ``los_samples`` (line of sight samples,
    every half cell: the steer point is at most ``los_samples · cell / 2`` m away in a straight
    line)."""

    blocked: Array
    origin: Array
    cell: Array
    escape: Array | None = None
    corner_ok: Array | None = None
    max_iterations: int = struct.field(static=True, default=4096)
    max_steer_steps: int = struct.field(static=True, default=32)
    los_samples: int = struct.field(static=True, default=32)

    @property
    def shape(self) -> tuple[int, int]:
        return tuple(self.blocked.shape[-2:])


@struct.dataclass
class ChaseFields:
    """Fleet-level chase fields: ``fields [T, H, W]`` to ``goal [T, 2]`` (the targets' positions at
    the last refresh), ``timer [T]`` (s until the next refresh)."""

    fields: Array
    goal: Array
    timer: Array


@struct.dataclass
class NavView:
    """What one boat's driver reads: the shared ``grid``, ``route_fields [R, W, H, Wg]`` (one field
    per waypoint of every route), ``chase_fields [T, H, Wg]`` and ``chase_goal [T, 2]``, and this
    boat's ``route_index`` and ``chase_index`` (int32) into them. vmap with
    :func:`nav_in_axes` so that the shared arrays are not copied per boat."""

    grid: NavGrid
    route_fields: Array
    chase_fields: Array
    chase_goal: Array
    route_index: Array
    chase_index: Array


# ----------------------------------------------------------------------------- grid


def build_grid(
    obstacles: wshapes.Shapes,
    bounds,
    cell: float,
    inflate: float = 0.0,
    max_steer_steps: int = 32,
    max_iterations: int | None = None,
    los_samples: int = 32,
    dtype=None,
) -> NavGrid:
    """Occupancy grid over ``bounds = (x_min, z_min, x_max, z_max)`` (m) with square cells of
    ``cell`` m; a cell is blocked when its centre is within ``inflate`` m of an obstacle's
    footprint. Runs on the host (the shape is static). ``max_iterations`` defaults to ``H · W``
    (enough for any grid; open water converges in about ``max(H, W)`` rounds)."""
    x0, z0, x1, z1 = (float(b) for b in bounds)
    cell = float(cell)
    if not (cell > 0 and x1 > x0 and z1 > z0):
        raise ValueError(f"build_grid needs cell > 0 and non-empty bounds, got {bounds}, {cell}")
    w = max(1, int(math.ceil((x1 - x0) / cell - 1e-9)))
    h = max(1, int(math.ceil((z1 - z0) / cell - 1e-9)))
    xs = x0 + (np.arange(w) + 0.5) * cell
    zs = z0 + (np.arange(h) + 0.5) * cell
    centres = np.stack(np.meshgrid(xs, zs, indexing="xy"), axis=-1)  # [H, W, 2] (x, z)
    sd = np.asarray(jax.jit(wshapes.signed_distance_xz)(obstacles, jnp.asarray(centres)))
    blocked = sd <= float(inflate)
    return make_grid(blocked, (x0, z0), cell, max_steer_steps, max_iterations, los_samples, dtype)


def make_grid(
    blocked,
    origin,
    cell: float,
    max_steer_steps: int = 32,
    max_iterations: int | None = None,
    los_samples: int = 32,
    dtype=None,
) -> NavGrid:
    """A grid from an occupancy array ``blocked [H, W]`` (host side), with its escape field."""
    blocked = np.asarray(blocked, bool)
    h, w = blocked.shape
    fdt = dtype or jnp.zeros(()).dtype
    grid = NavGrid(
        blocked=jnp.asarray(blocked, jnp.bool_),
        origin=jnp.asarray(origin, fdt),
        cell=jnp.asarray(cell, fdt),
        max_iterations=int(max_iterations if max_iterations is not None else h * w),
        max_steer_steps=int(max_steer_steps),
        los_samples=int(los_samples),
    )
    return grid.replace(
        escape=jax.jit(escape_field)(grid), corner_ok=jax.jit(_corner_ok)(grid.blocked)
    )


def _corner_ok(blocked: Array) -> Array:
    """``[H, W, 8]``: which of the 8 moves out of each cell the no-corner-cutting rule allows
    (straight moves always; a diagonal when both cells it passes between are free)."""
    free = ~jnp.asarray(blocked)
    out = []
    for di, dj in _NEIGHBOURS:
        if di != 0 and dj != 0:
            out.append(_shift(free, di, 0, False) & _shift(free, 0, dj, False))
        else:
            out.append(jnp.ones_like(free))
    return jnp.stack(out, axis=-1)


def cell_index(grid: NavGrid, xz: Array) -> tuple[Array, Array, Array]:
    """``(i, j, inside)`` of the cell holding ``xz [2]``; outside points clamp to the border."""
    h, w = grid.shape
    rel = (xz - grid.origin) / grid.cell
    j = jnp.floor(rel[..., 0]).astype(jnp.int32)
    i = jnp.floor(rel[..., 1]).astype(jnp.int32)
    inside = (i >= 0) & (i < h) & (j >= 0) & (j < w)
    return jnp.clip(i, 0, h - 1), jnp.clip(j, 0, w - 1), inside


def cell_center(grid: NavGrid, i: Array, j: Array) -> Array:
    """Centre ``[..., 2]`` (x, z) of cell ``(i, j)``."""
    c = grid.cell
    return grid.origin + jnp.stack([(j + 0.5) * c, (i + 0.5) * c], axis=-1).astype(
        grid.origin.dtype
    )


# ----------------------------------------------------------------------------- distance fields


def _shift(a: Array, di: int, dj: int, fill) -> Array:
    """``out[i, j] = a[i + di, j + dj]`` (``fill`` outside)."""
    h, w = a.shape
    p = jnp.pad(a, 1, constant_values=fill)
    return p[1 + di : 1 + di + h, 1 + dj : 1 + dj + w]


def _min_plus(
    d0: Array, passable: Array, corner_free: Array | None, cell: Array, max_iterations: int
) -> Array:
    """Relax ``d0`` to the shortest 8-neighbour path lengths over ``passable`` cells (straight
    ``cell``, diagonal ``cell·√2``; with ``corner_free``, a diagonal needs both cells it passes
    between free). Jacobi rounds in a ``while_loop`` until nothing changes (at most
    ``max_iterations`` relaxations, four per round)."""
    fdt = d0.dtype
    inf = jnp.asarray(jnp.inf, fdt)
    costs = []
    for di, dj in _NEIGHBOURS:
        nb_ok = _shift(passable, di, dj, False)
        if di != 0 and dj != 0:
            if corner_free is not None:
                nb_ok = (
                    nb_ok & _shift(corner_free, di, 0, False) & _shift(corner_free, 0, dj, False)
                )
            costs.append(jnp.where(nb_ok, cell * SQRT2, inf))
        else:
            costs.append(jnp.where(nb_ok, cell, inf))
    costs = jnp.stack(costs)  # [8, H, W]: cost of the move from each neighbour into the cell

    def relax(d):
        h, w = d.shape
        p = jnp.pad(d, 1, constant_values=inf)
        cand = d
        for k, (di, dj) in enumerate(_NEIGHBOURS):
            cand = jnp.minimum(cand, p[1 + di : 1 + di + h, 1 + dj : 1 + dj + w] + costs[k])
        return jnp.where(passable, cand, inf)

    def cond(carry):
        _, changed, it = carry
        return changed & (it < max_iterations)

    def body(carry):
        d, _, it = carry
        nd = relax(relax(relax(relax(d))))
        return nd, jnp.any(nd != d), it + 4

    d, _, _ = jax.lax.while_loop(cond, body, (d0, jnp.asarray(True), jnp.asarray(0, jnp.int32)))
    return d


def distance_field(grid: NavGrid, goal_xz: Array) -> Array:
    """Shortest 8-neighbour path length (m) from every cell to the cell of ``goal_xz [2]``,
    ``[H, W]``; ``inf`` where blocked or unreachable. Jacobi min-plus relaxation in a
    ``lax.while_loop`` that stops when a round changes nothing (at most ``max_iterations``
    relaxations)."""
    free = ~grid.blocked
    h, w = grid.shape
    fdt = grid.cell.dtype
    gi, gj, _ = cell_index(grid, goal_xz)
    goal = (jnp.arange(h)[:, None] == gi) & (jnp.arange(w)[None, :] == gj)
    d0 = jnp.where(goal, jnp.zeros((), fdt), jnp.asarray(jnp.inf, fdt))
    return _min_plus(d0, free | goal, free, grid.cell, grid.max_iterations)


def escape_field(grid: NavGrid) -> Array:
    """Distance (m) from every cell to the nearest free cell through any cells (0 on free cells):
    the walk descends it to leave a blocked cell (a boat inside an obstacle's inflated margin)."""
    free = ~grid.blocked
    fdt = grid.cell.dtype
    d0 = jnp.where(free, jnp.zeros((), fdt), jnp.asarray(jnp.inf, fdt))
    return _min_plus(d0, jnp.ones_like(free), None, grid.cell, grid.max_iterations)


def route_fields(grid: NavGrid, waypoints: Array) -> Array:
    """Fields to every waypoint: ``waypoints [..., W, 2]`` -> ``[..., W, H, Wg]`` (vmapped)."""
    flat = waypoints.reshape((-1, 2))
    out = jax.vmap(lambda g: distance_field(grid, g))(flat)
    return out.reshape(waypoints.shape[:-1] + grid.shape)


def init_chase_fields(grid: NavGrid, targets_xz: Array, interval: Array) -> ChaseFields:
    """Chase fields to ``targets_xz [T, 2]`` now; the next refresh in ``interval [T]`` s."""
    fields = route_fields(grid, targets_xz)
    timer = jnp.broadcast_to(jnp.asarray(interval, grid.cell.dtype), targets_xz.shape[:1])
    return ChaseFields(fields=fields, goal=jnp.asarray(targets_xz, grid.cell.dtype), timer=timer)


def update_chase_fields(
    grid: NavGrid, chase: ChaseFields, targets_xz: Array, interval: Array, dt: Array
) -> ChaseFields:
    """Advance the refresh timers by ``dt``; the fields whose timer is due (less than half a step
    left) are rebuilt to the targets' current ``targets_xz [T, 2]`` and their timer restarts
    (``+= interval``, so the mean period is exact). Call at the fleet level, not under a boat
    vmap: the rebuild is a ``lax.cond`` that costs nothing between refreshes."""
    dt = jnp.asarray(dt, grid.cell.dtype)
    interval = jnp.broadcast_to(jnp.asarray(interval, grid.cell.dtype), chase.timer.shape)
    timer = chase.timer - dt
    due = timer < 0.5 * dt

    def rebuild(_):
        new = route_fields(grid, targets_xz)
        return (
            jnp.where(due[:, None, None], new, chase.fields),
            jnp.where(due[:, None], targets_xz, chase.goal),
        )

    def keep(_):
        return chase.fields, chase.goal

    fields, goal = jax.lax.cond(jnp.any(due), rebuild, keep, None)
    timer = jnp.where(due, timer + interval, timer)
    return ChaseFields(fields=fields, goal=goal, timer=timer)


# ----------------------------------------------------------------------------- steering


def walk(
    lookup, grid: NavGrid, pos_xz: Array, look_ahead: Array, goal_xz: Array | None = None
) -> tuple[Array, Array]:
    """The steer point: follow a field's descent from the cell of ``pos_xz`` for ``look_ahead``
    metres of path (at most ``grid.max_steer_steps`` cells), then pull the string.

    ``lookup(i, j)`` reads the field at int cells (so a fleet can read a shared stack of fields
    without copying one per boat). Each step moves to the allowed neighbour minimising ``field +
    move cost`` (the next cell of a shortest path) when the field descends; among equally short
    moves (8-neighbour paths tie a lot) the one nearest the straight line from ``pos_xz`` to
    ``goal_xz`` wins, so in open water the walk is a Bresenham line to the goal. From a cell off
    the field (``inf``: blocked, e.g. the boat cut into an obstacle's inflated margin) with no
    finite neighbour, it descends ``grid.escape`` toward the nearest free water instead.
    Positions outside the grid start from the nearest border cell.

    String pulling (the NavMesh path's corners): the point returned is the centre of the
    farthest walk cell in line of sight of ``pos_xz`` (free samples every half cell, within
    ``los_samples`` half cells; found by bisection over the walk, which assumes sight is lost
    once along it), or the walk's first cell when none is; the goal itself when it is in sight.
    So a boat steering at it heads for the next corner of its path and does not cut the grid's
    corners.

    Returns ``(point [2], reached)``: ``reached`` is true when the point is the goal (in sight,
    or its cell) or the walk ended at a local minimum of the field (a region the goal cannot be
    reached from) there: the caller then steers at the goal itself.
    """
    h, w = grid.shape
    fdt = grid.cell.dtype
    inf = jnp.asarray(jnp.inf, fdt)
    c = grid.cell
    n_steps = grid.max_steer_steps
    i0, j0, _ = cell_index(grid, pos_xz)
    free = ~grid.blocked
    tol = 1e-3 * c
    di = jnp.asarray([d[0] for d in _NEIGHBOURS], jnp.int32)
    dj = jnp.asarray([d[1] for d in _NEIGHBOURS], jnp.int32)
    cost = c * jnp.asarray([1.0 if a == 0 or b == 0 else SQRT2 for a, b in _NEIGHBOURS], fdt)
    esc = grid.escape
    corner_ok = grid.corner_ok if grid.corner_ok is not None else _corner_ok(grid.blocked)
    if goal_xz is not None:
        line = goal_xz - pos_xz
        line = line / jnp.maximum(jnp.sqrt(jnp.sum(line * line)), 1e-9)

    def field_at(i, j):
        ok = (i >= 0) & (i < h) & (j >= 0) & (j < w)
        return jnp.where(ok, lookup(jnp.clip(i, 0, h - 1), jnp.clip(j, 0, w - 1)), inf)

    def esc_at(i, j):
        ok = (i >= 0) & (i < h) & (j >= 0) & (j < w)
        return jnp.where(ok, esc[jnp.clip(i, 0, h - 1), jnp.clip(j, 0, w - 1)], inf)

    def step(carry):
        k, i, j, v, e, walked, stopped, n, path = carry
        ni, nj = i + di, j + dj  # [8]
        fv = field_at(ni, nj)
        cand = jnp.where(corner_ok[i, j], fv + cost, inf)
        best = jnp.min(cand)
        # Among the (near-)optimal moves: nearest the line to the goal, else the first.
        if goal_xz is not None:
            rel = cell_center(grid, ni, nj) - pos_xz
            key = jnp.abs(rel[:, 0] * line[1] - rel[:, 1] * line[0])
        else:
            key = jnp.zeros((8,), fdt)
        kf = jnp.argmin(jnp.where(cand <= best + tol, key, inf))
        ok = jnp.isfinite(best) & (fv[kf] < v)  # a strict descent (from inf: any finite cell)
        pick = kf
        if esc is not None:
            # Off the field (blocked or cut off) with no finite neighbour: head for free water.
            ev = esc_at(ni, nj)
            ke = jnp.argmin(ev + cost)
            use_e = ~ok & ~jnp.isfinite(v) & (ev[ke] < e)
            ok = ok | use_e
            pick = jnp.where(use_e, ke, kf)
            e_new = ev[pick]
        else:
            e_new = e
        move = ok  # the loop only runs while active
        i, j = jnp.where(move, ni[pick], i), jnp.where(move, nj[pick], j)
        v, e = jnp.where(move, fv[pick], v), jnp.where(move, e_new, e)
        walked = walked + jnp.where(move, cost[pick], 0.0)
        stopped = stopped | ~move
        n = n + move.astype(jnp.int32)
        path = path.at[n].set(jnp.stack([i, j]))
        return k + 1, i, j, v, e, walked, stopped, n, path

    def active(carry):
        k, _, _, _, _, walked, stopped, _, _ = carry
        return (k < n_steps) & ~stopped & (walked < look_ahead)

    path0 = jnp.zeros((n_steps + 1, 2), jnp.int32).at[0].set(jnp.stack([i0, j0]))
    e0 = esc_at(i0, j0) if esc is not None else jnp.zeros((), fdt)
    zero = jnp.asarray(0, jnp.int32)
    init = (zero, i0, j0, field_at(i0, j0), e0, jnp.zeros((), fdt), jnp.asarray(False), zero, path0)
    _, i, j, _, _, _, stopped, n, path = jax.lax.while_loop(active, step, init)

    half = 0.5 * c
    n_los = grid.los_samples

    def clear(q):
        """Line of sight from the boat to ``q``: samples every half cell are all free (segments
        longer than ``los_samples`` half cells count as not clear)."""
        d = q - pos_xz
        length = jnp.sqrt(jnp.sum(d * d))
        u = d / jnp.maximum(length, 1e-9)
        t = jnp.minimum(half * jnp.arange(1, n_los + 1, dtype=fdt), length)
        pts = pos_xz + t[:, None] * u
        si, sj, inside = cell_index(grid, pts)
        return jnp.all(free[si, sj] | ~inside) & (length <= half * n_los)

    # Bisection for the farthest cell in sight: lo is taken (cell 1 at least), hi is not.
    def bisect(_, lohi):
        lo, hi = lohi
        mid = (lo + hi) // 2
        go = hi - lo > 1
        vis = clear(cell_center(grid, path[mid, 0], path[mid, 1]))
        return (jnp.where(go & vis, mid, lo), jnp.where(go & ~vis, mid, hi))

    lo0 = jnp.minimum(n, 1)
    lo, _ = jax.lax.fori_loop(0, max(1, int(n_steps).bit_length()), bisect, (lo0, n + 1))
    si, sj = path[lo, 0], path[lo, 1]
    point = cell_center(grid, si, sj)
    reached = (stopped & (lo == n)) | (field_at(si, sj) == 0)
    if goal_xz is not None:
        see_goal = clear(goal_xz)
        point = jnp.where(see_goal, goal_xz, point)
        reached = reached | see_goal
    return point, reached


def steer_point(
    field: Array, grid: NavGrid, pos_xz: Array, look_ahead: Array, goal_xz: Array | None = None
) -> Array:
    """Where a boat at ``pos_xz [2]`` steers on ``field [H, W]`` (see :func:`walk`); with
    ``goal_xz`` (the field's goal) ties break toward it and a goal in sight is steered at."""
    point, reached = walk(lambda i, j: field[i, j], grid, pos_xz, look_ahead, goal_xz)
    if goal_xz is not None:
        point = jnp.where(reached, goal_xz, point)
    return point


def nav_view(
    grid: NavGrid, route_fields_: Array, chase: ChaseFields | None, route_index, chase_index
) -> NavView:
    """Bundle the shared fields and one boat's (or, batched, every boat's) indices."""
    h, w = grid.shape
    if chase is None:
        cf = jnp.full((1, h, w), jnp.inf, grid.cell.dtype)
        cg = jnp.zeros((1, 2), grid.cell.dtype)
    else:
        cf, cg = chase.fields, chase.goal
    return NavView(
        grid=grid,
        route_fields=route_fields_,
        chase_fields=cf,
        chase_goal=cg,
        route_index=jnp.asarray(route_index, jnp.int32),
        chase_index=jnp.asarray(chase_index, jnp.int32),
    )


def nav_in_axes() -> NavView:
    """``in_axes`` for a :class:`NavView` under the boat vmap: shared arrays ``None``, indices 0."""
    return NavView(
        grid=None,
        route_fields=None,
        chase_fields=None,
        chase_goal=None,
        route_index=0,
        chase_index=0,
    )

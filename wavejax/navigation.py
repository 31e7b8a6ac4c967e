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
    "NavGrid", "ChaseFields", "NavView", "build_grid", "make_grid", "cell_index", "cell_center",
    "distance_field", "escape_field", "route_fields", "init_chase_fields", "update_chase_fields", "steer_point",
    "walk", "nav_view", "nav_in_axes",
]

SQRT2 = math.sqrt(2.0)
# (di, dj) of the 8 neighbours: 4 straight then 4 diagonal.
_NEIGHBOURS = ((1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (1, -1), (-1, 1), (-1, -1))


@struct.dataclass
class NavGrid:
    """``blocked [H, W]`` (bool), ``origin [2]`` (m, x and z of the grid's low corner), ``cell``
    (m, the cell size), ``escape [H, W]`` (m, :func:`escape_field`; ``None`` when the grid was
    built by hand without :func:`make_grid`: a walk from a blocked cell with no free neighbour
    then stays put). Static: ``max_iterations`` (the cap on relaxations; the loop stops at
    convergence, after about the longest path in cells), ``max_steer_steps`` (the most cells a
    steer walk takes: ``look_ahead`` is capped at about that many cells), ``los_samples`` (line
    of sight samples, every half cell: the steer point is at most ``los_samples · cell / 2`` m
    away in a straight line)."""

    blocked: Array
    origin: Array
    cell: Array
    escape: Array | None = None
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


def build_grid(obstacles: wshapes.Shapes, bounds, cell: float, inflate: float = 0.0,
               max_steer_steps: int = 32, max_iterations: int | None = None,
               los_samples: int = 32, dtype=None) -> NavGrid:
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


def make_grid(blocked, origin, cell: float, max_steer_steps: int = 32,
              max_iterations: int | None = None, los_samples: int = 32, dtype=None) -> NavGrid:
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
    return grid.replace(escape=jax.jit(escape_field)(grid))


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
        grid.origin.dtype)


# ----------------------------------------------------------------------------- distance fields


def _shift(a: Array, di: int, dj: int, fill) -> Array:
    """``out[i, j] = a[i + di, j + dj]`` (``fill`` outside)."""
    h, w = a.shape
    p = jnp.pad(a, 1, constant_values=fill)
    return p[1 + di: 1 + di + h, 1 + dj: 1 + dj + w]


def _min_plus(d0: Array, passable: Array, corner_free: Array | None, cell: Array,
              max_iterations: int) -> Array:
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
                nb_ok = nb_ok & _shift(corner_free, di, 0, False) & _shift(corner_free, 0, dj, False)
            costs.append(jnp.where(nb_ok, cell * SQRT2, inf))
        else:
            costs.append(jnp.where(nb_ok, cell, inf))
    costs = jnp.stack(costs)  # [8, H, W]: cost of the move from each neighbour into the cell

    def relax(d):
        h, w = d.shape
        p = jnp.pad(d, 1, constant_values=inf)
        cand = d
        for k, (di, dj) in enumerate(_NEIGHBOURS):
            cand = jnp.minimum(cand, p[1 + di: 1 + di + h, 1 + dj: 1 + dj + w] + costs[k])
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


def update_chase_fields(grid: NavGrid, chase: ChaseFields, targets_xz: Array, interval: Array,
                        dt: Array) -> ChaseFields:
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
        return (jnp.where(due[:, None, None], new, chase.fields),
                jnp.where(due[:, None], targets_xz, chase.goal))

    def keep(_):
        return chase.fields, chase.goal

    fields, goal = jax.lax.cond(jnp.any(due), rebuild, keep, None)
    timer = jnp.where(due, timer + interval, timer)
    return ChaseFields(fields=fields, goal=goal, timer=timer)


# ----------------------------------------------------------------------------- steering


def walk(lookup, grid: NavGrid, pos_xz: Array, look_ahead: Array) -> tuple[Array, Array]:
    """Follow a field's steepest descent from the cell of ``pos_xz`` for ``look_ahead`` metres of
    path (at most ``grid.max_steer_steps`` cells). ``lookup(i, j)`` reads the field at int cells
    (so a fleet can read a shared stack of fields without copying one per boat).

    Each step moves to the allowed neighbour minimising ``field + move cost`` (the next cell of
    a shortest path) when that is below the current value. From a cell off the field (``inf``:
    blocked, e.g. the boat cut into an obstacle's inflated margin) with no finite neighbour, it
    descends ``grid.escape`` toward the nearest free water instead. Returns ``(point [2],
    reached)``. Positions outside the grid start from the nearest border cell.

    String pulling (the NavMesh path's corners): the point returned is the centre of the
    farthest cell of the walk such that it and every walk cell before it are in line of sight of
    ``pos_xz`` (free samples every half cell), or the walk's first cell when none is; so a boat
    steering at it does not cut the grid's corners. ``reached`` is true when the walk ended at a
    local minimum (the goal's cell, or a region the goal cannot be reached from) and that end is
    the point returned, or when the point is the goal's cell: the caller then steers at the goal
    itself.
    """
    h, w = grid.shape
    fdt = grid.cell.dtype
    inf = jnp.asarray(jnp.inf, fdt)
    c = grid.cell
    i0, j0, _ = cell_index(grid, pos_xz)
    free = ~grid.blocked

    def is_free(i, j):
        ok = (i >= 0) & (i < h) & (j >= 0) & (j < w)
        return ok & free[jnp.clip(i, 0, h - 1), jnp.clip(j, 0, w - 1)]

    def value(i, j):
        ok = (i >= 0) & (i < h) & (j >= 0) & (j < w)
        return jnp.where(ok, lookup(jnp.clip(i, 0, h - 1), jnp.clip(j, 0, w - 1)), inf)

    esc = grid.escape

    def esc_value(i, j):
        ok = (i >= 0) & (i < h) & (j >= 0) & (j < w)
        return jnp.where(ok, esc[jnp.clip(i, 0, h - 1), jnp.clip(j, 0, w - 1)], inf)

    def best_move(val, i, j, corner_rule):
        best, bi, bj, bc = inf, i, j, jnp.zeros((), fdt)
        for di, dj in _NEIGHBOURS:
            ni, nj = i + di, j + dj
            diag = di != 0 and dj != 0
            cost = c * SQRT2 if diag else c
            cand = val(ni, nj) + cost
            if diag and corner_rule:
                cand = jnp.where(is_free(i + di, j) & is_free(i, j + dj), cand, inf)
            better = cand < best
            best = jnp.where(better, cand, best)
            bi, bj = jnp.where(better, ni, bi), jnp.where(better, nj, bj)
            bc = jnp.where(better, cost, bc)
        # A strict descent of the value itself (from an inf cell: any finite neighbour).
        return jnp.isfinite(best) & ((best - bc) < val(i, j)), bi, bj, bc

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
        si, sj, _ = cell_index(grid, pts)
        return jnp.all(free[si, sj]) & (length <= half * n_los)

    def step(k, carry):
        i, j, walked, stopped, si, sj, seen = carry
        ok, bi, bj, bc = best_move(value, i, j, True)
        if esc is not None:
            # Off the field (blocked or cut off) with no finite neighbour: head for free water.
            eok, ei, ej, ec = best_move(esc_value, i, j, False)
            use_e = ~ok & ~jnp.isfinite(value(i, j)) & eok
            ok = ok | use_e
            bi, bj, bc = (jnp.where(use_e, ei, bi), jnp.where(use_e, ej, bj),
                          jnp.where(use_e, ec, bc))
        active = ~stopped & (walked < look_ahead)
        move = active & ok
        stopped = stopped | (active & ~move)
        i, j = jnp.where(move, bi, i), jnp.where(move, bj, j)
        # String pulling: the steer cell is the farthest cell of the walk so far with every cell
        # up to it in sight (the first cell of the walk in any case).
        vis = clear(cell_center(grid, i, j))
        take = move & ((k == 0) | (seen & vis))
        seen = jnp.where(move, seen & vis, seen)
        si, sj = jnp.where(take, i, si), jnp.where(take, j, sj)
        return i, j, walked + jnp.where(move, bc, 0.0), stopped, si, sj, seen

    f = jnp.asarray(False)
    init = (i0, j0, jnp.zeros((), fdt), f, i0, j0, jnp.asarray(True))
    i, j, _, stopped, si, sj, _ = jax.lax.fori_loop(0, grid.max_steer_steps, step, init)
    reached = (stopped & (si == i) & (sj == j)) | (value(si, sj) == 0)
    return cell_center(grid, si, sj), reached


def steer_point(field: Array, grid: NavGrid, pos_xz: Array, look_ahead: Array) -> Array:
    """The point ``look_ahead`` m down ``field [H, W]``'s descent from ``pos_xz [2]`` (the centre
    of the cell the walk reaches; the goal cell's centre when it is nearer than that)."""
    point, _ = walk(lambda i, j: field[i, j], grid, pos_xz, look_ahead)
    return point


def nav_view(grid: NavGrid, route_fields_: Array, chase: ChaseFields | None, route_index,
             chase_index) -> NavView:
    """Bundle the shared fields and one boat's (or, batched, every boat's) indices."""
    h, w = grid.shape
    if chase is None:
        cf = jnp.full((1, h, w), jnp.inf, grid.cell.dtype)
        cg = jnp.zeros((1, 2), grid.cell.dtype)
    else:
        cf, cg = chase.fields, chase.goal
    return NavView(grid=grid, route_fields=route_fields_, chase_fields=cf, chase_goal=cg,
                   route_index=jnp.asarray(route_index, jnp.int32),
                   chase_index=jnp.asarray(chase_index, jnp.int32))


def nav_in_axes() -> NavView:
    """``in_axes`` for a :class:`NavView` under the boat vmap: shared arrays ``None``, indices 0."""
    return NavView(grid=None, route_fields=None, chase_fields=None, chase_goal=None,
                   route_index=0, chase_index=0)

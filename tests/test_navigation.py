"""Navigation (SPEC §9): occupancy grid, distance fields (vs a float64 Dijkstra written here) and
the steer point that goes around obstacles.

Tolerances: the relaxation and Dijkstra add the same edge costs in float64, in possibly different
orders, so they agree to 1e-9 m; ``inf`` cells must match exactly.
"""

from __future__ import annotations

import heapq
import math

import jax
import jax.numpy as jnp
import numpy as np

from wavejax import navigation as nv
from wavejax import shapes

SQ2 = math.sqrt(2.0)

# Jitted once per module: an eager call re-traces (and re-compiles) the loops every time.
_field = jax.jit(nv.distance_field)
_steer = jax.jit(nv.steer_point)
_walk = jax.jit(lambda f, g, p, la: nv.walk(lambda i, j: f[i, j], g, p, la))


def dijkstra(blocked, goal_ij, cell):
    """Shortest 8-neighbour paths with the no-corner-cutting rule; the goal cell is passable."""
    h, w = blocked.shape
    free = ~blocked
    passable = free.copy()
    passable[goal_ij] = True
    dist = np.full((h, w), np.inf)
    dist[goal_ij] = 0.0
    pq = [(0.0, goal_ij)]
    while pq:
        d, (i, j) = heapq.heappop(pq)
        if d > dist[i, j]:
            continue
        for di in (-1, 0, 1):
            for dj in (-1, 0, 1):
                if di == dj == 0:
                    continue
                ni, nj = i + di, j + dj
                if not (0 <= ni < h and 0 <= nj < w) or not passable[ni, nj]:
                    continue
                if di and dj:
                    if not (0 <= i + di < h and free[i + di, j]) or not (
                        0 <= j + dj < w and free[i, j + dj]
                    ):
                        continue
                    cost = cell * SQ2
                else:
                    cost = cell
                if d + cost < dist[ni, nj]:
                    dist[ni, nj] = d + cost
                    heapq.heappush(pq, (d + cost, (ni, nj)))
    return dist


def random_grid(rng, h, w, p, cell=1.5, origin=(-3.0, 2.0)):
    blocked = rng.random((h, w)) < p
    return nv.make_grid(blocked, origin, cell), blocked


def goal_of(grid, i, j):
    return np.asarray(grid.origin) + (np.array([j, i]) + 0.5) * float(grid.cell)


def test_distance_field_matches_dijkstra(x64, rng):
    for h, w, p in ((9, 13, 0.2), (16, 11, 0.35), (20, 20, 0.3), (7, 7, 0.0)):
        grid, blocked = random_grid(rng, h, w, p)
        goals_ij = [(int(rng.integers(h)), int(rng.integers(w))) for _ in range(4)]
        goals = jnp.asarray(np.stack([goal_of(grid, i, j) for i, j in goals_ij]))
        fields = np.asarray(jax.jit(nv.route_fields)(grid, goals))  # vmapped over goals
        for k, gij in enumerate(goals_ij):
            ref = dijkstra(blocked, gij, float(grid.cell))
            np.testing.assert_array_equal(np.isinf(fields[k]), np.isinf(ref))
            fin = np.isfinite(ref)
            np.testing.assert_allclose(fields[k][fin], ref[fin], rtol=0, atol=1e-9)
            assert fields[k][gij] == 0.0


def test_distance_field_float32_and_maze(rng):
    """A serpentine maze (long detours: many relaxation rounds), in float32."""
    h, w = 21, 21
    blocked = np.zeros((h, w), bool)
    for r in range(2, h - 1, 4):
        blocked[r, : w - 2] = True
    for r in range(4, h - 1, 4):
        blocked[r, 2:] = True
    grid = nv.make_grid(blocked, (0.0, 0.0), 2.0)
    f = np.asarray(_field(grid, jnp.asarray(goal_of(grid, 0, 0))))
    ref = dijkstra(blocked, (0, 0), 2.0)
    fin = np.isfinite(ref)
    np.testing.assert_array_equal(np.isfinite(f), fin)
    np.testing.assert_allclose(f[fin], ref[fin], rtol=2e-6)  # float32 sums of ~200 edges
    assert ref[fin].max() > 200.0


def test_build_grid_occupancy():
    obs = shapes.make_shapes(
        [
            {"shape": "sphere", "center": [5.0, 3.0, -4.0], "radius": 3.0},
            {
                "shape": "box",
                "center": [-8.0, 0.0, 6.0],
                "half_extents": [2.0, 1.0, 4.0],
                "rotation": [math.cos(0.3), 0.0, math.sin(0.3), 0.0],
            },
        ]
    )
    g = nv.build_grid(obs, (-20.0, -15.0, 20.0, 16.0), 1.0, inflate=1.5)
    assert g.shape == (31, 40)
    xs = -20.0 + np.arange(40) + 0.5
    zs = -15.0 + np.arange(31) + 0.5
    X, Z = np.meshgrid(xs, zs)
    ds = np.hypot(X - 5.0, Z + 4.0) - 3.0
    # Box of yaw 0.6 rad: local coordinates of the centre offsets.
    yaw = 0.6
    rx, rz = X + 8.0, Z - 6.0
    lx = math.cos(yaw) * rx - math.sin(yaw) * rz
    lz = math.sin(yaw) * rx + math.cos(yaw) * rz
    qx, qz = np.abs(lx) - 2.0, np.abs(lz) - 4.0
    db = np.hypot(np.maximum(qx, 0), np.maximum(qz, 0)) + np.minimum(np.maximum(qx, qz), 0)
    ref = np.minimum(ds, db) <= 1.5
    np.testing.assert_array_equal(np.asarray(g.blocked), ref)
    i, j, inside = nv.cell_index(g, jnp.asarray([5.2, -3.9]))
    assert (int(i), int(j), bool(inside)) == (11, 25, True)
    assert np.asarray(g.blocked)[11, 25]
    np.testing.assert_allclose(np.asarray(nv.cell_center(g, i, j)), [5.5, -3.5])
    assert not bool(nv.cell_index(g, jnp.asarray([25.0, 0.0]))[2])


def _wall_grid():
    # A wall along z at x = 0 from z = -12 to 12; the straight line (-15,0)->(15,0) crosses it.
    obs = shapes.make_shapes(
        [{"shape": "box", "center": [0.0, 0.0, 0.0], "half_extents": [1.0, 1.0, 12.0]}]
    )
    # 1 m cells: 64 sight samples (32 m) so that the wall's far corner is in sight range.
    return obs, nv.build_grid(obs, (-30.0, -30.0, 30.0, 30.0), 1.0, inflate=2.0, los_samples=64)


def test_steer_point_goes_around_obstacle():
    obs, grid = _wall_grid()
    start, goal = jnp.asarray([-15.0, 0.0]), jnp.asarray([15.0, 0.0])
    field = _field(grid, goal)

    def follow(g):
        @jax.jit
        def run(pos):
            def step(p, _):
                sp = nv.steer_point(field, grid, p, 20.0, g)
                return p + 1.0 * (sp - p) / jnp.maximum(jnp.linalg.norm(sp - p), 1.0), p

            return jax.lax.scan(step, pos, None, length=70)

        return run(start)

    for g in (goal, None):  # with the goal: ties toward it and a goal in sight is steered at
        end, path = follow(g)
        path = np.asarray(path)
        sd = np.asarray(shapes.signed_distance_xz(obs, jnp.asarray(path)))
        assert sd.min() > 1.5  # stays out of the 2 m margin but for the cell rounding
        assert np.linalg.norm(np.asarray(end) - np.asarray(goal)) < 1.0
        assert np.abs(path[:, 1]).max() > 12.0  # it went around an end of the wall
        arrive = np.argmax(np.linalg.norm(path - np.asarray(goal), axis=1) < 1.0)
        assert 0 < arrive < 52  # 1 m a step: about the shortest way round (~47 m)
    # The first steer point is off the straight line, in sight, about the wall's corner.
    sp0 = np.asarray(jax.jit(nv.steer_point)(field, grid, start, 20.0, goal))
    assert abs(sp0[1]) > 12.0 and np.linalg.norm(sp0 - np.asarray(start)) <= 20.0 + SQ2
    seg = np.asarray(start) + np.linspace(0, 1, 50)[:, None] * (sp0 - np.asarray(start))
    assert float(shapes.signed_distance_xz(obs, jnp.asarray(seg)).min()) > 1.5


def test_steer_point_open_water_and_goal():
    grid = nv.make_grid(np.zeros((40, 40), bool), (-20.0, -20.0), 1.0, los_samples=64)
    goal = jnp.asarray([15.5, 15.5])
    field = _field(grid, goal)
    sp = np.asarray(_steer(field, grid, jnp.asarray([-10.5, -10.5]), 5.0))
    d = sp - np.array([-10.5, -10.5])
    assert np.isclose(np.linalg.norm(d), 4 * SQ2)  # four diagonal cells, the first past 5 m
    # With the goal: in sight (within los_samples half cells) it is the steer point itself;
    # beyond the sight range (32 m here, 8 m with 16 samples) it is not.
    g = jax.jit(nv.steer_point)
    np.testing.assert_allclose(
        np.asarray(g(field, grid, jnp.asarray([0.0, 1.0]), 5.0, goal)), np.asarray(goal)
    )
    short = nv.make_grid(np.zeros((40, 40), bool), (-20.0, -20.0), 1.0, los_samples=16)
    sp = np.asarray(g(field, short, jnp.asarray([0.0, 1.0]), 5.0, goal))
    assert np.linalg.norm(sp - np.asarray(goal)) > 10.0
    # Far (out of sight range), open water: a Bresenham walk along the line to the goal.
    far = jnp.asarray([-19.5, 15.5])
    sp = np.asarray(g(field, grid, far, 12.0, goal))
    assert abs(sp[1] - 15.5) < 0.6 and 11.0 <= sp[0] - (-19.5) <= 12.5
    # Near the goal the walk stops in the goal's cell.
    point, stopped = _walk(field, grid, jnp.asarray([14.2, 13.9]), 10.0)
    assert bool(stopped)
    np.testing.assert_allclose(np.asarray(point), [15.5, 15.5])
    # Unreachable (walled-in) start: stopped at once, stays put.
    blocked = np.zeros((40, 40), bool)
    blocked[5:10, 5] = blocked[5:10, 9] = blocked[5, 5:10] = blocked[9, 5:10] = True
    g2 = nv.make_grid(blocked, (-20.0, -20.0), 1.0, los_samples=64)
    f2 = _field(g2, goal)
    assert np.isinf(np.asarray(f2)[7, 7])
    point, stopped = _walk(f2, g2, jnp.asarray([-12.5, -12.5]), 10.0)
    assert bool(stopped)
    np.testing.assert_allclose(np.asarray(point), [-12.5, -12.5])


def test_walk_vmaps_over_fleet_with_shared_fields():
    obs, grid = _wall_grid()
    goals = jnp.asarray([[15.0, 0.0], [-15.0, 20.0], [0.0, -25.0]])
    fields = nv.route_fields(grid, goals)  # [3, H, W]
    rng = np.random.default_rng(3)
    pos = jnp.asarray(rng.uniform(-25, 25, (16, 2)))
    idx = jnp.asarray(rng.integers(0, 3, 16), jnp.int32)

    def one(p, k):
        return nv.walk(lambda i, j: fields[k, i, j], grid, p, 7.0)[0]

    batched = np.asarray(jax.jit(jax.vmap(one))(pos, idx))
    for n in range(16):
        ref = np.asarray(_steer(fields[int(idx[n])], grid, pos[n], 7.0))
        np.testing.assert_allclose(batched[n], ref)


def test_chase_fields_refresh_every_interval():
    grid = nv.make_grid(np.zeros((12, 12), bool), (0.0, 0.0), 1.0)
    targets = lambda k: jnp.asarray([[0.5 + 0.1 * k, 3.5], [8.5, 0.5 + 0.05 * k]])  # noqa: E731
    dt, interval = 0.02, 0.1
    cf = nv.init_chase_fields(grid, targets(0), interval)
    upd = jax.jit(nv.update_chase_fields)
    refreshed = []
    for k in range(1, 26):
        old = np.asarray(cf.goal)
        cf = upd(grid, cf, targets(k), interval, dt)
        if not np.array_equal(np.asarray(cf.goal), old):
            refreshed.append(k)
            np.testing.assert_allclose(np.asarray(cf.goal), np.asarray(targets(k)))
            for t in range(2):
                np.testing.assert_allclose(
                    np.asarray(cf.fields[t]), np.asarray(_field(grid, cf.goal[t]))
                )
    assert refreshed == [5, 10, 15, 20, 25]

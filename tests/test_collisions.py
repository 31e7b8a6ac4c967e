"""Overlap depenetration (SPEC §7): exact minimum separation vectors, resolution, bounce, mass
sharing, the scalable broad phase against all-pairs, overflow reporting.

The independent reference for every MSV is the Minkowski difference computed by Qhull
(``scipy.spatial.ConvexHull``): for a box A against a convex polytope B (a box, a point, a
segment) ``M = A − B`` is the hull of the vertex differences; the shapes overlap iff the origin
is inside M (plus the radius for spheres and capsules), the penetration depth is the distance
from the origin to M's nearest facet, and the distance of separated shapes is the distance from
the origin to M's boundary triangles. None of this uses wavejax's separating axes.
"""

import functools
import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial import ConvexHull, cKDTree

from wavejax import applier as A
from wavejax import collisions as C
from wavejax import math as wm
from wavejax import shapes as S
from wavejax import struct
from wavejax.body import BodyState
from wavejax.hull import HullParams

SKIN = 0.01
CORNERS = np.array(list(itertools.product([-1.0, 1.0], repeat=3)))

# ----------------------------------------------------------------------------- NumPy reference


def np_mat(q):
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def box_vertices(c, h, q):
    return c + (CORNERS * h) @ np_mat(q).T


def _point_segment_dist(a, b):
    ab = b - a
    t = np.clip(-np.sum(a * ab, -1) / np.maximum(np.sum(ab * ab, -1), 1e-300), 0.0, 1.0)
    return np.linalg.norm(a + t[:, None] * ab, axis=-1)


def _origin_triangle_dist(tri):
    """Distance from the origin to each triangle ``tri [T, 3, 3]``."""
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    n = np.cross(b - a, c - a)
    nn = np.sum(n * n, -1)
    p = -np.sum(a * n, -1)[:, None] * n / nn[:, None]  # projection of the origin on the plane
    # barycentric test of p
    inside = np.ones(len(tri), bool)
    for u, v in ((a, b), (b, c), (c, a)):
        inside &= np.sum(np.cross(v - u, p - u) * n, -1) >= 0.0
    d_plane = np.linalg.norm(p, axis=-1)
    d_edge = np.minimum(
        np.minimum(_point_segment_dist(a, b), _point_segment_dist(b, c)), _point_segment_dist(c, a)
    )
    return np.where(inside, d_plane, d_edge)


def minkowski(points):
    """``(inside, depth, normal, distance)`` of the origin against the hull of ``points``: depth
    and outward normal of the nearest facet when inside, the distance to the boundary when not."""
    hull = ConvexHull(points)
    off = hull.equations[:, 3]
    inside = bool(np.all(off < 0.0))
    k = int(np.argmin(-off))
    dist = float(_origin_triangle_dist(points[hull.simplices]).min())
    return inside, float(-off[k]), hull.equations[k, :3], dist


def ref_box_box(ca, ha, qa, cb, hb, qb):
    """Penetration depth (> 0) or −distance of two boxes, by the Minkowski difference."""
    va, vb = box_vertices(ca, ha, qa), box_vertices(cb, hb, qb)
    inside, depth, _, dist = minkowski((va[:, None, :] - vb[None, :, :]).reshape(-1, 3))
    return depth if inside else -dist


def ref_box_capsule(c, h, q, a, b, r):
    """Penetration depth (> 0) or −distance of a box and a capsule (a sphere when a = b)."""
    va = box_vertices(c, h, q)
    seg = np.stack([a, b]) if np.linalg.norm(b - a) > 0 else a[None, :]
    pts = (va[:, None, :] - seg[None, :, :]).reshape(-1, 3)
    inside, depth, _, dist = minkowski(pts)
    return (depth + r) if inside else (r - dist)


def random_quat(rng):
    q = rng.normal(size=4)
    return q / np.linalg.norm(q)


def random_dir(rng):
    d = rng.normal(size=3)
    return d / np.linalg.norm(d)


# ----------------------------------------------------------------------------- helpers


def stack(trees):
    return jax.tree_util.tree_map(lambda *x: jnp.stack(x), *trees)


def boats(pos, rot, vel=None):
    n = len(pos)
    return struct.to_arrays(
        BodyState(
            position=np.asarray(pos, float),
            rotation=np.asarray(rot, float),
            velocity=np.zeros((n, 3)) if vel is None else np.asarray(vel, float),
            angular_velocity=np.zeros((n, 3)),
        )
    )


GRID = C.BroadPhaseConfig(cell_size=10.0, cell_capacity=8, max_neighbors=8)
resolve_jit = jax.jit(C.resolve, static_argnums=6)
bp_grid = jax.jit(C.broad_phase_grid, static_argnums=2)
bp_all = jax.jit(C.broad_phase_all_pairs, static_argnums=2)


def params64(iters=4, e=0.5, mu=0.1):
    return struct.to_arrays(
        C.CollisionParams(
            skin_width=SKIN, bounciness=e, friction=mu, max_collision_iterations=iters
        )
    )


# ----------------------------------------------------------------------------- one scene
# Every pair type in one fleet, one resolve call (one compilation): each case gets its own
# region 100 m from the others, so the cases do not interact.


def _scene(rng):
    cases = []  # (kind, boat indices, data)
    pos, rot, half, mass, vel = [], [], [], [], []
    items = []

    def boat(c, q, h, m=1000.0, v=(0.0, 0.0, 0.0)):
        pos.append(c), rot.append(q), half.append(h), mass.append(m), vel.append(v)
        return len(pos) - 1

    region = 0

    def origin():
        nonlocal region
        region += 1
        return np.array([100.0 * region, 0.0, 0.0])

    for _ in range(100):  # box vs sphere
        o = origin()
        h, q, c = rng.uniform(0.3, 2.0, 3), random_quat(rng), o + rng.uniform(-0.5, 0.5, 3)
        r = rng.uniform(0.2, 1.5)
        sc = c + random_dir(rng) * rng.uniform(0.0, np.linalg.norm(h) + r)
        items.append({"shape": "sphere", "center": sc, "radius": r})
        cases.append(("sphere", boat(c, q, h), (sc, sc, r)))
    for _ in range(60):  # box vs oriented box
        o = origin()
        ha, hb, qa, qb = (
            rng.uniform(0.3, 2.0, 3),
            rng.uniform(0.3, 2.0, 3),
            random_quat(rng),
            random_quat(rng),
        )
        cb = o + random_dir(rng) * rng.uniform(0.0, np.linalg.norm(ha) + np.linalg.norm(hb))
        items.append({"shape": "box", "center": cb, "half_extents": hb, "rotation": qb})
        cases.append(("box", boat(o, qa, ha), (cb, hb, qb)))
    for k in range(100):  # box vs capsule
        o = origin()
        h, q, c = rng.uniform(0.3, 2.0, 3), random_quat(rng), o + rng.uniform(-0.5, 0.5, 3)
        r = rng.uniform(0.1, 1.0)
        a = c + random_dir(rng) * rng.uniform(0.0, np.linalg.norm(h) + r + 0.5)
        b = a + random_dir(rng) * (0.0 if k % 15 == 0 else rng.uniform(0.1, 4.0))
        if k % 10 == 1:  # along a box edge (degenerate cross products)
            b = a + np_mat(q)[:, 1] * rng.uniform(0.5, 3.0)
        items.append({"shape": "capsule", "a": a, "b": b, "radius": r})
        cases.append(("capsule", boat(c, q, h), (a, b, r)))
    for _ in range(60):  # boat vs boat, random orientations and masses
        o = origin()
        ha, hb, qa, qb = (
            rng.uniform(0.3, 2.0, 3),
            rng.uniform(0.3, 2.0, 3),
            random_quat(rng),
            random_quat(rng),
        )
        cb = o + random_dir(rng) * rng.uniform(0.0, 0.8 * (np.linalg.norm(ha) + np.linalg.norm(hb)))
        ia = boat(o, qa, ha, rng.uniform(100.0, 5000.0))
        ib = boat(cb, qb, hb, rng.uniform(100.0, 5000.0))
        cases.append(("boats", (ia, ib), None))
    # the crafted pair: overlapping 0.2 m along x, masses 1000 and 3000, closing at 3 m/s
    o = origin()
    ia = boat(o, [1.0, 0, 0, 0], [1.0, 0.5, 2.0], 1000.0, (2.0, 0.0, 0.5))
    ib = boat(o + [1.8, 0, 0], [1.0, 0, 0, 0], [1.0, 0.5, 2.0], 3000.0, (-1.0, 0.0, 0.0))
    cases.append(("crafted", (ia, ib), None))
    # moving apart already: pushed out, velocity untouched
    o = origin()
    ia = boat(o, [1.0, 0, 0, 0], [1.0, 0.5, 2.0], 1.0, (-1.0, 0.0, 0.0))
    ib = boat(o + [1.8, 0, 0], [1.0, 0, 0, 0], [1.0, 0.5, 2.0], 1.0, (1.0, 0.0, 0.0))
    cases.append(("apart", (ia, ib), None))
    return (
        cases,
        items,
        (np.array(pos), np.array(rot), np.array(half), np.array(mass), np.array(vel, float)),
    )


@pytest.fixture(scope="module")
def scene():
    with jax.enable_x64(True):
        rng = np.random.default_rng(7)
        cases, items, (pos, rot, half, mass, vel) = _scene(rng)
        obs = S.make_shapes(items)
        b = boats(pos, rot, vel)
        out, st = resolve_jit(
            b, jnp.asarray(half), jnp.asarray(mass), jnp.zeros_like(half), obs, params64(), GRID
        )
        return dict(
            cases=cases,
            pos=pos,
            rot=rot,
            half=half,
            mass=mass,
            vel=vel,
            out_pos=np.asarray(out.position),
            out_vel=np.asarray(out.velocity),
            stats=jax.tree_util.tree_map(int, st),
        )


@functools.lru_cache(maxsize=None)
def kernel(name):
    return jax.jit(jax.vmap(getattr(C, name)))


# ----------------------------------------------------------------------------- MSV exactness


def _check_exact(kind, fn, ref_fn, scene):
    """Exact depth (overlapping: penetration; apart: −distance), and the resolved position."""
    cs = [c for c in scene["cases"] if c[0] == kind]
    idx = np.array([c[1] for c in cs])
    data = [np.stack(x) for x in zip(*[c[2] for c in cs], strict=True)]
    p, q, h = scene["pos"][idx], scene["rot"][idx], scene["half"][idx]
    n, d = fn(p, h, q, *data)
    d = np.asarray(d)
    ref = np.array([ref_fn(p[i], h[i], q[i], *(x[i] for x in data)) for i in range(len(idx))])
    return idx, data, p, q, h, np.asarray(n), d, ref


@pytest.mark.parametrize("kind", ["sphere", "capsule"])
def test_box_sphere_and_capsule_msv_exact_and_resolved(x64, scene, kind):
    fn = kernel("box_sphere") if kind == "sphere" else kernel("box_capsule")
    if kind == "sphere":

        def call(p, h, q, a, b, r):
            return fn(
                jnp.asarray(p), jnp.asarray(h), jnp.asarray(q), jnp.asarray(a), jnp.asarray(r)
            )
    else:

        def call(p, h, q, a, b, r):
            return fn(*(jnp.asarray(x) for x in (p, h, q, a, b, r)))

    idx, (a, b, r), p, q, h, n, d, ref = _check_exact(kind, call, ref_box_capsule, scene)
    hit = ref > 0
    assert hit.sum() > 50 and (~hit).sum() > 10
    # exact, overlapping or not (−distance when apart); float64 rounding only
    np.testing.assert_allclose(d, ref, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(n, axis=-1), 1.0, atol=1e-12)
    # resolved: overlapping (or nearer than the skin) → exactly skin apart; else untouched
    out = scene["out_pos"][idx]
    for i in range(len(idx)):
        after = ref_box_capsule(out[i], h[i], q[i], a[i], b[i], r[i])
        if ref[i] > -SKIN:
            assert after == pytest.approx(-SKIN, abs=1e-9)
        else:
            np.testing.assert_array_equal(out[i], p[i])


def test_box_box_msv_exact_many_orientations(x64, scene):
    fn = kernel("box_box")

    def call(p, h, q, cb, hb, qb):
        return fn(*(jnp.asarray(x) for x in (p, h, q, cb, hb, qb)))

    idx, (cb, hb, qb), p, q, h, n, d, ref = _check_exact("box", call, ref_box_box, scene)
    hit = ref > 0
    assert hit.sum() > 30 and (~hit).sum() > 5
    np.testing.assert_allclose(d[hit], ref[hit], atol=1e-9)  # the exact penetration depth
    # apart: SAT's value is a lower bound of the distance (never claims an overlap)
    assert np.all(d[~hit] <= 0.0) and np.all(d[~hit] >= ref[~hit] - 1e-9)
    np.testing.assert_allclose(np.linalg.norm(n, axis=-1), 1.0, atol=1e-12)
    out = scene["out_pos"][idx]
    for i in range(len(idx)):
        after = ref_box_box(out[i], h[i], q[i], cb[i], hb[i], qb[i])
        if hit[i]:
            assert after == pytest.approx(-SKIN, abs=1e-9)  # moved out, exactly skin apart
        else:
            assert after <= -SKIN + 1e-9 or after == pytest.approx(ref[i])
            if ref[i] < -2 * SKIN:
                np.testing.assert_array_equal(out[i], p[i])


def test_box_box_random_pairs_more(x64, rng):
    """More orientations through the kernel alone (cheap): 300 random pairs."""
    cases = []
    for _ in range(300):
        ha, hb = rng.uniform(0.3, 2.0, 3), rng.uniform(0.3, 2.0, 3)
        qa, qb = random_quat(rng), random_quat(rng)
        cb = random_dir(rng) * rng.uniform(0.0, 0.9 * (np.linalg.norm(ha) + np.linalg.norm(hb)))
        cases.append((np.zeros(3), ha, qa, cb, hb, qb))
    arrs = [jnp.asarray(np.stack(x)) for x in zip(*cases, strict=True)]
    n, d = kernel("box_box")(*arrs)
    n, d = np.asarray(n), np.asarray(d)
    ref = np.array([ref_box_box(*c) for c in cases])
    hit = ref > 0
    assert hit.sum() > 150
    np.testing.assert_allclose(d[hit], ref[hit], atol=1e-9)
    for i in np.flatnonzero(hit)[:100]:
        ca, ha, qa, cb, hb, qb = cases[i]
        after = ref_box_box(ca + (d[i] + SKIN) * n[i], ha, qa, cb, hb, qb)
        assert after == pytest.approx(-SKIN, abs=1e-9)


def test_boat_boat_pairs_resolved_random_orientations(x64, scene):
    out, half, rot, pos, mass = (scene[k] for k in ("out_pos", "half", "rot", "pos", "mass"))
    hits = 0
    for kind, pair, _ in scene["cases"]:
        if kind != "boats":
            continue
        ia, ib = pair
        before = ref_box_box(pos[ia], half[ia], rot[ia], pos[ib], half[ib], rot[ib])
        after = ref_box_box(out[ia], half[ia], rot[ia], out[ib], half[ib], rot[ib])
        if before > 0:
            hits += 1
            assert after == pytest.approx(-SKIN, abs=1e-9)
            da, db = out[ia] - pos[ia], out[ib] - pos[ib]
            # pushes opposite, shared by the mass ratio: m_a Δa = −m_b Δb
            np.testing.assert_allclose(mass[ia] * da, -mass[ib] * db, atol=1e-9)
        elif before < -2 * SKIN:
            np.testing.assert_array_equal(out[[ia, ib]], pos[[ia, ib]])
    assert hits > 30


def test_boat_boat_mass_ratio_bounce_friction(x64, scene):
    ((ia, ib),) = [c[1] for c in scene["cases"] if c[0] == "crafted"]
    p, v, p0 = scene["out_pos"], scene["out_vel"], scene["pos"]
    push = 0.2 + SKIN
    np.testing.assert_allclose(p[ia] - p0[ia], [-0.75 * push, 0, 0], atol=1e-12)
    np.testing.assert_allclose(p[ib] - p0[ib], [0.25 * push, 0, 0], atol=1e-12)
    # relative normal velocity: −e × before (3 m/s closing); momentum kept
    np.testing.assert_allclose(v[ia, 0] - v[ib, 0], -0.5 * 3.0, atol=1e-12)
    np.testing.assert_allclose(
        1000 * v[ia] + 3000 * v[ib], [1000 * 2.0 - 3000.0, 0.0, 500.0], atol=1e-9
    )
    # friction: the relative tangential velocity (0.5 m/s) drops by μ (1 + e) 3 = 0.45 m/s
    np.testing.assert_allclose(v[ia, 2] - v[ib, 2], 0.5 - 0.45, atol=1e-12)
    ((ja, jb),) = [c[1] for c in scene["cases"] if c[0] == "apart"]
    np.testing.assert_array_equal(v[[ja, jb]], scene["vel"][[ja, jb]])  # separating: untouched
    assert scene["stats"].overflow == 0 and scene["stats"].oversize == 0


def test_contact_count(x64, scene):
    """The first pass's contacts: every overlap of the scene, or nearer than the skin (pairs
    once)."""
    pos, half, rot = scene["pos"], scene["half"], scene["rot"]
    expect = 0
    boxes = []  # (i, j or None, data)
    for kind, i, data in scene["cases"]:
        if kind in ("sphere", "capsule"):
            a, b, r = data
            expect += ref_box_capsule(pos[i], half[i], rot[i], a, b, r) > -SKIN
        elif kind == "box":
            boxes.append((pos[i], half[i], rot[i]) + tuple(data))
        else:
            ia, ib = i
            boxes.append((pos[ia], half[ia], rot[ia], pos[ib], half[ib], rot[ib]))
    _, d = kernel("box_box")(*(jnp.asarray(np.stack(x)) for x in zip(*boxes, strict=True)))
    expect += int(np.sum(np.asarray(d) > -SKIN))
    assert scene["stats"].contacts == expect


def test_segment_box_closest_exact(x64, rng):
    """The closed-form segment–box distance against dense sampling of the segment."""
    h = rng.uniform(0.3, 2.0, (50, 3))
    a = rng.uniform(-4, 4, (50, 3))
    b = rng.uniform(-4, 4, (50, 3))
    _, d2 = kernel("segment_box_closest")(jnp.asarray(a), jnp.asarray(b), jnp.asarray(h))
    ts = np.linspace(0, 1, 100001)
    for i in range(50):
        p = a[i] + ts[:, None] * (b[i] - a[i])
        e = p - np.clip(p, -h[i], h[i])
        dd = np.sum(e * e, -1)
        assert float(d2[i]) <= dd.min() + 1e-12  # never worse than the best sample
        assert float(d2[i]) >= dd.min() - 1e-5  # and the samples come within their spacing


def test_float32_geometry_close_to_float64(rng):
    """The kernels in float32 (the default) agree with the exact depth to float32 precision."""
    cases = []
    for _ in range(100):
        ha, hb = rng.uniform(0.3, 2.0, 3), rng.uniform(0.3, 2.0, 3)
        qa, qb = random_quat(rng), random_quat(rng)
        cb = random_dir(rng) * rng.uniform(0.0, np.linalg.norm(ha) + np.linalg.norm(hb))
        cases.append((np.zeros(3), ha, qa, cb, hb, qb))
    arrs = [np.stack(x) for x in zip(*cases, strict=True)]
    _, d = jax.vmap(C.box_box)(*(jnp.asarray(x, jnp.float32) for x in arrs))
    ref = np.array([ref_box_box(*c) for c in cases])
    hit = ref > 0
    # float32: ~1e-7 relative on coordinates of a few metres
    np.testing.assert_allclose(np.asarray(d, np.float64)[hit], ref[hit], atol=2e-5)


# ----------------------------------------------------------------------------- wall

WALL_YAW = 0.35
WALL_NORMAL = -np.array([np.sin(WALL_YAW), 0.0, np.cos(WALL_YAW)])  # its face toward the boat
WALL_CENTER = -WALL_NORMAL * 12.0
WALL_FACE = WALL_CENTER + WALL_NORMAL * 0.5
WALL_STEPS = 500


def wall_obstacle():
    qw = np.asarray(wm.quat_from_yaw(jnp.asarray(WALL_YAW)), np.float64)
    return S.make_shapes(
        [{"shape": "box", "center": WALL_CENTER, "half_extents": [30.0, 5.0, 0.5], "rotation": qw}]
    )


@jax.jit
def wall_rollout(b, force, cp, obs):
    """Integrate (no damping) and resolve against the wall, ``WALL_STEPS`` steps."""
    hull = struct.to_arrays(HullParams())
    ap = struct.to_arrays(A.ApplierParams(damping_epsilon=0.0))
    half = hull.size[None] / 2

    def f(b, _):
        b = jax.vmap(A.integrate, (None, None, 0, None, None, None))(
            hull, ap, b, force, jnp.zeros(3), 0.02
        )
        b, st = C.resolve(b, half, hull.mass[None], jnp.zeros((1, 3)), obs, cp, GRID)
        return b, (b, st.contacts)

    return jax.lax.scan(f, b, None, length=WALL_STEPS)[1]


def wall_gaps(traj):
    half = np.asarray(HullParams().size) / 2
    return np.array(
        [
            float(
                np.min(
                    (
                        box_vertices(
                            np.asarray(traj.position[k, 0]), half, np.asarray(traj.rotation[k, 0])
                        )
                        - WALL_FACE
                    )
                    @ WALL_NORMAL
                )
            )
            for k in range(traj.position.shape[0])
        ]
    )


@pytest.mark.parametrize("mu", [0.0, 0.1])
def test_boat_into_wall_bounces(x64, mu):
    vin = -4.0 * WALL_NORMAL + 1.5 * np.cross(WALL_NORMAL, [0.0, 1.0, 0.0])  # in + sliding
    b0 = boats([[0.0, 0.0, 0.0]], [[1.0, 0, 0, 0]], [vin])
    traj, contacts = wall_rollout(b0, jnp.zeros(3), params64(mu=mu), wall_obstacle())
    contacts = np.asarray(contacts)
    gaps = wall_gaps(traj)
    assert gaps.min() >= SKIN - 1e-9  # never inside the wall, nor nearer than the skin
    (k,) = np.flatnonzero(contacts)  # exactly one contact, then it moves away
    v0 = np.asarray(traj.velocity[k - 1, 0])  # no force, no damping: the velocity it hit with
    v1 = np.asarray(traj.velocity[k, 0])
    vn0, vn1 = v0 @ WALL_NORMAL, v1 @ WALL_NORMAL
    assert vn0 < -3.9
    assert vn1 == pytest.approx(-0.5 * vn0, abs=1e-12)  # −bounciness × before
    vt0, vt1 = v0 - vn0 * WALL_NORMAL, v1 - vn1 * WALL_NORMAL
    drop = min(mu * 1.5 * abs(vn0), np.linalg.norm(vt0))  # Coulomb: ≤ μ × normal change
    assert np.linalg.norm(vt1) == pytest.approx(np.linalg.norm(vt0) - drop, abs=1e-12)
    np.testing.assert_allclose(np.cross(vt0, vt1), 0.0, atol=1e-12)  # friction opposes sliding
    assert gaps[k] == pytest.approx(SKIN, abs=1e-9)  # stopped at the wall, skin away
    assert gaps[-1] > 5.0  # and gone


def test_boat_driven_into_wall_stops_at_it(x64):
    """A constant push of 3 m/s² into the wall: one bounce of decaying height after another,
    then at rest against the wall (skin away, moving less than a step's acceleration)."""
    m = float(HullParams().mass)
    force = jnp.asarray(-WALL_NORMAL * m * 3.0)
    traj, contacts = wall_rollout(
        boats([[0.0, 0.0, 0.0]], [[1.0, 0, 0, 0]]), force, params64(), wall_obstacle()
    )
    gaps = wall_gaps(traj)
    vn = np.asarray(traj.velocity[:, 0]) @ WALL_NORMAL
    assert gaps.min() >= SKIN - 1e-9
    assert int(np.sum(contacts)) > 10
    a_dt = 3.0 * 0.02
    np.testing.assert_allclose(gaps[-100:], SKIN, atol=1e-9)
    assert np.abs(vn[-100:]).max() <= a_dt


# ----------------------------------------------------------------------------- broad phase


def random_fleet(rng, n, side, inactive=0.0):
    pos = np.c_[rng.uniform(0, side, n), rng.normal(0, 0.4, n), rng.uniform(0, side, n)]
    pos[: n // 200] += np.array([-3.0e5, 0.0, 2.0e5])  # some far away (clipped cells)
    half = np.c_[rng.uniform(0.4, 1.2, n), rng.uniform(0.3, 0.6, n), rng.uniform(1.0, 2.8, n)]
    active = rng.uniform(size=n) >= inactive
    return pos, half, active


def test_grid_broad_phase_equals_all_pairs_10000(rng):
    n = 10_000
    pos, half, active = random_fleet(rng, n, 500.0, inactive=0.1)
    r = np.linalg.norm(half, axis=-1)
    c = jnp.asarray(pos, jnp.float32)
    rj = jnp.asarray(r, jnp.float32)
    act = jnp.asarray(active)
    g = C.BroadPhaseConfig(cell_size=6.5, cell_capacity=12, max_neighbors=16)
    grid = bp_grid(c, rj, g, act)
    ref = bp_all(c, rj, g, act)
    assert int(grid[1]) == 0 and int(ref[1]) == 0 and int(grid[2]) == 0
    np.testing.assert_array_equal(np.asarray(grid[0]), np.asarray(ref[0]))
    nb = np.asarray(grid[0])
    rows, cols = np.nonzero(nb < n)
    found = set(zip(rows.tolist(), nb[rows, cols].tolist(), strict=True))
    assert all((j, i) in found for (i, j) in found)  # symmetric
    assert len(found) // 2 > 3000
    # the reference itself against a k-d tree in float64 (pairs within float32 rounding of the
    # touching distance may go either way)
    tree = cKDTree(pos)
    cand = tree.query_pairs(2 * r.max(), output_type="ndarray")
    d = np.linalg.norm(pos[cand[:, 0]] - pos[cand[:, 1]], axis=-1)
    rr = r[cand[:, 0]] + r[cand[:, 1]]
    both = active[cand[:, 0]] & active[cand[:, 1]]
    sure = cand[both & (d < rr - 1e-4)]
    maybe = {tuple(x) for x in cand[both & (d <= rr + 1e-4)].tolist()}
    assert all((i, j) in found for i, j in sure.tolist())
    assert all((min(i, j), max(i, j)) in maybe for i, j in found)


def cluster(n_boats=10):
    """``n_boats`` unit-cube boats inside one 10 m cell, all mutually touching."""
    rng = np.random.default_rng(1)
    pos = np.c_[rng.uniform(2.0, 3.0, n_boats), np.zeros(n_boats), rng.uniform(2.0, 3.0, n_boats)]
    return jnp.asarray(pos, jnp.float32), jnp.full((n_boats,), np.sqrt(3) * 0.5, jnp.float32)


def test_overflow_counted_exactly():
    c, r = cluster(10)
    g = C.BroadPhaseConfig(cell_size=10.0, cell_capacity=4, max_neighbors=16)
    nbr, over, osz = bp_grid(c, r, g)
    assert int(over) == 10 * (10 - 4)  # each boat could read only 4 of the 10 in its cell
    assert int(osz) == 0
    g = C.BroadPhaseConfig(cell_size=10.0, cell_capacity=16, max_neighbors=3)
    nbr, over, _ = bp_grid(c, r, g)
    assert int(over) == 10 * (9 - 3)  # 9 touching neighbours, 3 kept
    np.testing.assert_array_equal(np.asarray(nbr[0]), [1, 2, 3])  # the lowest indices
    _, over_ref, _ = bp_all(c, r, g)
    assert int(over_ref) == 60
    g = C.BroadPhaseConfig(cell_size=10.0, cell_capacity=16, max_neighbors=9)
    assert int(bp_grid(c, r, g)[1]) == 0


# ----------------------------------------------------------------------------- fleet


@jax.jit
def fleet_max_depth(pos, rot, half, obstacles):
    """Deepest remaining overlap (all pairs and the sphere, by the exact kernels)."""
    n = pos.shape[0]
    f = jax.vmap(jax.vmap(C.box_box, (None, None, None, 0, 0, 0)), (0, 0, 0, None, None, None))
    _, d = f(pos, half, rot, pos, half, rot)
    d = jnp.where(jnp.eye(n, dtype=bool), -jnp.inf, d)
    ds = jax.vmap(jax.vmap(C.box_sphere, (None, None, None, 0, 0)), (0, 0, 0, None, None))(
        pos, half, rot, obstacles.sphere_center, obstacles.sphere_radius
    )[1]
    ds = jnp.where(obstacles.sphere_mask[None], ds, -jnp.inf)
    return jnp.maximum(d.max(), ds.max())


def test_fleet_resolves_and_grid_matches_all_pairs(rng):
    """A crowded fleet (120 boats on 45 m × 45 m around a rock, 72 contacts): 40 Jacobi passes
    clear every overlap (about 20 are needed here: a jam converges slowly); the grid and
    all-pairs broad phases give bitwise the same result; without the rock the fleet's momentum
    is kept."""
    n = 120
    pos = np.c_[rng.uniform(0, 45, n), rng.normal(0, 0.2, n), rng.uniform(0, 45, n)]
    rot = np.stack([np.asarray(wm.quat_from_yaw(jnp.asarray(y))) for y in rng.uniform(0, 6, n)])
    half = np.c_[rng.uniform(0.5, 1.0, n), np.full(n, 0.5), rng.uniform(1.0, 2.0, n)]
    b = struct.to_arrays(boats(pos, rot, rng.normal(0, 2.0, (n, 3))), jnp.float32)
    obs = S.make_shapes([{"shape": "sphere", "center": [22.0, 0.0, 22.0], "radius": 4.0}])
    m = jnp.asarray(rng.uniform(500, 2000, n), jnp.float32)
    h = jnp.asarray(half, jnp.float32)
    p = struct.to_arrays(C.CollisionParams(max_collision_iterations=40))
    g = C.BroadPhaseConfig(cell_size=5.0, cell_capacity=16, max_neighbors=16)
    before = float(fleet_max_depth(b.position, b.rotation, h, obs))
    out, st = resolve_jit(b, h, m, jnp.zeros((n, 3)), obs, p, g)
    assert before > 0.5 and int(st.contacts) > 20 and int(st.overflow) == 0
    assert float(fleet_max_depth(out.position, out.rotation, h, obs)) <= -0.5 * 0.01
    out2, st2 = resolve_jit(b, h, m, jnp.zeros((n, 3)), obs, p, g.replace(method="all_pairs"))
    np.testing.assert_array_equal(np.asarray(out.position), np.asarray(out2.position))
    np.testing.assert_array_equal(np.asarray(out.velocity), np.asarray(out2.velocity))
    assert int(st2.contacts) == int(st.contacts)
    out3, _ = resolve_jit(b, h, m, jnp.zeros((n, 3)), S.make_shapes([]), p, g)  # same shapes
    mom0 = np.sum(np.asarray(m)[:, None] * np.asarray(b.velocity), 0)
    mom1 = np.sum(np.asarray(m)[:, None] * np.asarray(out3.velocity), 0)
    np.testing.assert_allclose(mom1, mom0, atol=1e-5 * float(np.sum(np.asarray(m))))


def test_resolve_overflow_oversize_inactive_no_recompile():
    """Through ``resolve``: overflow and oversize are reported, inactive boats are left alone,
    and new parameter values do not recompile."""
    traces = []
    c, _ = cluster(10)
    b = BodyState(
        position=c,
        rotation=wm.quat_identity((10,)),
        velocity=jnp.ones((10, 3)),
        angular_velocity=jnp.zeros((10, 3)),
    )
    obs = S.make_shapes([{"shape": "capsule", "a": [0.0, 0, 0], "b": [0.0, 0, 5], "radius": 1.0}])
    g = C.BroadPhaseConfig(cell_size=10.0, cell_capacity=4, max_neighbors=16)

    @jax.jit
    def f(b, half, p, obs, active):
        traces.append(1)
        return C.resolve(b, half, jnp.ones(10), jnp.zeros((10, 3)), obs, p, g, active=active)

    p = struct.to_arrays(C.CollisionParams(max_collision_iterations=2))
    half = jnp.full((10, 3), 0.5)
    one = jnp.asarray([True] + [False] * 9)
    out, st = f(b, half, p, obs, one)  # one active boat, away from the capsule: nothing to do
    np.testing.assert_array_equal(np.asarray(out.position), np.asarray(b.position))
    np.testing.assert_array_equal(np.asarray(out.velocity), np.asarray(b.velocity))
    assert int(st.contacts) == 0 and int(st.overflow) == 0
    half = half.at[3].set(jnp.asarray([6.0, 0.5, 6.0]))  # bounding sphere wider than a cell
    out, st = f(
        b, half, p.replace(bounciness=jnp.asarray(0.2, jnp.float32)), obs, jnp.ones(10, bool)
    )
    assert int(st.contacts) > 0 and int(st.overflow) > 0 and int(st.oversize) == 1
    assert len(traces) == 1

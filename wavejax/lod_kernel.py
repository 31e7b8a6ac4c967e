"""The cheap LOD tiers' GPU kernel (Pallas, Triton): one pass over the fleet for the NPC fallback
move and SimpleWaterAlign, single-point and triangle (SPEC §11).

In a LOD fleet most boats are cheap, and XLA splits their step into a dozen passes over the
whole fleet (the fallback move, the water query, the smoothing, the selects between them), each
reading and writing every boat's state: at 10^6 boats on an H100 they took 0.42 ms of a 1.2 ms
step (``docs/benchmarks.md``, session 23). This kernel reads each boat's pose, velocity and steering
target once and writes its new pose once. Per boat it computes what
:func:`wavejax.fleet.step` computes for a cheap boat without a triangle target:

- the heading kept as the rotation's twist about +Y (:func:`wavejax.math.twist_yaw`);
- the move (:func:`wavejax.drivers.fallback_move` for a moving NPC, standing still for an idle
  or anchored one, coasting with the horizontal velocity otherwise);
- the single-point target (:func:`wavejax.lod.single_target`: the water height at the new
  ``(x, z)`` by :func:`wavejax.gerstner_kernel.height_at`, plus the bob) with an upright target
  swing, or, for the boats marked ``triangle``, the triangle's (:func:`wavejax.lod.triangle_target`:
  three more heights at the preset's points placed by the kept yaw, the plane through them);
- the smoothing of :func:`wavejax.lod.follow_targets` toward the target;
- the pose ``(x, smoothed height, z)``, its velocity ``(pose − position) / dt`` and rotation.

The triangle's three queries run only in the blocks of boats that hold a triangle boat (a
branch on the block): a fleet of single-point boats pays one query a boat, and no buffer of
triangle boats is gathered and scattered (the fleet step marks the boats that its
``lod_triangle_capacity`` admits, as its ``jnp`` path's buffer does).

The formulas are written on components (one ``[B]`` array per coordinate: Triton has no small
axes), so :func:`cheap_boat` is plain ``jnp`` on arrays of any shape: the interpreter runs it in
the tests, and the tests compare it with the fleet step's own path. The fleet step runs this
kernel where :func:`wavejax.waves.SamplingConfig`'s ``gpu_kernel`` asks for one, the sea is
directional, the height mode is iterated and the stats and layers are shared by the fleet.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from wavejax import gerstner_kernel as gk
from wavejax import math as wm

Array = jax.Array

# Boats a program and its warps (a power of two, as Triton's blocks must be).
BLOCK = 256
NUM_WARPS = 4
# Whether "auto" runs this kernel on a GPU (a switch for bench/run.py's A/B).
ON_AUTO = True

# The per-call scalars, a [16] vector: dt (s), the fallback move's step (m) and turn (rad) in one
# step, the smoothing factor 1 − exp(−align_speed dt), the bob (m) at this step, and the triangle
# preset's half length and half width (m: its points are (0, 0, hz), (−hx, 0, −hz), (hx, 0, −hz),
# fleet.triangle_points).
P_DT, P_MOVE, P_TURN, P_BLEND, P_BOB, P_HX, P_HZ = range(7)
SCALARS = 16
# The move a boat makes: coast (no NPC driver), stand still (an idle or anchored NPC), move.
MOVE_COAST, MOVE_STILL, MOVE_NPC = 0, 1, 2


def _wrap(x):
    """:func:`wavejax.math.wrap_angle` with the kernel's rounding (ties differ, nothing else)."""
    two_pi = 2.0 * jnp.pi
    return x - two_pi * gk._round(x * (1.0 / two_pi))


def _normalize4(w, x, y, z):
    """:func:`wavejax.math.quat_normalize` on components (the identity for the zero vector)."""
    s = w * w + x * x + y * y + z * z
    ok = s > 0
    inv = jnp.where(ok, 1.0 / jnp.sqrt(jnp.where(ok, s, 1.0)), 0.0)
    return jnp.where(ok, w * inv, 1.0), x * inv, y * inv, z * inv


def _swing_about_up(w, x, y, z):
    """:func:`wavejax.math.swing_about_up` on components."""
    n2 = w * w + y * y
    ok = n2 > 0
    inv = jnp.where(ok, 1.0 / jnp.sqrt(jnp.where(ok, n2, 1.0)), 0.0)
    c = jnp.where(ok, w * inv, 1.0)
    s = y * inv
    return w * c + y * s, x * c + z * s, jnp.where(ok, 0.0, y), z * c - x * s


def _slerp(q0, q1, t, sin, cos):
    """:func:`wavejax.math.slerp` from ``q0`` toward ``q1`` by ``t`` (components)."""
    w, x, y, z = q0
    d = w * q1[0] + x * q1[1] + y * q1[2] + z * q1[3]
    sign = jnp.where(d < 0, -1.0, 1.0)  # q1 on the shorter arc
    bw, bx, by, bz = (sign * c for c in q1)
    d = jnp.abs(d)
    near = d > 0.9995
    dc = jnp.where(near, 0.5, d)
    s = jnp.sqrt((1.0 - dc) * (1.0 + dc))
    theta = wm.atan2(s, dc)
    b = sin(t * theta) / s
    a = cos(t * theta) - dc * b
    u = 1.0 - t
    return _normalize4(
        *(
            jnp.where(near, u * p + t * q, a * p + b * q)
            for p, q in zip(q0, (bw, bx, by, bz), strict=True)
        )
    )


def _triangle_target(const, scalar, px, pz, yaw, *, iterations, tile, sin, cos):
    """:func:`wavejax.lod.triangle_target` on components: the preset's three points placed at
    ``(px, pz)`` by ``yaw`` (rad), the water heights there, and the plane through them: its
    height above ``(px, pz)`` and the shortest-arc rotation ``(w, x, y, z)`` from +Y to its
    upward normal (upright at the mean height for a degenerate or vertical plane)."""
    hx, hz = scalar(P_HX), scalar(P_HZ)
    sy, cy = sin(yaw), cos(yaw)  # quat_from_yaw's rotation: (x, z) -> (x c + z s, z c − x s)
    pts = []
    for ox, oz in ((0.0, hz), (-hx, -hz), (hx, -hz)):
        wx, wz = px + ox * cy + oz * sy, pz + oz * cy - ox * sy
        h = gk.height_at(const, wx, wz, iterations=iterations, tile=tile, sin=sin, cos=cos)
        pts.append((wx, h, wz))
    (x0, y0, z0), (x1, y1, z1), (x2, y2, z2) = pts
    ax, ay, az = x1 - x0, y1 - y0, z1 - z0
    bx, by, bz = x2 - x0, y2 - y0, z2 - z0
    nx, ny, nz = ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx
    flip = jnp.where(ny < 0, -1.0, 1.0)  # the upward normal
    nx, ny, nz = nx * flip, ny * flip, nz * flip
    s = nx * nx + ny * ny + nz * nz
    ok = s > 0
    inv = jnp.where(ok, 1.0 / jnp.sqrt(jnp.where(ok, s, 1.0)), 0.0)
    nx, ny, nz = nx * inv, jnp.where(ok, ny * inv, 1.0), nz * inv
    steep = ny > 1e-6
    plane_h = y0 - (nx * (px - x0) + nz * (pz - z0)) / jnp.where(steep, ny, 1.0)
    plane_h = jnp.where(steep, plane_h, (y0 + y1 + y2) * (1.0 / 3.0))
    # math.rotation_between(+Y, n) = normalize(1 + n_y, n_z, 0, −n_x); n_y >= 0 here, so its
    # branch for opposite vectors is never taken
    return plane_h, _normalize4(1.0 + ny, nz, jnp.zeros_like(ny), -nx)


def cheap_boat(
    const,
    scalar,
    position,
    rotation,
    velocity_xz,
    target_xz,
    move,
    triangle,
    *,
    iterations: int,
    tile: float,
    sin=jnp.sin,
    cos=jnp.cos,
):
    """One step of a cheap boat, on components.

    ``const(row, layer)``: the sea's packed constants (:data:`gerstner_kernel.PACK_SHAPE`, time
    ``t``); ``scalar(i)``: the per-call scalars (``P_*``). Per boat (arrays of one shape):
    ``position (x, y, z)`` (m), ``rotation (w, x, y, z)``, ``velocity_xz (vx, vz)`` (m/s),
    ``target_xz`` (m, the driver's steering point), ``move`` (``MOVE_*``) and ``triangle``
    (int, nonzero: the triangle target, else the single-point one); the smoothing starts from
    the pose (:func:`wavejax.lod.init_align`). Returns ``(position (x, y, z), velocity (x, y,
    z), rotation (w, x, y, z))``: the new pose and ``(pose − position) / dt``. The triangle's
    queries run when any of the boats given is a triangle boat (a ``lax.cond``: in the kernel,
    a branch on the block).
    """
    px, py, pz = position
    qw, qx, qy, qz = rotation
    dt = scalar(P_DT)
    yaw = _wrap(2.0 * wm.atan2(qy, qw))  # the twist about +Y (math.twist_yaw)
    # drivers.fallback_move: move_towards on (x, z), the yaw turned toward the target
    tx, tz = target_xz
    dx, dz = tx - px, tz - pz
    s = dx * dx + dz * dz
    dist = jnp.where(s > 0, jnp.sqrt(jnp.where(s > 0, s, 1.0)), 0.0)
    step = scalar(P_MOVE)
    frac = jnp.where(dist != 0, step / jnp.where(dist != 0, dist, 1.0), 0.0)
    arrived = dist <= step
    mx = jnp.where(arrived, tx, px + dx * frac)
    mz = jnp.where(arrived, tz, pz + dz * frac)
    far = dist > 1e-6
    want = wm.atan2(jnp.where(far, dx, 0.0), jnp.where(far, dz, 1.0))
    turn = scalar(P_TURN)
    new_yaw = _wrap(jnp.where(far, yaw + jnp.clip(_wrap(want - yaw), -turn, turn), yaw))
    moving = move == MOVE_NPC
    coast = move == MOVE_COAST
    vx, vz = velocity_xz
    nx = jnp.where(moving, mx, jnp.where(coast, px + vx * dt, px))
    nz = jnp.where(moving, mz, jnp.where(coast, pz + vz * dt, pz))
    yaw = jnp.where(moving, new_yaw, yaw)
    # the single-point target (upright), or the triangle's for the triangle boats
    single = gk.height_at(const, nx, nz, iterations=iterations, tile=tile, sin=sin, cos=cos)
    single = single + scalar(P_BOB)
    is_tri = triangle != 0
    one, zero = jnp.ones_like(single), jnp.zeros_like(single)

    def triangle_targets():
        h, q = _triangle_target(
            const, scalar, nx, nz, yaw, iterations=iterations, tile=tile, sin=sin, cos=cos
        )
        return (h, *q)

    tri = jax.lax.cond(
        jnp.max(triangle) > 0, triangle_targets, lambda: (single, one, zero, zero, zero)
    )
    target = jnp.where(is_tri, tri[0], single)
    target_swing = tuple(
        jnp.where(is_tri, c, u) for c, u in zip(tri[1:], (one, zero, zero, zero), strict=True)
    )
    # lod.follow_targets toward the target from the pose (lod.init_align: the alignment state
    # is the pose)
    h0, q0 = py, rotation
    blend = scalar(P_BLEND)
    h = h0 + (target - h0) * blend
    sw, sx, sy, sz = _slerp(_swing_about_up(*q0), target_swing, blend, sin, cos)
    hs, hc = sin(0.5 * yaw), cos(0.5 * yaw)  # quat_from_yaw: (hc, 0, hs, 0)
    rw, rx, ry, rz = _normalize4(
        sw * hc - sy * hs, sx * hc - sz * hs, sw * hs + sy * hc, sx * hs + sz * hc
    )
    inv_dt = 1.0 / dt
    vel = ((nx - px) * inv_dt, (h - py) * inv_dt, (nz - pz) * inv_dt)
    return (nx, h, nz), vel, (rw, rx, ry, rz)


def _kernel(
    c_ref,
    s_ref,
    pos_ref,
    rot_ref,
    vel_ref,
    tgt_ref,
    move_ref,
    tri_ref,
    opos_ref,
    ovel_ref,
    orot_ref,
    *,
    n,
    iterations,
    tile,
    approx,
):
    """One block of boats: the inputs' components loaded (the arrays are row-major ``[N, k]``
    flattened), :func:`cheap_boat`, the outputs stored; rows past ``n`` masked."""
    from jax.experimental import pallas as pl
    from jax.experimental.pallas import triton as plgpu

    i = pl.program_id(0)
    rows = i * BLOCK + jax.lax.iota(jnp.int32, BLOCK)
    mask = rows < n

    # Gathered rather than strided: the interpreter has no masked strided load. The offsets
    # are k, k + width, ... from the block's first row, as a strided slice's would be.
    def load(ref, width, k):
        return plgpu.load(ref.at[rows * width + k], mask=mask, other=0)

    def store(ref, width, k, v):
        plgpu.store(ref.at[rows * width + k], v, mask=mask)

    trig = (
        dict(sin=functools.partial(gk._approx, "sin"), cos=functools.partial(gk._approx, "cos"))
        if approx
        else {}
    )
    pos, vel, rot = cheap_boat(
        lambda r, j: c_ref[r, j],
        lambda j: s_ref[j],
        [load(pos_ref, 3, k) for k in range(3)],
        [load(rot_ref, 4, k) for k in range(4)],
        [load(vel_ref, 3, k) for k in (0, 2)],
        [load(tgt_ref, 2, k) for k in range(2)],
        load(move_ref, 1, 0),
        load(tri_ref, 1, 0),
        iterations=iterations,
        tile=tile,
        **trig,
    )
    for k in range(3):
        store(opos_ref, 3, k, pos[k])
        store(ovel_ref, 3, k, vel[k])
    for k in range(4):
        store(orot_ref, 4, k, rot[k])


def cheap_tiers(
    packed: Array,
    scalars: Array,
    position: Array,
    rotation: Array,
    velocity: Array,
    target_xz: Array,
    move: Array,
    triangle: Array,
    *,
    iterations: int,
    tile: float,
    approx: bool = True,
    interpret: bool = False,
):
    """:func:`cheap_boat` for every boat by the kernel: ``position [N, 3]``, ``rotation [N,
    4]``, ``velocity [N, 3]``, ``target_xz [N, 2]``, ``move [N]`` and ``triangle [N]`` (int32);
    ``packed`` the sea's constants, ``scalars [16]`` (``P_*``). Returns ``(position [N, 3],
    velocity [N, 3], rotation [N, 4])``. ``interpret`` on a CPU, where ``approx`` must be off
    (the approximate sine and cosine are the GPU's)."""
    from jax.experimental import pallas as pl
    from jax.experimental.pallas import triton as plgpu

    n = position.shape[0]
    dtype = position.dtype
    if n == 0:
        z = jnp.zeros((0,), dtype)
        return z.reshape(0, 3), z.reshape(0, 3), z.reshape(0, 4)
    # The interpreter reads and writes masked rows too: it gets arrays padded to whole blocks
    # (on a GPU the masked rows are not touched, and nothing is copied).
    rows = n + ((-n) % BLOCK if interpret else 0)

    def flat(a):
        a = a.reshape(n, -1)
        if rows != n:
            a = jnp.pad(a, ((0, rows - n), (0, 0)))
        return a.reshape(-1)

    args = (position, rotation, velocity, target_xz, move, triangle)
    out = pl.pallas_call(
        functools.partial(_kernel, n=n, iterations=iterations, tile=tile, approx=approx),
        out_shape=[jax.ShapeDtypeStruct((k * rows,), dtype) for k in (3, 3, 4)],
        grid=(pl.cdiv(n, BLOCK),),
        compiler_params=plgpu.CompilerParams(num_warps=NUM_WARPS, num_stages=1),
        interpret=interpret,
    )(packed, scalars, *[flat(a) for a in args])
    pos, vel, rot = (o.reshape(rows, -1)[:n] for o in out)
    return pos, vel, rot

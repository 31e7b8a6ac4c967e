"""Scenario-level checks of the boat system (issue 5): whole fleets through ``fleet.rollout``.

1. An obstacle field: 64 NPCs on ping-pong lanes, each lane blocked by a rock (sphere, rotated
   box or capsule), in the reference sea, collisions on. With navigation every boat completes at
   least 3 route legs and no boat ever overlaps a rock (checked independently with the
   collisions narrow phase at every recorded step); with navigation off (every boat's
   ``NPCParams.navigation`` false: the same compiled program, each boat steering straight at its
   waypoint as without a grid) the same boats run into the rocks: many more contacts, boats
   pinned on rocks and fewer legs.
2. A chase: a player boat on a recorded input track is detected, chased and rammed by a slower
   NPC and outruns it beyond ``escape_radius``; a second NPC on a short leash
   (``max_chase_radius``) gives up next to its target and the cooldown, not the distance, keeps
   it from re-detecting at once.
3. Gradients of the final positions of a 200-step rollout with respect to thrust_force,
   forward_drag, lateral_drag and rudder_torque are finite, non-zero and (in float64) equal to
   central differences.
4. An anchored boat under a constant push stays within anchor_slack plus the energy bound of
   the spring's stretch, and settles at the static stretch; the same push drifts a free boat away.

Everything is reconstructed from the recorded outputs, independently of the driver code: leg
counts replay the SPEC §9 waypoint rule on the recorded positions (and must end on the
driver's final waypoint index), distances are those the driver sees (positions at the start of
each step). The compiled rollouts are shared through module-scoped fixtures.
"""

import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from wavejax import collisions, drivers, fleet
from wavejax.io import scenario

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CONFIGS = os.path.join(ROOT, "configs")
DT = 0.02

# ----------------------------------------------------------------------------- helpers


def _rollout(
    config, params, state, steps, inputs=None, outputs=("position", "rotation", "npc_state")
):
    run = jax.jit(lambda p, s, i: fleet.rollout(config, p, s, steps, i, outputs=outputs))
    final, out = run(params, state, inputs)
    return final, {k: np.asarray(v) for k, v in out.items()}


def _start_positions(state, out):
    """Positions at the start of every step (what the drivers read): ``[T, N, 3]``."""
    p0 = np.asarray(state.body.position)
    return np.concatenate([p0[None], out["position"][:-1]], axis=0)


def _replay_legs(prev_xz, waypoints, count, ping_pong, arrival):
    """Replay the SPEC §9 waypoint rule (follow_path: at most one advance per step, within
    ``arrival`` of the current waypoint; ping-pong reverses at an end) on positions ``[T, N, 2]``.
    Returns (legs [N] = waypoint index changes, final index [N], final direction [N], the step
    of each boat's third change [N] (-1: none))."""
    t_steps, n = prev_xz.shape[:2]
    wi = np.zeros(n, int)
    dr = np.ones(n, int)
    legs = np.zeros(n, int)
    third = np.full(n, -1)
    last = count - 1
    rows = np.arange(n)
    for t in range(t_steps):
        d = np.linalg.norm(prev_xz[t] - waypoints[rows, wi], axis=-1)
        arr = d <= arrival
        out = (wi + dr < 0) | (wi + dr > last)
        ndr = np.where(ping_pong & out, -dr, dr)
        nwi = np.where(ping_pong, np.clip(wi + ndr, 0, last), np.where(wi + 1 > last, 0, wi + 1))
        wi = np.where(arr, nwi, wi)
        dr = np.where(arr, np.where(ping_pong, ndr, 1), dr)
        legs += arr
        third = np.where(arr & (legs == 3), t, third)
    return legs, wi, dr, third


@jax.jit
def _max_obstacle_depth(position, rotation, half, obstacles):
    """Deepest penetration (m; negative: the clearance) of each recorded boat pose into any
    obstacle, by the exact narrow phase: ``position [T, N, 3]``, ``rotation [T, N, 4]`` ->
    ``[T, N]``."""
    ninf = jnp.asarray(-jnp.inf, position.dtype)
    o = obstacles

    def one(p, q, h):
        ds = jax.vmap(lambda c, r: collisions.box_sphere(p, h, q, c, r)[1])(
            o.sphere_center, o.sphere_radius
        )
        db = jax.vmap(lambda c, hb, qb: collisions.box_box(p, h, q, c, hb, qb)[1])(
            o.box_center, o.box_half_extents, o.box_rotation
        )
        dc = jax.vmap(lambda a, b, r: collisions.box_capsule(p, h, q, a, b, r)[1])(
            o.capsule_a, o.capsule_b, o.capsule_radius
        )
        return jnp.max(
            jnp.concatenate(
                [
                    jnp.where(o.sphere_mask, ds, ninf),
                    jnp.where(o.box_mask, db, ninf),
                    jnp.where(o.capsule_mask, dc, ninf),
                ]
            )
        )

    per_step = jax.vmap(one, in_axes=(0, 0, 0))
    return jax.lax.map(lambda pq: per_step(pq[0], pq[1], half), (position, rotation))


# ============================================================================ 1. obstacle field

N_COLS, N_ROWS = 4, 16  # 64 lanes, one NPC each
LANE_SPACING = 20.0  # m between lanes (z)
HALF_LANE = 35.0  # a lane runs x_c ± 35 m
ROCK_OFFSET = 12.0  # each lane's rock sits at x_c ± 12 m, on the lane
COLUMN_GAP = 50.0  # m of open water between the columns' lane ends
FIELD_STEPS = 2000  # 40 s of simulated time


def _field_data() -> dict:
    routes, rocks, boats = {}, [], []
    pitch = 2 * HALF_LANE + COLUMN_GAP
    k = 0
    for c in range(N_COLS):
        xc = (c - (N_COLS - 1) / 2) * pitch
        for r in range(N_ROWS):
            z = (r - (N_ROWS - 1) / 2) * LANE_SPACING
            routes[f"lane{k}"] = {
                "waypoints": [[xc - HALF_LANE, z], [xc + HALF_LANE, z]],
                "ping_pong": True,
            }
            xo = xc + (-ROCK_OFFSET if (r + c) % 2 == 0 else ROCK_OFFSET)
            if k % 3 == 0:
                rocks.append({"shape": "sphere", "center": [xo, 0, z], "radius": 3.5})
            elif k % 3 == 1:
                rocks.append({"shape": "box", "center": [xo, 0, z], "size": [5, 6, 5], "yaw": 45})
            else:
                rocks.append(
                    {"shape": "capsule", "a": [xo - 3, 0, z], "b": [xo + 3, 0, z], "radius": 2.5}
                )
            # Start on waypoint 1 facing waypoint 0: every leg is a full run past the rock.
            boats.append(
                {"type": "npc", "position": [xc + HALF_LANE, 0, z], "yaw": -90, "route": f"lane{k}"}
            )
            k += 1
    return {
        "dt": DT,
        "steps": FIELD_STEPS,
        "seed": 0,
        "sea": {"profile": "waves/reference.yaml", "height_iterations": 3},
        "boat_types": {"npc": "boats/npc.yaml"},
        "routes": routes,
        "obstacles": rocks,
        "collisions": True,
        "navigation": True,
        "boats": boats,
    }


@pytest.fixture(scope="module")
def field_program():
    """The obstacle field loaded once and its rollout compiled once: the navigation-off run is
    the same program with every boat's ``NPCParams.navigation`` off (a traced per-boat flag:
    the boat steers straight at its waypoint, exactly as without a grid, SPEC §9)."""
    path = os.path.join(CONFIGS, "scenarios", "obstacle_field.yaml")  # anchors relative paths
    config, params, state, _ = scenario.load_data(_field_data(), path)
    assert config.navigation and params.nav_grid is not None
    run = jax.jit(
        lambda p, s: fleet.rollout(
            config, p, s, FIELD_STEPS, outputs=("position", "rotation", "npc_state")
        )
    )
    return params, state, run


def _field_run(program, nav: bool) -> dict:
    params, state, run = program
    npc = params.stats.npc
    params = params.replace(
        stats=params.stats.replace(npc=npc.replace(navigation=jnp.full_like(npc.navigation, nav)))
    )
    final, out = run(params, state)
    out = {k: np.asarray(v) for k, v in out.items()}
    n = state.tier.shape[0]
    half = 0.5 * np.broadcast_to(np.asarray(params.stats.hull.size), (n, 3))
    depth = np.asarray(
        _max_obstacle_depth(
            jnp.asarray(out["position"]),
            jnp.asarray(out["rotation"]),
            jnp.asarray(half, jnp.float32),
            params.obstacles,
        )
    )
    prev = _start_positions(state, out)
    route = params.route
    arrival = float(np.asarray(params.stats.npc.arrival_radius).reshape(-1)[0])
    legs, wi, wdir, third = _replay_legs(
        prev[:, :, [0, 2]],
        np.asarray(route.waypoints),
        np.asarray(route.count),
        np.asarray(route.ping_pong),
        arrival,
    )
    speed = (
        np.linalg.norm(
            np.diff(np.concatenate([prev[:1], out["position"]]), axis=0)[:, :, [0, 2]], axis=-1
        )
        / DT
    )
    return dict(
        out=out,
        final=final,
        depth=depth,
        legs=legs,
        third=third,
        wi=wi,
        wdir=wdir,
        speed=speed,
        skin=float(np.asarray(params.collision.skin_width)),
        n=n,
    )


@pytest.fixture(scope="module")
def field_nav(field_program):
    return _field_run(field_program, True)


@pytest.fixture(scope="module")
def field_straight(field_program):
    return _field_run(field_program, False)


TOUCH = 0.05  # m: a boat nearer than this to a rock counts as in contact (resting: skin 0.01)


def _field_summary(r):
    touching = r["depth"] > -TOUCH
    pinned = touching & (r["speed"] < 1.0)
    return dict(
        legs_min=int(r["legs"].min()),
        legs_mean=float(r["legs"].mean()),
        short=int(np.sum(r["legs"] < 3)),
        last_third_leg_s=float(r["third"].max() * DT) if np.all(r["third"] >= 0) else None,
        max_depth=float(r["depth"].max()),
        overlaps=int(np.sum(r["depth"] > r["skin"])),
        contacts=int(touching.sum()),
        boats_touching=int(touching.any(0).sum()),
        pinned=int(pinned.sum()),
        boats_pinned_1s=int(np.sum(pinned.sum(0) >= int(1.0 / DT))),
    )


def test_obstacle_field_with_navigation(field_nav):
    r = field_nav
    s = _field_summary(r)
    print("\nnavigation on:", s)
    out = r["out"]
    assert np.all(np.isfinite(out["position"]))
    assert np.all(out["npc_state"] == drivers.FOLLOW_PATH)
    # The replayed waypoint rule ends where the driver did: the leg counts are the driver's.
    np.testing.assert_array_equal(r["wi"], np.asarray(r["final"].npc.waypoint))
    np.testing.assert_array_equal(r["wdir"], np.asarray(r["final"].npc.direction))
    assert s["legs_min"] >= 3, r["legs"]
    # No overlap beyond the skin width at any recorded step (in fact none at all).
    assert s["overlaps"] == 0 and s["max_depth"] < 1e-3, s
    # Boats keep off the rocks: at most a graze now and then (the grid's inflated margin is a
    # metre beyond the hull's half diagonal; sideslip in waves can still brush a corner).
    assert s["contacts"] <= 0.005 * r["depth"].size, s
    assert s["boats_pinned_1s"] == 0, s


def test_obstacle_field_without_navigation_hits_rocks(field_nav, field_straight):
    on, off = _field_summary(field_nav), _field_summary(field_straight)
    print("\nnavigation on: ", on, "\nnavigation off:", off)
    r = field_straight
    np.testing.assert_array_equal(r["wi"], np.asarray(r["final"].npc.waypoint))
    # Depenetration still works: no overlap beyond the skin.
    assert off["overlaps"] == 0 and off["max_depth"] < 1e-3, off
    # Straight-line boats run into the rocks: most boats touch one, contacts are an order of
    # magnitude (here: over 100x) more frequent, boats sit pinned against rocks, fewer legs.
    assert off["boats_touching"] >= 0.75 * r["n"], off
    assert off["contacts"] >= 0.05 * r["depth"].size, off
    assert off["contacts"] >= 10 * max(on["contacts"], 1), (on, off)
    assert off["boats_pinned_1s"] >= 0.25 * r["n"], off
    assert off["short"] >= 0.125 * r["n"] and off["legs_mean"] <= on["legs_mean"] - 0.25, (on, off)


# ============================================================================ 2 & 4. chase, anchor

CHASE_STEPS = 2000  # 40 s
FLEE_AT = 12.0  # s: the player's recorded track opens the throttle
PUSH = 2.0  # N/kg: the constant push on the anchored and the free boat
P0, A, P1, B, ANCHORED, FREE = range(6)


def _chase_data() -> dict:
    return {
        "dt": DT,
        "steps": CHASE_STEPS,
        "seed": 0,
        "sea": {"profile": "waves/reference.yaml", "height_iterations": 3},
        "boat_types": {"player": "boats/player.yaml", "npc": "boats/npc.yaml"},
        "routes": {
            "a": {"waypoints": [[-80, -20], [80, -20]], "ping_pong": True},
            "b": {"waypoints": [[385, -20], [415, -20]], "ping_pong": True},
        },
        "collisions": True,
        "player": 0,
        "boats": [
            # The player: waits, then flees at full throttle (top speed 15 m/s).
            {
                "type": "player",
                "position": [0, 0, 0],
                "yaw": 0,
                "inputs": {"throttle": [[0, 0.0], [FLEE_AT, 1.0]], "turning": [[0, 0.0]]},
            },
            # A: patrols past the player; slowed to 7.2 m/s so the player outruns it. Its
            # leash is out of the way: only escape_radius (120 m) can end its chase.
            {
                "type": "npc",
                "position": [-80, 0, -20],
                "yaw": 90,
                "route": "a",
                "chase_target": P0,
                "overrides": {"thrust_force": 3600, "max_chase_radius": 2000},
            },
            # B and its bait: the bait (no driver) sits 50 m from B's patrol centre, beyond B's
            # 35 m leash; B chases it, gives up at the leash with the bait still within its
            # detection radius, and only the cooldown keeps it from chasing again at once.
            {"type": "player", "position": [400, 0, 30], "yaw": 0, "driver": "none"},
            {
                "type": "npc",
                "position": [345, 0, -20],
                "yaw": 90,
                "route": "b",
                "chase_target": P1,
                "overrides": {"max_chase_radius": 35},
            },
            # The anchor test, far from the others: one anchored and one free boat, pushed.
            {"type": "npc", "position": [-400, 0, 0], "yaw": 0, "driver": "none"},
            {"type": "npc", "position": [-400, 0, 100], "yaw": 0, "driver": "none"},
        ],
    }


@pytest.fixture(scope="module")
def chase_run():
    path = os.path.join(CONFIGS, "scenarios", "chase.yaml")
    config, params, state, _ = scenario.load_data(_chase_data(), path)
    n = state.tier.shape[0]
    mass = np.broadcast_to(np.asarray(params.stats.hull.mass), (n,))
    push = np.zeros((CHASE_STEPS, n, 3), np.float32)
    push[:, [ANCHORED, FREE], 0] = PUSH * mass[[ANCHORED, FREE]]
    anchor = np.zeros((CHASE_STEPS, n), np.int32)
    anchor[0, ANCHORED] = 1  # drop on the first step, then keep
    inp = jax.tree_util.tree_map(
        lambda x: jnp.broadcast_to(x, (CHASE_STEPS,) + x.shape), fleet.no_inputs(n)
    )
    inp = inp.replace(
        anchor=jnp.asarray(anchor), external=inp.external.replace(force=jnp.asarray(push))
    )
    final, out = _rollout(
        config, params, state, CHASE_STEPS, inp, outputs=("position", "velocity", "npc_state")
    )
    return dict(
        config=config,
        params=params,
        state=state,
        final=final,
        out=out,
        prev=_start_positions(state, out),
    )


def _npc(params, i, name):
    return float(np.asarray(getattr(params.stats.npc, name))[i])


def _compress(states):
    s = np.asarray(states)
    keep = np.concatenate([[True], s[1:] != s[:-1]])
    return s[keep].tolist(), np.nonzero(keep)[0]


def _chase_geometry(r, npc, target):
    prev = r["prev"]
    d = np.linalg.norm(prev[:, npc, [0, 2]] - prev[:, target, [0, 2]], axis=-1)
    centroid = np.asarray(
        drivers.route_centroid(jax.tree_util.tree_map(lambda x: x[npc], r["params"].route))
    )
    home = np.linalg.norm(prev[:, npc, [0, 2]] - centroid, axis=-1)
    return d, home


def test_chase_detect_ram_and_outrun(chase_run):
    r = chase_run
    p, out = r["params"], r["out"]
    assert np.all(np.isfinite(out["position"]))
    seq, starts = _compress(out["npc_state"][:, A])
    d, home = _chase_geometry(r, A, P0)
    det, esc = _npc(p, A, "detection_radius"), _npc(p, A, "escape_radius")
    ram = _npc(p, A, "ram_distance")
    print(f"\nA: states {seq} from steps {starts.tolist()}")
    assert seq == [drivers.FOLLOW_PATH, drivers.CHASE, drivers.FOLLOW_PATH], seq
    k_chase, k_give_up = int(starts[1]), int(starts[2])
    chase = slice(k_chase, k_give_up)
    print(
        f"   detected at t={k_chase * DT:.2f} s, d={d[k_chase]:.2f} m (radius {det}); "
        f"closest {d[chase].min():.2f} m (ram {ram}); gave up at t={k_give_up * DT:.2f} s, "
        f"d={d[k_give_up]:.2f} m (escape {esc}), {home[k_give_up]:.1f} m from home"
    )
    # Detected on the first step within the detection radius (the cooldown starts at 0).
    assert d[k_chase] <= det < d[k_chase - 1]
    # Rammed: the chaser got within ram_distance of the player.
    assert d[chase].min() <= ram
    # Outrun: gave up on the first step beyond escape_radius, not at the leash.
    assert d[k_give_up] > esc >= d[k_give_up - 1]
    assert home[k_give_up] <= _npc(p, A, "max_chase_radius")
    # The player fled on its recorded track faster than the chaser can go.
    v = np.linalg.norm(out["velocity"][:, :, [0, 2]], axis=-1)
    assert v[k_give_up, P0] > v[chase, A].max()
    # Back on patrol for good: the player stays out of reach to the end.
    assert np.all(d[k_give_up:] > det)


def test_chase_leash_and_cooldown(chase_run):
    r = chase_run
    p, out = r["params"], r["out"]
    seq, starts = _compress(out["npc_state"][:, B])
    d, home = _chase_geometry(r, B, P1)
    det, leash = _npc(p, B, "detection_radius"), _npc(p, B, "max_chase_radius")
    cool = int(round(_npc(p, B, "chase_cooldown") / DT))
    print(f"\nB: states {seq} from steps {starts.tolist()}")
    assert seq[:3] == [drivers.FOLLOW_PATH, drivers.CHASE, drivers.FOLLOW_PATH], seq
    give_ups = [
        int(k)
        for k, s0, s1 in zip(starts[1:], seq[:-1], seq[1:], strict=True)
        if s0 == drivers.CHASE and s1 == drivers.FOLLOW_PATH
    ]
    assert give_ups
    rechased = 0
    for k in give_ups:
        # The leash ended the chase with the bait still in detection range ...
        assert home[k] > leash and d[k] <= det, (k, home[k], d[k])
        nxt = [int(j) for j, s in zip(starts, seq, strict=True) if j > k and s == drivers.CHASE]
        j = nxt[0] if nxt else len(d)
        print(
            f"   gave up at step {k} ({home[k]:.1f} m from home, bait at {d[k]:.1f} m); "
            f"next chase at step {j if nxt else None}; in range for "
            f"{int(np.sum(d[k + 1 : j] <= det))} of the {j - k - 1} steps between"
        )
        # ... so only the cooldown kept it on patrol: no chase for chase_cooldown seconds
        # (one step more in float32), although the bait was in range right after.
        assert j >= k + cool, (k, j)
        assert d[k + 1] <= det
        if nxt and d[k + cool + 1] <= det and np.all(d[k + cool : j] <= det):
            # ... and once the cooldown is over it chases again at once.
            assert j in (k + cool, k + cool + 1), (k, j)
            rechased += 1
    assert rechased >= 1  # the scenario holds a give-up with the bait in range to the re-chase


def test_anchor_holds_against_constant_push(chase_run):
    r = chase_run
    p, out, state, final = r["params"], r["out"], r["state"], r["final"]
    dyn = p.stats.dynamics
    k = float(np.asarray(dyn.anchor_spring)[ANCHORED])
    slack = float(np.asarray(dyn.anchor_slack)[ANCHORED])
    assert bool(np.asarray(p.stats.hull.scale_forces_with_mass)[ANCHORED])  # k per kg
    # Static stretch a/k; without drag or damping the stretch of a boat let go at rest at the
    # anchor point (free over the slack, then the spring) peaks where the work of the push
    # equals the spring energy, a (slack + x) = k x² / 2: that peak is the stated margin.
    static = PUSH / k
    peak = (PUSH + np.sqrt(PUSH**2 + 2 * k * PUSH * slack)) / k
    anchor_point = np.asarray(final.dynamics.anchor_point)[ANCHORED]
    np.testing.assert_allclose(
        anchor_point[[0, 2]], np.asarray(state.body.position)[ANCHORED, [0, 2]], atol=1e-5
    )
    assert bool(np.asarray(final.dynamics.anchored)[ANCHORED])
    assert not bool(np.asarray(final.dynamics.anchored)[FREE])
    off = np.linalg.norm(out["position"][:, ANCHORED, [0, 2]] - anchor_point[[0, 2]], axis=-1)
    tail = off[-int(5.0 / DT) :]
    drift = np.linalg.norm(
        out["position"][-1, FREE, [0, 2]] - np.asarray(state.body.position)[FREE, [0, 2]]
    )
    print(
        f"\nanchor: slack {slack} m, static stretch {static} m, bound {peak:.2f} m; max "
        f"offset {off.max():.3f} m, last 5 s {tail.min():.3f}..{tail.max():.3f} m; "
        f"free boat drifted {drift:.1f} m"
    )
    assert off.max() <= slack + peak
    assert tail.min() > slack  # held by the spring, not by luck
    assert abs(tail.mean() - (slack + static)) < 0.25
    assert drift > 3 * (slack + peak)


# ============================================================================ 3. gradients

GRAD_STEPS = 200
GRAD_LEAVES = {
    "thrust_force": "dynamics",
    "rudder_torque": "dynamics",
    "forward_drag": "forces",
    "lateral_drag": "forces",
}


def _grad_problem():
    # One height iteration (the backward program is this file's slowest compile; it grows with
    # the rounds) and finite-difference normals, the default. Float64, so that the gradient can
    # be held to central differences tightly.
    data = {
        "dt": DT,
        "steps": GRAD_STEPS,
        "seed": 0,
        "sea": {"profile": "waves/reference.yaml", "height_iterations": 1},
        "boat_types": {"npc": "boats/npc.yaml"},
        "boats": [
            {"type": "npc", "position": [0, 0, 0], "yaw": 0, "inputs": {"throttle": [[0, 1.0]]}},
            {
                "type": "npc",
                "position": [50, 0, 0],
                "yaw": 0,
                "inputs": {"throttle": [[0, 1.0]], "turning": [[0, 0.0], [1, 0.7]]},
            },
        ],
    }
    config, params, state, _ = scenario.load_data(
        data, os.path.join(CONFIGS, "scenarios", "grad.yaml"), dtype=jnp.float64
    )
    n = state.tier.shape[0]
    # One boat type broadcasts a [1] axis: give every boat its own parameters.
    params = params.replace(
        stats=jax.tree_util.tree_map(
            lambda x: jnp.broadcast_to(x, (n,) + x.shape[1:]), params.stats
        )
    )
    theta = {k: getattr(getattr(params.stats, g), k) for k, g in GRAD_LEAVES.items()}

    def loss(theta):
        st = params.stats
        st = st.replace(
            dynamics=st.dynamics.replace(
                thrust_force=theta["thrust_force"], rudder_torque=theta["rudder_torque"]
            ),
            forces=st.forces.replace(
                forward_drag=theta["forward_drag"], lateral_drag=theta["lateral_drag"]
            ),
        )
        final, _ = fleet.rollout(config, params.replace(stats=st), state, GRAD_STEPS, outputs=())
        return jnp.sum(final.body.position[:, jnp.asarray([0, 2])])

    # XLA's backend optimisation level 0 cuts this backward program's compile by a quarter
    # (measured 57 -> 44 s of CPU); it changes float64 results by rounding only, and its slower
    # code costs < 0.5 s per evaluation here.
    compiled = (
        jax.jit(jax.value_and_grad(loss))
        .lower(theta)
        .compile({"xla_backend_optimization_level": 0})
    )
    return compiled, theta


def test_gradients_through_200_step_rollout(x64):
    """d(sum of final x, z) / d(params.stats leaves) through 200 fleet steps in the reference
    sea: boat 0 runs straight at full throttle, boat 1 turns."""
    vg, theta = _grad_problem()
    value, grads = vg(theta)
    assert value.dtype == jnp.float64
    g = {k: np.asarray(v) for k, v in grads.items()}
    print(f"\nloss {float(value):.3f}; d loss / d", {k: v.tolist() for k, v in g.items()})
    for k, v in g.items():
        assert v.shape == (2,) and np.all(np.isfinite(v)), (k, v)
    # The turning boat (1): every one of the four parameters moves its final position.
    for k, v in g.items():
        assert abs(v[1]) > 1e-6, (k, v)
    # The straight boat (0) heads +Z: more thrust takes it further, more drag less far; waves
    # give it some sideslip, so lateral drag matters too. It never turns: no rudder gradient.
    assert g["thrust_force"][0] > 0 and g["forward_drag"][0] < 0
    assert abs(g["lateral_drag"][0]) > 1e-6
    assert g["rudder_torque"][0] == 0.0
    # Central differences through the same compiled program agree closely: the gradient is the
    # derivative of the simulated rollout (a dropped or approximate derivative anywhere in the
    # step would show here: analytic normals, whose position derivative is cut, are 0.2-2 %
    # off).
    for k, i in (
        ("thrust_force", 0),
        ("forward_drag", 0),
        ("lateral_drag", 1),
        ("rudder_torque", 1),
    ):
        h = 1e-5 * float(np.asarray(theta[k])[i])
        up = dict(theta, **{k: theta[k].at[i].add(h)})
        dn = dict(theta, **{k: theta[k].at[i].add(-h)})
        fd = (float(vg(up)[0]) - float(vg(dn)[0])) / (2 * h)
        print(f"   {k}[{i}]: grad {g[k][i]:.9g}, central difference {fd:.9g}")
        np.testing.assert_allclose(g[k][i], fd, rtol=1e-4)

"""The fleet step: the whole FixedUpdate of every boat as one XLA program (SPEC §12).

``step(config, params, state, inputs) -> (state, outputs)`` advances N boats by one fixed step;
``rollout`` scans it. The order inside a step follows the design's execution order:

1. applier commands (teleport, impulse) at the start of the step;
2. the wave manager and the tweener (one sea), then the effective wave layers;
3. drivers: recorded player input tracks, the NPC state machine and PD laws (vmapped);
4. LOD tiers (distance to the reference boat, with hysteresis);
5. BoatDynamics (reads the previous step's ForceResult) -> pending forces;
6. WaterForces, once per boat, its ForceResult shared by every consumer;
7. the applier (manual integrator, then collisions; or MuJoCo MJX);
8. the cheap LOD tiers: the NPC fallback move and SimpleWaterAlign; props; outputs.

``config`` (:class:`FleetConfig`) is static: shapes, modes and switches that choose code paths;
changing it recompiles. ``params`` (:class:`FleetParams`) and ``state`` (:class:`FleetState`) are
traced: new values never recompile. Per-boat BoatStats carry a leading axis of size N, or of size
1 for a fleet of one boat type (broadcast, no per-boat copy).
"""

from __future__ import annotations

import functools
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from wavejax import applier as app
from wavejax import (
    boats,
    drivers,
    dynamics,
    forces,
    lod,
    lod_kernel,
    navigation,
    props,
    sea,
    shapes,
    struct,
    waves,
)
from wavejax import collisions as coll
from wavejax import math as wm
from wavejax.body import BodyState, ForceResult, Pending

Array = jnp.ndarray

DRIVER_INPUT, DRIVER_NPC, DRIVER_NONE, DRIVER_POLICY = 0, 1, 2, 3
DRIVER_NAMES = ("input", "npc", "none", "policy")
APPLIER_MANUAL, APPLIER_DYNAMIC = "manual", "dynamic"


@struct.dataclass
class FleetConfig:
    """Static configuration (hashed by jit; a change recompiles).

    ``dt`` (s); ``sampling`` (waves.SamplingConfig); ``features`` (which water samples the fleet
    needs); ``applier`` ("manual" | "dynamic"); ``collisions``; ``broad_phase``;
    ``max_collision_iterations``; ``navigation`` (grid present); ``lod`` (tiers on);
    ``lod_capacity`` (0: masked compute; C > 0: full-physics boats are compacted into a buffer of
    C, boats beyond it are counted in ``outputs['lod_overflow']`` and take the cheap path for that
    step); ``lod_triangle_capacity`` (0: every boat computes the triangle target of
    SimpleWaterAlign; C > 0: the boats in triangle mode are compacted into a buffer of C, those
    beyond it take the single-point target that step; a tier-1 boat among them is counted in
    ``lod_overflow`` too, which so counts each boat that ran a cheaper path than its tier);
    ``per_boat_amplitude`` (each boat samples the sea with the IDW amplitude at its own
    position); ``player`` (the boat index of the wave manager's reference point, -1: the fixed
    ``params.sea_point``); ``lod_reference`` (boat index); ``policy`` (a
    ``policy_driver.PolicyDriver`` or ``None``: the learned driver of the DRIVER_POLICY boats;
    without one they get zero input).
    """

    dt: float = struct.field(static=True, default=0.02)
    sampling: waves.SamplingConfig = struct.field(static=True, default=waves.SamplingConfig())
    features: forces.ForceFeatures = struct.field(static=True, default=forces.ForceFeatures())
    applier: str = struct.field(static=True, default=APPLIER_MANUAL)
    collisions: bool = struct.field(static=True, default=False)
    broad_phase: coll.BroadPhaseConfig = struct.field(static=True, default=coll.BroadPhaseConfig())
    max_collision_iterations: int = struct.field(static=True, default=4)
    navigation: bool = struct.field(static=True, default=False)
    lod: bool = struct.field(static=True, default=False)
    lod_capacity: int = struct.field(static=True, default=0)
    lod_triangle_capacity: int = struct.field(static=True, default=0)
    per_boat_amplitude: bool = struct.field(static=True, default=False)
    player: int = struct.field(static=True, default=-1)
    lod_reference: int = struct.field(static=True, default=0)
    mjx: Any = struct.field(static=True, default=None)
    policy: Any = struct.field(static=True, default=None)


@struct.dataclass
class InputTracks:
    """Recorded inputs per boat: key ``k`` holds from step ``*_step[:, k]`` on (SPEC §13: the first
    step with n·dt ≥ t); ``*_step`` is int32 ``[N, K]`` padded with a huge step,
    ``*_value [N, K]``."""

    throttle_step: Array
    throttle_value: Array
    turning_step: Array
    turning_value: Array


@struct.dataclass
class FleetParams:
    """Traced parameters of a fleet and its world.

    ``stats`` BoatStats ``[N or 1]``; ``driver [N]`` (input 0, npc 1, none 2, policy 3: the NPC
    state machine with ``config.policy``'s network in place of the PD laws); ``route`` Route
    ``[N]``; ``route_index [N]`` (into the nav route fields); ``chase_slot [N]`` (into
    ``chase_boats``, -1: no chase target); ``chase_boats [T]`` (boat indices of the chase
    targets); ``tracks``; ``sea`` SeaParams; ``areas`` (influence areas, ``value`` = their
    target_amplitude); ``obstacles``; ``collision`` CollisionParams; ``env`` (current, wind);
    ``nav_grid`` / ``nav_route_fields`` (when ``config.navigation``); ``sea_point [3]``;
    ``policy`` (the learned driver's network parameters, any pytree, or ``None``).
    """

    stats: boats.BoatStats
    driver: Array
    route: drivers.Route
    route_index: Array
    chase_slot: Array
    chase_boats: Array
    tracks: InputTracks
    sea: sea.SeaParams
    areas: shapes.Shapes
    obstacles: shapes.Shapes
    collision: coll.CollisionParams
    env: forces.Environment
    nav_grid: Any
    nav_route_fields: Any
    sea_point: Array
    policy: Any = None


@struct.dataclass
class FleetState:
    """Everything that changes between steps, so a run can stop, save and resume bit-exactly.

    ``step`` (int32: steps done; the next step runs at t = step · dt); ``body`` [N]; ``forces``
    (wave-push memory) [N]; ``last`` (the previous step's ForceResult) [N]; ``dynamics`` [N];
    ``npc`` [N]; ``tier`` [N]; ``props`` [N]; ``sea``; ``chase`` (chase fields, or ``None``);
    ``mjx`` (the MJX data, dynamic applier only). SimpleWaterAlign's state is the boat's pose
    (:func:`wavejax.lod.init_align`: a cheap boat's height and rotation are the smoothed ones,
    and a boat leaving full physics starts from its pose), so it is not kept twice.
    """

    step: Array
    body: BodyState
    forces: forces.ForceState
    last: ForceResult
    dynamics: dynamics.DynamicsState
    npc: drivers.NPCState
    tier: Array
    props: props.PropState
    sea: sea.SeaState
    chase: Any
    mjx: Any


@struct.dataclass
class FleetInputs:
    """Per-step inputs. ``override [N]`` (bool): take ``throttle``/``turning`` from here instead of
    the boat's driver (for external controllers, e.g. an RL policy); ``boost_thrust [N]``,
    ``boost_torque_reduction [N]``, ``anchor [N]`` (keep 0, drop 1, raise 2; NPCs drive their
    own), ``npc_command [N]`` (none 0, anchor 1, resume 2), ``commands`` (applier commands [N]),
    ``external`` (AddForce / AddTorque this step [N]), ``sea`` (SeaCommands)."""

    override: Array
    throttle: Array
    turning: Array
    boost_thrust: Array
    boost_torque_reduction: Array
    anchor: Array
    npc_command: Array
    commands: app.Commands
    external: Pending
    sea: sea.SeaCommands


def no_inputs(num_boats: int, dtype=None) -> FleetInputs:
    """Inputs that ask for nothing: drivers drive, no commands, no external forces."""
    dtype = dtype or jnp.zeros(()).dtype
    n = num_boats
    z = jnp.zeros((n,), dtype)
    zi = jnp.zeros((n,), jnp.int32)
    cmd = jax.tree_util.tree_map(
        lambda x: jnp.broadcast_to(x, (n,) + x.shape), app.Commands.none(dtype)
    )
    return FleetInputs(
        override=jnp.zeros((n,), bool),
        throttle=z,
        turning=z,
        boost_thrust=z,
        boost_torque_reduction=z,
        anchor=zi,
        npc_command=zi,
        commands=cmd,
        external=Pending.zeros((n,), dtype),
        sea=sea.no_commands(dtype),
    )


# ----------------------------------------------------------------------------- helpers


def _boat_axis(stats: boats.BoatStats, n: int):
    """``(stats, in_axis)``: squeeze a broadcast ``[1]`` fleet axis so vmap does not copy it."""
    lead = jax.tree_util.tree_leaves(stats)[0].shape[0]
    if lead == 1 and n != 1:
        return jax.tree_util.tree_map(lambda x: x[0], stats), None
    if lead != n:
        raise ValueError(f"per-boat stats have a leading axis of {lead}, expected {n} or 1")
    return stats, 0


def _select(mask: Array, a, b):
    """Per-boat select of two pytrees with a leading N axis."""

    def sel(x, y):
        m = mask.reshape(mask.shape + (1,) * (x.ndim - 1))
        return jnp.where(m, x, y)

    return jax.tree_util.tree_map(sel, a, b)


def _compaction(mask: Array, capacity: int):
    """A static buffer of the first ``capacity`` boats where ``mask [N]`` holds.

    Returns ``(gather, scatter, member)``: ``gather(tree)`` takes the buffer's rows of every
    ``[N, ...]`` leaf; ``scatter(base, new)`` writes a buffer tree back into an ``[N, ...]`` tree
    (empty slots are dropped); ``member [N]`` marks the boats in the buffer, so
    ``mask & ~member`` are those that did not fit."""
    n = mask.shape[0]
    # The k-th boat of the mask goes to slot k: a running count, then one scatter of boat
    # indices into the slots (the boats that are not members go out of range and are dropped).
    # jnp.nonzero(size=) does the same with a scatter-add of all N boats into the slots, whose
    # atomics serialise on a GPU: 0.7 ms each of the two in the LOD step at 10^6 boats (H100).
    slot = jnp.cumsum(mask.astype(jnp.int32)) - 1
    member = mask & (slot < capacity)
    idx = (
        jnp.full((capacity,), n, jnp.int32)
        .at[jnp.where(member, slot, capacity)]
        .set(jnp.arange(n, dtype=jnp.int32), mode="drop")
    )
    gi = jnp.minimum(idx, n - 1)
    sc = idx  # an empty slot holds n, out of range: its write is dropped by mode="drop"

    def gather(tree):
        return jax.tree_util.tree_map(lambda x: jnp.take(x, gi, axis=0), tree)

    def scatter(base, new):
        return jax.tree_util.tree_map(lambda b, x: b.at[sc].set(x, mode="drop"), base, new)

    return gather, scatter, member


# Two other forms of the buffers were tried and removed in session 18, both slower on the CPU
# and on an H100 (docs/benchmarks.md, sessions 16 and 17): the leaves of each dtype packed into
# one [rows, F] array (one gather and one scatter per dtype, 0.63x), and the buffer written back
# by a gather and a select instead of a scatter (0.85x).


def _materialise(pred: Array, tree):
    """``tree``, computed once and stored. ``pred`` is always true but known only at run time
    (the step counter), so XLA keeps the ``lax.cond``, and a cond, unlike an
    ``optimization_barrier`` (which XLA:CPU removes before fusion), ends the fusion of what
    computes ``tree`` into each of its consumers (see ``waves._keep``). On CPU only: other
    backends get ``tree`` as it is, with no conditional to run on the device."""

    def keep(v):
        return jax.lax.cond(
            pred, lambda v: v, lambda v: jax.tree_util.tree_map(lambda a: a + 0 * a, v), v
        )

    return jax.lax.platform_dependent(tree, cpu=keep, default=lambda v: v)


def _track_value(steps: Array, values: Array, n: Array) -> Array:
    """Value of held-key tracks ``[N, K]`` at step ``n`` (0 before the first key)."""
    active = steps <= n
    idx = jnp.sum(active, axis=-1) - 1
    v = jnp.take_along_axis(values, jnp.maximum(idx, 0)[:, None], axis=-1)[:, 0]
    return jnp.where(idx >= 0, v, 0.0)


def triangle_points(hull) -> Array:
    """The triangle probe preset over the hull's half size, ``[3, 3]`` (SimpleWaterAlign)."""
    hx, hz = 0.5 * hull.size[0], 0.5 * hull.size[2]
    z = jnp.zeros_like(hx)
    return jnp.stack([jnp.stack([z, z, hz]), jnp.stack([-hx, z, -hz]), jnp.stack([hx, z, -hz])])


def empty_result(num_probes: int, dtype=None) -> ForceResult:
    dtype = dtype or jnp.zeros(()).dtype
    z3 = jnp.zeros((3,), dtype)
    return ForceResult(
        force=z3,
        torque=z3,
        submerged_ratio=jnp.zeros((), dtype),
        velocity=z3,
        angular_velocity=z3,
        wave_push_force=z3,
        probe_depth=jnp.zeros((num_probes,), dtype),
        probe_submerged=jnp.zeros((num_probes,), bool),
    )


# ----------------------------------------------------------------------------- stages


def _layers_for(
    config: FleetConfig, params: FleetParams, sea_state: sea.SeaState, positions: Array
):
    """The effective layers every boat samples: one shared set, or one per boat (per_boat),
    with their vmap axis (:func:`_layers_axis`)."""
    if _layers_axis(config) is None:
        return waves.effective_layers(sea_state.active), None
    amps = sea.amplitude_at(params.sea, sea_state, params.areas, positions)
    layers = jax.vmap(
        lambda a: waves.effective_layers(sea_state.active.replace(amplitude_multiplier=a))
    )(amps)
    return layers, 0


def _layers_axis(config: FleetConfig):
    """The vmap axis of :func:`_layers_for`'s layers: 0 per boat, None for one shared set."""
    return 0 if config.per_boat_amplitude else None


def _physics(
    config: FleetConfig,
    stats,
    s_axis,
    layers,
    l_axis,
    params: FleetParams,
    body: BodyState,
    fstate,
    last,
    dyn,
    dyn_inputs,
    external,
    t,
):
    """BoatDynamics -> WaterForces -> the manual integrator, for a batch of boats."""
    dt = config.dt
    env = params.env

    def one(st, lay, b, fs, la, ds, di, ext):
        ds, pending = dynamics.boat_dynamics(
            st.hull, st.forces, st.dynamics, ds, di, b, la, dt, pending=ext
        )
        res, fs = forces.compute_forces(
            st.hull,
            st.forces,
            st.filters,
            b,
            lay,
            t,
            fs,
            pending,
            dt,
            config.sampling,
            env,
            config.features,
        )
        if config.applier == APPLIER_MANUAL:
            nb = app.integrate(st.hull, st.applier, b, res.force, res.torque, dt)
        else:
            nb = b  # the MJX applier integrates the whole fleet afterwards
        return nb, fs, res, ds

    return jax.vmap(one, in_axes=(s_axis, l_axis, 0, 0, 0, 0, 0, 0))(
        stats, layers, body, fstate, last, dyn, dyn_inputs, external
    )


def step(
    config: FleetConfig, params: FleetParams, state: FleetState, inputs: FleetInputs
) -> tuple[FleetState, dict[str, Array]]:
    """Advance the whole fleet by one fixed step. Pure; jit it with ``config`` static."""
    n_boats = state.tier.shape[0]
    dt = config.dt
    fdt = state.body.position.dtype
    n = state.step
    t = n.astype(fdt) * jnp.asarray(dt, fdt)
    stats, s_axis = _boat_axis(params.stats, n_boats)

    with jax.named_scope("commands"):
        body = jax.vmap(app.apply_commands, in_axes=(s_axis, 0, 0))(
            stats.hull, state.body, inputs.commands
        )

    with jax.named_scope("sea"):
        ref = params.sea_point if config.player < 0 else body.position[config.player]
        sea_state = sea.sea_step(params.sea, state.sea, inputs.sea, ref, params.areas, dt)
        layers, l_axis = _layers_for(config, params, sea_state, body.position)

    with jax.named_scope("lod"):
        # The tiers read only the positions, so they are set before the drivers: the PD laws then
        # run only for the boats that will be simulated (the order of SPEC §12 is unchanged in
        # effect: nothing the drivers compute reaches the tiers).
        if config.lod:
            ref_pos = body.position[config.lod_reference]
            dist = wm.safe_norm(body.position - ref_pos)
            tier = jax.vmap(lod.update_tier, in_axes=(0, 0, s_axis))(state.tier, dist, stats.lod)
        else:
            tier = state.tier
        full = tier == 0
        compact = config.lod and 0 < config.lod_capacity < n_boats
        if compact:
            # The full-physics boats, compacted into a static buffer of lod_capacity rows.
            gather, scatter, simulated = _compaction(full, config.lod_capacity)
            lod_overflow = jnp.sum(full & ~simulated)
            st_c = stats if s_axis is None else gather(stats)
            lay_c = layers if l_axis is None else gather(layers)
        else:
            simulated = full if config.lod else jnp.ones((n_boats,), bool)
            lod_overflow = jnp.zeros((), jnp.int32)

    with jax.named_scope("drivers"):
        chase = state.chase
        if config.navigation and chase is not None:
            targets = body.position[params.chase_boats][:, jnp.asarray([0, 2])]
            chase = navigation.update_chase_fields(
                params.nav_grid,
                chase,
                targets,
                stats.npc.chase_refresh_interval
                if s_axis is None
                else stats.npc.chase_refresh_interval[0],
                dt,
            )
        slot = params.chase_slot
        has_target = slot >= 0
        tgt_idx = params.chase_boats[jnp.maximum(slot, 0)]
        # The T targets' positions, gathered once and then read per boat (the values of
        # body.position[tgt_idx]): on a sharded fleet only T rows cross devices, not N.
        tgt_pos = body.position[params.chase_boats][jnp.maximum(slot, 0)]
        if config.navigation:
            view = navigation.nav_view(
                params.nav_grid,
                params.nav_route_fields,
                chase,
                params.route_index,
                jnp.maximum(slot, 0),
            )
            nav_axes = navigation.nav_in_axes()
        else:
            view, nav_axes = None, None
        npc_fn = jax.vmap(drivers.npc_update, in_axes=(s_axis, 0, 0, 0, 0, 0, 0, nav_axes, None))
        npc_state, anc_npc, steer_xz, goal_xz = npc_fn(
            stats.npc,
            state.npc,
            params.route,
            body,
            tgt_pos,
            has_target,
            inputs.npc_command,
            view,
            dt,
        )
        pd_fn = jax.vmap(drivers.npc_inputs, in_axes=(s_axis, 0, 0, 0, 0, 0))
        if compact:
            # The PD laws feed only BoatDynamics, which runs on the buffer: a boat outside it
            # keeps its dynamics state, so its inputs would be thrown away.
            th_c, tu_c = pd_fn(
                st_c.npc, *gather((npc_state.state, body, state.last, steer_xz, goal_xz))
            )
            zeros = jnp.zeros((n_boats,), th_c.dtype)
            th_npc, tu_npc = scatter((zeros, zeros), (th_c, tu_c))
        else:
            th_npc, tu_npc = pd_fn(stats.npc, npc_state.state, body, state.last, steer_xz, goal_xz)
        is_input = params.driver == DRIVER_INPUT
        if config.policy is not None:
            # Learned boats run the NPC state machine (waypoints, chase, anchor) and take their
            # inputs from the policy instead of the PD laws (zero while idle or anchored).
            from wavejax import policy_driver

            th_pol, tu_pol = policy_driver.fleet_actions(
                config.policy,
                params.policy,
                body,
                state.dynamics.throttle,
                state.dynamics.turning,
                npc_state,
                params.route,
                tgt_pos,
                body.velocity[tgt_idx],
                layers,
                l_axis,
                t,
                config.sampling,
                params.obstacles,
            )
            drive = (npc_state.state == drivers.FOLLOW_PATH) | (npc_state.state == drivers.CHASE)
            is_pol = params.driver == DRIVER_POLICY
            th_npc = jnp.where(is_pol, jnp.where(drive, th_pol, 0.0), th_npc)
            tu_npc = jnp.where(is_pol, jnp.where(drive, tu_pol, 0.0), tu_npc)
            is_npc = (params.driver == DRIVER_NPC) | is_pol
        else:
            is_npc = params.driver == DRIVER_NPC
        tr = params.tracks
        th_track = _track_value(tr.throttle_step, tr.throttle_value, n)
        tu_track = _track_value(tr.turning_step, tr.turning_value, n)
        throttle = jnp.where(is_npc, th_npc, jnp.where(is_input, th_track, 0.0))
        turning = jnp.where(is_npc, tu_npc, jnp.where(is_input, tu_track, 0.0))
        throttle = jnp.where(inputs.override, inputs.throttle, throttle)
        turning = jnp.where(inputs.override, inputs.turning, turning)
        anchor = jnp.where(is_npc, anc_npc, inputs.anchor)
        npc_state = _select(is_npc, npc_state, state.npc)
        dyn_inputs = dynamics.DynamicsInputs(
            throttle=throttle.astype(fdt),
            turning=turning.astype(fdt),
            boost_thrust=inputs.boost_thrust,
            boost_torque_reduction=inputs.boost_torque_reduction,
            anchor=anchor.astype(jnp.int32),
        )

    with jax.named_scope("physics"):
        if compact:
            out = _physics(
                config,
                st_c,
                s_axis,
                lay_c,
                l_axis,
                params,
                *gather(
                    (body, state.forces, state.last, state.dynamics, dyn_inputs, inputs.external)
                ),
                t,
            )
            # Without MJX and collisions nothing reads the whole fleet's physics body or result
            # before the cheap tiers: scatter the buffer straight into the cheap-tier values
            # there (one pass over the fleet instead of a scatter and a select).
            direct = config.applier == APPLIER_MANUAL and not config.collisions
            phys_body = None if direct else scatter(body, out[0])
            fstate = scatter(state.forces, out[1])
            result = None if direct else scatter(state.last, out[2])
            dyn = scatter(state.dynamics, out[3])
        else:
            direct = False
            phys_body, fstate, result, dyn = _physics(
                config,
                stats,
                s_axis,
                layers,
                l_axis,
                params,
                body,
                state.forces,
                state.last,
                state.dynamics,
                dyn_inputs,
                inputs.external,
                t,
            )
            if config.lod:
                # Masked compute: a cheap-tier boat's wave-push memory and dynamics state stay
                # as they were, as in the compacted buffer (WaterForces and dynamics run only
                # for full-physics boats, SPEC §11).
                fstate = _select(simulated, fstate, state.forces)
                dyn = _select(simulated, dyn, state.dynamics)
        if config.lod:
            # A cheap-tier boat keeps its dynamics state, but not at the price of an anchor
            # command: dropped (or raised) there, the anchor holds when physics resumes.
            cmd = jnp.where(simulated, dynamics.ANCHOR_KEEP, dyn_inputs.anchor)
            anchored, anchor_point = dynamics.anchor_command(
                dyn.anchored, dyn.anchor_point, cmd, body.position
            )
            dyn = dyn.replace(anchored=anchored, anchor_point=anchor_point)

    with jax.named_scope("applier"):
        mjx_state = state.mjx
        if config.applier == APPLIER_DYNAMIC:
            from wavejax import mjx_applier

            phys_body, mjx_state = mjx_applier.fleet_step(
                config.mjx, stats, s_axis, mjx_state, phys_body, result, simulated, dt
            )
        coll_stats = None
        if config.collisions and config.applier == APPLIER_MANUAL:
            half = (
                0.5 * jnp.broadcast_to(stats.hull.size, (n_boats, 3))
                if s_axis is None
                else 0.5 * stats.hull.size
            )
            mass = jnp.broadcast_to(stats.hull.mass, (n_boats,))
            com = jnp.broadcast_to(stats.hull.center_of_mass, (n_boats, 3))
            cparams = params.collision.replace(
                max_collision_iterations=config.max_collision_iterations
            )
            phys_body, coll_stats = coll.resolve(
                phys_body,
                half,
                mass,
                com,
                params.obstacles,
                cparams,
                config.broad_phase,
                active=simulated,
            )

    with jax.named_scope("cheap_tiers"):
        if config.lod:
            cheap = ~simulated
            # Idle and anchored NPCs feed zero input (SPEC §9): their fallback move stands still.
            still = (npc_state.state == drivers.IDLE) | (npc_state.state == drivers.ANCHOR)
            moving = is_npc & ~still
            is_tri = cheap & (lod.align_mode(tier) == lod.ALIGN_TRIANGLE)
            x = CheapInputs(n, t, body, steer_xz, moving, is_npc, is_tri, tier)
            kmode = _lod_kernel_mode(config, s_axis, l_axis, fdt)
            if kmode is None:
                cheap_body, tri_overflow = _cheap_tiers(config, stats, s_axis, layers, l_axis, x)
            else:
                cheap_body, tri_overflow = _cheap_tiers_fast(kmode, config, stats, layers, x)
            lod_overflow = lod_overflow + tri_overflow
            vel_cheap = cheap_body.velocity
            # A cheap boat's "last" result keeps its force memory but reads its fallback motion.
            last_cheap = state.last.replace(
                velocity=vel_cheap, angular_velocity=jnp.zeros_like(vel_cheap)
            )
            if direct:
                body_out = scatter(cheap_body, out[0])
                result_out = scatter(last_cheap, out[2])
            else:
                body_out = _select(cheap, cheap_body, phys_body)
                result_out = _select(cheap, last_cheap, result)
        else:
            body_out = phys_body
            result_out = result

    with jax.named_scope("props"):
        ms = jax.vmap(_max_speed, in_axes=(s_axis,))(stats) if s_axis == 0 else _max_speed(stats)
        # BoatProp runs in LateUpdate, "after all physics": the speeds are the step's result
        # (after the applier and collisions; a cheap-tier boat's fallback velocity).
        v_h = wm.safe_norm(wm.flatten_y(body_out.velocity))
        v_all = wm.safe_norm(body_out.velocity)
        prop_state = jax.vmap(props.prop_step, in_axes=(s_axis, 0, 0, 0, 0, 0, None))(
            stats.props,
            state.props,
            dyn.throttle,
            dyn.turning,
            wm.safe_div(v_all, ms),
            wm.safe_div(v_h, ms),
            dt,
        )

    new_state = FleetState(
        step=n + 1,
        body=body_out,
        forces=fstate,
        last=result_out,
        dynamics=dyn,
        npc=npc_state,
        tier=tier,
        props=prop_state,
        sea=sea_state,
        chase=chase,
        mjx=mjx_state,
    )
    shown_force = jnp.where(simulated[:, None], result_out.force, 0.0)
    shown_torque = jnp.where(simulated[:, None], result_out.torque, 0.0)
    outputs = {
        "time": (n + 1).astype(fdt) * jnp.asarray(dt, fdt),
        "position": body_out.position,
        "rotation": body_out.rotation,
        "velocity": body_out.velocity,
        "angular_velocity": body_out.angular_velocity,
        "submerged_ratio": jnp.where(simulated, result_out.submerged_ratio, 0.0),
        "force": shown_force,
        "torque": shown_torque,
        "throttle": dyn.throttle,
        "turning": dyn.turning,
        "npc_state": npc_state.state,
        "lod_tier": tier,
        "prop_angle": prop_state.angle,
        "amplitude": sea_state.active.amplitude_multiplier,
        "tweener_phase": sea_state.phase,
        "lod_overflow": jnp.asarray(lod_overflow, jnp.int32),
        "collision_overflow": (
            coll_stats.overflow if coll_stats is not None else jnp.zeros((), jnp.int32)
        ),
    }
    return new_state, outputs


@struct.dataclass
class CheapInputs:
    """What the cheap tiers read in a step, for N boats: the step count and time ``t`` (s),
    every boat's ``body`` before the step, its steering target ``steer_xz [N, 2]`` (m), whether
    it makes the NPC fallback move (``moving [N]``) or is an NPC at all (``is_npc [N]``),
    whether it aligns to the triangle targets (``is_tri [N]``) and its tier (``tier [N]``)."""

    step: Array
    t: Array
    body: BodyState
    steer_xz: Array
    moving: Array
    is_npc: Array
    is_tri: Array
    tier: Array


def _lod_kernel_mode(config: FleetConfig, s_axis, l_axis, dtype) -> str | None:
    """The form of :mod:`wavejax.lod_kernel` for this fleet ("auto", "interpret") or ``None``
    for the ``jnp`` path: the sampling asks for kernels, the height mode is iterated, and the
    stats and the sea are the fleet's (the kernel reads them as one set of scalars)."""
    cfg = config.sampling
    mode = waves.kernel_mode(cfg, dtype)
    if mode == "auto" and not lod_kernel.ON_AUTO:
        return None
    if cfg.height_mode != waves.HEIGHT_ITERATE or s_axis is not None or l_axis is not None:
        return None
    return mode


def _cheap_move(config, stats, s_axis, x: CheapInputs):
    """``(position [N, 3], yaw [N])`` after the cheap tiers' move: the NPC fallback move for
    ``moving`` boats, standing still for the other NPCs, a coast with the horizontal velocity
    for boats without an NPC driver; the height is the old one (SimpleWaterAlign sets it)."""
    dt = config.dt
    body, moving, is_npc = x.body, x.moving, x.is_npc
    # SimpleWaterAlign keeps the yaw as the rotation's twist about +Y (SPEC §11 "swing-twist"):
    # the twist, not the heading angle, so that a tilted boat that does not turn keeps its
    # rotation.
    yaw_now = wm.twist_yaw(body.rotation)
    xz_new, yaw_new = jax.vmap(drivers.fallback_move, in_axes=(s_axis, 0, 0, None, 0))(
        stats.npc, body, x.steer_xz, dt, yaw_now
    )
    xz_now = body.position[:, jnp.asarray([0, 2])]
    coast = xz_now + body.velocity[:, jnp.asarray([0, 2])] * dt
    xz_new = jnp.where(moving[:, None], xz_new, jnp.where(is_npc[:, None], xz_now, coast))
    yaw_new = jnp.where(moving, yaw_new, yaw_now)
    # Materialise the move: XLA:CPU would otherwise recompute it inside every component of the
    # quaternions built from it (a concatenate fusion per output slice).
    xz_new, yaw_new = _materialise(x.step >= 0, (xz_new, yaw_new))
    return jnp.stack([xz_new[:, 0], body.position[:, 1], xz_new[:, 1]], -1), yaw_new


def _cheap_tiers(
    config: FleetConfig, stats, s_axis, layers, l_axis, x: CheapInputs
) -> tuple[BodyState, Array]:
    """Every boat's cheap-tier body (the fleet step keeps the cheap boats'), and the count of
    tier-1 boats that did not fit the triangle buffer: the NPC fallback move for ``moving``
    boats (standing still for the other NPCs, a coast with the horizontal velocity for boats
    without an NPC driver), then SimpleWaterAlign toward the single-point target, or the
    triangle's for the boats in ``is_tri``."""
    n_boats = x.tier.shape[0]
    pos_new, yaw_new = _cheap_move(config, stats, s_axis, x)
    # Every boat gets the single-point target (one height query); the boats in triangle mode
    # (tier 1, or a tier-0 boat that did not fit the physics buffer) get the triangle's (three
    # more), computed in a buffer of lod_triangle_capacity rows when that is set, so that
    # single-point boats cost one query, not four.
    target_h = jax.vmap(lod.single_target, in_axes=(s_axis, 0, l_axis, None, None))(
        stats.lod, pos_new, layers, x.t, config.sampling
    )
    ident = wm.quat_identity((n_boats,), dtype=pos_new.dtype)
    tri = _triangle_points_of(stats, s_axis)
    rows, put, _, tri_overflow = _triangle_rows(config, x)
    tri_h, tri_sw = _triangle_targets(
        config,
        rows(pos_new),
        rows(yaw_new),
        layers if l_axis is None else rows(layers),
        l_axis,
        x.t,
        tri if s_axis is None else rows(tri),
        s_axis,
    )
    target_h, target_sw = put((target_h, ident), (tri_h, tri_sw))
    body = _aligned_body(config, stats.lod, s_axis, x.body, pos_new, yaw_new, target_h, target_sw)
    return body, tri_overflow


def _triangle_rows(config: FleetConfig, x: CheapInputs):
    """``(rows, put, held, overflow)`` for the boats in ``x.is_tri``: ``rows(tree)`` their rows
    of ``[N, ...]`` leaves and ``put(base, new)`` those rows written over ``base`` (a buffer of
    ``lod_triangle_capacity`` rows when that is below N, else every boat and a select), the
    boats that get the triangle targets (``held [N]``) and how many tier-1 boats did not fit the
    buffer. (A caller that needs only ``held`` and the count leaves the buffer's gather and
    scatter unused, and XLA drops them.)"""
    n_boats = x.tier.shape[0]
    cap = config.lod_triangle_capacity
    if 0 < cap < n_boats:
        rows, put, in_buf = _compaction(x.is_tri, cap)
        # Counted once per boat: a tier-0 boat already counted for the physics buffer is not
        # counted again when it also misses this one.
        return rows, put, in_buf, jnp.sum(x.is_tri & ~in_buf & (x.tier != 0))
    return (
        (lambda tree: tree),
        (lambda base, new: _select(x.is_tri, new, base)),
        x.is_tri,
        jnp.zeros((), jnp.int32),
    )


def _aligned_body(config, lod_params, s_axis, body, pos_new, yaw_new, target_h, target_sw):
    """SimpleWaterAlign toward ``(target_h [B], target_sw [B, 4])`` from the pose of ``body``
    (its state: see FleetState) for B boats moved to ``pos_new`` with yaw ``yaw_new``: the cheap
    body, its velocity ``(pose − position) / dt`` and no angular velocity."""
    dt = config.dt
    align = jax.vmap(lod.follow_targets, in_axes=(s_axis, 0, 0, 0, 0, None))(
        lod_params, lod.init_align(body.position, body.rotation), target_h, target_sw, yaw_new, dt
    )
    pos = pos_new.at[:, 1].set(align.height)
    vel = (pos - body.position) / dt
    return BodyState(
        position=pos, rotation=align.rotation, velocity=vel, angular_velocity=jnp.zeros_like(vel)
    )


def _cheap_tiers_kernel(
    mode: str, config: FleetConfig, stats, layers, x: CheapInputs
) -> tuple[BodyState, Array]:
    """:func:`_cheap_tiers` in one pass of :func:`lod_kernel.cheap_tiers` over the fleet (the
    fleet shares its stats and sea). The triangle boats are those the triangle buffer of
    :func:`_cheap_tiers` would hold (the first ``lod_triangle_capacity`` of them), so both paths
    give the same targets and overflow count; no buffer is gathered or scattered. While a radial
    layer is active, and wherever the program is not lowered for CUDA under "auto", the values
    are :func:`_cheap_tiers`' own."""
    body, t = x.body, x.t
    fdt = body.position.dtype
    dtj = jnp.asarray(config.dt, fdt)
    lp = stats.lod
    tri = _triangle_points_of(stats, None)  # (0, 0, hz), (−hx, 0, −hz), (hx, 0, −hz)
    bob = lp.bob_amplitude * jnp.sin(2.0 * jnp.pi * lp.bob_frequency * t + lp.bob_phase)
    scalars = jnp.zeros((lod_kernel.SCALARS,), fdt)
    for i, v in (
        (lod_kernel.P_DT, dtj),
        (lod_kernel.P_MOVE, stats.npc.fallback_move_speed * dtj),
        (lod_kernel.P_TURN, stats.npc.fallback_turn_speed * dtj),
        (lod_kernel.P_BLEND, wm.exp_blend(dtj, lp.align_speed)),
        (lod_kernel.P_BOB, bob),
        (lod_kernel.P_HX, tri[2, 0]),
        (lod_kernel.P_HZ, tri[0, 2]),
    ):
        scalars = scalars.at[i].set(v)
    move = jnp.where(
        x.moving,
        lod_kernel.MOVE_NPC,
        jnp.where(x.is_npc, lod_kernel.MOVE_STILL, lod_kernel.MOVE_COAST),
    ).astype(jnp.int32)
    _, _, in_buf, overflow = _triangle_rows(config, x)

    def kernel(packed):
        pos, vel, rot = lod_kernel.cheap_tiers(
            packed,
            scalars,
            body.position,
            body.rotation,
            body.velocity,
            x.steer_xz.astype(fdt),
            move,
            in_buf.astype(jnp.int32),
            iterations=config.sampling.height_iterations,
            tile=waves.TILE,
            approx=mode != "interpret",
            interpret=mode == "interpret",
        )
        return BodyState(
            position=pos, rotation=rot, velocity=vel, angular_velocity=jnp.zeros_like(vel)
        )

    def reference():
        return _cheap_tiers(config, stats, None, layers, None, x)[0]

    def run(t):
        return waves.with_directional_pack(layers, t, kernel, reference)

    if mode == "interpret":
        return run(t), overflow
    return jax.lax.platform_dependent(t, cuda=run, default=lambda t: reference()), overflow


@functools.partial(jax.custom_jvp, nondiff_argnums=(0, 1))
def _cheap_tiers_fast(mode, config, stats, layers, x):
    """:func:`_cheap_tiers_kernel`, differentiated as :func:`_cheap_tiers` (the kernel has no
    derivatives of its own: the tuner's gradients go through the ``jnp`` path)."""
    return _cheap_tiers_kernel(mode, config, stats, layers, x)


@_cheap_tiers_fast.defjvp
def _cheap_tiers_fast_jvp(mode, config, primals, tangents):
    def ref(stats, layers, x):
        return _cheap_tiers(config, stats, None, layers, None, x)

    _, tan = jax.jvp(ref, primals, tangents)
    return _cheap_tiers_kernel(mode, config, *primals), tan


def _triangle_points_of(stats, s_axis):
    """The triangle probe preset per boat ``[N, 3, 3]`` (per-boat stats) or shared ``[3, 3]``."""
    if s_axis == 0:
        return jax.vmap(triangle_points, in_axes=(s_axis,))(stats.hull)
    return triangle_points(stats.hull)


def _triangle_targets(config: FleetConfig, position, yaw, layers, l_axis, t, tri, s_axis):
    """SimpleWaterAlign's triangle targets ``(height [B], swing [B, 4])`` for B boats.

    With one shared sea the 3·B heights are queried as one ``[3, B]`` batch: boats along the
    minor axis, where XLA:CPU vectorises (a ``[B, 3]`` batch ran 10× slower per query here)."""
    pts = jax.vmap(lod.triangle_world_points, in_axes=(0, 0, s_axis))(position, yaw, tri)
    if l_axis is None:
        xz = jnp.swapaxes(pts[..., jnp.asarray([0, 2])], 0, 1)  # [3, B, 2]
        h = waves.height(layers, xz, t, config.sampling).T  # [B, 3]
    else:
        h = jax.vmap(waves.height, in_axes=(l_axis, 0, None, None))(
            layers, pts[..., jnp.asarray([0, 2])], t, config.sampling
        )
    return jax.vmap(lod.triangle_plane)(position, pts, h)


def _max_speed(st: boats.BoatStats) -> Array:
    return dynamics.max_speed(st.hull, st.dynamics, st.forces.forward_drag, st.forces.drag_mode)


def _rollout_inputs(state: FleetState, inputs: FleetInputs | None):
    """``(inputs, per_step)``: :func:`no_inputs` when none are given, and whether they carry a
    leading time axis (``override [T, N]``)."""
    if inputs is None:
        inputs = no_inputs(state.tier.shape[0], state.body.position.dtype)
    return inputs, jax.tree_util.tree_leaves(inputs.override)[0].ndim == 2


def _pick(out: dict, outputs: tuple[str, ...] | None) -> dict:
    """The step's outputs named in ``outputs`` (all of them for ``None``)."""
    return out if outputs is None else {k: out[k] for k in outputs}


def rollout(
    config: FleetConfig,
    params: FleetParams,
    state: FleetState,
    num_steps: int,
    inputs: FleetInputs | None = None,
    outputs: tuple[str, ...] | None = None,
):
    """Scan ``step`` for ``num_steps`` steps. ``inputs``: one FleetInputs used every step, or one
    with a leading time axis ``[num_steps]``; default :func:`no_inputs`. ``outputs``: the output
    names to stack (default all). Returns ``(final_state, {name: [T, ...]})``.

    SPEC §12's order, ``rollout(config, params, state, inputs, n)``, is accepted too: the two
    are told apart by type (a FleetInputs or an int)."""

    def is_count(x):
        return isinstance(x, (int, np.integer)) and not isinstance(x, bool)

    if isinstance(num_steps, FleetInputs) or (num_steps is None and is_count(inputs)):
        num_steps, inputs = inputs, num_steps
    if not is_count(num_steps):
        raise TypeError(f"fleet.rollout: the step count must be an int, got {num_steps!r}")
    inputs, per_step = _rollout_inputs(state, inputs)

    def body_fn(s, x):
        s, out = step(config, params, s, x if per_step else inputs)
        return s, _pick(out, outputs)

    xs = inputs if per_step else None
    return jax.lax.scan(body_fn, state, xs, length=num_steps)


def rollout_upto(
    config: FleetConfig,
    params: FleetParams,
    state: FleetState,
    max_steps: int,
    num_steps: Array,
    inputs: FleetInputs | None = None,
    outputs: tuple[str, ...] | None = None,
):
    """:func:`rollout` for ``num_steps`` steps, a traced count ``0 <= num_steps <= max_steps``:
    one compiled program serves every count up to ``max_steps`` (``wavejax run``'s last, shorter
    chunk runs through its other chunks' executable instead of compiling one of its own). A
    while loop with that trip count writes each step's outputs into ``[max_steps, ...]``
    buffers; the rows from ``num_steps`` on are zeros. ``inputs`` as in :func:`rollout` (a
    time axis is ``[max_steps]``). Returns ``(final_state, {name: [max_steps, ...]})``: for
    ``num_steps = max_steps`` the values of ``rollout(..., max_steps, ...)`` (a larger count runs
    ``max_steps``: the buffers hold no more). Forward only: a while loop has no reverse-mode
    derivative (for gradients, :func:`rollout` or ``tune.checkpointed_rollout``)."""
    max_steps = int(max_steps)
    inputs, per_step = _rollout_inputs(state, inputs)

    # Jitted so that the step is traced once: eval_shape (the output buffers' shapes) fills the
    # trace cache that the loop body's call, with the same argument types, then reuses.
    @jax.jit
    def one(p, s, i, inp):
        inp = jax.tree_util.tree_map(lambda x: x[i], inp) if per_step else inp
        s, out = step(config, p, s, inp)
        return s, _pick(out, outputs)

    count = jax.ShapeDtypeStruct((), jnp.int32)
    shapes = jax.eval_shape(one, params, state, count, inputs)[1]
    bufs = jax.tree_util.tree_map(lambda a: jnp.zeros((max_steps,) + a.shape, a.dtype), shapes)

    def body(i, carry):
        s, b = carry
        s, out = one(params, s, jnp.asarray(i, jnp.int32), inputs)
        return s, jax.tree_util.tree_map(lambda buf, y: buf.at[i].set(y), b, out)

    n = jnp.minimum(jnp.asarray(num_steps, jnp.int32), max_steps)
    return jax.lax.fori_loop(0, n, body, (state, bufs))


@functools.partial(jax.jit, static_argnums=(0, 3), static_argnames=("outputs",))
def rollout_jit(
    config: FleetConfig,
    params: FleetParams,
    state: FleetState,
    num_steps: int,
    inputs: FleetInputs | None = None,
    outputs: tuple[str, ...] | None = None,
):
    """``rollout`` under jit (``config`` and ``num_steps`` static)."""
    return rollout(config, params, state, num_steps, inputs, outputs)


step_jit = jax.jit(step, static_argnums=(0,))


# ----------------------------------------------------------------------------- initial state


@functools.partial(jax.jit, static_argnums=(0, 1, 2, 3, 4))
def _initial_result(
    dt: float, sampling, features, s_axis, l_axis, stats, layers, env, bodies: BodyState, fstate
) -> ForceResult:
    """Every boat's ForceResult at its initial pose (water at t = 0, no pending forces).

    Jitted at module level and keyed only on what WaterForces reads (``dt``, the sampling
    config, the force features, the batch axes) and the shapes, so that loading a scenario again
    (a resumed run, a test), or another scenario with the same boats, reuses the compiled program
    instead of compiling a new closure; op-by-op dispatch of the vmapped force computation would
    be very slow on the host."""
    n = bodies.position.shape[0]
    fdt = bodies.position.dtype
    zero_p = Pending.zeros((n,), fdt)

    def first(st, lay, b, fs, pend):
        res, _ = forces.compute_forces(
            st.hull,
            st.forces,
            st.filters,
            b,
            lay,
            jnp.zeros((), fdt),
            fs,
            pend,
            dt,
            sampling,
            env,
            features,
        )
        return res

    return jax.vmap(first, in_axes=(s_axis, l_axis, 0, 0, 0))(stats, layers, bodies, fstate, zero_p)


def init_state(
    config: FleetConfig,
    params: FleetParams,
    bodies: BodyState,
    reference,
    ring_size: int = forces.DEFAULT_RING_SIZE,
    chase=None,
    mjx_state=None,
    tiers=None,
) -> FleetState:
    """The state before step 0. ``bodies`` [N]; ``reference`` the sea's reference WaveProfile.

    The initial ``last`` ForceResult is evaluated at the initial pose (water at t = 0, no pending
    forces, filters applied, force-state not advanced), so step 0's dynamics read it too (SPEC §8).
    """
    n = bodies.position.shape[0]
    frames = params.stats.forces.wave_push_smoothing_frames
    if not isinstance(frames, jax.core.Tracer):
        # A ring shorter than a boat's smoothing window would average fewer frames than asked
        # (the loader sizes it; params built in code are checked here).
        need = forces.ring_size_for(params.stats.forces)
        if need > int(ring_size):
            raise ValueError(
                f"fleet.init_state: wave_push_smoothing_frames reaches {need} but ring_size is "
                f"{int(ring_size)} (rule: ring_size >= every boat's wave_push_smoothing_frames; "
                "pass ring_size=forces.ring_size_for(params.stats.forces))"
            )
    tier = jnp.zeros((n,), jnp.int32) if tiers is None else jnp.asarray(tiers, jnp.int32)
    stats, s_axis = _boat_axis(params.stats, n)
    sea_state, fstate, layers, dyn, npc, pst = _initial_parts(
        config, int(ring_size), s_axis, params, stats.props, bodies, reference
    )
    last = _initial_result(
        config.dt,
        config.sampling,
        config.features,
        s_axis,
        _layers_axis(config),
        stats,
        layers,
        params.env,
        bodies,
        fstate,
    )
    return FleetState(
        step=jnp.zeros((), jnp.int32),
        body=bodies,
        forces=fstate,
        last=last,
        dynamics=dyn,
        npc=npc,
        tier=tier,
        props=pst,
        sea=sea_state,
        chase=chase,
        mjx=mjx_state,
    )


@functools.partial(jax.jit, static_argnums=(0, 1, 2))
def _initial_parts(
    config: FleetConfig,
    ring_size: int,
    s_axis,
    params: FleetParams,
    prop_stats: props.PropParams,
    bodies: BodyState,
    reference,
):
    """The initial state's arrays other than the first ForceResult, as one program: run op by op
    they were about a hundred small compiles a new fleet size, seconds of every load.
    ``prop_stats`` are the boats' PropParams along ``s_axis`` (see :func:`_boat_axis`)."""
    n = bodies.position.shape[0]
    fdt = bodies.position.dtype
    sea_state = sea.init_sea(reference, params.sea)
    fs0 = forces.init_force_state(ring_size, fdt)
    fstate = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (n,) + x.shape), fs0)
    layers, _ = _layers_for(config, params, sea_state, bodies.position)
    dyn = jax.vmap(dynamics.init_dynamics_state)(bodies)
    npc = jax.vmap(drivers.init_npc_state)(params.route)
    pst = (
        jax.vmap(props.init_props, in_axes=(s_axis,))(prop_stats)
        if s_axis == 0
        else jax.tree_util.tree_map(
            lambda x: jnp.broadcast_to(x, (n,) + x.shape), props.init_props(prop_stats)
        )
    )
    return sea_state, fstate, layers, dyn, npc, pst


__all__ = [
    "FleetConfig",
    "FleetParams",
    "FleetState",
    "FleetInputs",
    "InputTracks",
    "step",
    "rollout",
    "rollout_jit",
    "rollout_upto",
    "step_jit",
    "init_state",
    "no_inputs",
    "triangle_points",
    "DRIVER_INPUT",
    "DRIVER_NPC",
    "DRIVER_NONE",
    "DRIVER_POLICY",
]

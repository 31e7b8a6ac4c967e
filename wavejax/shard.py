"""The fleet axis sharded over devices with JAX's own sharding (SPEC §12, issue 11).

One program, many devices: the boats are split over a 1-D :class:`jax.sharding.Mesh` with the
axis name ``"boats"``; every array with a leading boat axis gets ``NamedSharding(mesh,
P("boats"))`` (its trailing axes whole on each device) and every shared array (the sea state, the
per-type stats of leading axis 1, the obstacles and influence areas, the navigation grid and its
fields, the chase fields, the step counter) is replicated. The fleet step itself is not changed or
copied: :func:`sharded_rollout` is :func:`wavejax.fleet.rollout` under ``jit`` with the in and out
arrays constrained to those shardings, and XLA's GSPMD partitioner splits the program. What
crosses shards is inserted by the partitioner, not written here: the boat–boat broad phase (a sort
of the whole fleet by grid cell, the neighbour reads and the scatter-adds of the pushes), the
shared chase target (``body.position[chase_boats]``), the wave manager's reference boat, the LOD
reference boat and the compaction of ``lod.capacity``.

    mesh = shard.fleet_mesh()                       # every device: one shard per device
    params, state = shard.shard_fleet(config, params, state, mesh, pad=True)
    final, outs = shard.sharded_rollout(config, params, state, 100, mesh=mesh)
    outs = shard.unpad(outs, n_real, axis=1)        # drop the inert boats again

The number of boats must divide by the number of devices. :func:`shard_fleet` refuses a fleet
that does not, unless ``pad=True``: then :func:`pad_fleet` appends inert boats first (copies of
boat 0's type with driver ``none``, at rest, in a row far beyond every boat and obstacle, so that
no real boat ever meets one; they are simulated like any boat and cost their share of the work).
Real boats keep their indices, so ``player``, ``lod_reference`` and ``chase_boats`` are unchanged;
:func:`unpad` drops the extra rows of states and outputs.

Several hosts: call ``jax.distributed.initialize()`` (coordinator address, process count and id,
or the cluster's environment) in every process before anything else touches JAX, build the same
fleet in every process (same scenario, same seed), then call :func:`fleet_mesh` (it spans the
devices of every process) and :func:`shard_fleet`: each process places only the rows of its own
devices (``jax.make_array_from_callback``). Outputs are global arrays; read them per process with
``addressable_shards`` or gather them with ``jax.experimental.multihost_utils``.

Changing the mesh (its devices or size) recompiles, like any static argument; new param and state
values on the same mesh never do.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import AxisType, Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from wavejax import drivers, dynamics, fleet, forces, lod
from wavejax.body import BodyState

AXIS = "boats"

__all__ = [
    "AXIS",
    "fleet_mesh",
    "num_boats",
    "state_specs",
    "params_specs",
    "inputs_specs",
    "output_specs",
    "shardings",
    "place",
    "shard_fleet",
    "shard_inputs",
    "pad_fleet",
    "pad_inputs",
    "unpad",
    "sharded_step",
    "sharded_rollout",
]

# Which fields of the fleet's containers carry a leading boat axis ("boat"), are shared by the
# fleet ("shared"), or hold per-boat values or broadcast ones ("either": a leaf whose leading axis
# is N is per boat, any other is shared). Every field must be listed: a new field fails loudly.
_STATE_FIELDS = {
    "step": "shared",
    "body": "boat",
    "forces": "boat",
    "last": "boat",
    "dynamics": "boat",
    "npc": "boat",
    "tier": "boat",
    "align": "boat",
    "props": "boat",
    "sea": "shared",
    "chase": "shared",
    "mjx": "boat",
}
_PARAMS_FIELDS = {
    "stats": "stats",
    "driver": "boat",
    "route": "boat",
    "route_index": "boat",
    "chase_slot": "boat",
    "chase_boats": "shared",
    "tracks": "boat",
    "sea": "shared",
    "areas": "shared",
    "obstacles": "shared",
    "collision": "either",
    "env": "shared",
    "nav_grid": "shared",
    "nav_route_fields": "shared",
    "sea_point": "shared",
    "policy": "shared",  # a learned driver's network weights, one copy per device
}
_INPUTS_FIELDS = {
    "override": "boat",
    "throttle": "boat",
    "turning": "boat",
    "boost_thrust": "boat",
    "boost_torque_reduction": "boat",
    "anchor": "boat",
    "npc_command": "boat",
    "commands": "boat",
    "external": "boat",
    "sea": "shared",
}
# Outputs of fleet.step that are one value for the whole fleet; every other output is per boat.
SHARED_OUTPUTS = frozenset(
    {"time", "amplitude", "tweener_phase", "lod_overflow", "collision_overflow"}
)


# ----------------------------------------------------------------------------- mesh


def fleet_mesh(devices: Sequence[jax.Device] | int | None = None) -> Mesh:
    """A 1-D mesh with the axis ``"boats"`` over ``devices`` (default: every device, of every
    process; an int: the first that many). The axis is ``AxisType.Auto``: the partitioner
    (GSPMD) propagates shardings through the step (``jax.make_mesh``'s default, Explicit,
    would make every cross-shard gather of the step a type error)."""
    if devices is None:
        devices = jax.devices()
    elif isinstance(devices, int):
        all_devices = jax.devices()
        if not 1 <= devices <= len(all_devices):
            raise ValueError(f"asked for a mesh of {devices} devices, {len(all_devices)} exist")
        devices = all_devices[:devices]
    devices = list(devices)
    return jax.make_mesh((len(devices),), (AXIS,), axis_types=(AxisType.Auto,), devices=devices)


def num_boats(state: fleet.FleetState) -> int:
    """N, the fleet's boat count (the leading axis of ``state.tier``)."""
    return int(state.tier.shape[0])


# ----------------------------------------------------------------------------- specs


def _boat_spec(x, n: int, lead: tuple, where: str):
    shape = np.shape(x)
    k = len(lead)
    if len(shape) <= k or shape[k] != n:
        raise ValueError(f"{where}: expected a boat axis of {n} at position {k}, got shape {shape}")
    return P(*lead, AXIS)


def _field_specs(obj, table: dict[str, str], n: int, lead: tuple, name: str):
    """The PartitionSpec pytree of one container (same structure, a spec per leaf)."""
    known = {f.name for f in dataclasses.fields(obj) if not f.metadata.get("static", False)}
    missing = known - set(table)
    if missing:
        raise TypeError(
            f"wavejax.shard does not know how to place {name}.{sorted(missing)}: "
            f"add them to its field table"
        )
    out = {}
    for fname in known:
        kind = table[fname]
        sub = getattr(obj, fname)
        where = f"{name}.{fname}"
        if kind == "stats":
            leaves = jax.tree_util.tree_leaves(sub)
            lead_n = np.shape(leaves[0])[len(lead)] if leaves else 1
            kind = "boat" if lead_n == n and n > 1 else "shared"
            if lead_n not in (1, n):
                raise ValueError(f"{where}: a leading axis of {lead_n}, expected {n} or 1")
        if kind == "boat":
            out[fname] = jax.tree_util.tree_map(
                lambda x, where=where: _boat_spec(x, n, lead, where), sub
            )
        elif kind == "shared":
            out[fname] = jax.tree_util.tree_map(lambda x: P(), sub)
        else:  # either

            def spec(x):
                s = np.shape(x)
                return P(*lead, AXIS) if len(s) > len(lead) and s[len(lead)] == n else P()

            out[fname] = jax.tree_util.tree_map(spec, sub)
    return obj.replace(**out)


def state_specs(state: fleet.FleetState) -> fleet.FleetState:
    """A FleetState of PartitionSpecs: ``P("boats")`` for per-boat leaves, ``P()`` for shared."""
    return _field_specs(state, _STATE_FIELDS, num_boats(state), (), "FleetState")


def params_specs(params: fleet.FleetParams, n: int) -> fleet.FleetParams:
    """A FleetParams of PartitionSpecs for a fleet of ``n`` boats. BoatStats of leading axis 1
    (one type, broadcast) are replicated; of leading axis N, sharded."""
    return _field_specs(params, _PARAMS_FIELDS, n, (), "FleetParams")


def inputs_specs(inputs: fleet.FleetInputs, n: int) -> fleet.FleetInputs:
    """A FleetInputs of PartitionSpecs: one step's inputs (``[N, ...]``), or a time series
    (``[T, N, ...]``, the boat axis second); the sea commands are replicated."""
    per_step = np.ndim(inputs.override) == 2
    return _field_specs(inputs, _INPUTS_FIELDS, n, (None,) if per_step else (), "FleetInputs")


def output_specs(outputs: dict[str, Any], stacked: bool = True) -> dict[str, P]:
    """PartitionSpecs of ``fleet.step``'s outputs: per-boat outputs along the boat axis (second
    when ``stacked`` by a rollout ``[T, N, ...]``), fleet-wide ones replicated."""
    lead = (None,) if stacked else ()
    return {k: (P() if k in SHARED_OUTPUTS else P(*lead, AXIS)) for k in outputs}


def shardings(mesh: Mesh, specs):
    """The NamedSharding pytree of a PartitionSpec pytree on ``mesh``."""
    return jax.tree_util.tree_map(
        lambda s: NamedSharding(mesh, s), specs, is_leaf=lambda s: isinstance(s, P)
    )


# ----------------------------------------------------------------------------- placement


def _check_divisible(n: int, mesh: Mesh) -> None:
    d = mesh.shape[AXIS]
    if n % d:
        extra = -n % d
        raise ValueError(
            f"a fleet of {n} boats does not divide over {d} devices: pass pad=True to "
            f"shard_fleet (or call shard.pad_fleet) to add {extra} inert boats, or change the "
            f"fleet size to a multiple of {d}"
        )


def _put(x, sharding: NamedSharding):
    if jax.process_count() == 1:
        return jax.device_put(x, sharding)
    host = np.asarray(x)  # every process holds the whole fleet; each places its own rows
    return jax.make_array_from_callback(host.shape, sharding, lambda idx: host[idx])


def place(tree, specs, mesh: Mesh):
    """``jax.device_put`` every leaf of ``tree`` with its spec from ``specs`` on ``mesh``."""
    sh = shardings(mesh, specs)
    return jax.tree_util.tree_map(_put, tree, sh)


def shard_fleet(
    config: fleet.FleetConfig,
    params: fleet.FleetParams,
    state: fleet.FleetState,
    mesh: Mesh,
    *,
    pad: bool = False,
) -> tuple[fleet.FleetParams, fleet.FleetState]:
    """Place ``params`` and ``state`` on ``mesh``: per-boat leaves split along the boat axis,
    shared leaves replicated. N must divide by the mesh size; with ``pad=True`` inert boats are
    appended first (:func:`pad_fleet`), else a fleet that does not divide is refused."""
    n = num_boats(state)
    d = mesh.shape[AXIS]
    if n % d and pad:
        params, state = pad_fleet(config, params, state, d)
        n = num_boats(state)
    _check_divisible(n, mesh)
    return place(params, params_specs(params, n), mesh), place(state, state_specs(state), mesh)


def shard_inputs(inputs: fleet.FleetInputs, mesh: Mesh) -> fleet.FleetInputs:
    """Place one step's inputs (or a ``[T]`` series of them) on ``mesh``. Inputs built for the
    real fleet are padded with "no input" rows when the fleet was padded: pass the padded size
    through :func:`pad_inputs` first."""
    n = int(np.shape(inputs.override)[-1])
    _check_divisible(n, mesh)
    return place(inputs, inputs_specs(inputs, n), mesh)


# ----------------------------------------------------------------------------- padding


def _far_row(
    params: fleet.FleetParams, state: fleet.FleetState, count: int, config: fleet.FleetConfig
) -> np.ndarray:
    """Positions ``[count, 3]`` for inert boats: a row along +x beyond every boat and obstacle."""
    pos = np.asarray(state.body.position, np.float64)
    reach = float(np.max(np.abs(pos[:, [0, 2]]))) if pos.size else 0.0
    o = params.obstacles
    parts = []
    if o is not None:
        for c, r in (
            (o.sphere_center, o.sphere_radius),
            (o.capsule_a, o.capsule_radius),
            (o.capsule_b, o.capsule_radius),
        ):
            c, r = np.asarray(c, np.float64), np.asarray(r, np.float64)
            if c.size:
                parts.append(np.max(np.abs(c[:, [0, 2]]), axis=-1) + r)
        c = np.asarray(o.box_center, np.float64)
        if c.size:
            parts.append(
                np.max(np.abs(c[:, [0, 2]]), axis=-1)
                + np.linalg.norm(np.asarray(o.box_half_extents, np.float64), axis=-1)
            )
    for p in parts:
        if p.size:
            reach = max(reach, float(np.max(p)))
    size = np.asarray(params.stats.hull.size, np.float64).reshape(-1, 3)
    diag = float(np.max(np.linalg.norm(size, axis=-1)))
    spacing = max(2.0 * config.broad_phase.cell_size, 2.0 * diag) + 10.0
    x0 = reach + 1000.0 + spacing
    return np.stack([x0 + spacing * np.arange(count), np.zeros(count), np.zeros(count)], -1)


def pad_fleet(
    config: fleet.FleetConfig, params: fleet.FleetParams, state: fleet.FleetState, multiple: int
) -> tuple[fleet.FleetParams, fleet.FleetState]:
    """Append inert boats so that N becomes a multiple of ``multiple``.

    An inert boat has boat 0's stats, driver ``none``, no chase target, no route, and starts at
    rest (upright, at height 0) in a row along +x, 1 km beyond the farthest boat or obstacle and
    at least ``2 · cell_size`` apart, so no boat–boat pair with a real boat (or another inert
    boat) can form and the broad phase's capacities are not touched. Its state is that of a
    fresh boat at rest (as :func:`wavejax.fleet.init_state` makes it, but with a zero ``last``
    ForceResult, so nothing is compiled here). Real boats keep their indices; the shared state
    (sea, chase fields, step) is unchanged, so a running fleet can be padded too. Not for the
    MJX applier (its model is built for a fixed N): build that fleet with a multiple of the
    device count instead.
    """
    n = num_boats(state)
    extra = -n % int(multiple)
    if extra == 0:
        return params, state
    if config.applier != fleet.APPLIER_MANUAL:
        raise ValueError(
            "pad_fleet: the MJX applier is built for a fixed number of boats; build "
            "the scenario with a multiple of the device count instead"
        )
    fdt = state.body.position.dtype

    def first(x):
        x = jnp.asarray(x)
        return jnp.repeat(x[:1], extra, axis=0)

    pspec = params_specs(params, n)
    is_boat = jax.tree_util.tree_map(lambda s: s != P(), pspec, is_leaf=lambda s: isinstance(s, P))
    sub = jax.tree_util.tree_map(lambda x, b: first(x) if b else x, params, is_boat)
    sub = sub.replace(
        driver=jnp.full((extra,), fleet.DRIVER_NONE, jnp.int32),
        chase_slot=jnp.full((extra,), -1, jnp.int32),
        route=sub.route.replace(count=jnp.zeros_like(sub.route.count)),
    )
    pos = _far_row(params, state, extra, config)
    bodies = BodyState(
        position=jnp.asarray(pos, fdt),
        rotation=jnp.tile(jnp.asarray([1.0, 0.0, 0.0, 0.0], fdt), (extra, 1)),
        velocity=jnp.zeros((extra, 3), fdt),
        angular_velocity=jnp.zeros((extra, 3), fdt),
    )
    new_params = jax.tree_util.tree_map(
        lambda a, b, boat: (
            jnp.concatenate([jnp.asarray(a), jnp.asarray(b).astype(jnp.asarray(a).dtype)], 0)
            if boat
            else a
        ),
        params,
        sub,
        is_boat,
    )
    # The inert boats' state: what init_state gives a boat at rest, built without compiling
    # anything; ``last`` (the previous step's ForceResult) is zero: the boat is at rest and its
    # first step computes its forces. A field not named here takes boat 0's rows.
    ring = int(np.shape(state.forces.push_buffer_force)[1])
    fresh = {
        "body": bodies,
        "forces": jax.tree_util.tree_map(
            lambda x: jnp.broadcast_to(x, (extra,) + x.shape), forces.init_force_state(ring, fdt)
        ),
        "last": jax.tree_util.tree_map(lambda x: jnp.zeros_like(first(x)), state.last),
        "dynamics": jax.vmap(dynamics.init_dynamics_state)(bodies),
        "npc": jax.vmap(drivers.init_npc_state)(sub.route),
        "tier": jnp.zeros((extra,), jnp.asarray(state.tier).dtype),
        "align": lod.init_align(bodies.position, bodies.rotation),
        "props": jax.tree_util.tree_map(lambda x: jnp.zeros_like(first(x)), state.props),
    }
    fields = {}
    for f in dataclasses.fields(state):
        cur = getattr(state, f.name)
        if _STATE_FIELDS[f.name] != "boat" or f.name == "mjx" or cur is None:
            continue
        add = fresh.get(f.name)
        if add is None:
            add = jax.tree_util.tree_map(first, cur)
        fields[f.name] = jax.tree_util.tree_map(
            lambda a, b: jnp.concatenate([a, jnp.asarray(b).astype(a.dtype)], 0), cur, add
        )
    return new_params, state.replace(**fields)


def pad_inputs(inputs: fleet.FleetInputs, n_total: int) -> fleet.FleetInputs:
    """Inputs for a padded fleet: the given rows, then "no input" rows up to ``n_total``."""
    per_step = np.ndim(inputs.override) == 2
    ax = 1 if per_step else 0
    n = int(np.shape(inputs.override)[ax])
    extra = n_total - n
    if extra < 0:
        raise ValueError(f"inputs for {n} boats cannot be padded to {n_total}")
    if extra == 0:
        return inputs
    none = fleet.no_inputs(extra, jnp.asarray(inputs.throttle).dtype)
    if per_step:
        t = int(np.shape(inputs.override)[0])
        none = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (t,) + x.shape), none)
    fields = {}
    for f in dataclasses.fields(inputs):
        if _INPUTS_FIELDS[f.name] == "boat":
            fields[f.name] = jax.tree_util.tree_map(
                lambda a, b: jnp.concatenate([jnp.asarray(a), b.astype(jnp.asarray(a).dtype)], ax),
                getattr(inputs, f.name),
                getattr(none, f.name),
            )
    return inputs.replace(**fields)


def unpad(tree, n: int, axis: int = 0):
    """The first ``n`` boats of a state, a params tree or outputs: slices ``axis`` of every leaf
    whose size there exceeds ``n`` (use ``axis=1`` for a rollout's stacked ``[T, N, ...]``
    outputs). Shared leaves of a FleetState or FleetParams are left alone."""
    if isinstance(tree, fleet.FleetState):
        spec = state_specs(tree)
    elif isinstance(tree, fleet.FleetParams):
        spec = params_specs(tree, int(np.shape(tree.driver)[0]))
    else:

        def cut(x):
            s = np.shape(x)
            if len(s) > axis and s[axis] > n:
                return jax.lax.slice_in_dim(x, 0, n, axis=axis)
            return x

        return jax.tree_util.tree_map(cut, tree)
    return jax.tree_util.tree_map(
        lambda x, s: jax.lax.slice_in_dim(x, 0, n, axis=0) if s != P() else x,
        tree,
        spec,
        is_leaf=lambda s: isinstance(s, P),
    )


# ----------------------------------------------------------------------------- programs


def _constrain(tree, specs, mesh: Mesh):
    return jax.lax.with_sharding_constraint(tree, shardings(mesh, specs))


def partitionable(config: fleet.FleetConfig, num_devices: int) -> fleet.FleetConfig:
    """``config`` for a program GSPMD partitions over ``num_devices``: the sampler's and the
    cheap LOD tiers' GPU kernels (``waves.SamplingConfig.gpu_kernel``, Pallas custom calls) have
    no partitioning rule, so GSPMD would gather every boat's points onto each device; on more
    than one device "auto" is "off" (XLA's own fusion of the same formulas, which partitions)."""
    if num_devices > 1 and config.sampling.gpu_kernel == "auto":
        return config.replace(sampling=config.sampling.replace(gpu_kernel="off"))
    return config


@functools.partial(jax.jit, static_argnames=("config", "mesh"))
def sharded_step(
    config: fleet.FleetConfig,
    params: fleet.FleetParams,
    state: fleet.FleetState,
    inputs: fleet.FleetInputs | None = None,
    *,
    mesh: Mesh,
):
    """:func:`wavejax.fleet.step` over ``mesh``: the arguments and results constrained to the
    fleet's shardings (per-boat along ``"boats"``, shared replicated); GSPMD does the rest."""
    n = num_boats(state)
    if inputs is None:
        inputs = fleet.no_inputs(n, state.body.position.dtype)
    params = _constrain(params, params_specs(params, n), mesh)
    state = _constrain(state, state_specs(state), mesh)
    inputs = _constrain(inputs, inputs_specs(inputs, n), mesh)
    new, out = fleet.step(partitionable(config, mesh.size), params, state, inputs)
    return (
        _constrain(new, state_specs(new), mesh),
        _constrain(out, output_specs(out, stacked=False), mesh),
    )


@functools.partial(jax.jit, static_argnames=("config", "num_steps", "outputs", "mesh"))
def sharded_rollout(
    config: fleet.FleetConfig,
    params: fleet.FleetParams,
    state: fleet.FleetState,
    num_steps: int,
    inputs: fleet.FleetInputs | None = None,
    outputs: tuple[str, ...] | None = None,
    *,
    mesh: Mesh,
):
    """:func:`wavejax.fleet.rollout` over ``mesh`` (``config``, ``num_steps``, ``outputs`` and
    ``mesh`` static). Arguments placed by :func:`shard_fleet` / :func:`shard_inputs` stay where
    they are; others are resharded inside the program. The final state keeps the fleet's
    shardings (so it feeds the next call as it is) and the stacked per-boat outputs ``[T, N, ...]``
    are split along their boat axis."""
    n = num_boats(state)
    params = _constrain(params, params_specs(params, n), mesh)
    state = _constrain(state, state_specs(state), mesh)
    if inputs is not None:
        inputs = _constrain(inputs, inputs_specs(inputs, n), mesh)
    final, outs = fleet.rollout(
        partitionable(config, mesh.size), params, state, num_steps, inputs, outputs
    )
    return _constrain(final, state_specs(final), mesh), _constrain(outs, output_specs(outs), mesh)

"""BoatStats: the single source of truth of a boat (SPEC §8), and its config files.

The document's ``ApplyStats`` copies a BoatStats ScriptableObject into WaterForces and the other
components; here every stage reads its part of :class:`BoatStats` directly, so nothing can drift
out of sync. A boat file (``configs/boats/*.yaml``) holds SPEC §14's leaf keys at its top level:

- every parameter field of the sub-dataclasses below, under its own name;
- ``probe_preset`` (cross | square | triangle | square8), ``probe_half_size`` ([hx, hz] m; default
  half the hull size) and ``probe_height`` (m), or ``probes`` (a list of ``{position: [x, y, z],
  weight: w}``); weights are normalised to sum to 1 at load;
- ``filters`` (the filter names in run order) and ``wave_push_angle_bands`` (a list of
  ``{dot_min, dot_max, multiplier}``);
- ``props`` (a list of ``{input, mode, spin_speed, ...}`` maps, SPEC §11).
"""

from __future__ import annotations

import dataclasses
import math
import os
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from wavejax import applier as applier_mod
from wavejax import curves, drivers, dynamics, filters, forces, hull, lod, probes, props, struct
from wavejax.io import config as cfgio

Array = jnp.ndarray


@struct.dataclass
class BoatStats:
    """Every per-boat parameter, grouped by the stage that reads it."""

    hull: hull.HullParams
    forces: forces.ForceParams
    filters: filters.FilterParams
    applier: applier_mod.ApplierParams
    dynamics: dynamics.DynamicsParams
    player: drivers.PlayerParams
    npc: drivers.NPCParams
    lod: lod.LODParams
    props: props.PropParams


GROUPS: tuple[tuple[str, type], ...] = (
    ("hull", hull.HullParams),
    ("forces", forces.ForceParams),
    ("filters", filters.FilterParams),
    ("applier", applier_mod.ApplierParams),
    ("dynamics", dynamics.DynamicsParams),
    ("player", drivers.PlayerParams),
    ("npc", drivers.NPCParams),
    ("lod", lod.LODParams),
)

# SPEC §14's NPC route keys: not BoatStats (a route is fleet data, ``FleetParams.route``). In a
# boat file or a scenario boat's ``overrides`` they give those boats their own route (the scenario
# loader, ``wavejax.io.scenario``); here they are only checked.
ROUTE_KEYS = ("route_waypoints", "ping_pong")
SPECIAL_KEYS = {
    "probe_preset",
    "probe_half_size",
    "probe_height",
    "probes",
    "filters",
    "wave_push_angle_bands",
    "props",
    "name",
    "description",
    *ROUTE_KEYS,
}
PROP_KEYS = {
    "input",
    "mode",
    "spin_speed",
    "spin_ramp_up",
    "spin_ramp_down",
    "idle_turn_spin",
    "max_angle",
    "angle_speed",
}


def all_keys() -> set[str]:
    keys = set(SPECIAL_KEYS)
    for _, cls in GROUPS:
        keys |= set(cfgio.param_keys(cls))
    return keys


def default_stats() -> BoatStats:
    """The defaults of every group (Python values; see :func:`to_arrays`)."""
    return BoatStats(
        hull=hull.HullParams(),
        forces=forces.ForceParams(),
        filters=filters.FilterParams(),
        applier=applier_mod.ApplierParams(),
        dynamics=dynamics.DynamicsParams(),
        player=drivers.PlayerParams(),
        npc=drivers.NPCParams(),
        lod=lod.LODParams(),
        props=props.PropParams(),
    )


def _probe_layout(data: dict, hull_p: hull.HullParams, faults: cfgio.Faults):
    if "probes" in data:
        if "probe_preset" in data:
            faults.add("probes", "give either probes or probe_preset, not both")
        raw = data["probes"]
        if not isinstance(raw, list) or not raw:
            faults.add("probes", "must be a non-empty list of {position: [x, y, z], weight: w}")
            return None
        pos, w = [], []
        for i, p in enumerate(raw):
            if not isinstance(p, dict) or set(p) - {"position", "weight"} or "position" not in p:
                faults.add(f"probes[{i}]", "must be a map {position: [x, y, z], weight: w}")
                continue
            v = cfgio.read_value(
                {"kind": "vec3", "unit": "m", "rule": "", "enum": None},
                p["position"],
                f"probes[{i}].position",
                faults,
            )
            wt = cfgio.read_value(
                {"kind": "float", "unit": "", "rule": ">=0", "enum": None},
                p.get("weight", 1.0),
                f"probes[{i}].weight",
                faults,
            )
            if v is not None and wt is not None:
                pos.append(v)
                w.append(wt)
        if not pos:
            return None
        pos, w = np.asarray(pos, float), np.asarray(w, float)
    else:
        name = data.get("probe_preset", "square8")
        if name not in ("cross", "square", "triangle", "square8"):
            faults.add(
                "probe_preset", f"must be one of cross, square, triangle, square8, got {name!r}"
            )
            return None
        hs = data.get("probe_half_size", None)
        if hs is None:
            size = np.asarray(hull_p.size, float)
            hs = (size[0] / 2, size[2] / 2)
        else:
            hs = cfgio.read_value(
                {"kind": "vec2", "unit": "m", "rule": ">0", "enum": None},
                hs,
                "probe_half_size",
                faults,
            )
            if hs is None:
                return None
        y0 = data.get("probe_height", 0.0)
        y0 = cfgio.read_value(
            {"kind": "float", "unit": "m", "rule": "", "enum": None}, y0, "probe_height", faults
        )
        if y0 is None:
            return None
        pos, w = probes.preset(name, hs, y0)
        pos, w = np.asarray(pos, float), np.asarray(w, float)
    if not np.any(w > 0):
        faults.add("probes", "no probe has a weight > 0")
        return None
    return pos, w / w.sum()


def _props(data: dict, faults: cfgio.Faults) -> props.PropParams | None:
    raw = data.get("props", None)
    if raw is None:
        return props.PropParams()
    if not isinstance(raw, list) or not raw:
        faults.add("props", "must be a non-empty list of prop maps")
        return None
    meta = {f.name: f.metadata for f in struct.param_fields(props.PropParams)}
    cols: dict[str, list] = {k: [] for k in meta}
    defaults = props.PropParams()
    for i, p in enumerate(raw):
        if not isinstance(p, dict):
            faults.add(f"props[{i}]", "must be a map")
            continue
        for k in sorted(set(p) - PROP_KEYS):
            faults.add(f"props[{i}].{k}", f"unknown key (known: {', '.join(sorted(PROP_KEYS))})")
        for k, md in meta.items():
            key = f"props[{i}].{k}"
            if k not in p:
                cols[k].append(getattr(defaults, k)[0])
                continue
            if md["enum"]:
                v = cfgio.read_value(dict(md, kind="enum"), p[k], key, faults)
            else:
                v = cfgio.read_value(dict(md, kind="float"), p[k], key, faults)
            cols[k].append(v if v is not None else 0)
    return props.PropParams(**{k: tuple(v) for k, v in cols.items()})


def check_route_keys(data: dict, faults: cfgio.Faults, prefix: str = ""):
    """``(waypoints [[x, z], ...] or None, ping_pong or None)`` of a boat mapping's
    ``route_waypoints`` / ``ping_pong``, each fault added (the key and the rule)."""
    wps, pp = data.get("route_waypoints"), data.get("ping_pong")
    if wps is not None:
        ok = (
            isinstance(wps, list)
            and len(wps) > 0
            and all(
                isinstance(w, (list, tuple))
                and len(w) == 2
                and all(
                    isinstance(x, (int, float))
                    and not isinstance(x, bool)
                    and math.isfinite(float(x))
                    for x in w
                )
                for w in wps
            )
        )
        if not ok:
            faults.add(
                prefix + "route_waypoints",
                f"must be a non-empty list of [x, z] finite numbers, got {wps!r}",
            )
            wps = None
        else:
            wps = [[float(x) for x in w] for w in wps]
    if pp is not None and not isinstance(pp, bool):
        faults.add(prefix + "ping_pong", f"must be true or false, got {pp!r}")
        pp = None
    return wps, pp


# The document's WavePushAngleConfig, as SPEC §5.4c writes it (``wave_push_angle.enabled``,
# ``fallback_multiplier``): a nested map is read as the flat §14 keys.
_ANGLE_CONFIG = {
    "enabled": "wave_push_angle_enabled",
    "bands": "wave_push_angle_bands",
    "fallback_multiplier": "wave_push_angle_fallback_multiplier",
}


def _flatten_angle_config(data: dict, faults: cfgio.Faults) -> dict:
    """``wave_push_angle: {enabled, bands, fallback_multiplier}`` as the §14 keys
    ``wave_push_angle_enabled`` …; a key given both ways, or an unknown one, is a fault."""
    if "wave_push_angle" not in data:
        return data
    data = dict(data)
    nested = data.pop("wave_push_angle")
    if not isinstance(nested, dict):
        faults.add(
            "wave_push_angle",
            f"must be a map {{enabled, bands, fallback_multiplier}}, got {nested!r}",
        )
        return data
    for k, v in nested.items():
        if k not in _ANGLE_CONFIG:
            faults.add(f"wave_push_angle.{k}", f"unknown key (known: {', '.join(_ANGLE_CONFIG)})")
        elif _ANGLE_CONFIG[k] in data:
            faults.add(f"wave_push_angle.{k}", f"given twice: also as {_ANGLE_CONFIG[k]}")
        else:
            data[_ANGLE_CONFIG[k]] = v
    return data


def stats_from_dict(
    data: dict,
    faults: cfgio.Faults,
    base: BoatStats | None = None,
    ring_size: int = forces.DEFAULT_RING_SIZE,
) -> BoatStats | None:
    """Validate a boat mapping (file units) into BoatStats (Python values), or ``None``."""
    base = base or default_stats()
    data = _flatten_angle_config(data, faults)
    known = all_keys()
    for k in sorted(set(data) - known):
        faults.add(k, "unknown key (see SPEC §14 for the parameter names)")
    groups = {}
    for attr, cls in GROUPS:
        groups[attr], _ = cfgio.fill(cls, data, faults, base=getattr(base, attr))
    h = groups["hull"]
    if (
        "probes" in data
        or "probe_preset" in data
        or "probe_half_size" in data
        or "probe_height" in data
    ):
        layout = _probe_layout(data, h, faults)
        if layout is not None:
            h = h.replace(
                probe_position=tuple(map(tuple, layout[0])), probe_weight=tuple(layout[1])
            )
    elif "size" in data and base is not None:
        # A new hull size moves the default probes (square8 over half the hull) with it.
        layout = _probe_layout({}, h, faults)
        if layout is not None:
            h = h.replace(
                probe_position=tuple(map(tuple, layout[0])), probe_weight=tuple(layout[1])
            )
    groups["hull"] = h
    f = groups["filters"]
    if "filters" in data:
        order, fl = filters.filter_order_from_config(data["filters"])
        for k, r in fl:
            faults.add(k, r)
        if order is not None:
            f = f.replace(filter_order=tuple(int(x) for x in order))
    groups["filters"] = f
    fp = groups["forces"]
    if "wave_push_angle_bands" in data:
        res = forces.angle_bands_from_config(data["wave_push_angle_bands"])
        bands, fl = res
        for k, r in fl:
            faults.add(k, r)
        if bands is not None:
            fp = fp.replace(
                **{k: (tuple(v.tolist()) if np.ndim(v) else v.item()) for k, v in bands.items()}
            )
    groups["forces"] = fp
    d1, d2 = np.asarray(groups["lod"].lod_distances, float).reshape(-1)[:2]
    if "lod_distances" in data and d1 > d2:  # the scenario's lod: block has the same rule
        faults.add("lod_distances", "the first distance must not exceed the second")
    pr = _props(data, faults)
    check_route_keys(data, faults)
    if faults.items:
        return None
    stats = BoatStats(props=pr, **groups)
    for msg in forces.validate_force_params(struct.to_arrays(stats.forces, jnp.float32), ring_size):
        faults.add("", msg)
    for msg in filters.validate_filter_params(struct.to_arrays(stats.filters, jnp.float32)):
        faults.add("", msg)
    if faults.items:
        return None
    return stats


def default_boat() -> BoatStats:
    """A default boat with the square8 probe layout over its hull."""
    faults = cfgio.Faults("<defaults>")
    s = stats_from_dict({"probe_preset": "square8"}, faults)
    faults.raise_if_any()
    return s


def load_boat(
    path: str | os.PathLike,
    overrides: dict | None = None,
    ring_size: int = forces.DEFAULT_RING_SIZE,
) -> BoatStats:
    """Load and validate a boat file; ``overrides`` (file units) win over the file's keys."""
    data = cfgio.read_yaml(path)
    if overrides:
        data = dict(data, **overrides)
    faults = cfgio.Faults(path)
    if "probes" not in data and "probe_preset" not in data:
        data = dict(data, probe_preset="square8")
    stats = stats_from_dict(data, faults, ring_size=ring_size)
    faults.raise_if_any()
    return stats


# ----------------------------------------------------------------------------- fleets


def _curve_fields(obj) -> list[str]:
    return [
        f.name for f in dataclasses.fields(obj) if isinstance(getattr(obj, f.name), curves.Curve)
    ]


def pad_stats(stats: BoatStats, num_probes: int, num_keys: int, num_props: int) -> BoatStats:
    """Pad probes, every curve and the props to static capacities (inert padding)."""
    h = stats.hull
    pos = np.asarray(h.probe_position, float).reshape(-1, 3)
    w = np.asarray(h.probe_weight, float).reshape(-1)
    if pos.shape[0] > num_probes:
        raise ValueError(f"{pos.shape[0]} probes exceed the capacity {num_probes}")
    pos, w = probes.pad(pos, w, num_probes)
    h = h.replace(probe_position=np.asarray(pos), probe_weight=np.asarray(w))
    out = {"hull": h}
    for attr in ("forces", "filters", "applier", "dynamics", "player", "npc", "lod"):
        grp = getattr(stats, attr)
        ch = {n: curves.pad(getattr(grp, n), num_keys) for n in _curve_fields(grp)}
        out[attr] = grp.replace(**ch) if ch else grp
    pr = stats.props
    n = len(np.atleast_1d(pr.spin_speed))
    if n > num_props:
        raise ValueError(f"{n} props exceed the capacity {num_props}")
    pad_n = num_props - n

    def padp(name, fill):
        a = np.atleast_1d(np.asarray(getattr(pr, name), float))
        return np.concatenate([a, np.full(pad_n, fill)])

    out["props"] = props.PropParams(
        input=padp("input", 0).astype(np.int32),
        mode=padp("mode", 0).astype(np.int32),
        spin_speed=padp("spin_speed", 0.0),
        spin_ramp_up=padp("spin_ramp_up", 0.0),
        spin_ramp_down=padp("spin_ramp_down", 0.0),
        idle_turn_spin=padp("idle_turn_spin", 0.0),
        max_angle=padp("max_angle", 0.0),
        angle_speed=padp("angle_speed", 0.0),
    )
    return BoatStats(**out)


def capacities(types: list[BoatStats]) -> tuple[int, int, int]:
    """Static (probes, curve keys, props) capacities that hold every boat type."""
    p = max(len(np.asarray(t.hull.probe_weight).reshape(-1)) for t in types)
    k = 1
    for t in types:
        for attr in ("forces", "filters", "applier", "dynamics", "player", "npc", "lod"):
            grp = getattr(t, attr)
            for n in _curve_fields(grp):
                k = max(k, np.asarray(getattr(grp, n).keys).shape[-2])
    r = max(len(np.atleast_1d(t.props.spin_speed)) for t in types)
    return p, k, r


def stack_types(types: list[BoatStats], dtype=None) -> BoatStats:
    """Stack boat types into one BoatStats with a leading type axis ``[T]`` (arrays)."""
    p, k, r = capacities(types)
    padded = [struct.to_arrays(pad_stats(t, p, k, r), dtype) for t in types]
    if _traced(padded):
        return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *padded)
    # On the host: a jnp.stack per leaf is a compile per leaf shape (about a hundred, a second
    # or more of every scenario load).
    return jax.tree_util.tree_map(
        lambda *xs: jnp.asarray(np.stack([np.asarray(x) for x in xs])), *padded
    )


def take(stats: BoatStats, index) -> BoatStats:
    """Per-boat stats ``[N]`` from per-type stats ``[T]`` and the boats' type indices ``[N]``."""
    if _traced((stats, index)):
        idx = jnp.asarray(index, jnp.int32)
        return jax.tree_util.tree_map(lambda x: jnp.take(x, idx, axis=0), stats)
    idx = np.asarray(index, np.int32)  # on the host, as stack_types
    return jax.tree_util.tree_map(lambda x: jnp.asarray(np.take(np.asarray(x), idx, axis=0)), stats)


def _traced(tree) -> bool:
    return any(isinstance(x, jax.core.Tracer) for x in jax.tree_util.tree_leaves(tree))


def fleet_stats(types: list[BoatStats], type_index, dtype=None) -> BoatStats:
    """Per-boat BoatStats with a leading axis: ``[1]`` (broadcast) when the fleet has one type,
    else ``[N]``."""
    stacked = stack_types(types, dtype)
    if len(types) == 1:
        return stacked
    return take(stacked, type_index)


def params_to_file_dict(obj, cls) -> dict[str, Any]:
    """The file form (file units, degrees; plain Python values) of the parameter fields of
    ``obj``, an instance of the dataclass ``cls`` (one boat or one sea: no fleet axis)."""
    out: dict[str, Any] = {}
    for f in struct.param_fields(cls):
        v = getattr(obj, f.name)
        md = f.metadata
        if md["kind"] == "curve":
            out[f.name] = curves.to_spec(curves.Curve(np.asarray(v.keys)))
            continue
        a = np.asarray(v)
        if md["unit"] in ("deg", "deg/s"):
            a = np.degrees(a)
        if md["kind"] == "bool":
            out[f.name] = bool(a)
        elif md["kind"] in ("int", "enum"):
            out[f.name] = int(a)
        elif md["kind"] == "mask3":
            out[f.name] = [bool(x) for x in a.reshape(-1)]
        elif a.ndim:
            out[f.name] = [float(x) for x in a.reshape(-1)]
        else:
            x = float(a)
            out[f.name] = x if math.isfinite(x) else str(x)
    return out


def to_yaml_dict(stats: BoatStats) -> dict[str, Any]:
    """The file form (file units, degrees) of one boat's stats (no fleet axis)."""
    out: dict[str, Any] = {}
    for attr, cls in GROUPS:
        out.update(params_to_file_dict(getattr(stats, attr), cls))
    h = stats.hull
    w = np.asarray(h.probe_weight).reshape(-1)
    pos = np.asarray(h.probe_position).reshape(-1, 3)
    out["probes"] = [
        {"position": [float(c) for c in p], "weight": float(x)}
        for p, x in zip(pos, w, strict=True)
        if x > 0
    ]
    names = {c: n for n, c in filters.registered_filters().items()}
    out["filters"] = [names[int(c)] for c in np.asarray(stats.filters.filter_order) if c >= 0]
    fp = stats.forces
    cnt = int(np.asarray(fp.wave_push_angle_count))
    out["wave_push_angle_bands"] = [
        {
            "dot_min": float(np.asarray(fp.wave_push_angle_dot_min)[i]),
            "dot_max": float(np.asarray(fp.wave_push_angle_dot_max)[i]),
            "multiplier": float(np.asarray(fp.wave_push_angle_multiplier)[i]),
        }
        for i in range(cnt)
    ]
    return out

"""Unity interop: BoatStats and WaveProfile as Unity ScriptableObject ``.asset`` files.

A Unity ``.asset`` is YAML 1.1 with Unity's tag directive and one document per object::

    %YAML 1.1
    %TAG !u! tag:unity3d.com,2011:
    --- !u!114 &11400000
    MonoBehaviour:
      m_ObjectHideFlags: 0
      ...
      m_Script: {fileID: 11500000, guid: 0123..., type: 3}
      m_Name: NPCBoat
      m_EditorClassIdentifier:
      buoyancyForce: 19.62
      ...

Fields sit under their C# names (camelCase, the design document's: ``buoyancyForce``,
``hullDepth``, ``waveLength``, ...; ``m_`` names are Unity's own and are kept as they are). An
AnimationCurve is ``{serializedVersion: 2, m_Curve: [keys], m_PreInfinity: 2, m_PostInfinity: 2,
m_RotationOrder: 4}`` with keys ``time, value, inSlope, outSlope, tangentMode, weightedMode,
inWeight, outWeight`` (``Infinity`` slopes for a stepped key); a Vector3 is ``{x, y, z}``; a bool
is 0/1; an enum is its integer code; the force filters are ``[SerializeReference]`` entries
``forceFilters: [{rid: ...}]`` resolved under ``references: {version: 2, RefIds: [...]}``.
``docs/unity.md`` holds the whole mapping table (:func:`mapping_table` prints it).

Files are read with a small reader of our own on top of PyYAML's composer (PyYAML alone reads
``Infinity`` and ``1e-05`` as strings and cannot parse ``stripped`` documents); values are
validated by the same code as the YAML configs (:func:`wavejax.boats.stats_from_dict`,
:func:`wavejax.io.config.check_profile_dict`) and a bad asset raises
:class:`~wavejax.io.config.ConfigError` naming the file and the Unity field (with the wavejax key
beside it), e.g. ``npc.asset: hullDepth (hull_depth): must be > 0 (got -1)``.

Choices where neither SPEC nor the document decides (also in ``docs/unity.md``):

- Only non-weighted keys are evaluated (SPEC §2): a key with ``weightedMode`` ≠ 0 is refused
  unless its weights are the neutral 1/3; ``m_PreInfinity``/``m_PostInfinity`` must be 2 (clamp).
- Force filters carry an ``enabled`` flag. A built-in filter that is not in the boat's filter list
  but whose parameters differ from the defaults is written with ``enabled: 0`` (after the active
  ones), so a round trip keeps its values; on read, filters with ``enabled: 0`` keep their
  parameters but do not run.
- ``props`` (BoatProp components in the game) ride along in the BoatStats asset as a list, so a
  round trip keeps every value of :class:`~wavejax.boats.BoatStats`.
- Floats are written with at most 12 significant digits (Unity stores float32; the degrees that
  wavejax keeps in radians come back as 30, not 29.999999999999996).
- ``m_Script``'s guid is the game's script GUID, which wavejax cannot know:
  :data:`BOAT_STATS_GUID` / :data:`WAVE_PROFILE_GUID` are placeholders to replace (or pass
  ``script_guid=``); reading ignores it.
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
from typing import Any

import numpy as np
import yaml

from wavejax.io.config import ConfigError, Faults

__all__ = [
    "UnityDocument",
    "Flow",
    "FlowList",
    "loads",
    "dumps",
    "read_asset",
    "write_asset",
    "BOAT_FIELDS",
    "PROFILE_FIELDS",
    "LAYER_FIELDS",
    "FILTER_CLASSES",
    "mapping_table",
    "boat_to_unity",
    "boat_from_unity",
    "boat_asset_text",
    "read_boat_asset",
    "load_boat_asset",
    "save_boat_asset",
    "profile_to_dict",
    "profile_to_unity",
    "profile_from_unity",
    "profile_asset_text",
    "read_profile_asset",
    "load_profile_asset",
    "save_profile_asset",
    "convert",
    "BOAT_STATS_GUID",
    "WAVE_PROFILE_GUID",
    "boat_fields",
    "curve_to_unity",
    "curve_from_unity",
]

BOAT_STATS_GUID = "b0a751a7500000000000000000000001"  # placeholder: the game's BoatStats.cs GUID
WAVE_PROFILE_GUID = "3a7e9f01000000000000000000000002"  # placeholder: SW3's WaveProfile.cs GUID
MONOBEHAVIOUR = 114
MAIN_FILE_ID = "11400000"


# ============================================================================ YAML layer


class Flow(dict):
    """A mapping written in flow style (``{x: 0, y: 1, z: 0}``), as Unity writes small structs."""


class FlowList(list):
    """A sequence written in flow style (``[1, 2]``), kept as read."""


@dataclasses.dataclass
class UnityDocument:
    """One ``--- !u!<class_id> &<file_id>`` document: ``type_name`` is its single top key
    (``MonoBehaviour``), ``body`` that key's mapping; ``stripped`` documents (prefab stubs) have
    no body to edit."""

    class_id: int
    file_id: str
    type_name: str
    body: dict
    stripped: bool = False


_HEADER_RE = re.compile(r"^--- !u!(\d+) &(-?\d+)( stripped)?\s*$")
_INT_RE = re.compile(r"^[-+]?\d+$")
_FLOAT_RE = re.compile(r"^[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$")
_SPECIAL = {
    "infinity": math.inf,
    "+infinity": math.inf,
    "-infinity": -math.inf,
    "nan": math.nan,
    ".inf": math.inf,
    "-.inf": -math.inf,
    ".nan": math.nan,
    "inf": math.inf,
    "-inf": -math.inf,
}
# Keys whose values stay text even when they look like numbers.
_TEXT_KEYS = {"guid", "m_Name", "m_EditorClassIdentifier", "name", "class", "ns", "asm"}


def _scalar(text: str, style, key: str | None):
    if style in ("'", '"') or key in _TEXT_KEYS:
        return text
    t = text.strip()
    if t == "" or t in ("~", "null"):
        return "" if key is not None else None
    if _INT_RE.match(t):
        return int(t)
    if _FLOAT_RE.match(t):
        return float(t)
    if t.lower() in _SPECIAL:
        return _SPECIAL[t.lower()]
    if t in ("true", "false"):
        return t == "true"
    return text


def _construct(node, key: str | None = None):
    if isinstance(node, yaml.MappingNode):
        out = Flow() if node.flow_style else {}
        for kn, vn in node.value:
            k = kn.value if isinstance(kn, yaml.ScalarNode) else str(_construct(kn))
            out[k] = _construct(vn, k)
        return out
    if isinstance(node, yaml.SequenceNode):
        items = [_construct(v, key) for v in node.value]
        return FlowList(items) if node.flow_style else items
    return _scalar(node.value, node.style, key)


def loads(text: str, where: str = "<asset>") -> list[UnityDocument]:
    """Parse a Unity YAML text into its documents. A malformed file raises ConfigError."""
    docs: list[UnityDocument] = []
    lines = text.splitlines()
    heads = [i for i, ln in enumerate(lines) if ln.startswith("--- ")]
    if not heads:
        raise ConfigError([(where, "", "not a Unity asset: no '--- !u!<class> &<id>' document")])
    for n, i in enumerate(heads):
        m = _HEADER_RE.match(lines[i])
        if not m:
            raise ConfigError([(where, f"line {i + 1}", f"bad document header {lines[i]!r}")])
        end = heads[n + 1] if n + 1 < len(heads) else len(lines)
        body_text = "\n".join(lines[i + 1 : end])
        try:
            node = yaml.compose(body_text, Loader=yaml.SafeLoader)
        except yaml.YAMLError as exc:
            raise ConfigError(
                [(where, f"document &{m.group(2)}", f"not valid YAML: {exc}")]
            ) from None
        data = _construct(node) if node is not None else {}
        if not isinstance(data, dict) or len(data) != 1:
            raise ConfigError(
                [
                    (
                        where,
                        f"document &{m.group(2)}",
                        "must hold one top-level key (e.g. MonoBehaviour)",
                    )
                ]
            )
        ((tname, body),) = data.items()
        docs.append(
            UnityDocument(
                int(m.group(1)),
                m.group(2),
                tname,
                body if isinstance(body, dict) else {},
                bool(m.group(3)),
            )
        )
    return docs


def read_asset(path: str | os.PathLike) -> list[UnityDocument]:
    path = os.fspath(path)
    if not os.path.exists(path):
        raise ConfigError([(path, "", "file not found")])
    with open(path, encoding="utf-8") as fh:
        return loads(fh.read(), path)


def _fmt_float(x: float) -> str:
    """Unity's spelling: shortest float32 text for float32 values (0.33333334, 1e+09), else at
    most 12 significant digits; ``Infinity``, ``-Infinity``, ``NaN``."""
    if math.isnan(x):
        return "NaN"
    if math.isinf(x):
        return "Infinity" if x > 0 else "-Infinity"
    f32 = np.float32(x)
    if np.isfinite(f32) and float(f32) == x:
        s = str(f32)
    else:
        s = repr(float(f"{x:.12g}"))
    if s.endswith(".0"):
        s = s[:-2]
    return s


_PLAIN_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_ .()/-]*$")
_HEX_RE = re.compile(r"^[0-9A-Fa-f]+$")


def _fmt_scalar(v, key: str | None = None) -> str:
    if isinstance(v, bool):
        return "1" if v else "0"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        return _fmt_float(float(v))
    if v is None:
        return ""
    s = str(v)
    if key in _TEXT_KEYS and _HEX_RE.match(s):  # guids: Unity writes them plain
        return s
    if s == "" or (
        _PLAIN_RE.match(s)
        and s.lower() not in _SPECIAL
        and s not in ("true", "false", "null", "~")
        and not s.endswith(" ")
    ):
        return s
    return "'" + s.replace("'", "''") + "'"


def _emit(value, indent: int, out: list[str], key: str):
    pad = " " * indent
    if isinstance(value, Flow):
        inner = ", ".join(f"{k}: {_flow_value(v, k)}" for k, v in value.items())
        out.append(f"{pad}{key}: {{{inner}}}")
    elif isinstance(value, dict):
        if not value:
            out.append(f"{pad}{key}: {{}}")
            return
        out.append(f"{pad}{key}:")
        for k, v in value.items():
            _emit(v, indent + 2, out, k)
    elif isinstance(value, (list, tuple)):
        if not value or isinstance(value, FlowList):
            out.append(f"{pad}{key}: {_flow_value(value)}")
            return
        out.append(f"{pad}{key}:")
        for item in value:
            if isinstance(item, Flow) or not isinstance(item, dict):
                out.append(f"{pad}- {_flow_value(item)}")
            else:
                first = True
                for k, v in item.items():
                    sub: list[str] = []
                    _emit(v, indent + 2, sub, k)
                    if first:
                        sub[0] = f"{pad}- " + sub[0][indent + 2 :]
                        first = False
                    out.extend(sub)
                if first:
                    out.append(f"{pad}- {{}}")
    else:
        s = _fmt_scalar(value, key)
        out.append(f"{pad}{key}: {s}" if s != "" else f"{pad}{key}: ")


def _flow_value(v, key: str | None = None) -> str:
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k}: {_flow_value(x, k)}" for k, x in v.items()) + "}"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_flow_value(x) for x in v) + "]"
    return _fmt_scalar(v, key)


def dumps(docs: list[UnityDocument]) -> str:
    """Unity's text form of the documents (2-space indent, lists at their key's indent)."""
    out = ["%YAML 1.1", "%TAG !u! tag:unity3d.com,2011:"]
    for d in docs:
        out.append(f"--- !u!{d.class_id} &{d.file_id}" + (" stripped" if d.stripped else ""))
        _emit(d.body, 0, out, d.type_name)
    return "\n".join(out) + "\n"


def write_asset(path: str | os.PathLike, docs: list[UnityDocument]) -> None:
    path = os.fspath(path)
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with open(path, "w", encoding="utf-8", newline="\n") as fh:
        fh.write(dumps(docs))


def _header(name: str, guid: str) -> dict:
    return {
        "m_ObjectHideFlags": 0,
        "m_CorrespondingSourceObject": Flow(fileID=0),
        "m_PrefabInstance": Flow(fileID=0),
        "m_PrefabAsset": Flow(fileID=0),
        "m_GameObject": Flow(fileID=0),
        "m_Enabled": 1,
        "m_EditorHideFlags": 0,
        "m_Script": Flow(fileID=11500000, guid=guid, type=3),
        "m_Name": name,
        "m_EditorClassIdentifier": "",
    }


def _main_doc(docs: list[UnityDocument], where: str) -> UnityDocument:
    for d in docs:
        if d.type_name == "MonoBehaviour" and not d.stripped:
            return d
    raise ConfigError([(where, "", "no MonoBehaviour (ScriptableObject) document in the asset")])


# ============================================================================ field tables


def _camel(snake: str) -> str:
    head, *rest = snake.split("_")
    return head + "".join(w[:1].upper() + w[1:] for w in rest)


# wavejax key -> C# field where the design document names it differently from camelCase.
_BOAT_RENAMES = {
    "chase_refresh_interval": "chaseNavMeshRefreshInterval",  # the document's name
    "navigation": "dynamicAvoidance",  # m_dynamicAvoidance in the document
}
# Keys that do not map one to one (handled apart): filters and their parameters, angle bands.
_FILTER_PARAM_KEYS = {
    "capsizing_min_angle",
    "capsizing_max_angle",
    "capsizing_spring",
    "capsizing_damper",
    "max_force",
    "max_torque",
    "force_scale",
    "torque_scale",
    "vertical_min_y",
    "vertical_max_y",
    "vertical_spring",
    "vertical_damping",
}
_ANGLE_KEYS = {"wave_push_angle_enabled", "wave_push_angle_fallback_multiplier"}

# Built-in filters: wavejax name -> (C# class, {wavejax key: C# field}).
FILTER_CLASSES = {
    "capsizing_prevention": (
        "CapsizingPreventionFilter",
        {
            "capsizing_min_angle": "minAngle",
            "capsizing_max_angle": "maxAngle",
            "capsizing_spring": "spring",
            "capsizing_damper": "damper",
        },
    ),
    "clamp_forces": ("ClampForces", {"max_force": "maxForce", "max_torque": "maxTorque"}),
    "scale_forces": ("ScaleForces", {"force_scale": "forceScale", "torque_scale": "torqueScale"}),
    "vertical_range": (
        "VerticalRangeFilter",
        {
            "vertical_min_y": "minY",
            "vertical_max_y": "maxY",
            "vertical_spring": "spring",
            "vertical_damping": "damping",
        },
    ),
}
_PROP_FIELDS = {
    "input": "input",
    "mode": "mode",
    "spin_speed": "spinSpeed",
    "spin_ramp_up": "spinRampUp",
    "spin_ramp_down": "spinRampDown",
    "idle_turn_spin": "idleTurnSpin",
    "max_angle": "maxAngle",
    "angle_speed": "angleSpeed",
}


def _boat_param_meta() -> dict[str, dict]:
    from wavejax import boats, struct

    out = {}
    for _, cls in boats.GROUPS:
        for f in struct.param_fields(cls):
            out[f.name] = f.metadata
    return out


def _build_boat_fields() -> dict[str, str]:
    out = {}
    for k in _boat_param_meta():
        if k in _FILTER_PARAM_KEYS or k in _ANGLE_KEYS:
            continue
        out[k] = _BOAT_RENAMES.get(k, _camel(k))
    out["probes"] = "probes"
    out["filters"] = "forceFilters"
    out["wave_push_angle_bands"] = "wavePushAngle"
    out["props"] = "props"
    return out


BOAT_FIELDS: dict[str, str] = {}  # filled lazily (needs wavejax.boats)

PROFILE_FIELDS = {
    "wavelength_multiplier": "waveLengthMultiplier",
    "amplitude_multiplier": "amplitudeMultiplier",
    "steepness_multiplier": "steepnessMultiplier",
    "wavelength_curve": "waveLengthCurve",
    "amplitude_curve": "amplitudeCurve",
    "steepness_curve": "steepnessCurve",
    "steepness_clamping": "steepnessClamping",
    "position_offset": "positionOffset",
    "offset_velocity": "offsetVelocity",
    "layers": "layers",
}
LAYER_FIELDS = {
    "name": "name",
    "enabled": "enabled",
    "wavelength": "waveLength",
    "amplitude": "amplitude",
    "steepness": "steepness",
    "direction": "direction",
    "mode": "mode",
    "origin": "origin",
}


def boat_fields() -> dict[str, str]:
    """wavejax boat key -> C# field (see :data:`FILTER_CLASSES` for the filter parameters)."""
    if not BOAT_FIELDS:
        BOAT_FIELDS.update(_build_boat_fields())
    return BOAT_FIELDS


def mapping_table() -> str:
    """The Markdown mapping table of docs/unity.md (C# field, wavejax key, how it is written)."""
    meta = _boat_param_meta()
    rows = ["| C# field (Unity) | wavejax key | written as |", "|---|---|---|"]

    def how(k):
        md = meta.get(k)
        if md is None:
            return ""
        kind = md["kind"]
        return {
            "float": "float" + (f" ({md['unit']})" if md["unit"] else ""),
            "int": "int",
            "bool": "0/1",
            "enum": "int: " + ", ".join(f"{n}={i}" for i, n in enumerate(md["enum"] or ())),
            "vec2": "Vector2 {x, y}",
            "vec3": "Vector3 {x, y, z}",
            "mask3": "AxisMask flags X=1, Y=2, Z=4",
            "curve": "AnimationCurve",
            "list": "list",
        }.get(kind, kind)

    for k, u in boat_fields().items():
        extra = {
            "probes": "list of {localPos: Vector3, weight}",
            "filters": "[SerializeReference] list (below)",
            "wave_push_angle_bands": "WavePushAngleConfig {enabled, bands: [{dotMin, "
            "dotMax, multiplier}], fallbackMultiplier}",
            "props": "list of BoatProp settings (below)",
        }.get(k)
        rows.append(f"| `{u}` | `{k}` | {extra or how(k)} |")
    rows.append("| `wavePushAngle.enabled` | `wave_push_angle_enabled` | 0/1 |")
    rows.append(
        "| `wavePushAngle.fallbackMultiplier` | `wave_push_angle_fallback_multiplier` | float |"
    )
    for name, (cls, fields) in FILTER_CLASSES.items():
        for k, u in fields.items():
            rows.append(f"| `{cls}.{u}` | `{k}` (filter `{name}`) | {how(k)} |")
    for k, u in _PROP_FIELDS.items():
        rows.append(
            f"| `props[].{u}` | `props[].{k}` | "
            + {
                "input": "int: throttle=0, turning=1, speed=2, horizontal_speed=3",
                "mode": "int: continuous_spin=0, target_angle=1",
                "spin_speed": "float (deg/s)",
                "max_angle": "float (deg)",
            }.get(k, "float")
            + " |"
        )
    rows.append("| **WaveProfile** | | |")
    for k, u in PROFILE_FIELDS.items():
        rows.append(
            f"| `{u}` | `{k}` | "
            + {
                "wavelength_curve": "AnimationCurve",
                "amplitude_curve": "AnimationCurve",
                "steepness_curve": "AnimationCurve",
                "steepness_clamping": "0/1",
                "position_offset": "Vector2 {x, y} = (x, z) m",
                "offset_velocity": "Vector2 {x, y} = (x, z) m/s",
                "layers": "list of Wave (below)",
            }.get(k, "float")
            + " |"
        )
    for k, u in LAYER_FIELDS.items():
        rows.append(
            f"| `layers[].{u}` | `layers[].{k}` | "
            + {
                "name": "string",
                "enabled": "0/1",
                "wavelength": "float (m)",
                "amplitude": "float (m)",
                "steepness": "float",
                "direction": "float (deg)",
                "mode": "int: directional=0, radial=1",
                "origin": "Vector2 {x, y} = (x, z) m",
            }[k]
            + " |"
        )
    return "\n".join(rows)


# ============================================================================ value converters


def _vec_to_unity(v, n: int) -> Flow:
    names = ("x", "y", "z", "w")[:n]
    return Flow({c: float(x) for c, x in zip(names, list(v), strict=True)})


def _vec_from_unity(v, n: int, key: str, faults: Faults):
    names = ("x", "y", "z", "w")[:n]
    if not isinstance(v, dict) or set(v) != set(names):
        faults.add(key, f"must be a Vector{n} {{{', '.join(names)}}}, got {v!r}")
        return None
    vals = [v[c] for c in names]
    if not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in vals):
        faults.add(key, f"must hold numbers, got {v!r}")
        return None
    return [float(x) for x in vals]


def _bool_from_unity(v, key: str, faults: Faults):
    if isinstance(v, bool):
        return v
    if isinstance(v, int) and v in (0, 1):
        return bool(v)
    faults.add(key, f"must be 0 or 1, got {v!r}")
    return None


_NEUTRAL_WEIGHT = float(np.float32(1.0 / 3.0))  # Unity's default key weight, 0.33333334


def curve_to_unity(spec) -> dict:
    """A wavejax curve (its YAML form: a number or key maps) as a Unity AnimationCurve."""
    from wavejax import curves

    c = curves.from_spec(spec)
    keys = []
    for t, v, a, b in np.asarray(c.keys, float):
        stepped = math.isinf(a) and math.isinf(b)
        keys.append(
            {
                "serializedVersion": 3,
                "time": float(t),
                "value": float(v),
                "inSlope": float(a),
                "outSlope": float(b),
                "tangentMode": 103 if stepped else 0,
                "weightedMode": 0,
                "inWeight": _NEUTRAL_WEIGHT,
                "outWeight": _NEUTRAL_WEIGHT,
            }
        )
    return {
        "serializedVersion": 2,
        "m_Curve": keys,
        "m_PreInfinity": 2,
        "m_PostInfinity": 2,
        "m_RotationOrder": 4,
    }


def curve_from_unity(v, key: str, faults: Faults):
    """A Unity AnimationCurve mapping as the wavejax YAML form (a list of key maps)."""
    if not isinstance(v, dict) or "m_Curve" not in v:
        faults.add(key, f"must be an AnimationCurve (a map with m_Curve), got {v!r}")
        return None
    ok = True
    for w in ("m_PreInfinity", "m_PostInfinity"):
        if w in v and v[w] != 2:
            faults.add(f"{key}.{w}", f"only 2 (clamp) is supported, got {v[w]!r}")
            ok = False
    raw = v["m_Curve"]
    if not isinstance(raw, list) or not raw:
        faults.add(f"{key}.m_Curve", "must be a non-empty list of keys")
        return None
    out = []
    for j, k in enumerate(raw):
        kk = f"{key}.m_Curve[{j}]"
        if not isinstance(k, dict):
            faults.add(kk, "must be a key map")
            ok = False
            continue
        missing = [f for f in ("time", "value", "inSlope", "outSlope") if f not in k]
        if missing:
            faults.add(kk, f"needs {', '.join(missing)}")
            ok = False
            continue
        vals = [k[f] for f in ("time", "value", "inSlope", "outSlope")]
        if not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in vals):
            faults.add(kk, f"time, value, inSlope and outSlope must be numbers, got {vals!r}")
            ok = False
            continue
        wm = k.get("weightedMode", 0)
        if wm not in (0, None):
            wi, wo = k.get("inWeight", _NEUTRAL_WEIGHT), k.get("outWeight", _NEUTRAL_WEIGHT)
            used = [wi] if wm == 1 else [wo] if wm == 2 else [wi, wo]
            if not all(
                isinstance(x, (int, float)) and abs(x - _NEUTRAL_WEIGHT) < 1e-6 for x in used
            ):
                faults.add(
                    f"{kk}.weightedMode",
                    "weighted tangents are not supported (SPEC §2 "
                    f"evaluates non-weighted keys), got {wm!r}",
                )
                ok = False
                continue
        out.append(
            {
                "time": float(vals[0]),
                "value": float(vals[1]),
                "in": float(vals[2]),
                "out": float(vals[3]),
            }
        )
    return out if ok else None


# ============================================================================ BoatStats


def _builtin_defaults() -> dict[str, Any]:
    from wavejax import filters

    d = filters.FilterParams()
    return {
        k: float(np.degrees(getattr(d, k))) if k.endswith("_angle") else float(getattr(d, k))
        for k in _FILTER_PARAM_KEYS
    }


def _props_to_file(stats) -> list[dict]:
    pr = stats.props
    n = len(np.atleast_1d(np.asarray(pr.spin_speed)))
    out = []
    for i in range(n):

        def g(name, deg=False, i=i):
            x = float(np.atleast_1d(np.asarray(getattr(pr, name), float))[i])
            return float(np.degrees(x)) if deg else x

        out.append(
            {
                "input": int(g("input")),
                "mode": int(g("mode")),
                "spin_speed": g("spin_speed", True),
                "spin_ramp_up": g("spin_ramp_up"),
                "spin_ramp_down": g("spin_ramp_down"),
                "idle_turn_spin": g("idle_turn_spin"),
                "max_angle": g("max_angle", True),
                "angle_speed": g("angle_speed"),
            }
        )
    return out


def _boat_file_dict(stats) -> dict:
    """BoatStats (or a file-form mapping, validated here) as the complete file-form mapping:
    every parameter, explicit probes, filters, bands and props."""
    from wavejax import boats

    if isinstance(stats, dict):
        data = dict(stats)
        if "probes" not in data and "probe_preset" not in data:
            data["probe_preset"] = "square8"
        faults = Faults("<boat>")
        stats = boats.stats_from_dict(data, faults)
        faults.raise_if_any()
    d = boats.to_yaml_dict(stats)
    d["props"] = _props_to_file(stats)
    return d


def boat_to_unity(stats) -> dict:
    """The BoatStats MonoBehaviour fields (without Unity's ``m_`` header) and the
    ``references`` block, from BoatStats or its file-form mapping (file units)."""
    from wavejax import filters

    data = _boat_file_dict(stats)
    meta = _boat_param_meta()
    fields: dict[str, Any] = {}
    for k, u in boat_fields().items():
        if k not in data or k in ("probes", "filters", "wave_push_angle_bands", "props"):
            continue
        md = meta[k]
        v = data[k]
        kind = md["kind"]
        if kind == "curve":
            fields[u] = curve_to_unity(v)
        elif kind in ("vec2", "vec3"):
            fields[u] = _vec_to_unity(v, int(kind[-1]))
        elif kind == "mask3":
            m = [v] * 3 if isinstance(v, bool) else list(v)
            fields[u] = int(m[0]) | (int(m[1]) << 1) | (int(m[2]) << 2)
        elif kind == "bool":
            fields[u] = int(bool(v))
        elif kind in ("int", "enum"):
            fields[u] = list(md["enum"]).index(v) if isinstance(v, str) else int(v)
        else:
            fields[u] = float(v)
    if "probes" in data:
        fields["probes"] = [
            {"localPos": _vec_to_unity(p["position"], 3), "weight": float(p.get("weight", 1.0))}
            for p in data["probes"]
        ]
    bands = data.get("wave_push_angle_bands", []) or []
    fields["wavePushAngle"] = {
        "enabled": int(bool(data.get("wave_push_angle_enabled", False))),
        "bands": [
            {
                "dotMin": float(b["dot_min"]),
                "dotMax": float(b["dot_max"]),
                "multiplier": float(b["multiplier"]),
            }
            for b in bands
        ],
        "fallbackMultiplier": float(data.get("wave_push_angle_fallback_multiplier", 1.0)),
    }
    if "props" in data:
        fields["props"] = [
            {
                _PROP_FIELDS[k]: (
                    int(v) if k in ("input", "mode") and not isinstance(v, str) else v
                )
                for k, v in p.items()
                if k in _PROP_FIELDS
            }
            for p in data["props"]
        ]
        for p in fields["props"]:
            for k in ("input", "mode"):
                if isinstance(p.get(k), str):
                    names = (
                        ("throttle", "turning", "speed", "horizontal_speed")
                        if k == "input"
                        else ("continuous_spin", "target_angle")
                    )
                    p[k] = names.index(p[k])
    # force filters: [SerializeReference]
    active = list(data.get("filters", []) or [])
    defaults = _builtin_defaults()
    refs, ids = [], []
    rid = 1000

    def filter_entry(name, enabled):
        nonlocal rid
        cls, pf = FILTER_CLASSES.get(name, (name, {}))
        body = {"enabled": int(enabled)}
        for k, u in pf.items():
            body[u] = float(data.get(k, defaults[k]))
        refs.append(
            {
                "rid": rid,
                "type": Flow({"class": cls, "ns": "", "asm": "Assembly-CSharp"}),
                "data": body,
            }
        )
        ids.append(Flow(rid=rid))
        rid += 1

    for name in active:
        if isinstance(name, int):
            name = {c: n for n, c in filters.registered_filters().items()}[name]
        filter_entry(name, True)
    for name, (_, pf) in FILTER_CLASSES.items():
        if name in active:
            continue
        if any(
            k in data
            and not math.isclose(float(data[k]), defaults[k], rel_tol=1e-12, abs_tol=1e-12)
            for k in pf
        ):
            filter_entry(name, False)
    fields["forceFilters"] = ids
    return {"fields": fields, "references": {"version": 2, "RefIds": refs}}


def boat_asset_text(stats, name: str = "BoatStats", script_guid: str = BOAT_STATS_GUID) -> str:
    """The ``.asset`` text of a boat (BoatStats or its file-form mapping)."""
    conv = boat_to_unity(stats)
    body = _header(name, script_guid)
    body.update(conv["fields"])
    body["references"] = conv["references"]
    return dumps([UnityDocument(MONOBEHAVIOUR, MAIN_FILE_ID, "MonoBehaviour", body)])


def save_boat_asset(
    path: str | os.PathLike, stats, name: str | None = None, script_guid: str = BOAT_STATS_GUID
) -> None:
    """Write a boat as a BoatStats ``.asset`` (``name``: m_Name, default the file's stem)."""
    _write_asset(path, name, lambda nm: boat_asset_text(stats, nm, script_guid))


def _write_asset(path: str | os.PathLike, name: str | None, text_for) -> None:
    """Write ``text_for(name)`` to ``path`` (``name`` defaults to the file's stem), LF endings."""
    path = os.fspath(path)
    name = name or os.path.splitext(os.path.basename(path))[0]
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with open(path, "w", encoding="utf-8", newline="\n") as fh:
        fh.write(text_for(name))


_UNITY_HEADER_KEYS = {
    "m_ObjectHideFlags",
    "m_CorrespondingSourceObject",
    "m_PrefabInstance",
    "m_PrefabAsset",
    "m_GameObject",
    "m_Enabled",
    "m_EditorHideFlags",
    "m_Script",
    "m_Name",
    "m_EditorClassIdentifier",
    "references",
}


def boat_from_unity(body: dict, faults: Faults) -> dict:
    """A BoatStats MonoBehaviour body as the wavejax file-form mapping (file units). Faults name
    the Unity field with the wavejax key in brackets."""
    from wavejax import filters

    meta = _boat_param_meta()
    rev = {u: k for k, u in boat_fields().items()}
    out: dict[str, Any] = {}
    for u, v in body.items():
        if u in _UNITY_HEADER_KEYS or (u.startswith("m_") and u not in rev):
            continue
        if u not in rev:
            faults.add(u, "unknown field (see docs/unity.md for the BoatStats fields)")
            continue
        k = rev[u]
        label = f"{u} ({k})" if u != k else u
        if k == "probes":
            if not isinstance(v, list):
                faults.add(label, "must be a list of {localPos, weight}")
                continue
            probes = []
            for i, p in enumerate(v):
                pk = f"{u}[{i}]"
                if not isinstance(p, dict) or "localPos" not in p:
                    faults.add(pk, "must be a map {localPos: {x, y, z}, weight}")
                    continue
                extra = set(p) - {"localPos", "weight"}
                if extra:
                    faults.add(pk, f"unknown fields {sorted(extra)}")
                pos = _vec_from_unity(p["localPos"], 3, f"{pk}.localPos", faults)
                if pos is not None:
                    probes.append({"position": pos, "weight": p.get("weight", 1.0)})
            out["probes"] = probes
            continue
        if k == "filters":
            continue  # resolved with references below
        if k == "wave_push_angle_bands":
            if not isinstance(v, dict):
                faults.add(
                    label, "must be a WavePushAngleConfig {enabled, bands, fallbackMultiplier}"
                )
                continue
            for x in sorted(set(v) - {"enabled", "bands", "fallbackMultiplier"}):
                faults.add(f"{u}.{x}", "unknown field (known: enabled, bands, fallbackMultiplier)")
            if "enabled" in v:
                b = _bool_from_unity(v["enabled"], f"{u}.enabled (wave_push_angle_enabled)", faults)
                if b is not None:
                    out["wave_push_angle_enabled"] = b
            if "fallbackMultiplier" in v:
                out["wave_push_angle_fallback_multiplier"] = v["fallbackMultiplier"]
            bands = []
            for i, b in enumerate(v.get("bands", []) or []):
                bk = f"{u}.bands[{i}]"
                if not isinstance(b, dict) or set(b) != {"dotMin", "dotMax", "multiplier"}:
                    faults.add(bk, "must be a map {dotMin, dotMax, multiplier}")
                    continue
                bands.append(
                    {"dot_min": b["dotMin"], "dot_max": b["dotMax"], "multiplier": b["multiplier"]}
                )
            out["wave_push_angle_bands"] = bands
            continue
        if k == "props":
            if not isinstance(v, list):
                faults.add(label, "must be a list of prop maps")
                continue
            prev = {pu: pk for pk, pu in _PROP_FIELDS.items()}
            props = []
            for i, p in enumerate(v):
                if not isinstance(p, dict):
                    faults.add(f"{u}[{i}]", "must be a map")
                    continue
                q = {}
                for pu, pv in p.items():
                    if pu not in prev:
                        faults.add(f"{u}[{i}].{pu}", f"unknown field (known: {', '.join(prev)})")
                        continue
                    q[prev[pu]] = pv
                props.append(q)
            out["props"] = props
            continue
        md = meta[k]
        kind = md["kind"]
        if kind == "curve":
            c = curve_from_unity(v, label, faults)
            if c is not None:
                out[k] = c
        elif kind in ("vec2", "vec3"):
            vec = _vec_from_unity(v, int(kind[-1]), label, faults)
            if vec is not None:
                out[k] = vec
        elif kind == "mask3":
            if not isinstance(v, int) or isinstance(v, bool) or not 0 <= v <= 7:
                faults.add(label, f"must be an AxisMask 0..7 (X=1, Y=2, Z=4), got {v!r}")
                continue
            out[k] = [bool(v & 1), bool(v & 2), bool(v & 4)]
        elif kind == "bool":
            b = _bool_from_unity(v, label, faults)
            if b is not None:
                out[k] = b
        else:
            out[k] = v  # numbers, ints and enum codes: validated by the boat loader
    # force filters
    refs = body.get("references", {}) or {}
    table = {}
    if isinstance(refs, dict):
        for e in refs.get("RefIds", []) or []:
            if isinstance(e, dict) and "rid" in e:
                table[e["rid"]] = e
    order: list[str] = []
    known = filters.registered_filters()
    by_class = {cls: name for name, (cls, _) in FILTER_CLASSES.items()}
    ff = body.get("forceFilters", [])
    if ff and not isinstance(ff, list):
        faults.add("forceFilters (filters)", "must be a list of {rid: ...} references")
        ff = []
    for i, ref in enumerate(ff or []):
        fk = f"forceFilters[{i}]"
        rid = ref.get("rid") if isinstance(ref, dict) else None
        if rid not in table:
            faults.add(fk, f"reference {rid!r} is not in references.RefIds")
            continue
        e = table[rid]
        cls = (e.get("type") or {}).get("class") if isinstance(e.get("type"), dict) else None
        name = by_class.get(cls) or (cls if cls in known else None)
        if name is None:
            faults.add(
                f"{fk}.type.class",
                f"unknown force filter class {cls!r} (built-in: "
                f"{', '.join(by_class)}; or a registered filter)",
            )
            continue
        data = e.get("data") or {}
        if not isinstance(data, dict):
            data = {}
        pf = FILTER_CLASSES.get(name, ("", {}))[1]
        rpf = {uu: kk for kk, uu in pf.items()}
        enabled = True
        for du, dv in data.items():
            if du == "enabled":
                b = _bool_from_unity(dv, f"{fk}.data.enabled", faults)
                enabled = True if b is None else b
            elif du in rpf:
                out[rpf[du]] = dv
            else:
                faults.add(
                    f"{fk}.data.{du}",
                    f"unknown field of {cls} (known: enabled{''.join(', ' + x for x in rpf)})",
                )
        if enabled:
            order.append(name)
    out["filters"] = order
    return out


def _relabel(items: list[tuple[str, str, str]], where: str) -> list[tuple[str, str, str]]:
    """Name wavejax keys in loader faults by their Unity fields: ``hullDepth (hull_depth)``."""
    fwd = dict(boat_fields())
    for _, (cls, pf) in FILTER_CLASSES.items():
        for k, u in pf.items():
            fwd[k] = f"{cls}.{u}"
    fwd["wave_push_angle_enabled"] = "wavePushAngle.enabled"
    fwd["wave_push_angle_fallback_multiplier"] = "wavePushAngle.fallbackMultiplier"
    out = []
    for _, key, rule in items:
        base = re.split(r"[\[.]", key, maxsplit=1)[0] if key else key
        if base in fwd and fwd[base] != base:
            key = f"{fwd[base]}{key[len(base) :]} ({key})"
        out.append((where, key, rule))
    return out


def read_boat_asset(path: str | os.PathLike) -> dict:
    """The wavejax file-form mapping of a BoatStats ``.asset`` (not yet validated as a boat)."""
    path = os.fspath(path)
    doc = _main_doc(read_asset(path), path)
    faults = Faults(path)
    data = boat_from_unity(doc.body, faults)
    faults.raise_if_any()
    return data


def load_boat_asset(path: str | os.PathLike, overrides: dict | None = None):
    """Load and validate a BoatStats ``.asset`` into :class:`~wavejax.boats.BoatStats`.
    ``overrides`` (wavejax keys, file units) win over the asset's fields."""
    from wavejax import boats

    path = os.fspath(path)
    doc = _main_doc(read_asset(path), path)
    faults = Faults(path)
    data = boat_from_unity(doc.body, faults)
    faults.raise_if_any()
    if overrides:
        data.update(overrides)
    if "probes" not in data and "probe_preset" not in data:
        data["probe_preset"] = "square8"
    inner = Faults(path)
    stats = boats.stats_from_dict(data, inner)
    if inner.items:
        raise ConfigError(_relabel(inner.items, path))
    return stats


# ============================================================================ WaveProfile


_PAD_LAYER = {
    "wavelength": 1.0,
    "amplitude": 0.0,
    "steepness": 0.0,
    "direction": 0.0,
    "mode": 0,
    "origin": [0.0, 0.0],
    "enabled": False,
}


def profile_to_dict(profile) -> dict:
    """A :class:`~wavejax.waves.WaveProfile` as the file-form mapping (degrees); trailing
    padding layers (disabled, wavelength 1, amplitude 0) are left out."""
    from wavejax import curves

    def a(x):
        return np.asarray(x, float)

    layers = []
    for i in range(len(a(profile.wavelength))):
        lay = {
            "wavelength": float(a(profile.wavelength)[i]),
            "amplitude": float(a(profile.amplitude)[i]),
            "steepness": float(a(profile.steepness)[i]),
            "direction": float(np.degrees(a(profile.direction)[i])),
            "mode": int(np.asarray(profile.mode)[i]),
            "origin": [float(x) for x in a(profile.origin)[i]],
            "enabled": bool(np.asarray(profile.enabled)[i]),
        }
        layers.append(lay)
    while layers and all(
        np.allclose(layers[-1][k], v) if not isinstance(v, bool) else layers[-1][k] == v
        for k, v in _PAD_LAYER.items()
    ):
        layers.pop()

    def curve(c):
        return curves.to_spec(curves.Curve(np.asarray(c.keys)))

    return {
        "wavelength_multiplier": float(a(profile.wavelength_multiplier)),
        "amplitude_multiplier": float(a(profile.amplitude_multiplier)),
        "steepness_multiplier": float(a(profile.steepness_multiplier)),
        "wavelength_curve": curve(profile.wavelength_curve),
        "amplitude_curve": curve(profile.amplitude_curve),
        "steepness_curve": curve(profile.steepness_curve),
        "steepness_clamping": bool(np.asarray(profile.steepness_clamping)),
        "position_offset": [float(x) for x in a(profile.position_offset)],
        "offset_velocity": [float(x) for x in a(profile.offset_velocity)],
        "layers": layers,
    }


def profile_to_unity(profile) -> dict:
    """The WaveProfile MonoBehaviour fields from a WaveProfile or its file-form mapping."""
    data = dict(profile) if isinstance(profile, dict) else profile_to_dict(profile)
    f: dict[str, Any] = {}
    for k in ("wavelength_multiplier", "amplitude_multiplier", "steepness_multiplier"):
        f[PROFILE_FIELDS[k]] = float(data.get(k, 1.0))
    for k in ("wavelength_curve", "amplitude_curve", "steepness_curve"):
        f[PROFILE_FIELDS[k]] = curve_to_unity(data.get(k, 1.0))
    f["steepnessClamping"] = int(bool(data.get("steepness_clamping", True)))
    for k in ("position_offset", "offset_velocity"):
        f[PROFILE_FIELDS[k]] = _vec_to_unity(data.get(k, [0.0, 0.0]), 2)
    layers = []
    for lay in data.get("layers", []) or []:
        mode = lay.get("mode", 0)
        mode = {"directional": 0, "radial": 1}.get(mode, mode)
        u = {
            "name": str(lay.get("name", "")),
            "enabled": int(bool(lay.get("enabled", True))),
            "waveLength": float(lay["wavelength"]),
            "amplitude": float(lay["amplitude"]),
            "steepness": float(lay.get("steepness", 0.0)),
            "direction": float(lay.get("direction", 0.0)),
            "mode": int(mode),
            "origin": _vec_to_unity(lay.get("origin", [0.0, 0.0]), 2),
        }
        layers.append(u)
    f["layers"] = layers
    return f


def profile_from_unity(body: dict, faults: Faults) -> dict:
    """A WaveProfile MonoBehaviour body as the wavejax file-form mapping."""
    rev = {u: k for k, u in PROFILE_FIELDS.items()}
    lrev = {u: k for k, u in LAYER_FIELDS.items()}
    out: dict[str, Any] = {}
    for u, v in body.items():
        if u in _UNITY_HEADER_KEYS or (u.startswith("m_") and u not in rev):
            continue
        if u not in rev:
            faults.add(u, "unknown field (see docs/unity.md for the WaveProfile fields)")
            continue
        k = rev[u]
        label = f"{u} ({k})"
        if k.endswith("_curve"):
            c = curve_from_unity(v, label, faults)
            if c is not None:
                out[k] = c
        elif k == "steepness_clamping":
            b = _bool_from_unity(v, label, faults)
            if b is not None:
                out[k] = b
        elif k in ("position_offset", "offset_velocity"):
            vec = _vec_from_unity(v, 2, label, faults)
            if vec is not None:
                out[k] = vec
        elif k == "layers":
            if not isinstance(v, list):
                faults.add(label, "must be a list of Wave layers")
                continue
            layers = []
            for i, lay in enumerate(v):
                lk = f"layers[{i}]"
                if not isinstance(lay, dict):
                    faults.add(lk, "must be a map")
                    continue
                q: dict[str, Any] = {}
                for lu, lv in lay.items():
                    if lu not in lrev:
                        faults.add(f"{lk}.{lu}", f"unknown field (known: {', '.join(lrev)})")
                        continue
                    kk = lrev[lu]
                    lab = f"{lk}.{lu} ({lk}.{kk})" if lu != kk else f"{lk}.{lu}"
                    if kk == "enabled":
                        b = _bool_from_unity(lv, lab, faults)
                        if b is not None:
                            q[kk] = b
                    elif kk == "origin":
                        vec = _vec_from_unity(lv, 2, lab, faults)
                        if vec is not None:
                            q[kk] = vec
                    else:
                        q[kk] = lv
                if q.get("name") in ("", None):
                    q.pop("name", None)
                layers.append(q)
            out["layers"] = layers
        else:
            out[k] = v
    return out


def _check_profile(data: dict, where: str):
    """Validate a file-form profile into a WaveProfile, naming faults by their Unity fields."""
    import jax.numpy as jnp

    from wavejax.io import config as cfgio

    faults = Faults(where)
    # make_profile cannot take an explicit `enabled` today: validate without it, then apply it.
    layers = [dict(lay) for lay in data.get("layers", []) or [] if isinstance(lay, dict)]
    enabled = [lay.pop("enabled", True) for lay in layers]
    ok_en = all(isinstance(e, bool) for e in enabled)
    prof = cfgio.check_profile_dict(dict(data, layers=layers), faults)
    if faults.items or not ok_en:
        if not ok_en:
            faults.add("layers", "enabled must be true or false")
        rev = dict(PROFILE_FIELDS)
        out = []
        for f, key, rule in faults.items:
            m = re.match(r"^layers\[(\d+)\]\.(\w+)(.*)$", key)
            if m and m.group(2) in LAYER_FIELDS:
                key = f"layers[{m.group(1)}].{LAYER_FIELDS[m.group(2)]}{m.group(3)} ({key})"
            elif key in rev and rev[key] != key:
                key = f"{rev[key]} ({key})"
            out.append((f, key, rule))
        raise ConfigError(out)
    en = np.zeros(len(np.asarray(prof.enabled)), bool)
    en[: len(enabled)] = enabled
    return prof.replace(enabled=jnp.asarray(en))


def read_profile_asset(path: str | os.PathLike) -> dict:
    """The wavejax file-form mapping of a WaveProfile ``.asset``."""
    path = os.fspath(path)
    doc = _main_doc(read_asset(path), path)
    faults = Faults(path)
    data = profile_from_unity(doc.body, faults)
    faults.raise_if_any()
    return data


def load_profile_asset(path: str | os.PathLike):
    """Load and validate a WaveProfile ``.asset`` into :class:`~wavejax.waves.WaveProfile`."""
    path = os.fspath(path)
    return _check_profile(read_profile_asset(path), path)


def profile_asset_text(
    profile, name: str = "WaveProfile", script_guid: str = WAVE_PROFILE_GUID
) -> str:
    body = _header(name, script_guid)
    body.update(profile_to_unity(profile))
    return dumps([UnityDocument(MONOBEHAVIOUR, MAIN_FILE_ID, "MonoBehaviour", body)])


def save_profile_asset(
    path: str | os.PathLike, profile, name: str | None = None, script_guid: str = WAVE_PROFILE_GUID
) -> None:
    """Write a WaveProfile (or its file-form mapping, which keeps layer names) as an asset."""
    _write_asset(path, name, lambda nm: profile_asset_text(profile, nm, script_guid))


# ============================================================================ conversion


def _is_profile_mapping(d: dict) -> bool:
    return "layers" in d or "waveLengthMultiplier" in d


def convert(src: str, dst: str) -> str:
    """Convert between a wavejax YAML file and a Unity asset (boat or wave profile, told by its
    keys). ``.asset`` -> ``.yaml`` writes the file-form mapping; ``.yaml`` -> ``.asset`` writes
    the asset (a boat file is validated first). Returns ``dst``."""
    from wavejax import boats
    from wavejax.io import config as cfgio

    if src.endswith(".asset"):
        doc = _main_doc(read_asset(src), src)
        faults = Faults(src)
        if _is_profile_mapping(doc.body):
            data = profile_from_unity(doc.body, faults)
        else:
            data = boat_from_unity(doc.body, faults)
        faults.raise_if_any()
        with open(dst, "w", encoding="utf-8") as fh:
            yaml.safe_dump(data, fh, sort_keys=False, default_flow_style=None)
        return dst
    data = cfgio.read_yaml(src)
    if _is_profile_mapping(data):
        _check_profile(data, src)
        save_profile_asset(dst, data)
    else:
        save_boat_asset(dst, boats.load_boat(src))
    return dst


def _main(argv=None) -> int:  # pragma: no cover - thin wrapper
    import argparse
    import sys

    p = argparse.ArgumentParser(
        prog="python -m wavejax.unity",
        description="Convert a boat or wave profile between a wavejax "
        "YAML file and a Unity .asset.",
    )
    p.add_argument("src", nargs="?")
    p.add_argument("dst", nargs="?")
    p.add_argument("--table", action="store_true", help="print the mapping table and exit")
    a = p.parse_args(argv)
    if a.table:
        print(mapping_table())
        return 0
    if not (a.src and a.dst):
        p.error("give SRC and DST (or --table)")
    try:
        print(convert(a.src, a.dst))
    except ConfigError as exc:
        print(f"wavejax: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(_main())

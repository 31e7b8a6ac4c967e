"""The one host boundary: YAML files into parameter pytrees, refusing bad input (SPEC §13).

Every fault is collected (not only the first) and reported together in a :class:`ConfigError`
whose lines name the file, the key and the rule, e.g.::

    configs/boats/npc.yaml: mass: must be > 0 (got -5)

Nothing is silently fixed or clamped. Parameter fields are read through the metadata that
:func:`wavejax.struct.param` attaches (kind, unit, rule, enum); degrees become radians here.
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
from typing import Any

import numpy as np
import yaml

from wavejax import curves, struct

__all__ = [
    "ConfigError",
    "Faults",
    "read_yaml",
    "read_value",
    "read_enum",
    "fill",
    "load_profile",
    "param_keys",
]


class ConfigError(ValueError):
    """Bad configuration input. ``faults`` is the list of ``(file, key, rule)`` lines."""

    def __init__(self, faults: list[tuple[str, str, str]]):
        self.faults = list(faults)
        lines = [f"{f}: {k}: {r}" if k else f"{f}: {r}" for f, k, r in self.faults]
        super().__init__("invalid configuration:\n  " + "\n  ".join(lines))


class Faults:
    """Collects faults for one file; ``raise_if_any()`` raises them all at once."""

    def __init__(self, file: str):
        self.file = str(file)
        self.items: list[tuple[str, str, str]] = []

    def add(self, key: str, rule: str) -> None:
        self.items.append((self.file, key, rule))

    def extend(self, other: Faults) -> None:
        self.items.extend(other.items)

    def raise_if_any(self) -> None:
        if self.items:
            raise ConfigError(self.items)


class _Loader(yaml.SafeLoader):
    """SafeLoader that also reads ``inf``/``-inf``/``nan`` spelled plainly (so they can be refused
    as non-finite with a clear message instead of passing as strings)."""


_FLOAT_RE = re.compile(r"^[-+]?(\.inf|\.Inf|\.INF|inf|Inf|infinity|Infinity|nan|NaN|\.nan)$")
_Loader.add_implicit_resolver("tag:yaml.org,2002:float", _FLOAT_RE, list("-+.iInN"))


def _float_constructor(loader, node):
    v = loader.construct_scalar(node)
    s = v.strip().lower().lstrip("+")
    if s in (".inf", "inf", "infinity"):
        return math.inf
    if s in ("-.inf", "-inf", "-infinity"):
        return -math.inf
    if s in (".nan", "nan"):
        return math.nan
    return float(v.replace("_", ""))


_Loader.add_constructor("tag:yaml.org,2002:float", _float_constructor)


def read_yaml(path: str | os.PathLike) -> dict:
    """Read a YAML mapping; a missing file, a parse error or a non-mapping is a ConfigError."""
    path = str(path)
    if not os.path.exists(path):
        raise ConfigError([(path, "", "file not found")])
    try:
        with open(path) as fh:
            data = yaml.load(fh, Loader=_Loader)
    except yaml.YAMLError as exc:
        raise ConfigError([(path, "", f"not valid YAML: {exc}")]) from None
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(
            [(path, "", f"the top level must be a mapping, got {type(data).__name__}")]
        )
    return data


# ----------------------------------------------------------------------------- rules


def _is_number(x: Any) -> bool:
    return isinstance(x, (int, float, np.integer, np.floating)) and not isinstance(x, bool)


_RANGE_RE = re.compile(r"^([\[(])\s*([-+0-9.einf]+)\s*,\s*([-+0-9.einf]+)\s*([\])])$")


def check_rule(value: float, rule: str) -> str | None:
    """``None`` if ``value`` satisfies ``rule``, else the rule text to report."""
    if not rule:
        return None
    rule = rule.strip()
    for op in (">=", "<=", ">", "<"):
        if rule.startswith(op):
            b = float(rule[len(op) :])
            ok = {">=": value >= b, "<=": value <= b, ">": value > b, "<": value < b}[op]
            return None if ok else f"must be {op} {rule[len(op) :].strip()}"
    m = _RANGE_RE.match(rule)
    if m:
        lo_b, lo, hi, hi_b = m.group(1), float(m.group(2)), float(m.group(3)), m.group(4)
        ok_lo = value >= lo if lo_b == "[" else value > lo
        ok_hi = value <= hi if hi_b == "]" else value < hi
        return None if (ok_lo and ok_hi) else f"must be in {rule}"
    raise ValueError(f"unknown rule {rule!r}")


def alternatives(names) -> str:
    """``"a, b or c"``: the accepted names of a fault message."""
    names = tuple(names)
    return names[0] if len(names) == 1 else f"{', '.join(names[:-1])} or {names[-1]}"


def read_enum(names, raw: Any, key: str, faults: Faults) -> int | None:
    """An enum value (SPEC §13: "enums may be written as codes or names"): one of ``names``, or
    its code, a whole number ``0..len(names)-1``. ``true``/``false`` and floats (``1.0`` too) are
    refused, not read as codes. Returns the code, or ``None`` after recording a fault. The one
    enum rule of every file: boat-file enums, the scenario's ``sea.height_mode`` /
    ``sea.normal_mode`` and a wave layer's ``mode``."""
    names = tuple(names)
    if isinstance(raw, str) and raw in names:
        return names.index(raw)
    if (
        isinstance(raw, (int, np.integer))
        and not isinstance(raw, bool)
        and 0 <= int(raw) < len(names)
    ):
        return int(raw)
    faults.add(
        key,
        f"must be one of {alternatives(names)}, or a whole-number code "
        f"0..{len(names) - 1} (not true/false or a float), got {raw!r}",
    )
    return None


def _deg(unit: str) -> bool:
    return unit in ("deg", "deg/s")


def read_value(meta: dict, raw: Any, key: str, faults: Faults) -> Any:
    """Read one parameter value per its field metadata; returns the value in internal units
    (radians, a Curve, tuples for vectors) or ``None`` after recording a fault."""
    kind, unit, rule, enum = meta["kind"], meta["unit"], meta["rule"], meta["enum"]

    def number(x, k=key):
        if not _is_number(x):
            faults.add(k, f"must be a number, got {x!r}")
            return None
        x = float(x)
        if not math.isfinite(x):
            faults.add(k, f"must be finite, got {x!r}")
            return None
        bad = check_rule(x, rule)
        if bad:
            faults.add(k, f"{bad} (got {x:g})")
            return None
        return math.radians(x) if _deg(unit) else x

    if kind == "float":
        return number(raw)
    if kind == "int":
        if not isinstance(raw, (int, np.integer)) or isinstance(raw, bool):
            faults.add(key, f"must be a whole number, got {raw!r}")
            return None
        bad = check_rule(float(raw), rule)
        if bad:
            faults.add(key, f"{bad} (got {raw})")
            return None
        return int(raw)
    if kind == "bool":
        if not isinstance(raw, bool):
            faults.add(key, f"must be true or false, got {raw!r}")
            return None
        return raw
    if kind == "enum":
        return read_enum(enum or (), raw, key, faults)
    if kind in ("vec2", "vec3", "vec4"):
        n = int(kind[-1])
        if not isinstance(raw, (list, tuple)) or len(raw) != n:
            faults.add(key, f"must be a list of {n} numbers, got {raw!r}")
            return None
        vals = [number(x, f"{key}[{i}]") for i, x in enumerate(raw)]
        return None if any(v is None for v in vals) else tuple(vals)
    if kind == "list":
        if not isinstance(raw, (list, tuple)):
            faults.add(key, f"must be a list of numbers, got {raw!r}")
            return None
        vals = [number(x, f"{key}[{i}]") for i, x in enumerate(raw)]
        return None if any(v is None for v in vals) else tuple(vals)
    if kind == "mask3":
        if isinstance(raw, bool):
            return (raw, raw, raw)
        if (
            not isinstance(raw, (list, tuple))
            or len(raw) != 3
            or not all(isinstance(x, bool) for x in raw)
        ):
            faults.add(key, f"must be true/false or a list of 3 of them (x, y, z), got {raw!r}")
            return None
        return tuple(raw)
    if kind == "curve":
        try:
            return curves.from_spec(raw)
        except ValueError as exc:
            faults.add(key, f"bad curve: {exc}")
            return None
    raise ValueError(f"unknown parameter kind {kind!r} for {key}")


def param_keys(cls) -> dict[str, dataclasses.Field]:
    return {f.name: f for f in struct.param_fields(cls)}


def fill(cls, mapping: dict, faults: Faults, base=None, prefix: str = ""):
    """Build ``cls`` (a params dataclass) from ``mapping``'s keys that name its param fields.

    Keys absent from ``mapping`` keep ``base``'s value (default: the dataclass default). Returns
    the instance and the set of keys used. Unknown keys are the caller's to report, since one map
    feeds several dataclasses.
    """
    fields = param_keys(cls)
    base = base if base is not None else cls()
    changes, used = {}, set()
    for name, f in fields.items():
        if name not in mapping:
            continue
        used.add(name)
        v = read_value(f.metadata, mapping[name], prefix + name, faults)
        if v is not None:
            changes[name] = v
    return dataclasses.replace(base, **changes), used


def unit_of(cls, name: str) -> str:
    return param_keys(cls)[name].metadata["unit"]


# ----------------------------------------------------------------------------- wave profiles

_PROFILE_KEYS = {
    "wavelength_multiplier",
    "amplitude_multiplier",
    "steepness_multiplier",
    "wavelength_curve",
    "amplitude_curve",
    "steepness_curve",
    "steepness_clamping",
    "position_offset",
    "offset_velocity",
    "layers",
    "name",
}
_LAYER_MODES = ("directional", "radial")  # codes waves.DIRECTIONAL, waves.RADIAL
_LAYER_KEYS = {
    "name",
    "wavelength",
    "amplitude",
    "steepness",
    "direction",
    "mode",
    "origin",
    "enabled",
}


def check_profile_dict(data: dict, faults: Faults, prefix: str = ""):
    """Validate a wave profile mapping (SPEC §3.1); returns a ``WaveProfile`` or ``None``."""
    from wavejax import waves  # lazy: io sits above every module

    for k in sorted(set(data) - _PROFILE_KEYS):
        faults.add(prefix + k, f"unknown key (known: {', '.join(sorted(_PROFILE_KEYS))})")
    glob: dict[str, Any] = {}
    for k in ("wavelength_multiplier", "amplitude_multiplier", "steepness_multiplier"):
        if k in data:
            v = data[k]
            if not _is_number(v) or not math.isfinite(float(v)):
                faults.add(prefix + k, f"must be a finite number, got {v!r}")
            elif float(v) < 0:
                faults.add(prefix + k, f"must be >= 0 (got {v})")
            else:
                glob[k] = float(v)
    for k in ("wavelength_curve", "amplitude_curve", "steepness_curve"):
        if k in data:
            try:
                glob[k] = curves.from_spec(data[k])
            except ValueError as exc:
                faults.add(prefix + k, f"bad curve: {exc}")
    if "steepness_clamping" in data:
        if not isinstance(data["steepness_clamping"], bool):
            faults.add(prefix + "steepness_clamping", "must be true or false")
        else:
            glob["steepness_clamping"] = data["steepness_clamping"]
    for k in ("position_offset", "offset_velocity"):
        if k in data:
            v = data[k]
            if (
                not isinstance(v, (list, tuple))
                or len(v) != 2
                or not all(_is_number(x) and math.isfinite(float(x)) for x in v)
            ):
                faults.add(prefix + k, f"must be a list of 2 finite numbers [x, z], got {v!r}")
            else:
                glob[k] = tuple(float(x) for x in v)
    layers_raw = data.get("layers", [])
    if not isinstance(layers_raw, list):
        faults.add(prefix + "layers", "must be a list of layer maps")
        layers_raw = []
    if len(layers_raw) > waves.NUM_LAYERS:
        faults.add(prefix + "layers", f"at most {waves.NUM_LAYERS} layers, got {len(layers_raw)}")
        layers_raw = layers_raw[: waves.NUM_LAYERS]
    layers = []
    for i, lay in enumerate(layers_raw):
        lp = f"{prefix}layers[{i}]."
        if not isinstance(lay, dict):
            faults.add(f"{prefix}layers[{i}]", "must be a map")
            continue
        for k in sorted(set(lay) - _LAYER_KEYS):
            faults.add(lp + k, f"unknown key (known: {', '.join(sorted(_LAYER_KEYS))})")
        out: dict[str, Any] = {}
        # SPEC §3.1: a layer with wavelength ≤ 0 counts as disabled (so it loads, and is off).
        rules = {"wavelength": "", "amplitude": ">=0", "steepness": ">=0", "direction": ""}
        for k, rule in rules.items():
            if k not in lay:
                if k in ("wavelength", "amplitude"):
                    faults.add(lp + k, "is required")
                continue
            v = lay[k]
            if not _is_number(v) or not math.isfinite(float(v)):
                faults.add(lp + k, f"must be a finite number, got {v!r}")
                continue
            bad = check_rule(float(v), rule)
            if bad:
                faults.add(lp + k, f"{bad} (got {v})")
                continue
            out[k] = float(v)
        mode = read_enum(_LAYER_MODES, lay.get("mode", 0), lp + "mode", faults)
        if mode is not None:
            out["mode"] = (waves.DIRECTIONAL, waves.RADIAL)[mode]
        if "origin" in lay:
            v = lay["origin"]
            if (
                not isinstance(v, (list, tuple))
                or len(v) != 2
                or not all(_is_number(x) and math.isfinite(float(x)) for x in v)
            ):
                faults.add(lp + "origin", f"must be a list of 2 finite numbers [x, z], got {v!r}")
            else:
                out["origin"] = tuple(float(x) for x in v)
        elif out.get("mode") == waves.RADIAL:
            faults.add(lp + "origin", "a radial layer needs an origin [x, z]")
        if "enabled" in lay:
            if not isinstance(lay["enabled"], bool):
                faults.add(lp + "enabled", "must be true or false")
            else:
                out["enabled"] = lay["enabled"]
        layers.append(out)
    if faults.items:
        return None
    return waves.make_profile(layers, **glob)


def load_profile(path: str | os.PathLike):
    """Load and validate a wave profile file (``configs/waves/*.yaml``)."""
    data = read_yaml(path)
    faults = Faults(path)
    prof = check_profile_dict(data, faults)
    faults.raise_if_any()
    return prof

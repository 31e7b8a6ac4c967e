"""Unity AnimationCurve evaluation (SPEC §2), padded to a static key count, differentiable.

A curve is ``keys[K, 4]`` holding ``(time, value, in_tangent, out_tangent)`` per key, sorted by
time. Between two keys it is the cubic Hermite segment with the left key's out-tangent and the
right key's in-tangent (Unity's non-weighted evaluation); outside the first/last key it is clamped.
Padding keys repeat the last key and are inert; a zero-length segment returns the right key's
value; an infinite tangent (a stepped key) holds the left key's value.

YAML forms (:func:`from_spec`): a number (a constant); a list of ``[time, value]`` pairs (exactly
piecewise linear: each interior key takes the slope of the segment on each side); a list of
``{time, value, in, out}`` maps.
"""

from __future__ import annotations

import math as _math
from typing import Any

import jax.numpy as jnp
import numpy as np

from wavejax import struct

Array = jnp.ndarray


@struct.dataclass
class Curve:
    """``keys``: ``[..., K, 4]`` = (time, value, in_tangent, out_tangent)."""

    keys: Array

    @property
    def num_keys(self) -> int:
        return self.keys.shape[-2]


def evaluate(curve: Curve, x: Array) -> Array:
    """Evaluate a curve with keys ``[K, 4]`` at ``x`` (any shape); returns the shape of ``x``."""
    keys = curve.keys
    x = jnp.asarray(x, keys.dtype)
    k = keys.shape[-2]
    if keys.ndim != 2:
        raise ValueError(f"evaluate takes one curve (keys [K, 4]); got keys {keys.shape}: vmap it")
    times, values, tin, tout = keys[:, 0], keys[:, 1], keys[:, 2], keys[:, 3]
    if k == 1:
        return jnp.broadcast_to(values[0], x.shape)
    xe = x[..., None]
    count = jnp.sum(times[: k - 1] <= xe, axis=-1)  # keys at or before x, excluding the last
    i = jnp.clip(count - 1, 0, k - 2)
    t0, t1 = times[i], times[i + 1]
    v0, v1 = values[i], values[i + 1]
    m0, m1 = tout[i], tin[i + 1]
    seg = t1 - t0
    zero_len = seg <= 0
    seg_safe = jnp.where(zero_len, 1.0, seg)
    u = (x - t0) / seg_safe
    stepped = jnp.isinf(m0) | jnp.isinf(m1)
    m0f = jnp.where(stepped, 0.0, m0)
    m1f = jnp.where(stepped, 0.0, m1)
    u2, u3 = u * u, u * u * u
    h00 = 2 * u3 - 3 * u2 + 1
    h10 = u3 - 2 * u2 + u
    h01 = -2 * u3 + 3 * u2
    h11 = u3 - u2
    y = h00 * v0 + h10 * seg * m0f + h01 * v1 + h11 * seg * m1f
    y = jnp.where(stepped, v0, y)
    y = jnp.where(zero_len, v1, y)
    # Strictly before the first key (at its time, a zero-length first segment gives its right key).
    y = jnp.where(x < times[0], values[0], y)
    y = jnp.where(x >= times[k - 1], values[k - 1], y)
    return y


# ----------------------------------------------------------------------------- construction


def _keys_to_curve(rows: list[tuple[float, float, float, float]]) -> Curve:
    return Curve(keys=np.asarray(rows, dtype=np.float64))


def constant(value: float) -> Curve:
    return _keys_to_curve([(0.0, float(value), 0.0, 0.0)])


def linear(t0: float, v0: float, t1: float, v1: float) -> Curve:
    """Unity's ``AnimationCurve.Linear``: the straight line from ``(t0, v0)`` to ``(t1, v1)``,
    both keys' tangents its slope (clamped outside the keys, as every curve).

    ``t0 == t1`` (no slope to take) does what Unity does: one key ``(t0, v0)``, i.e. a constant
    curve at ``v0`` (``v1`` is not used), instead of dividing by zero. ``t1 < t0`` gives the same
    line with its keys in time order (an AnimationCurve keeps its keys sorted)."""
    if t0 == t1:
        return _keys_to_curve([(float(t0), float(v0), 0.0, 0.0)])
    s = (v1 - v0) / (t1 - t0)
    return _keys_to_curve(sorted([(t0, v0, s, s), (t1, v1, s, s)]))


def ease_in_out(t0: float = 0.0, v0: float = 0.0, t1: float = 1.0, v1: float = 1.0) -> Curve:
    """Unity's ``AnimationCurve.EaseInOut``: flat tangents at both ends."""
    return _keys_to_curve([(t0, v0, 0.0, 0.0), (t1, v1, 0.0, 0.0)])


def piecewise_linear(points) -> Curve:
    """Keys through ``[(time, value), ...]`` with each side's tangent the adjacent segment slope."""
    pts = [(float(t), float(v)) for t, v in points]
    n = len(pts)
    if n == 1:
        return constant(pts[0][1])
    slopes = []
    for j in range(n - 1):
        dt = pts[j + 1][0] - pts[j][0]
        slopes.append((pts[j + 1][1] - pts[j][1]) / dt if dt > 0 else 0.0)
    rows = []
    for j, (t, v) in enumerate(pts):
        sin = slopes[j - 1] if j > 0 else slopes[0]
        sout = slopes[j] if j < n - 1 else slopes[-1]
        rows.append((t, v, sin, sout))
    return _keys_to_curve(rows)


def _num(x: Any, what: str) -> float:
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        if isinstance(x, str) and x.strip().lower() in (
            "inf",
            "infinity",
            "+inf",
            "-inf",
            "-infinity",
        ):
            return float(x.strip().lower().replace("infinity", "inf"))
        raise ValueError(f"{what} must be a number, got {x!r}")
    return float(x)


def from_spec(spec: Any) -> Curve:
    """Build a curve from its YAML form (see the module docstring). Raises ``ValueError``."""
    if isinstance(spec, Curve):
        return spec
    if isinstance(spec, bool):
        raise ValueError(f"a curve must be a number or a list of keys, got {spec!r}")
    if isinstance(spec, (int, float)):
        v = float(spec)
        if not _math.isfinite(v):
            raise ValueError(f"a constant curve must be finite, got {spec!r}")
        return constant(v)
    if not isinstance(spec, (list, tuple)) or len(spec) == 0:
        raise ValueError(f"a curve must be a number or a non-empty list of keys, got {spec!r}")
    if all(isinstance(k, dict) for k in spec):
        rows = []
        for j, k in enumerate(spec):
            extra = set(k) - {"time", "value", "in", "out"}
            if extra:
                raise ValueError(f"curve key {j} has unknown fields {sorted(extra)}")
            if "time" not in k or "value" not in k:
                raise ValueError(f"curve key {j} needs 'time' and 'value'")
            t = _num(k["time"], f"curve key {j} time")
            v = _num(k["value"], f"curve key {j} value")
            if not (_math.isfinite(t) and _math.isfinite(v)):
                raise ValueError(f"curve key {j}: time and value must be finite")
            ti = _num(k.get("in", 0.0), f"curve key {j} in")
            to = _num(k.get("out", 0.0), f"curve key {j} out")
            if _math.isnan(ti) or _math.isnan(to):
                raise ValueError(f"curve key {j}: tangents must not be NaN")
            rows.append((t, v, ti, to))
        curve = _keys_to_curve(rows)
    elif all(isinstance(k, (list, tuple)) and len(k) == 2 for k in spec):
        pts = []
        for j, (t, v) in enumerate(spec):
            t, v = _num(t, f"curve key {j} time"), _num(v, f"curve key {j} value")
            if not (_math.isfinite(t) and _math.isfinite(v)):
                raise ValueError(f"curve key {j}: time and value must be finite")
            pts.append((t, v))
        curve = piecewise_linear(pts)
    else:
        raise ValueError(
            "a curve list must hold either [time, value] pairs or {time, value, in, out} maps"
        )
    times = curve.keys[:, 0]
    if np.any(np.diff(times) < 0):
        raise ValueError(f"curve key times must be non-decreasing, got {times.tolist()}")
    return curve


def pad(curve: Curve, num_keys: int) -> Curve:
    """Pad to ``num_keys`` keys by repeating the last key (inert: zero-length segments)."""
    keys = np.asarray(curve.keys)
    k = keys.shape[-2]
    if k > num_keys:
        raise ValueError(f"curve has {k} keys, more than the static capacity {num_keys}")
    if k == num_keys:
        return curve
    last = np.repeat(keys[..., -1:, :], num_keys - k, axis=-2)
    return Curve(keys=np.concatenate([keys, last], axis=-2))


def to_spec(curve: Curve) -> Any:
    """The YAML form of a (one) curve, without padding keys: a number or a list of key maps."""
    keys = np.asarray(curve.keys)
    # Drop trailing padding (exact repeats of the last key).
    n = keys.shape[0]
    while n > 1 and np.array_equal(keys[n - 1], keys[n - 2]):
        n -= 1
    keys = keys[:n]
    if n == 1:
        return float(keys[0, 1])
    return [
        {"time": float(t), "value": float(v), "in": float(a), "out": float(b)}
        for t, v, a, b in keys
    ]

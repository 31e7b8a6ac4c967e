"""Probes: local sample points that detect submersion (SPEC §4).

A probe is ``(local_pos [3], weight)``; ``local_pos`` is in the body frame relative to the
transform origin (``world = position + rotate(q, local_pos)``, as Unity's
``objectPosition + objectRotation × localPos``). A boat has a static number ``P`` of probes;
padding probes have weight 0 and never count as submerged.

Host-side helpers (:func:`preset`, :func:`normalize_weights`, :func:`pad`) work on NumPy arrays
at load time; :func:`submerged_ratio` is traced code (it also accepts NumPy).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

Array = jnp.ndarray

__all__ = ["PRESETS", "preset", "normalize_weights", "pad", "submerged_ratio"]

PRESETS = ("cross", "square", "triangle", "square8")


def preset(name: str, half_size_xz, height: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """The probe layout ``name`` over a hull of half size ``(hx, hz)`` at local height ``height``.

    Returns ``(positions [n, 3], weights [n])`` as float64 NumPy arrays; the weights are the
    document's 1.0 each, already normalised (1/n each). Layouts (SPEC §4), in this order:

    - ``cross`` (4): front ``(0, y0, hz)``, back ``(0, y0, −hz)``, left ``(−hx, y0, 0)``,
      right ``(hx, y0, 0)``;
    - ``square`` (4): corners ``(−hx, −hz)``, ``(hx, −hz)``, ``(−hx, hz)``, ``(hx, hz)``;
    - ``triangle`` (3): bow point ``(0, y0, hz)`` and rear corners ``(−hx, y0, −hz)``,
      ``(hx, y0, −hz)``;
    - ``square8`` (8): the 4 ``square`` corners, then the 4 ``cross`` edge midpoints.
    """
    hs = np.asarray(half_size_xz, dtype=np.float64).reshape(-1)
    if hs.shape != (2,):
        raise ValueError(f"half_size_xz must be [hx, hz], got {half_size_xz!r}")
    if not np.all(np.isfinite(hs)) or np.any(hs < 0):
        raise ValueError(f"half_size_xz must be finite and >= 0, got {half_size_xz!r}")
    hx, hz = float(hs[0]), float(hs[1])
    y0 = float(height)
    cross = [(0.0, y0, hz), (0.0, y0, -hz), (-hx, y0, 0.0), (hx, y0, 0.0)]
    square = [(-hx, y0, -hz), (hx, y0, -hz), (-hx, y0, hz), (hx, y0, hz)]
    layouts = {
        "cross": cross,
        "square": square,
        "triangle": [(0.0, y0, hz), (-hx, y0, -hz), (hx, y0, -hz)],
        "square8": square + cross,
    }
    if name not in layouts:
        raise ValueError(f"unknown probe preset {name!r} (known: {', '.join(PRESETS)})")
    pos = np.asarray(layouts[name], dtype=np.float64)
    return pos, normalize_weights(np.ones(len(pos)))


def normalize_weights(w):
    """``w / Σ w`` (NormalizeProbeWeights). Host-side check: weights must be finite, ≥ 0 and
    some > 0 (raises ``ValueError``). Works on NumPy or JAX arrays; on traced arrays it only
    divides (the check needs concrete values)."""
    if isinstance(w, (list, tuple)) or isinstance(w, np.ndarray):
        a = np.asarray(w, dtype=np.float64)
        if not np.all(np.isfinite(a)):
            raise ValueError("probe weights must be finite")
        if np.any(a < 0):
            raise ValueError("probe weights must be >= 0")
        s = a.sum(axis=-1, keepdims=True)
        if np.any(s <= 0):
            raise ValueError("at least one probe weight must be > 0")
        return a / s
    return w / jnp.sum(w, axis=-1, keepdims=True)


def pad(positions, weights, num_probes: int) -> tuple[np.ndarray, np.ndarray]:
    """Pad to the static probe count ``P``: padding probes sit at the origin with weight 0.

    Raises ``ValueError`` when there are more than ``P`` probes.
    """
    pos = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    w = np.asarray(weights, dtype=np.float64).reshape(-1)
    if pos.shape[0] != w.shape[0]:
        raise ValueError(f"{pos.shape[0]} probe positions but {w.shape[0]} weights")
    n = pos.shape[0]
    if n > num_probes:
        raise ValueError(f"{n} probes, more than the static capacity P = {num_probes}")
    pos = np.concatenate([pos, np.zeros((num_probes - n, 3))], axis=0)
    w = np.concatenate([w, np.zeros(num_probes - n)])
    return pos, w


def submerged_ratio(weights: Array, submerged: Array) -> Array:
    """``Σ weight`` of the submerged probes (over the trailing axis)."""
    xp = jnp if isinstance(weights, jnp.ndarray) or isinstance(submerged, jnp.ndarray) else np
    return xp.sum(xp.where(submerged, weights, 0.0), axis=-1)

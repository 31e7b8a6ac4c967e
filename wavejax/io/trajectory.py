"""Trajectory and state files written by ``wavejax run`` (SPEC §13).

A trajectory is an ``.npz`` with ``time [T]``, ``position [T,N,3]``, ``rotation [T,N,4]``,
``velocity [T,N,3]``, ``angular_velocity [T,N,3]``, ``submerged_ratio [T,N]``, ``force [T,N,3]``,
``torque [T,N,3]``, ``throttle [T,N]``, ``turning [T,N]``, ``npc_state [T,N]``, ``lod_tier [T,N]``
(plus any extra outputs) and the resolved config as JSON text under ``config``. A state file is the
flattened state pytree (``leaf_0000 ...``) with its step count; restoring needs a state of the same
structure (the same scenario), which the loader checks.
"""

from __future__ import annotations

import json
from typing import Any

import jax
import numpy as np

REQUIRED = ("time", "position", "rotation", "velocity", "angular_velocity", "submerged_ratio",
            "force", "torque", "throttle", "turning", "npc_state", "lod_tier")


def save_trajectory(path: str, arrays: dict[str, np.ndarray], config: dict[str, Any]) -> None:
    missing = [k for k in REQUIRED if k not in arrays]
    if missing:
        raise ValueError(f"trajectory is missing arrays {missing}")
    out = {k: np.asarray(v) for k, v in arrays.items()}
    out["config"] = np.asarray(json.dumps(config, default=_json_default))
    np.savez_compressed(path, **out)


def load_trajectory(path: str) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    with np.load(path, allow_pickle=False) as f:
        arrays = {k: f[k] for k in f.files if k != "config"}
        config = json.loads(str(f["config"])) if "config" in f.files else {}
    return arrays, config


def _json_default(o):
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


def save_state(path: str, state, meta: dict[str, Any] | None = None) -> None:
    """Write every leaf of ``state`` bit-exactly (dtype kept), with its tree structure's text."""
    leaves, treedef = jax.tree_util.tree_flatten(state)
    out = {f"leaf_{i:04d}": np.asarray(x) for i, x in enumerate(leaves)}
    out["treedef"] = np.asarray(str(treedef))
    out["meta"] = np.asarray(json.dumps(meta or {}, default=_json_default))
    np.savez(path, **out)


def load_state(path: str, like):
    """Restore a state saved by :func:`save_state` into the structure of ``like``."""
    leaves_like, treedef = jax.tree_util.tree_flatten(like)
    with np.load(path, allow_pickle=False) as f:
        saved_def = str(f["treedef"])
        if saved_def != str(treedef):
            raise ValueError(f"{path}: the saved state does not match this scenario's state "
                             "structure (different scenario, boat count or configuration)")
        leaves = [f[f"leaf_{i:04d}"] for i in range(len(leaves_like))]
        meta = json.loads(str(f["meta"]))
    for i, (a, b) in enumerate(zip(leaves, leaves_like)):
        if a.shape != np.shape(b) or a.dtype != np.asarray(b).dtype:
            raise ValueError(f"{path}: leaf {i} has shape {a.shape} {a.dtype}, expected "
                             f"{np.shape(b)} {np.asarray(b).dtype}")
    return jax.tree_util.tree_unflatten(treedef, [jax.numpy.asarray(x) for x in leaves]), meta

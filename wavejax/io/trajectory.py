"""Trajectory and state files written by ``wavejax run`` (SPEC §13).

A trajectory is an ``.npz`` with ``time [T]``, ``position [T,N,3]``, ``rotation [T,N,4]``,
``velocity [T,N,3]``, ``angular_velocity [T,N,3]``, ``submerged_ratio [T,N]``, ``force [T,N,3]``,
``torque [T,N,3]``, ``throttle [T,N]``, ``turning [T,N]``, ``npc_state [T,N]``, ``lod_tier [T,N]``
(plus any extra outputs) and the resolved config as JSON text under ``config``. A state file is the
flattened state pytree (``leaf_0000 ...``) with its step count; restoring needs a state of the same
structure (the same scenario), which the loader checks.

Both are written to exactly the path given (``np.savez`` on a path without ``.npz`` would add the
suffix, and ``--resume`` of the name given to ``--save-state`` would then miss the file). A state
file that is missing, unreadable or of another scenario is a :class:`ConfigError` naming the file.
"""

from __future__ import annotations

import json
import os
import zipfile
from typing import Any

import jax
import numpy as np

from wavejax.io.config import ConfigError

REQUIRED = (
    "time",
    "position",
    "rotation",
    "velocity",
    "angular_velocity",
    "submerged_ratio",
    "force",
    "torque",
    "throttle",
    "turning",
    "npc_state",
    "lod_tier",
)


def save_trajectory(path: str, arrays: dict[str, np.ndarray], config: dict[str, Any]) -> None:
    missing = [k for k in REQUIRED if k not in arrays]
    if missing:
        raise ValueError(f"trajectory is missing arrays {missing}")
    out = {k: np.asarray(v) for k, v in arrays.items()}
    out["config"] = np.asarray(json.dumps(config, default=_json_default))
    with open(path, "wb") as fh:  # exactly this path: no ".npz" appended
        np.savez_compressed(fh, **out)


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
    with open(path, "wb") as fh:  # exactly this path: no ".npz" appended
        np.savez(fh, **out)


def state_path(path: str) -> str:
    """The state file ``--resume PATH`` reads: ``PATH``, else ``PATH.npz`` when only that exists
    (a state saved before :func:`save_state` wrote exactly the path given). A ConfigError naming
    the file when neither exists."""
    path = str(path)
    if os.path.isfile(path):
        return path
    if not path.endswith(".npz") and os.path.isfile(path + ".npz"):
        return path + ".npz"
    raise ConfigError(
        [(path, "", "state file not found (--resume needs a file written by --save-state)")]
    )


def load_state(path: str, like):
    """Restore a state saved by :func:`save_state` into the structure of ``like``."""
    path = state_path(path)
    leaves_like, treedef = jax.tree_util.tree_flatten(like)

    def bad(rule):
        return ConfigError([(path, "", rule)])

    try:
        with np.load(path, allow_pickle=False) as f:
            missing = [k for k in ("treedef", "meta") if k not in f.files]
            if missing:
                raise bad(f"not a state file written by --save-state (no {', '.join(missing)})")
            saved_def = str(f["treedef"])
            if saved_def != str(treedef):
                raise bad(
                    "the saved state does not match this scenario's state structure "
                    "(different scenario, boat count or configuration)"
                )
            leaves = [f[f"leaf_{i:04d}"] for i in range(len(leaves_like))]
            meta = json.loads(str(f["meta"]))
    except ConfigError:
        raise
    except (OSError, ValueError, KeyError, zipfile.BadZipFile) as exc:
        raise bad(f"not a readable state file ({type(exc).__name__}: {exc})") from None
    for i, (a, b) in enumerate(zip(leaves, leaves_like, strict=True)):
        if a.shape != np.shape(b) or a.dtype != np.asarray(b).dtype:
            raise bad(
                f"leaf {i} has shape {a.shape} {a.dtype}, expected {np.shape(b)} "
                f"{np.asarray(b).dtype}"
            )
    return jax.tree_util.tree_unflatten(treedef, [jax.numpy.asarray(x) for x in leaves]), meta

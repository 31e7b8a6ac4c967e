"""Plots of a trajectory (``wavejax run ... --out FILE.npz``), headless (matplotlib Agg).

A trajectory holds the arrays of SPEC §13 and the scenario config as JSON text. :func:`load_run`
reads one into a :class:`Run`, which also resolves what the plots, the video
(:mod:`wavejax.render`) and the browser viewer (:mod:`wavejax.viewer`) need from the files the
config names: the wave profile and the boat types' hulls (see :func:`resolve_profile`).

Plots (each returns a matplotlib ``Figure``; ``out=`` also writes it as a PNG):

- :func:`plot_fleet_map`: top-down map of the tracks, routes, obstacles and influence areas;
- :func:`plot_boat_series`: per boat, heave, pitch, roll, speed, submerged ratio and |force|;
- :func:`plot_npc_timeline`: NPC states over time (counts, and one row per boat);
- :func:`plot_sea_state`: the wave amplitude multiplier and the tweener phase/progress, when the
  trajectory carries them (``amplitude``, ``tweener_phase``, ``tweener_progress``);
- :func:`plot_all`: all four into a folder.

Angles (:func:`euler`): ``yaw`` as SPEC §1 (ψ maps +Z to (sin ψ, 0, cos ψ)); ``pitch`` > 0 when the
bow is up; ``roll`` > 0 when the starboard (+X) side is down. Speed is the horizontal speed of the
centre of mass. :func:`demo_trajectory` makes a small synthetic trajectory (for tests and docs).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import warnings
from typing import Any

import numpy as np

__all__ = [
    "Run",
    "load_run",
    "search_dirs",
    "resolve_path",
    "resolve_profile",
    "boat_layout",
    "euler",
    "heave_pitch_roll",
    "horizontal_speed",
    "shape_outline",
    "routes_of",
    "default_boats",
    "plot_fleet_map",
    "plot_boat_series",
    "plot_npc_timeline",
    "plot_sea_state",
    "plot_all",
    "height_fn",
    "sea_heights",
    "demo_trajectory",
    "demo_config",
    "NPC_STATE_NAMES",
    "NPC_STATE_COLORS",
    "TWEENER_PHASE_NAMES",
    "DEFAULT_HULL_SIZE",
]

NPC_STATE_NAMES = ("idle", "follow_path", "chase", "anchor")
NPC_STATE_COLORS = ("#9e9e9e", "#2e7d32", "#c62828", "#f9a825")
TWEENER_PHASE_NAMES = ("idle", "crossfade", "interrupt")
DEFAULT_HULL_SIZE = (2.0, 1.0, 4.0)
REFERENCE_PROFILE_PATH = "waves/reference.yaml"


# ----------------------------------------------------------------------------- resolving files


def _package_configs() -> str:
    """The ``configs/`` folder of a source checkout (beside the package)."""
    return os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "configs")


def _config_roots(start: str) -> list[str]:
    """``start`` and every ``configs/`` folder found walking up from it."""
    out = [start]
    d = os.path.abspath(start)
    while True:
        if os.path.basename(d) == "configs":
            out.append(d)
        cand = os.path.join(d, "configs")
        if os.path.isdir(cand):
            out.append(cand)
        parent = os.path.dirname(d)
        if parent == d:
            return out
        d = parent


def search_dirs(
    config: dict, trajectory_path: str | None = None, scenario_file: str | None = None
) -> list[str]:
    """Folders that relative paths in ``config`` are tried against, in order.

    1. the scenario file's folder and its ``configs/`` ancestors, when known: ``scenario_file``,
       else ``config['resolved']['scenario_file']`` or ``config['file']`` if the writer stored it;
    2. the trajectory's folder and its ``configs/`` ancestors;
    3. the working directory and its ``configs/`` ancestors;
    4. the ``configs/`` folder of the wavejax source checkout.
    """
    dirs: list[str] = []
    res = config.get("resolved", {}) if isinstance(config.get("resolved"), dict) else {}
    for f in (
        scenario_file,
        res.get("scenario_file"),
        config.get("scenario_file"),
        config.get("file"),
    ):
        if isinstance(f, str) and f:
            dirs += _config_roots(os.path.dirname(os.path.abspath(f)))
    if trajectory_path:
        dirs += _config_roots(os.path.dirname(os.path.abspath(trajectory_path)))
    dirs += _config_roots(os.getcwd())
    dirs.append(_package_configs())
    seen, out = set(), []
    for d in dirs:
        if d not in seen:
            seen.add(d)
            out.append(d)
    return out


def resolve_path(rel: str, dirs: list[str]) -> str | None:
    """The first existing ``dir/rel`` (or ``rel`` itself when absolute and existing)."""
    if os.path.isabs(rel):
        return rel if os.path.exists(rel) else None
    for d in dirs:
        cand = os.path.join(d, rel)
        if os.path.exists(cand):
            return os.path.abspath(cand)
    return None


def _profile_from_mapping(data: dict, where: str):
    from wavejax.io import config as cfgio

    faults = cfgio.Faults(where)
    prof = cfgio.check_profile_dict(data, faults)
    faults.raise_if_any()
    return prof


def resolve_profile(config: dict, dirs: list[str], override: str | None = None):
    """``(WaveProfile, source, notes)`` for the config's sea.

    ``override`` (a profile ``.yaml`` or Unity ``.asset`` path) wins. Else
    ``config['resolved']['profile']`` (an embedded profile mapping) if present, else
    ``config['sea']['profile']``: ``calm``/None gives flat water, a mapping is used as is, a path is
    looked up in ``dirs``. A path that cannot be found falls back to the reference profile
    (SPEC §3.4) with a note saying so.
    """
    from wavejax import waves
    from wavejax.io import config as cfgio

    notes: list[str] = []
    if override:
        if override.endswith(".asset"):
            from wavejax import unity

            return unity.load_profile_asset(override), os.path.abspath(override), notes
        return cfgio.load_profile(override), os.path.abspath(override), notes
    res = config.get("resolved", {}) if isinstance(config.get("resolved"), dict) else {}
    if isinstance(res.get("profile"), dict):
        return (
            _profile_from_mapping(res["profile"], "<trajectory resolved.profile>"),
            "embedded",
            notes,
        )
    sea = config.get("sea", {}) or {}
    spec = sea.get("profile", REFERENCE_PROFILE_PATH) if isinstance(sea, dict) else None
    if spec in (None, "calm"):
        return waves.calm_profile(), "calm", notes
    if isinstance(spec, dict):
        return _profile_from_mapping(spec, "<trajectory sea.profile>"), "inline", notes
    path = resolve_path(str(spec), dirs)
    if path is None:
        notes.append(
            f"wave profile {spec!r} not found (searched {len(dirs)} folders); using the "
            "reference profile (SPEC §3.4)"
        )
        return waves.reference_profile(), "reference (fallback)", notes
    if path.endswith(".asset"):
        from wavejax import unity

        return unity.load_profile_asset(path), path, notes
    return cfgio.load_profile(path), path, notes


def boat_layout(config: dict, num_boats: int) -> tuple[list[str | None], list[str], list[str]]:
    """Per boat ``(type names, driver names, notes)`` rebuilt from the config's ``boats`` list
    the way the scenario loader expands it (``count`` entries, rescaled by ``--boats``)."""
    notes: list[str] = []
    entries = config.get("boats") if isinstance(config.get("boats"), list) else []
    ents = []
    for b in entries:
        if not isinstance(b, dict):
            continue
        c = b.get("count", 1)
        c = int(c) if isinstance(c, (int, float)) and not isinstance(c, bool) else 1
        drv = b.get("driver") or (
            "npc"
            if ("route" in b or "chase_target" in b)
            else ("input" if "inputs" in b else "none")
        )
        ents.append((b, c, drv))
    total = sum(c for _, c, _ in ents)
    if ents and total != num_boats:
        fixed = sum(c for b, c, _ in ents if "count" not in b)
        scal = [i for i, (b, _, _) in enumerate(ents) if "count" in b]
        want = num_boats - fixed
        if scal and want >= len(scal):
            tot = sum(ents[i][1] for i in scal)
            new = [max(1, int(round(ents[i][1] * want / tot))) for i in scal]
            new[-1] += want - sum(new)
            for i, c in zip(scal, new, strict=True):
                ents[i] = (ents[i][0], c, ents[i][2])
    types: list[str | None] = []
    drivers: list[str] = []
    for b, c, d in ents:
        types += [b.get("type")] * c
        drivers += [d] * c
    if len(types) != num_boats:
        if ents:
            notes.append(
                f"the config's boats list gives {len(types)} boats, the trajectory has "
                f"{num_boats}: boat types unknown"
            )
        return [None] * num_boats, ["unknown"] * num_boats, notes
    return types, drivers, notes


def _load_type_file(path: str) -> dict:
    if path.endswith(".asset"):
        from wavejax import unity

        return unity.read_boat_asset(path)
    from wavejax.io import config as cfgio

    return cfgio.read_yaml(path)


@dataclasses.dataclass
class Run:
    """A loaded trajectory and what was resolved around it.

    ``arrays``: the trajectory's arrays (``time [T]``, ``position [T,N,3]``, ...); ``config``: the
    scenario config; ``path``: the file (or None); ``profile``: the sea's WaveProfile;
    ``profile_source``: where it came from; ``types`` ``[N]`` boat type names (None when unknown);
    ``drivers`` ``[N]``; ``type_data``: type name -> the boat file's mapping (file units, {} when
    not found); ``notes``: what fell back and why.
    """

    arrays: dict[str, np.ndarray]
    config: dict[str, Any]
    path: str | None
    profile: Any
    profile_source: str
    types: list
    drivers: list
    type_data: dict[str, dict]
    notes: list[str]

    @property
    def time(self) -> np.ndarray:
        return np.asarray(self.arrays["time"], float)

    @property
    def num_steps(self) -> int:
        return int(self.arrays["position"].shape[0])

    @property
    def num_boats(self) -> int:
        return int(self.arrays["position"].shape[1])

    @property
    def dt(self) -> float:
        res = self.config.get("resolved", {}) or {}
        if "dt" in res:
            return float(res["dt"])
        if "dt" in self.config:
            return float(self.config["dt"])
        t = self.time
        return float(t[1] - t[0]) if t.size > 1 else 0.02

    @property
    def player(self) -> int | None:
        p = self.config.get("player")
        if isinstance(p, int) and 0 <= p < self.num_boats:
            return p
        lod = self.config.get("lod") or {}
        if isinstance(lod, dict) and isinstance(lod.get("reference"), int):
            r = lod["reference"]
            return r if 0 <= r < self.num_boats else None
        return None

    def hull_size(self, boat: int) -> tuple[float, float, float]:
        """The full hull box (m) of a boat's type, or :data:`DEFAULT_HULL_SIZE`."""
        t = self.types[boat]
        size = (self.type_data.get(t) or {}).get("size") if t is not None else None
        if isinstance(size, (list, tuple)) and len(size) == 3:
            return tuple(float(x) for x in size)
        return DEFAULT_HULL_SIZE

    def hull_sizes(self) -> np.ndarray:
        """``[N, 3]`` hull sizes."""
        return np.asarray([self.hull_size(i) for i in range(self.num_boats)], float)

    def sampling(self):
        """The sea's SamplingConfig (height mode and iterations) from the config."""
        from wavejax import waves

        sea = self.config.get("sea", {}) or {}
        hm = sea.get("height_mode", 0)
        hm = {"iterate": 0, "exact": 1}.get(hm, hm)
        it = sea.get("height_iterations", 4)
        return waves.SamplingConfig(
            height_mode=int(hm) if hm in (0, 1) else 0,
            height_iterations=int(it) if isinstance(it, int) else 4,
        )

    def amplitude(self) -> np.ndarray:
        """``[T]`` the amplitude multiplier per step: recorded, else the profile's own."""
        if "amplitude" in self.arrays:
            a = np.asarray(self.arrays["amplitude"], float)
            return a.reshape(a.shape[0], -1)[:, 0]
        return np.full(self.num_steps, float(np.asarray(self.profile.amplitude_multiplier)))


def load_run(
    source, config: dict | None = None, scenario_file: str | None = None, profile: str | None = None
) -> Run:
    """Load a trajectory (a path, or an arrays dict with ``config``) and resolve its files.

    ``scenario_file``: the scenario the trajectory came from (for relative paths; see
    :func:`search_dirs`); ``profile``: a wave profile file that overrides the config's.
    """
    from wavejax.io import trajectory

    if isinstance(source, Run):
        return source
    if isinstance(source, (str, os.PathLike)):
        path = os.fspath(source)
        arrays, cfg = trajectory.load_trajectory(path)
        config = cfg if config is None else config
    else:
        path = None
        arrays = dict(source)
        config = config or {}
    for k in ("time", "position", "rotation"):
        if k not in arrays:
            raise ValueError(f"trajectory {path or '<arrays>'} has no {k!r} array")
    dirs = search_dirs(config, path, scenario_file)
    prof, src, notes = resolve_profile(config, dirs, profile)
    n = int(np.asarray(arrays["position"]).shape[1])
    types, drivers, n2 = boat_layout(config, n)
    notes += n2
    type_data: dict[str, dict] = {}
    bt = config.get("boat_types") or {}
    if isinstance(bt, dict):
        for name, rel in bt.items():
            if isinstance(rel, dict):
                type_data[name] = rel
                continue
            p = resolve_path(str(rel), dirs)
            if p is None:
                notes.append(
                    f"boat type {name!r}: file {rel!r} not found; hull size "
                    f"{list(DEFAULT_HULL_SIZE)} assumed"
                )
                type_data[name] = {}
                continue
            try:
                type_data[name] = _load_type_file(p)
            except Exception as exc:  # a broken type file must not stop a plot
                notes.append(f"boat type {name!r}: {p} could not be read ({exc})")
                type_data[name] = {}
    for msg in notes:
        warnings.warn(msg, stacklevel=2)
    return Run(
        arrays={k: np.asarray(v) for k, v in arrays.items()},
        config=config,
        path=path,
        profile=prof,
        profile_source=src,
        types=types,
        drivers=drivers,
        type_data=type_data,
        notes=notes,
    )


# ----------------------------------------------------------------------------- derived series


def _rotate(q: np.ndarray, v) -> np.ndarray:
    """Rotate ``v [3]`` by quaternions ``q [..., 4]`` (w, x, y, z)."""
    q = np.asarray(q, float)
    w, u = q[..., :1], q[..., 1:]
    v = np.broadcast_to(np.asarray(v, float), u.shape)
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def euler(rotation: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(pitch, roll, yaw)`` in radians from quaternions ``[..., 4]`` (see the module doc)."""
    f = _rotate(rotation, (0.0, 0.0, 1.0))
    r = _rotate(rotation, (1.0, 0.0, 0.0))
    u = _rotate(rotation, (0.0, 1.0, 0.0))
    pitch = np.arctan2(f[..., 1], np.hypot(f[..., 0], f[..., 2]))
    roll = np.arctan2(-r[..., 1], u[..., 1])
    yaw = np.arctan2(f[..., 0], f[..., 2])
    return pitch, roll, yaw


def heave_pitch_roll(arrays: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``heave [T,N]`` (m, origin height), ``pitch``, ``roll`` ``[T,N]`` (deg)."""
    pitch, roll, _ = euler(arrays["rotation"])
    return np.asarray(arrays["position"])[..., 1], np.degrees(pitch), np.degrees(roll)


def horizontal_speed(arrays: dict) -> np.ndarray:
    """``[T,N]`` m/s; from ``velocity`` when recorded, else differenced positions."""
    if "velocity" in arrays:
        v = np.asarray(arrays["velocity"], float)
        return np.hypot(v[..., 0], v[..., 2])
    p = np.asarray(arrays["position"], float)
    t = np.asarray(arrays["time"], float)
    d = np.gradient(p, t, axis=0) if len(t) > 1 else np.zeros_like(p)
    return np.hypot(d[..., 0], d[..., 2])


# ----------------------------------------------------------------------------- plotting helpers


def _plt():
    import matplotlib

    if matplotlib.get_backend().lower() != "agg":
        try:
            matplotlib.use("Agg")
        except Exception:  # pragma: no cover - a backend already in use
            pass
    import matplotlib.pyplot as plt

    return plt


def _finish(fig, out: str | None, dpi: int):
    if out:
        d = os.path.dirname(os.path.abspath(out))
        os.makedirs(d, exist_ok=True)
        fig.savefig(out, dpi=dpi)
    return fig


def _yaw_of_shape(item: dict) -> float:
    if "rotation" in item and isinstance(item["rotation"], (list, tuple)):
        _, _, yaw = euler(np.asarray(item["rotation"], float))
        return float(yaw)
    return math.radians(float(item.get("yaw", 0.0) or 0.0))


def shape_outline(item: dict, segments: int = 48) -> np.ndarray | None:
    """The (x, z) outline ``[M, 2]`` of a config shape (sphere, box, capsule) cut at y = 0."""
    shape = item.get("shape")
    try:
        if shape == "sphere":
            c, r = np.asarray(item["center"], float), float(item["radius"])
            a = np.linspace(0, 2 * np.pi, segments, endpoint=False)
            return np.stack([c[0] + r * np.cos(a), c[2] + r * np.sin(a)], -1)
        if shape == "box":
            c, s = np.asarray(item["center"], float), 0.5 * np.asarray(item["size"], float)
            yaw = _yaw_of_shape(item)
            corners = np.asarray([[-s[0], -s[2]], [s[0], -s[2]], [s[0], s[2]], [-s[0], s[2]]])
            # local +Z maps to (sin ψ, cos ψ) in (x, z), local +X to (cos ψ, −sin ψ)
            rx = np.asarray([math.cos(yaw), -math.sin(yaw)])
            rz = np.asarray([math.sin(yaw), math.cos(yaw)])
            return c[[0, 2]] + corners[:, :1] * rx + corners[:, 1:] * rz
        if shape == "capsule":
            a, b = np.asarray(item["a"], float)[[0, 2]], np.asarray(item["b"], float)[[0, 2]]
            r = float(item["radius"])
            d = b - a
            ang = math.atan2(d[1], d[0]) if np.hypot(*d) > 0 else 0.0
            h = segments // 2
            t1 = np.linspace(ang - np.pi / 2, ang + np.pi / 2, h)
            t2 = np.linspace(ang + np.pi / 2, ang + 3 * np.pi / 2, h)
            return np.concatenate(
                [
                    b + r * np.stack([np.cos(t1), np.sin(t1)], -1),
                    a + r * np.stack([np.cos(t2), np.sin(t2)], -1),
                ]
            )
    except (KeyError, TypeError, ValueError):
        return None
    return None


def routes_of(config: dict) -> dict[str, tuple[np.ndarray, bool]]:
    """``name -> (waypoints [W, 2] (x, z), ping_pong)`` from the config."""
    out = {}
    for name, r in (config.get("routes") or {}).items():
        if isinstance(r, dict) and isinstance(r.get("waypoints"), list) and r["waypoints"]:
            try:
                out[name] = (
                    np.asarray(r["waypoints"], float).reshape(-1, 2),
                    bool(r.get("ping_pong", False)),
                )
            except (TypeError, ValueError):
                continue
    return out


def _type_colors(run: Run) -> dict:
    names = sorted({t for t in run.types if t is not None})
    palette = ["#1565c0", "#6a1b9a", "#00838f", "#ef6c00", "#4e342e", "#ad1457"]
    return {t: palette[i % len(palette)] for i, t in enumerate(names)}


def plot_fleet_map(
    run,
    out: str | None = None,
    sea_time: float | None = None,
    max_tracks: int = 400,
    dpi: int = 110,
    ax=None,
):
    """Top-down map (x right, z up): boat tracks (colored by type, the player in orange, start o,
    end ▲), routes (dashed, waypoints numbered), obstacles (grey), influence areas (blue, with
    their target amplitude). ``sea_time`` (s): shade the sea height at that time underneath."""
    run = load_run(run)
    plt = _plt()
    from matplotlib.collections import LineCollection
    from matplotlib.patches import Polygon

    pos = np.asarray(run.arrays["position"], float)
    xs, zs = [pos[..., 0].ravel()], [pos[..., 2].ravel()]
    cfg = run.config
    obstacles = cfg.get("obstacles") or []
    areas = (
        ((cfg.get("sea") or {}).get("influence_areas") or [])
        if isinstance(cfg.get("sea"), dict)
        else []
    )
    outlines = []
    for item, kind in [(o, "obstacle") for o in obstacles] + [(a, "area") for a in areas]:
        poly = shape_outline(item) if isinstance(item, dict) else None
        if poly is not None:
            outlines.append((poly, kind, item))
            xs.append(poly[:, 0])
            zs.append(poly[:, 1])
    routes = routes_of(cfg)
    for wp, _ in routes.values():
        xs.append(wp[:, 0])
        zs.append(wp[:, 1])
    x_all, z_all = np.concatenate(xs), np.concatenate(zs)
    lo = np.asarray([x_all.min(), z_all.min()])
    hi = np.asarray([x_all.max(), z_all.max()])
    pad = 0.06 * max(float(np.max(hi - lo)), 20.0)
    lo, hi = lo - pad, hi + pad
    if ax is None:
        aspect = float((hi[1] - lo[1]) / (hi[0] - lo[0]))
        fig, ax = plt.subplots(
            figsize=(7.5, min(9.0, max(4.0, 6.2 * aspect + 1.0))), layout="constrained"
        )
    else:
        fig = ax.figure
    if sea_time is not None:
        h = sea_heights(run, lo, hi, 220, float(sea_time))
        ax.imshow(
            h,
            origin="lower",
            extent=(lo[0], hi[0], lo[1], hi[1]),
            cmap="Blues_r",
            alpha=0.55,
            zorder=0,
            interpolation="bilinear",
        )
    for poly, kind, item in outlines:
        if kind == "area":
            ax.add_patch(
                Polygon(
                    poly,
                    closed=True,
                    facecolor="#64b5f6",
                    alpha=0.25,
                    edgecolor="#1565c0",
                    lw=1.2,
                    zorder=1,
                )
            )
            c = poly.mean(0)
            ax.annotate(
                f"A={item.get('target_amplitude', '?')}",
                c,
                ha="center",
                va="center",
                fontsize=8,
                color="#0d47a1",
                zorder=6,
            )
        else:
            ax.add_patch(
                Polygon(
                    poly, closed=True, facecolor="#757575", edgecolor="#212121", lw=1.0, zorder=4
                )
            )
    for name, (wp, ping) in routes.items():
        pts = wp if ping or len(wp) < 3 else np.vstack([wp, wp[:1]])
        ax.plot(pts[:, 0], pts[:, 1], ls="--", lw=1.0, color="#424242", zorder=2)
        ax.scatter(wp[:, 0], wp[:, 1], s=16, color="#424242", zorder=3)
        for i, p in enumerate(wp):
            ax.annotate(
                f"{name}[{i}]",
                p,
                xytext=(3, 3),
                textcoords="offset points",
                fontsize=7,
                color="#424242",
            )
    colors = _type_colors(run)
    n = run.num_boats
    player = run.player
    idx = np.arange(n)
    if n > max_tracks:
        idx = np.unique(
            np.r_[
                np.linspace(0, n - 1, max_tracks).astype(int),
                [player] if player is not None else [],
            ]
        ).astype(int)
    segs, cols = [], []
    for i in idx:
        if i == player:
            continue
        segs.append(pos[:, i][:, [0, 2]])
        cols.append(colors.get(run.types[i], "#1565c0"))
    if segs:
        ax.add_collection(LineCollection(segs, colors=cols, linewidths=0.8, alpha=0.7, zorder=5))
    if player is not None:
        ax.plot(
            pos[:, player, 0],
            pos[:, player, 2],
            color="#ff6d00",
            lw=2.0,
            zorder=7,
            label=f"player (boat {player})",
        )
    _, _, yaw = euler(run.arrays["rotation"][-1])
    ax.scatter(
        pos[0, idx, 0], pos[0, idx, 2], s=8, facecolor="none", edgecolor="#263238", lw=0.6, zorder=6
    )
    ax.scatter(
        pos[-1, idx, 0],
        pos[-1, idx, 2],
        s=22,
        c=[colors.get(run.types[i], "#1565c0") if i != player else "#ff6d00" for i in idx],
        marker=(3, 0, 0),
        zorder=8,
    )
    ax.quiver(
        pos[-1, idx, 0],
        pos[-1, idx, 2],
        np.sin(yaw[idx]),
        np.cos(yaw[idx]),
        angles="xy",
        scale_units="inches",
        scale=4.0,
        width=0.003,
        color="#263238",
        zorder=8,
    )
    for t, c in colors.items():
        if any(run.types[i] == t and i != player for i in idx):
            ax.plot([], [], color=c, lw=1.5, label=f"type {t}")
    ax.plot([], [], ls="--", color="#424242", label="routes")
    ax.add_patch(Polygon(np.zeros((3, 2)), facecolor="#757575", label="obstacles"))
    if areas:
        ax.add_patch(
            Polygon(np.zeros((3, 2)), facecolor="#64b5f6", alpha=0.4, label="influence areas")
        )
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("z (m)")
    t = run.time
    name = cfg.get("name", os.path.basename(run.path or "trajectory"))
    ax.set_title(f"{name}: {n} boats, t = {t[0]:.2f} … {t[-1]:.2f} s")
    ax.legend(loc="upper right", fontsize=7, framealpha=0.8)
    ax.grid(alpha=0.2)
    return _finish(fig, out, dpi)


def default_boats(run: Run, count: int = 3) -> list[int]:
    """The player (if any) and the first NPC boats, ``count`` in all."""
    out = [run.player] if run.player is not None else []
    for i in range(run.num_boats):
        if len(out) >= count:
            break
        if i not in out:
            out.append(i)
    return out


def plot_boat_series(run, boats=None, out: str | None = None, dpi: int = 110):
    """Per boat over time: heave (m), pitch and roll (deg), horizontal speed (m/s), submerged ratio
    and |force| (kN). ``boats``: indices (default :func:`default_boats`)."""
    run = load_run(run)
    plt = _plt()
    boats = list(default_boats(run) if boats is None else boats)
    t = run.time
    a = run.arrays
    heave, pitch, roll = heave_pitch_roll(a)
    speed = horizontal_speed(a)
    rows = [
        ("heave (m)", heave),
        ("pitch (deg)", pitch),
        ("roll (deg)", roll),
        ("speed (m/s)", speed),
    ]
    rows.append(
        ("submerged ratio", np.asarray(a["submerged_ratio"], float))
        if "submerged_ratio" in a
        else ("submerged ratio", None)
    )
    rows.append(
        ("|force| (kN)", np.linalg.norm(np.asarray(a["force"], float), axis=-1) / 1e3)
        if "force" in a
        else ("|force| (kN)", None)
    )
    fig, axes = plt.subplots(len(rows), 1, figsize=(8, 10), sharex=True, layout="constrained")
    for ax, (label, data) in zip(axes, rows, strict=True):
        if data is None:
            ax.text(
                0.5,
                0.5,
                "not recorded in this trajectory",
                ha="center",
                va="center",
                transform=ax.transAxes,
                color="#757575",
            )
        else:
            for b in boats:
                who = "player" if b == run.player else (run.types[b] or "boat")
                ax.plot(t, data[:, b], lw=1.0, label=f"boat {b} ({who})")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=7, ncol=min(3, len(boats)))
    axes[-1].set_xlabel("time (s)")
    fig.suptitle("boat time series")
    return _finish(fig, out, dpi)


def plot_npc_timeline(run, boats=None, max_boats: int = 80, out: str | None = None, dpi: int = 110):
    """NPC states (idle, follow_path, chase, anchor) over time: the number of boats in each state
    (stacked) and one row per boat (``boats``: default the NPC-driven boats, at most
    ``max_boats`` of them, evenly picked)."""
    run = load_run(run)
    plt = _plt()
    from matplotlib.colors import BoundaryNorm, ListedColormap
    from matplotlib.patches import Patch

    t = run.time
    fig, (ax0, ax1) = plt.subplots(
        2,
        1,
        figsize=(8, 6.5),
        sharex=True,
        layout="constrained",
        gridspec_kw={"height_ratios": [1, 2]},
    )
    if "npc_state" not in run.arrays:
        for ax in (ax0, ax1):
            ax.text(
                0.5,
                0.5,
                "npc_state not recorded in this trajectory",
                ha="center",
                va="center",
                transform=ax.transAxes,
                color="#757575",
            )
        return _finish(fig, out, dpi)
    s = np.asarray(run.arrays["npc_state"]).astype(int)
    if boats is None:
        npc = [i for i, d in enumerate(run.drivers) if d == "npc"]
        boats = npc if npc else list(range(run.num_boats))
        if len(boats) > max_boats:
            boats = [boats[i] for i in np.linspace(0, len(boats) - 1, max_boats).astype(int)]
    boats = list(boats)
    sel = s[:, boats]
    counts = np.stack([(sel == k).sum(1) for k in range(len(NPC_STATE_NAMES))])
    ax0.stackplot(t, counts, colors=NPC_STATE_COLORS, labels=NPC_STATE_NAMES, step=None)
    ax0.set_ylabel("boats")
    ax0.set_title(f"NPC states ({len(boats)} boats)")
    ax0.set_ylim(0, max(1, len(boats)))
    cmap = ListedColormap(NPC_STATE_COLORS)
    norm = BoundaryNorm(np.arange(-0.5, len(NPC_STATE_NAMES) + 0.5), cmap.N)
    dt = run.dt
    ax1.imshow(
        sel.T,
        aspect="auto",
        interpolation="nearest",
        cmap=cmap,
        norm=norm,
        extent=(
            t[0] - dt / 2 if len(t) else 0,
            t[-1] + dt / 2 if len(t) else 1,
            len(boats) - 0.5,
            -0.5,
        ),
    )
    ticks = (
        list(range(len(boats)))
        if len(boats) <= 30
        else sorted({int(x) for x in np.linspace(0, len(boats) - 1, 7).round()})
    )
    ax1.set_yticks(ticks, [str(boats[k]) for k in ticks], fontsize=7)
    ax1.set_ylabel("boat")
    ax1.set_xlabel("time (s)")
    ax1.legend(
        handles=[
            Patch(color=c, label=n) for n, c in zip(NPC_STATE_NAMES, NPC_STATE_COLORS, strict=True)
        ],
        loc="upper right",
        fontsize=7,
        ncol=4,
        framealpha=0.85,
    )
    return _finish(fig, out, dpi)


def plot_sea_state(run, out: str | None = None, dpi: int = 110):
    """The wave amplitude multiplier (``amplitude [T]``) and the tweener's phase
    (``tweener_phase [T]``: idle, crossfade, interrupt) and progress (``tweener_progress [T]``,
    0..1), each when the trajectory carries it; a panel says so when it does not."""
    run = load_run(run)
    plt = _plt()
    t = run.time
    a = run.arrays
    fig, (ax0, ax1) = plt.subplots(2, 1, figsize=(8, 4.8), sharex=True, layout="constrained")
    if "amplitude" in a:
        amp = np.asarray(a["amplitude"], float).reshape(len(t), -1)
        if amp.shape[1] == 1:
            ax0.plot(t, amp[:, 0], color="#1565c0", lw=1.4, label="amplitude multiplier")
        else:  # per-boat amplitudes (amplitude_mode per_boat)
            ax0.plot(t, amp.mean(1), color="#1565c0", lw=1.4, label="mean over boats")
            ax0.fill_between(
                t, amp.min(1), amp.max(1), color="#1565c0", alpha=0.2, label="min..max"
            )
        ax0.legend(loc="best", fontsize=8)
    else:
        ax0.text(
            0.5,
            0.5,
            "amplitude not recorded in this trajectory\n(the profile's "
            f"multiplier is {float(np.asarray(run.profile.amplitude_multiplier)):g})",
            ha="center",
            va="center",
            transform=ax0.transAxes,
            color="#757575",
        )
    sea = run.config.get("sea") or {}
    if isinstance(sea, dict) and "ocean_max_amplitude" in sea:
        ax0.axhline(
            float(sea["ocean_max_amplitude"]),
            color="#9e9e9e",
            ls=":",
            lw=1,
            label="ocean_max_amplitude",
        )
    ax0.set_ylabel("amplitude ×")
    ax0.grid(alpha=0.3)
    ax0.set_title("wave manager and tweener")
    drew = False
    if "tweener_phase" in a:
        ph = np.asarray(a["tweener_phase"]).reshape(len(t), -1)[:, 0]
        ax1.step(t, ph, where="post", color="#6a1b9a", lw=1.4, label="phase")
        ax1.set_yticks(range(len(TWEENER_PHASE_NAMES)), TWEENER_PHASE_NAMES)
        ax1.set_ylim(-0.3, len(TWEENER_PHASE_NAMES) - 0.7)
        drew = True
    if "tweener_progress" in a:
        ax2 = ax1.twinx() if drew else ax1
        ax2.plot(
            t,
            np.asarray(a["tweener_progress"], float).reshape(len(t), -1)[:, 0],
            color="#ef6c00",
            lw=1.2,
            label="progress u",
        )
        ax2.set_ylabel("progress u")
        ax2.set_ylim(-0.05, 1.05)
        drew = True
    if not drew:
        ax1.text(
            0.5,
            0.5,
            "tweener_phase not recorded in this trajectory",
            ha="center",
            va="center",
            transform=ax1.transAxes,
            color="#757575",
        )
    ax1.set_ylabel("tweener")
    ax1.set_xlabel("time (s)")
    ax1.grid(alpha=0.3)
    if len(t) > 1:
        ax1.set_xlim(t[0], t[-1])
    return _finish(fig, out, dpi)


def plot_all(run, out_dir: str, boats=None, prefix: str = "", dpi: int = 110) -> dict[str, str]:
    """Write the four plots as PNGs into ``out_dir``; returns ``name -> path``."""
    run = load_run(run)
    plt = _plt()
    os.makedirs(out_dir, exist_ok=True)
    paths = {}
    for name, fn, kw in (
        ("fleet_map", plot_fleet_map, {}),
        ("boat_series", plot_boat_series, {"boats": boats}),
        ("npc_timeline", plot_npc_timeline, {}),
        ("sea_state", plot_sea_state, {}),
    ):
        p = os.path.join(out_dir, f"{prefix}{name}.png")
        fig = fn(run, out=p, dpi=dpi, **kw)
        plt.close(fig)
        paths[name] = p
    return paths


# ----------------------------------------------------------------------------- sea sampling


_HEIGHT_FNS: dict = {}


def height_fn(sampling):
    """A jitted ``(profile, amplitude_multiplier, xz [..., 2], t, min_wavelength [...]) ->
    height [...]`` for one SamplingConfig (cached; one compilation per point shape)."""
    if sampling not in _HEIGHT_FNS:
        import jax

        from wavejax import waves

        @jax.jit
        def fn(profile, amp, xz, t, min_wavelength):
            layers = waves.effective_layers(profile.replace(amplitude_multiplier=amp))
            return waves.height(layers, xz, t, sampling, min_wavelength=min_wavelength)

        _HEIGHT_FNS[sampling] = fn
    return _HEIGHT_FNS[sampling]


def sea_heights(
    run: Run,
    lo,
    hi,
    res: int,
    t: float,
    amplitude: float | None = None,
    min_wavelength: float | None = None,
) -> np.ndarray:
    """Surface heights ``[res, res]`` (rows along z, columns along x) over the box ``lo..hi``
    ((x, z) m) at time ``t``. Layers shorter than 3 grid cells are left out (they would alias)
    unless ``min_wavelength`` is given."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    x = np.linspace(lo[0], hi[0], res)
    z = np.linspace(lo[1], hi[1], res)
    xz = np.stack(np.meshgrid(x, z), -1).astype(np.float32)
    cell = float(np.max((hi - lo) / max(res - 1, 1)))
    mw = 3.0 * cell if min_wavelength is None else float(min_wavelength)
    if amplitude is None:
        amplitude = float(np.asarray(run.profile.amplitude_multiplier))
    fn = height_fn(run.sampling())
    return np.asarray(
        fn(
            run.profile,
            np.float32(amplitude),
            xz,
            np.float32(t),
            np.full(xz.shape[:-1], mw, np.float32),
        )
    )


# ----------------------------------------------------------------------------- demo data


def demo_config(num_boats: int, steps: int, dt: float) -> dict:
    """The scenario config of :func:`demo_trajectory` (file paths relative to ``configs/``)."""
    return {
        "name": "demo",
        "dt": dt,
        "steps": steps,
        "seed": 0,
        "sea": {
            "profile": REFERENCE_PROFILE_PATH,
            "height_iterations": 3,
            "ocean_max_amplitude": 1.0,
            "influence_areas": [
                {"shape": "sphere", "center": [0, 0, -60], "radius": 20, "target_amplitude": 0.2}
            ],
        },
        "boat_types": {"player": "boats/player.yaml", "npc": "boats/npc.yaml"},
        "routes": {
            "loop": {"waypoints": [[-60, -30], [60, -30], [60, 50], [-60, 50]], "ping_pong": False}
        },
        "obstacles": [
            {"shape": "sphere", "center": [0, 0, 10], "radius": 8},
            {"shape": "box", "center": [-40, 0, 10], "size": [12, 4, 6], "yaw": 30},
            {"shape": "capsule", "a": [35, 0, 0], "b": [45, 0, 20], "radius": 3},
        ],
        "player": 0,
        "lod": {"reference": 0, "distances": [60, 120], "hysteresis": 5},
        "boats": [{"type": "player", "position": [0, 0, -50], "driver": "input"}]
        + (
            [
                {
                    "type": "npc",
                    "count": num_boats - 1,
                    "spawn": {"center": [0, 0, 10], "radius": 50},
                    "route": "loop",
                    "chase_target": 0,
                }
            ]
            if num_boats > 1
            else []
        ),
        "resolved": {"boats": num_boats, "steps": steps, "start_step": 0, "dt": dt},
    }


def demo_trajectory(
    num_boats: int = 6, steps: int = 100, dt: float = 0.02, seed: int = 0, sea_outputs: bool = True
) -> tuple[dict[str, np.ndarray], dict]:
    """A small synthetic trajectory ``(arrays, config)`` in the format ``wavejax run`` writes.

    Boats circle the demo harbour; their height, pitch and roll follow the reference sea (the
    heights are real Gerstner samples), their NPC states cycle, the amplitude multiplier eases
    toward the influence area's value and a tweener crossfade runs mid-way (when
    ``sea_outputs``). Meant for tests and docs, not physics."""
    from wavejax import waves

    rng = np.random.default_rng(seed)
    n, T = int(num_boats), int(steps)
    t = (np.arange(T) + 1) * dt
    radius = rng.uniform(25, 55, n)
    radius[0] = 50.0
    phase0 = rng.uniform(0, 2 * np.pi, n)
    phase0[0] = -np.pi / 2
    omega = rng.uniform(0.1, 0.25, n) * np.where(rng.uniform(size=n) < 0.5, -1, 1)
    omega[0] = 0.2
    ang = phase0[None] + omega[None] * t[:, None]  # [T, N]
    x = radius * np.cos(ang)
    z = 10.0 + radius * np.sin(ang)
    vx = -radius * omega * np.sin(ang)
    vz = radius * omega * np.cos(ang)
    yaw = np.arctan2(vx, vz)
    prof = waves.reference_profile()
    layers = waves.effective_layers(prof)
    xz = np.stack([x, z], -1).astype(np.float32)
    tt = np.broadcast_to(t[:, None], x.shape).astype(np.float32)
    h = np.asarray(waves.height(layers, xz, tt))
    nrm = np.asarray(waves.normal(layers, xz, tt))
    y = h - 0.05
    # tilt: rotate the up axis to the (damped) normal, keeping the yaw (swing-twist)
    nx, nz = 0.5 * nrm[..., 0], 0.5 * nrm[..., 2]
    fy = -(nx * np.sin(yaw) + nz * np.cos(yaw))  # bow up on an up-slope ahead
    ry = -(nx * np.cos(yaw) - nz * np.sin(yaw))
    pitch, roll = np.arcsin(np.clip(fy, -1, 1)), np.arcsin(np.clip(-ry, -1, 1))
    q = _quat_from_euler(yaw, pitch, roll)
    vel = np.stack([vx, np.gradient(y, dt, axis=0) if T > 1 else 0 * y, vz], -1)
    sub = np.clip(0.5 + 0.3 * np.sin(3 * t[:, None] + phase0[None]), 0, 1)
    state = ((np.floor(t[:, None] / (T * dt / 4 + 1e-9)) + np.arange(n)[None]) % 4).astype(np.int32)
    state[:, 0] = 0
    arrays = {
        "time": t.astype(np.float32),
        "position": np.stack([x, y, z], -1).astype(np.float32),
        "rotation": q.astype(np.float32),
        "velocity": vel.astype(np.float32),
        "angular_velocity": np.zeros((T, n, 3), np.float32),
        "submerged_ratio": sub.astype(np.float32),
        "force": np.stack([0 * x, 9810 * (sub - 0.5), 0 * x], -1).astype(np.float32),
        "torque": np.zeros((T, n, 3), np.float32),
        "throttle": np.full((T, n), 0.8, np.float32),
        "turning": np.tile(np.sign(omega)[None] * 0.3, (T, 1)).astype(np.float32),
        "npc_state": state,
        "lod_tier": np.zeros((T, n), np.int32),
    }
    if sea_outputs:
        arrays["amplitude"] = (0.4 + 0.6 * np.exp(-0.5 * t)).astype(np.float32)
        ph = np.zeros(T, np.int32)
        ph[T // 3 : 2 * T // 3] = 1
        ph[2 * T // 3 : 2 * T // 3 + max(1, T // 10)] = 2
        arrays["tweener_phase"] = ph
    return arrays, demo_config(n, T, dt)


def _quat_from_euler(yaw, pitch, roll) -> np.ndarray:
    """Quaternion (w, x, y, z) of yaw about +Y, then pitch (bow up) and roll (starboard down)
    in the boat's frame: q = q_yaw ⊗ q_pitch ⊗ q_roll."""

    def qaxis(axis, a):
        h = 0.5 * np.asarray(a)
        out = np.zeros(h.shape + (4,))
        out[..., 0] = np.cos(h)
        out[..., 1 + axis] = np.sin(h)
        return out

    def mul(a, b):
        w1, x1, y1, z1 = np.moveaxis(a, -1, 0)
        w2, x2, y2, z2 = np.moveaxis(b, -1, 0)
        return np.stack(
            [
                w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
                w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
                w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
            ],
            -1,
        )

    # bow up = negative rotation about +X (rotating +Z toward +Y); starboard down = positive
    # rotation about +Z rotates +X toward +Y... so roll (starboard down) is negative about +Z.
    return mul(mul(qaxis(1, yaw), qaxis(0, -np.asarray(pitch))), qaxis(2, -np.asarray(roll)))


def _main(argv=None) -> int:  # pragma: no cover - thin wrapper, `wavejax render --plots`
    import argparse

    p = argparse.ArgumentParser(prog="python -m wavejax.viz")
    p.add_argument("trajectory")
    p.add_argument("--out", default="plots")
    a = p.parse_args(argv)
    print(json.dumps(plot_all(a.trajectory, a.out)))
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(_main())

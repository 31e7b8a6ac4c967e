"""A browser viewer for trajectories: ``wavejax view TRAJECTORY.npz [--port P]``.

A small HTTP server on localhost (standard library only) serves one page that plays the
trajectory in 3D with a hand-written WebGL renderer (``static/viewer.js``; no script from a CDN,
nothing from the network):

- the sea: the Gerstner surface of SPEC §3.2 evaluated in the page (JavaScript) from the
  profile's layers, multipliers and curves, with steepness clamping and the fixed-point inversion
  of §3.3 (``height_iterations`` rounds; Newton for ``height_mode: exact``), on a grid that follows
  the camera, and the per-step ``amplitude`` multiplier when the trajectory has it;
- boats as boxes of their type's hull ``size`` with their rotation, coloured by NPC state;
  obstacles, influence areas and routes from the config;
- a timeline scrubber, play/pause, a playback speed, boat selection (click a boat or type its
  number) with its stats and state, and a camera that orbits (drag), pans (right/shift-drag),
  zooms (wheel) and can follow the selected boat.

Endpoints: ``/`` (the page), ``/static/*``, ``/api/meta.json`` (config, profile, boat types,
layout of the frames), ``/api/frames.bin`` (positions ``f32 [T,N,3]``, rotations ``f32 [T,N,4]``,
NPC states and LOD tiers ``u8 [T,N]``, concatenated) and ``/api/boat/<i>.json`` (one boat's time
series). The page exposes ``window.wavejax`` (state and a few functions) for tests.
"""

from __future__ import annotations

import json
import math
import os
import threading
import webbrowser
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import numpy as np

from wavejax import viz

__all__ = ["ViewerServer", "serve", "build_meta", "build_frames", "boat_series", "STATIC_DIR"]

STATIC_DIR = os.path.join(os.path.dirname(os.path.abspath(__file__)), "static")
_TYPES = {
    ".html": "text/html; charset=utf-8",
    ".js": "text/javascript; charset=utf-8",
    ".css": "text/css; charset=utf-8",
    ".png": "image/png",
    ".json": "application/json",
    ".svg": "image/svg+xml",
}
# Boat-type keys shown in the page's stats panel (file units), when the type file has them.
STAT_KEYS = (
    "mass",
    "size",
    "hull_depth",
    "draft",
    "buoyancy_force",
    "gravity_multiplier",
    "thrust_force",
    "forward_drag",
    "lateral_drag",
    "drag_mode",
    "wave_push_mode",
    "wave_push_strength",
    "filters",
    "detection_radius",
    "escape_radius",
    "fallback_move_speed",
)


def _finite(o):
    """JSON-safe: non-finite floats become the strings 'Infinity', '-Infinity', 'NaN'."""
    if isinstance(o, dict):
        return {str(k): _finite(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_finite(v) for v in o]
    if isinstance(o, np.ndarray):
        return _finite(o.tolist())
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (float, np.floating)):
        x = float(o)
        if math.isfinite(x):
            return x
        return "NaN" if math.isnan(x) else ("Infinity" if x > 0 else "-Infinity")
    if isinstance(o, (np.bool_,)):
        return bool(o)
    return o


def _profile_json(profile) -> dict:
    def arr(x):
        return np.asarray(x).tolist()

    return {
        "wavelength": arr(profile.wavelength),
        "amplitude": arr(profile.amplitude),
        "steepness": arr(profile.steepness),
        "direction": arr(profile.direction),
        "mode": arr(profile.mode),
        "origin": arr(profile.origin),
        "enabled": [bool(x) for x in np.asarray(profile.enabled)],
        "wavelength_multiplier": float(np.asarray(profile.wavelength_multiplier)),
        "amplitude_multiplier": float(np.asarray(profile.amplitude_multiplier)),
        "steepness_multiplier": float(np.asarray(profile.steepness_multiplier)),
        "wavelength_curve": arr(profile.wavelength_curve.keys),
        "amplitude_curve": arr(profile.amplitude_curve.keys),
        "steepness_curve": arr(profile.steepness_curve.keys),
        "steepness_clamping": bool(np.asarray(profile.steepness_clamping)),
        "position_offset": arr(profile.position_offset),
        "offset_velocity": arr(profile.offset_velocity),
    }


_FRAME_ARRAYS = (
    ("position", "float32", 3),
    ("rotation", "float32", 4),
    ("npc_state", "uint8", 0),
    ("lod_tier", "uint8", 0),
)


def build_frames(run: viz.Run) -> tuple[bytes, list[dict]]:
    """The binary frames and their layout (name, dtype, shape, byte offset)."""
    T, N = run.num_steps, run.num_boats
    chunks, layout, off = [], [], 0
    for name, dtype, last in _FRAME_ARRAYS:
        shape = (T, N, last) if last else (T, N)
        a = run.arrays.get(name)
        a = np.zeros(shape, dtype) if a is None else np.asarray(a).reshape(shape)
        if dtype == "uint8":
            a = np.clip(a, 0, 255)
        b = np.ascontiguousarray(a.astype(dtype)).tobytes()
        layout.append({"name": name, "dtype": dtype, "shape": list(shape), "offset": off})
        pad = (-len(b)) % 4
        chunks.append(b + b"\0" * pad)
        off += len(b) + pad
    return b"".join(chunks), layout


def build_meta(run: viz.Run, layout: list[dict]) -> dict:
    """Everything the page needs besides the frames (JSON-able)."""
    cfg = run.config
    sea = cfg.get("sea") if isinstance(cfg.get("sea"), dict) else {}
    samp = run.sampling()
    exact_it = sea.get("exact_iterations", 12) if isinstance(sea, dict) else 12
    type_names = sorted({t for t in run.types if t is not None})
    types = {}
    for t in type_names:
        data = run.type_data.get(t) or {}
        types[t] = {
            "size": list(viz.DEFAULT_HULL_SIZE)
            if not data.get("size")
            else [float(x) for x in data["size"]],
            "stats": {k: data[k] for k in STAT_KEYS if k in data},
        }
    amp = run.arrays.get("amplitude")
    amp_list = None
    if amp is not None:
        a = np.asarray(amp, float)
        amp_list = a.reshape(a.shape[0], -1)[:, 0].tolist()
    return _finite(
        {
            "name": cfg.get("name", os.path.basename(run.path or "trajectory")),
            "file": os.path.basename(run.path) if run.path else None,
            "dt": run.dt,
            "num_steps": run.num_steps,
            "num_boats": run.num_boats,
            "time": np.asarray(run.time, float).tolist(),
            "profile": _profile_json(run.profile),
            "profile_source": run.profile_source,
            "sampling": {
                "height_mode": samp.height_mode,
                "height_iterations": samp.height_iterations,
                "exact_iterations": int(exact_it) if isinstance(exact_it, int) else 12,
            },
            "amplitude": amp_list,
            "player": run.player,
            "boats": {
                "type": [t if t is not None else "boat" for t in run.types],
                "driver": list(run.drivers),
            },
            "types": types,
            "default_size": list(viz.DEFAULT_HULL_SIZE),
            "obstacles": cfg.get("obstacles") or [],
            "areas": (sea.get("influence_areas") or []) if isinstance(sea, dict) else [],
            "routes": cfg.get("routes") or {},
            "npc_state_names": list(viz.NPC_STATE_NAMES),
            "npc_state_colors": list(viz.NPC_STATE_COLORS),
            "frames": layout,
            "notes": run.notes,
        }
    )


def boat_series(run: viz.Run, boat: int) -> dict:
    """One boat's time series (lists over the steps) for the page's stats panel."""
    a = run.arrays
    heave, pitch, roll = viz.heave_pitch_roll(
        {k: a[k][:, boat : boat + 1] for k in ("position", "rotation")}
    )
    out = {
        "heave": heave[:, 0],
        "pitch": pitch[:, 0],
        "roll": roll[:, 0],
        "speed": viz.horizontal_speed(
            {
                "time": a["time"],
                **{k: a[k][:, boat : boat + 1] for k in ("velocity", "position") if k in a},
            }
        )[:, 0],
    }
    for k in ("submerged_ratio", "throttle", "turning", "lod_tier", "npc_state"):
        if k in a:
            out[k] = np.asarray(a[k])[:, boat]
    if "force" in a:
        out["force"] = np.linalg.norm(np.asarray(a["force"], float)[:, boat], axis=-1)
    return _finite(
        {
            "boat": boat,
            "type": run.types[boat],
            "driver": run.drivers[boat],
            "size": list(run.hull_size(boat)),
            "series": {k: np.asarray(v, float).round(6) for k, v in out.items()},
        }
    )


class ViewerServer:
    """Serves one trajectory on ``http://host:port/`` (``port=0``: any free port).

    ``start()`` runs it in a daemon thread (for tests and notebooks), ``serve_forever()`` in the
    caller's; ``stop()`` shuts it down. ``url`` is the page's address."""

    def __init__(
        self,
        run,
        host: str = "127.0.0.1",
        port: int = 8765,
        scenario: str | None = None,
        profile: str | None = None,
        quiet: bool = True,
    ):
        self.run = viz.load_run(run, scenario_file=scenario, profile=profile)
        self.frames, layout = build_frames(self.run)
        self.meta = json.dumps(build_meta(self.run, layout)).encode()
        self.quiet = quiet
        self._series: dict[int, bytes] = {}
        self._thread: threading.Thread | None = None
        server = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, fmt, *args):  # noqa: D401 - quiet unless asked
                if not server.quiet:
                    super().log_message(fmt, *args)

            def do_GET(self):  # noqa: N802 - http.server's name
                server._handle(self)

        self.httpd = ThreadingHTTPServer((host, int(port)), Handler)
        self.httpd.daemon_threads = True

    @property
    def port(self) -> int:
        return int(self.httpd.server_address[1])

    @property
    def url(self) -> str:
        host = self.httpd.server_address[0]
        return f"http://{host}:{self.port}/"

    def _send(self, h, code: int, body: bytes, ctype: str):
        h.send_response(code)
        h.send_header("Content-Type", ctype)
        h.send_header("Content-Length", str(len(body)))
        h.send_header("Cache-Control", "no-store")
        h.end_headers()
        h.wfile.write(body)

    def _handle(self, h):
        path = h.path.split("?", 1)[0]
        try:
            if path in ("/", "/index.html"):
                with open(os.path.join(STATIC_DIR, "index.html"), "rb") as fh:
                    return self._send(h, 200, fh.read(), _TYPES[".html"])
            if path.startswith("/static/"):
                name = path[len("/static/") :]
                if name in os.listdir(STATIC_DIR):  # no traversal: only the folder's files
                    with open(os.path.join(STATIC_DIR, name), "rb") as fh:
                        ext = os.path.splitext(name)[1]
                        return self._send(
                            h, 200, fh.read(), _TYPES.get(ext, "application/octet-stream")
                        )
            if path == "/api/meta.json":
                return self._send(h, 200, self.meta, _TYPES[".json"])
            if path == "/api/frames.bin":
                return self._send(h, 200, self.frames, "application/octet-stream")
            if path.startswith("/api/boat/") and path.endswith(".json"):
                s = path[len("/api/boat/") : -len(".json")]
                if s.isdigit() and int(s) < self.run.num_boats:
                    i = int(s)
                    if i not in self._series:
                        self._series[i] = json.dumps(boat_series(self.run, i)).encode()
                    return self._send(h, 200, self._series[i], _TYPES[".json"])
            if path == "/favicon.ico":
                return self._send(h, 204, b"", "image/x-icon")
            return self._send(h, 404, b"not found", "text/plain")
        except (BrokenPipeError, ConnectionResetError):  # the page went away
            return None
        except Exception as exc:  # report, keep serving
            return self._send(h, 500, f"error: {exc}".encode(), "text/plain")

    def start(self) -> ViewerServer:
        self._thread = threading.Thread(
            target=self.httpd.serve_forever, daemon=True, name="wavejax-viewer"
        )
        self._thread.start()
        return self

    def serve_forever(self) -> None:
        self.httpd.serve_forever()

    def stop(self) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()
        if self._thread is not None:
            self._thread.join(timeout=5)

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()


def serve(
    trajectory,
    port: int = 8765,
    host: str = "127.0.0.1",
    open_browser: bool = False,
    scenario: str | None = None,
    profile: str | None = None,
) -> None:
    """Serve ``trajectory`` until interrupted (Ctrl-C); prints the address."""
    srv = ViewerServer(
        trajectory, host=host, port=port, scenario=scenario, profile=profile, quiet=True
    )
    print(
        f"wavejax viewer: {srv.url}  ({srv.run.num_boats} boats, {srv.run.num_steps} steps; "
        "Ctrl-C stops)",
        flush=True,
    )
    for n in srv.run.notes:
        print(f"  note: {n}", flush=True)
    if open_browser:
        webbrowser.open(srv.url)
    try:
        srv.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        srv.httpd.server_close()

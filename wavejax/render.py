"""Videos of a trajectory: the Gerstner sea and the boats, top-down and from a chase camera.

``wavejax render TRAJECTORY.npz --out run.mp4`` (or ``run.gif``) writes one frame per recorded
step (``--stride K`` keeps every K-th), played at the trajectory's rate (``1 / (dt · K)`` frames
per second unless ``--fps`` says otherwise), with a tqdm progress bar.

- The sea is evaluated with :mod:`wavejax.waves` (``height``, the fixed-point inversion with the
  scenario's ``height_iterations``) on a grid, from the config's wave profile (resolved as
  :func:`wavejax.viz.resolve_profile` says: the reference profile when the file cannot be found)
  and, when the trajectory carries it, the per-step ``amplitude`` multiplier; else the profile's own
  multiplier. Layers that change during a tweener crossfade are not in a trajectory: the sea drawn
  is the starting profile's.
- Top-down: a fixed map window around everything that moves, sea height as colour with hill
  shading (layers shorter than 3 grid cells left out, they would alias), obstacles (grey),
  influence areas (blue rings), routes, boats as their hull footprints coloured by NPC state
  (player orange; the followed boat ringed in white).
- Chase camera: behind and above the followed boat (``--boat``, default the player or boat 0),
  along its smoothed heading; a sea patch around it drawn as shaded quads back to front (a
  painter's algorithm in Pillow, no GPU), boats as boxes (bow face light), obstacles.

mp4 goes through imageio-ffmpeg's bundled ffmpeg (libx264, yuv420p); GIF through Pillow.
"""

from __future__ import annotations

import math
import os
import time as _time
from typing import Any

import numpy as np

from wavejax import viz

__all__ = ["Renderer", "render_frame", "render_video", "write_frames"]

_SKY_TOP = np.asarray([118, 166, 214], float)
_SKY_HORIZON = np.asarray([206, 224, 238], float)
_FAR_SEA = np.asarray([52, 104, 140], float)
_DEEP = np.asarray([10, 52, 86], float)
_CREST = np.asarray([96, 170, 204], float)
_SUN = np.asarray([0.45, 0.80, 0.40]) / np.linalg.norm([0.45, 0.80, 0.40])
_STATE_RGB = [tuple(int(c[i : i + 2], 16) for i in (1, 3, 5)) for c in viz.NPC_STATE_COLORS]
_PLAYER_RGB = (255, 109, 0)
_OBSTACLE_RGB = np.asarray([125, 118, 108], float)
_WATER_TINT = np.asarray([40, 100, 135], float)


def _font(size: int):
    from PIL import ImageFont

    try:
        return ImageFont.load_default(size=size)
    except TypeError:  # Pillow < 10.1
        return ImageFont.load_default()


def _even(n: int, m: int = 16) -> int:
    return max(m, int(round(n / m)) * m)


class Renderer:
    """Draws frames of one trajectory. Precomputes the map window, the chase camera's smoothed
    heading and the jitted height functions, so :meth:`frame` is cheap.

    ``view``: ``both`` (top-down left, chase right), ``top`` or ``chase``; ``size``: (width,
    height) px of the whole frame; ``boat``: the boat the chase camera follows; ``grid``: sea
    samples per side of the top-down map; ``chase_cells``/``chase_extent``: quads per side and
    side length (m) of the chase camera's sea patch.
    """

    def __init__(
        self,
        run,
        view: str = "both",
        size: tuple[int, int] | None = None,
        boat: int | None = None,
        grid: int = 160,
        chase_cells: int = 72,
        chase_extent: float | None = None,
    ):
        if view not in ("both", "top", "chase"):
            raise ValueError(f"view must be both, top or chase, got {view!r}")
        self.run = viz.load_run(run)
        self.view = view
        if size is None:
            size = (1280, 640) if view == "both" else (640, 640)
        self.size = (int(size[0]), int(size[1]))
        r = self.run
        self.boat = r.player if boat is None else int(boat)
        if self.boat is None:
            self.boat = 0
        if not 0 <= self.boat < r.num_boats:
            raise ValueError(f"boat {self.boat} is not in the trajectory ({r.num_boats} boats)")
        self.grid = int(grid)
        self.pos = np.asarray(r.arrays["position"], float)
        self.rot = np.asarray(r.arrays["rotation"], float)
        self.sizes = r.hull_sizes()
        self.state = (
            np.asarray(r.arrays["npc_state"]).astype(int)
            if "npc_state" in r.arrays
            else np.zeros(self.pos.shape[:2], int)
        )
        self.amp = r.amplitude()
        self.time = r.time
        _, _, yaw = viz.euler(self.rot)
        self.yaw = yaw
        self.cam_yaw = self._smooth_yaw(yaw[:, self.boat], r.dt)
        amp_sum = float(
            np.sum(np.asarray(r.profile.amplitude) * np.asarray(r.profile.enabled))
        ) * max(1e-6, float(np.max(np.abs(self.amp))) if self.amp.size else 1.0)
        self.amp_scale = max(amp_sum, 0.05)
        self._window()
        length = float(self.sizes[self.boat, 2])
        self.chase_extent = float(chase_extent or max(90.0, 30.0 * length))
        self.chase_cells = int(chase_cells)
        self.font = _font(max(11, self.size[1] // 40))
        self._shapes = self._shape_list()
        self._height = viz.height_fn(r.sampling())
        self._cache: tuple[int, Any] | None = None
        pw, ph = self._pane_size("top")
        gx = self.grid
        gz = max(8, int(round(gx * ph / pw)))
        lo, hi = self.win_lo, self.win_hi
        self.top_x = np.linspace(lo[0], hi[0], gx)
        self.top_z = np.linspace(lo[1], hi[1], gz)
        self.top_xz = np.stack(np.meshgrid(self.top_x, self.top_z), -1).astype(np.float32)
        cell = float(max((hi[0] - lo[0]) / (gx - 1), (hi[1] - lo[1]) / (gz - 1)))
        self.top_min_wavelength = 3.0 * cell

    # -------------------------------------------------------------- setup
    @staticmethod
    def _smooth_yaw(yaw: np.ndarray, dt: float, tau: float = 0.6) -> np.ndarray:
        y = np.unwrap(yaw)
        out = np.empty_like(y)
        a = 1.0 - math.exp(-dt / tau)
        acc = y[0] if y.size else 0.0
        for i, v in enumerate(y):
            acc += (v - acc) * a
            out[i] = acc
        return out

    def _window(self):
        r = self.run
        xs, zs = [self.pos[..., 0].ravel()], [self.pos[..., 2].ravel()]
        for item in r.config.get("obstacles") or []:
            poly = viz.shape_outline(item) if isinstance(item, dict) else None
            if poly is not None:
                xs.append(poly[:, 0])
                zs.append(poly[:, 1])
        for wp, _ in viz.routes_of(r.config).values():
            xs.append(wp[:, 0])
            zs.append(wp[:, 1])
        x, z = np.concatenate(xs), np.concatenate(zs)
        c = np.asarray([(x.min() + x.max()) / 2, (z.min() + z.max()) / 2])
        half = 0.5 * max(x.max() - x.min(), z.max() - z.min(), 30.0) * 1.1 + 5.0
        pw, ph = self._pane_size("top")
        aspect = pw / ph
        self.win_lo = c - np.asarray([half * max(aspect, 1.0), half / min(aspect, 1.0)])
        self.win_hi = c + np.asarray([half * max(aspect, 1.0), half / min(aspect, 1.0)])

    def _shape_list(self):
        r = self.run
        out = []
        for item in r.config.get("obstacles") or []:
            if isinstance(item, dict):
                out.append(("obstacle", item))
        sea = r.config.get("sea") or {}
        for item in (sea.get("influence_areas") or []) if isinstance(sea, dict) else []:
            if isinstance(item, dict):
                out.append(("area", item))
        return out

    def _pane_size(self, which: str) -> tuple[int, int]:
        w, h = self.size
        if self.view == "both":
            return (w // 2, h)
        return (w, h)

    # -------------------------------------------------------------- frames
    @property
    def num_frames(self) -> int:
        return self.run.num_steps

    def _chase_grid(self, i: int):
        n = self.chase_cells
        ext = self.chase_extent
        cell = ext / n
        h = np.asarray([math.sin(self.cam_yaw[i]), math.cos(self.cam_yaw[i])])
        centre = self.pos[i, self.boat, [0, 2]] + h * (0.35 * ext)
        o = np.floor((centre - 0.5 * ext) / cell) * cell
        gx = o[0] + cell * np.arange(n + 1)
        gz = o[1] + cell * np.arange(n + 1)
        return np.stack(np.meshgrid(gx, gz), -1).astype(np.float32), centre

    def heights(self, i: int):
        """``(top [gz, gx] or None, chase [n+1, n+1] or None, chase grid xz, chase centre)``:
        the sea heights of step ``i``, both panes in one call of the jitted sampler."""
        if self._cache is not None and self._cache[0] == i:
            return self._cache[1]
        parts, mws = [], []
        top = self.view in ("both", "top")
        chase = self.view in ("both", "chase")
        if top:
            parts.append(self.top_xz.reshape(-1, 2))
            mws.append(np.full(parts[-1].shape[0], self.top_min_wavelength, np.float32))
        cxz = centre = None
        if chase:
            cxz, centre = self._chase_grid(i)
            parts.append(cxz.reshape(-1, 2))
            mws.append(np.zeros(parts[-1].shape[0], np.float32))
        h = np.asarray(
            self._height(
                self.run.profile,
                np.float32(self.amp[i]),
                np.concatenate(parts),
                np.float32(self.time[i]),
                np.concatenate(mws),
            ),
            float,
        )
        ht = hc = None
        k = 0
        if top:
            k = self.top_xz.shape[0] * self.top_xz.shape[1]
            ht = h[:k].reshape(self.top_xz.shape[:2])
        if chase:
            hc = h[k:].reshape(cxz.shape[:2])
        out = (ht, hc, cxz, centre)
        self._cache = (i, out)
        return out

    def frame(self, i: int):
        """The frame of step ``i`` as a PIL RGB image of :attr:`size`."""
        from PIL import Image

        img = Image.new("RGB", self.size, (0, 0, 0))
        if self.view in ("both", "top"):
            img.paste(self.top(i), (0, 0))
        if self.view in ("both", "chase"):
            img.paste(self.chase(i), (self.size[0] - self._pane_size("chase")[0], 0))
        return img

    def _label(self, draw, text: str, xy=(8, 6)):
        x, y = xy
        draw.text((x + 1, y + 1), text, fill=(0, 0, 0), font=self.font)
        draw.text((x, y), text, fill=(255, 255, 255), font=self.font)

    def top(self, i: int):
        """The top-down pane of step ``i``."""
        from PIL import Image, ImageDraw

        pw, ph = self._pane_size("top")
        lo, hi = self.win_lo, self.win_hi
        x, z = self.top_x, self.top_z
        h = self.heights(i)[0]
        dhx = np.gradient(h, x, axis=1)
        dhz = np.gradient(h, z, axis=0)
        n = np.stack([-dhx, np.ones_like(h), -dhz], -1)
        n /= np.linalg.norm(n, axis=-1, keepdims=True)
        lam = np.clip(n @ _SUN, 0, 1)
        u = np.clip(0.5 + 0.5 * h / self.amp_scale, 0, 1)[..., None]
        rgb = (_DEEP * (1 - u) + _CREST * u) * (0.55 + 0.6 * lam[..., None])
        rgb = np.clip(rgb, 0, 255).astype(np.uint8)[::-1]  # image rows top = +z
        img = Image.fromarray(rgb, "RGB").resize((pw, ph), Image.BILINEAR)
        draw = ImageDraw.Draw(img, "RGBA")
        sx = pw / (hi[0] - lo[0])
        sz = ph / (hi[1] - lo[1])

        def px(p):
            p = np.asarray(p, float)
            return np.stack([(p[..., 0] - lo[0]) * sx, (hi[1] - p[..., 1]) * sz], -1)

        for kind, item in self._shapes:
            poly = viz.shape_outline(item)
            if poly is None:
                continue
            pts = [tuple(v) for v in px(poly)]
            if kind == "obstacle":
                draw.polygon(pts, fill=(120, 112, 100, 255), outline=(40, 36, 30, 255))
            else:
                draw.polygon(pts, fill=(120, 190, 255, 50), outline=(170, 220, 255, 220))
        for wp, ping in viz.routes_of(self.run.config).values():
            pts = wp if ping or len(wp) < 3 else np.vstack([wp, wp[:1]])
            draw.line([tuple(v) for v in px(pts)], fill=(255, 255, 255, 90), width=1)
        pos, yaw = self.pos[i], self.yaw[i]
        min_px = 4.0
        for b in range(pos.shape[0]):
            hx, hz = 0.5 * self.sizes[b, 0], 0.5 * self.sizes[b, 2]
            scale = max(1.0, min_px / (2 * hz * sx))
            hx, hz = hx * scale, hz * scale
            fwd = np.asarray([math.sin(yaw[b]), math.cos(yaw[b])])
            rgt = np.asarray([math.cos(yaw[b]), -math.sin(yaw[b])])
            c = pos[b, [0, 2]]
            corners = [
                c + fwd * hz * 1.25,
                c + rgt * hx + fwd * hz * 0.5,
                c + rgt * hx - fwd * hz,
                c - rgt * hx - fwd * hz,
                c - rgt * hx + fwd * hz * 0.5,
            ]
            color = _PLAYER_RGB if b == self.run.player else _STATE_RGB[self.state[i, b] % 4]
            draw.polygon(
                [tuple(v) for v in px(np.asarray(corners))],
                fill=color + (255,),
                outline=(20, 20, 20, 255),
            )
        c = px(pos[self.boat, [0, 2]])
        rr = max(8.0, 3.0 * self.sizes[self.boat, 2] * sx)
        draw.ellipse(
            [c[0] - rr, c[1] - rr, c[0] + rr, c[1] + rr], outline=(255, 255, 255, 230), width=2
        )
        self._label(draw, f"t = {self.time[i]:6.2f} s   top-down   {pos.shape[0]} boats")
        bar_m = _nice_length(0.25 * (hi[0] - lo[0]))
        y0 = ph - 14
        draw.line([(10, y0), (10 + bar_m * sx, y0)], fill=(255, 255, 255, 255), width=3)
        draw.text((10, y0 - 16), f"{bar_m:g} m", fill=(255, 255, 255), font=self.font)
        return img

    def _camera(self, i: int):
        b = self.boat
        p = self.pos[i, b]
        yaw = self.cam_yaw[i]
        h = np.asarray([math.sin(yaw), 0.0, math.cos(yaw)])
        length = float(self.sizes[b, 2])
        dist = max(10.0, 3.0 * length)
        eye = p + np.asarray([0.0, 0.42 * dist, 0.0]) - h * dist
        eye[1] = max(eye[1], 3.0)
        target = p + h * (0.6 * dist) + np.asarray([0.0, 0.5, 0.0])
        fwd = target - eye
        fwd /= np.linalg.norm(fwd)
        right = np.cross([0.0, 1.0, 0.0], fwd)
        right /= np.linalg.norm(right)
        up = np.cross(fwd, right)
        return eye, fwd, right, up, h

    def chase(self, i: int):
        """The chase-camera pane of step ``i``."""
        from PIL import Image, ImageDraw

        pw, ph = self._pane_size("chase")
        eye, fwd, right, up, h = self._camera(i)
        f = 0.5 * ph / math.tan(math.radians(55.0) / 2)
        cx, cy = 0.5 * pw, 0.5 * ph

        def project(p):
            d = np.asarray(p, float) - eye
            zc = d @ fwd
            zs = np.where(zc > 0.1, zc, 0.1)
            return np.stack([cx + f * (d @ right) / zs, cy - f * (d @ up) / zs], -1), zc

        # sky and far sea, split at the horizon
        hz_v = cy - f * (h @ up) / max(h @ fwd, 1e-3)
        rows = np.arange(ph)[:, None]
        sky_t = np.clip(rows / max(hz_v, 1.0), 0, 1)
        sky = _SKY_TOP * (1 - sky_t) + _SKY_HORIZON * sky_t
        sea = np.broadcast_to(_FAR_SEA, (ph, 3))
        bg = np.where(rows < hz_v, sky, sea)
        img = Image.fromarray(np.broadcast_to(bg[:, None, :], (ph, pw, 3)).astype(np.uint8), "RGB")
        draw = ImageDraw.Draw(img)
        prims: list[tuple[float, str, Any, tuple]] = []

        # sea patch: an axis-aligned grid snapped to its cell (no swimming), ahead of the boat
        n = self.chase_cells
        ext = self.chase_extent
        _, hh, xz, centre = self.heights(i)
        verts = np.concatenate([xz[..., :1], hh[..., None], xz[..., 1:]], -1)  # [n+1, n+1, 3]
        scr, zc = project(verts)
        q = [
            (slice(0, n), slice(0, n)),
            (slice(0, n), slice(1, n + 1)),
            (slice(1, n + 1), slice(1, n + 1)),
            (slice(1, n + 1), slice(0, n)),
        ]
        qs = np.stack([scr[a, b] for a, b in q], 2).reshape(-1, 4, 2)
        qz = np.stack([zc[a, b] for a, b in q], 2).reshape(-1, 4)
        qv = np.stack([verts[a, b] for a, b in q], 2).reshape(-1, 4, 3)
        nrm = np.cross(qv[:, 2] - qv[:, 0], qv[:, 1] - qv[:, 3])
        nrm *= np.sign(nrm[:, 1:2] + 1e-12)
        nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
        lam = np.clip(nrm @ _SUN, 0, 1)
        hm = qv[:, :, 1].mean(1)
        u = np.clip(0.5 + 0.5 * hm / self.amp_scale, 0, 1)[:, None]
        view_dir = qv.mean(1) - eye
        dist = np.linalg.norm(view_dir, axis=1)
        fres = np.clip(1 - np.abs((view_dir / dist[:, None] * nrm).sum(1)), 0, 1) ** 3
        col = (_DEEP * (1 - u) + _CREST * u) * (0.55 + 0.55 * lam[:, None])
        col = col * (1 - 0.5 * fres[:, None]) + _SKY_HORIZON * 0.5 * fres[:, None]
        fog = np.clip((dist - 0.15 * ext) / (0.55 * ext), 0, 1)[:, None] ** 1.5
        col = col * (1 - fog) + _FAR_SEA * fog
        col = np.clip(col, 0, 255).astype(int)
        ok = (
            (qz.min(1) > 0.5)
            & (np.abs(qs[..., 0] - cx).min(1) < 2 * pw)
            & (np.abs(qs[..., 1] - cy).min(1) < 2 * ph)
        )
        for k in np.nonzero(ok)[0]:
            prims.append((float(qz[k].mean()), "poly", qs[k].ravel().tolist(), tuple(col[k])))

        # boats (drawn over the sea quads around them, the part below the local water height
        # tinted, so that the painter's order cannot bury them) and obstacles near the patch
        reach = ext
        centre3 = np.asarray([centre[0], 0.0, centre[1]])
        for b in range(self.pos.shape[1]):
            p = self.pos[i, b]
            if np.hypot(*(p - centre3)[[0, 2]]) > reach:
                continue
            color = np.asarray(
                _PLAYER_RGB if b == self.run.player else _STATE_RGB[self.state[i, b] % 4], float
            )
            wl = _grid_height(hh, xz, p[[0, 2]])
            self._box(
                prims,
                project,
                eye,
                p,
                self.rot[i, b],
                0.5 * self.sizes[b],
                color,
                bow=True,
                waterline=wl,
                on_top=b == self.boat,
            )
        for kind, item in self._shapes:
            if kind != "obstacle":
                continue
            self._obstacle(prims, project, eye, item, f)
        prims.sort(key=lambda x: -x[0])
        for _, kind, pts, color in prims:
            if kind == "poly":
                draw.polygon(pts, fill=color)
            else:
                x, y, rad = pts
                draw.ellipse([x - rad, y - rad, x + rad, y + rad], fill=color, outline=(60, 56, 50))
        d2 = ImageDraw.Draw(img, "RGBA")
        st = viz.NPC_STATE_NAMES[self.state[i, self.boat] % 4]
        a = self.run.arrays
        spd = viz.horizontal_speed(
            {
                "time": a["time"][i : i + 1],
                **{k: a[k][i : i + 1] for k in ("velocity", "position") if k in a},
            }
        )
        self._label(
            d2,
            f"t = {self.time[i]:6.2f} s   chase: boat {self.boat} ({st})   "
            f"{float(spd[0, self.boat]):4.1f} m/s",
        )
        return img

    def _box(self, prims, project, eye, p, q, half, color, bow=False, waterline=None, on_top=False):
        """Add the visible faces of a box; with ``waterline`` (m) only what is above it, ordered
        by its nearest point (``on_top``: after everything)."""
        sx, sy, sz = half
        loc = np.asarray([[x, y, z] for x in (-sx, sx) for y in (-sy, sy) for z in (-sz, sz)])
        world = p + viz._rotate(np.broadcast_to(q, (8, 4)), loc)
        scr, zc = project(world)
        if zc.min() <= 0.5:
            return
        faces = [
            ((0, 1, 3, 2), (-1, 0, 0)),
            ((4, 6, 7, 5), (1, 0, 0)),
            ((0, 4, 5, 1), (0, -1, 0)),
            ((2, 3, 7, 6), (0, 1, 0)),
            ((0, 2, 6, 4), (0, 0, -1)),
            ((1, 5, 7, 3), (0, 0, 1)),
        ]
        for idx, ln in faces:
            nrm = viz._rotate(q, np.asarray(ln, float))
            centre = world[list(idx)].mean(0)
            if nrm @ (centre - eye) >= 0:
                continue
            shade = 0.45 + 0.6 * max(0.0, float(nrm @ _SUN))
            c = color * shade
            if bow and ln == (0, 0, 1):
                c = 0.5 * c + 0.5 * np.asarray([245, 245, 235])
            rgb = tuple(int(v) for v in np.clip(c, 0, 255))
            if waterline is None:
                prims.append(
                    (
                        float(zc[list(idx)].mean()) - 0.01,
                        "poly",
                        scr[list(idx)].ravel().tolist(),
                        rgb,
                    )
                )
                continue
            face = world[list(idx)]
            depth = -1.0 if on_top else float(zc[list(idx)].min()) - 0.5
            under = tuple(int(v) for v in np.clip(0.35 * c + 0.65 * _WATER_TINT, 0, 255))
            for part, col in (
                (_clip_above(face, waterline, below=True), under),
                (_clip_above(face, waterline), rgb),
            ):
                if len(part) >= 3:
                    prims.append((depth, "poly", project(part)[0].ravel().tolist(), col))

    def _obstacle(self, prims, project, eye, item, f):
        shape = item.get("shape")
        try:
            if shape == "box":
                yaw = viz._yaw_of_shape(item)
                q = (
                    np.asarray(item["rotation"], float)
                    if "rotation" in item
                    else np.asarray([math.cos(yaw / 2), 0.0, math.sin(yaw / 2), 0.0])
                )
                self._box(
                    prims,
                    project,
                    eye,
                    np.asarray(item["center"], float),
                    q,
                    0.5 * np.asarray(item["size"], float),
                    _OBSTACLE_RGB,
                )
                return
            if shape == "sphere":
                balls = [(np.asarray(item["center"], float), float(item["radius"]))]
            elif shape == "capsule":
                a, b = np.asarray(item["a"], float), np.asarray(item["b"], float)
                r = float(item["radius"])
                k = max(2, int(np.linalg.norm(b - a) / max(r, 1e-3)) + 2)
                balls = [(a + (b - a) * s, r) for s in np.linspace(0, 1, k)]
            else:
                return
        except (KeyError, TypeError, ValueError):
            return
        for c, r in balls:
            s, zc = project(c)
            if zc <= r + 0.5:
                continue
            rad = f * r / zc
            shade = np.clip(_OBSTACLE_RGB * 0.9, 0, 255).astype(int)
            prims.append((float(zc), "ball", (float(s[0]), float(s[1]), float(rad)), tuple(shade)))


def _clip_above(poly: np.ndarray, y0: float, below: bool = False) -> np.ndarray:
    """The part of a convex polygon ``[M, 3]`` with y ≥ ``y0`` (``below``: y < ``y0``), by
    Sutherland–Hodgman against one plane."""
    out = []
    m = len(poly)
    for k in range(m):
        a, b = poly[k], poly[(k + 1) % m]
        ina, inb = (a[1] >= y0) != below, (b[1] >= y0) != below
        if ina:
            out.append(a)
        if ina != inb:
            s = (y0 - a[1]) / (b[1] - a[1])
            out.append(a + s * (b - a))
    return np.asarray(out).reshape(-1, 3)


def _grid_height(hh: np.ndarray, xz: np.ndarray, p) -> float:
    """Bilinear height at ``p`` (x, z) from heights ``hh`` on the regular grid ``xz``."""
    o = xz[0, 0].astype(float)
    cell = float(xz[0, 1, 0] - xz[0, 0, 0])
    fx = np.clip((p[0] - o[0]) / cell, 0, hh.shape[1] - 1.001)
    fz = np.clip((p[1] - o[1]) / cell, 0, hh.shape[0] - 1.001)
    i, j = int(fz), int(fx)
    u, v = fz - i, fx - j
    return float(
        (hh[i, j] * (1 - v) + hh[i, j + 1] * v) * (1 - u)
        + (hh[i + 1, j] * (1 - v) + hh[i + 1, j + 1] * v) * u
    )


def _nice_length(x: float) -> float:
    e = 10 ** math.floor(math.log10(max(x, 1e-9)))
    for m in (5, 2, 1):
        if m * e <= x:
            return m * e
    return e


def render_frame(run, index: int = -1, view: str = "both", size=None, boat=None, **kw):
    """One frame (a PIL image) of step ``index`` (negative counts from the end)."""
    r = Renderer(run, view=view, size=size, boat=boat, **kw)
    return r.frame(index % r.num_frames)


def write_frames(
    frames,
    out: str,
    fps: float,
    size: tuple[int, int],
    total: int | None = None,
    progress: bool = True,
    desc: str = "render",
) -> int:
    """Write PIL frames (an iterable) to ``out`` (``.mp4`` via imageio-ffmpeg, ``.gif`` via
    Pillow) at ``fps``; returns the number of frames written."""
    from tqdm import tqdm

    ext = os.path.splitext(out)[1].lower()
    os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
    bar = tqdm(total=total, unit="frame", disable=not progress, desc=desc)
    count = 0
    if ext == ".gif":
        from PIL import Image

        pal = []
        for im in frames:
            pal.append(im.convert("RGB").quantize(colors=255, method=Image.Quantize.FASTOCTREE))
            count += 1
            bar.update(1)
        bar.close()
        if not pal:
            raise ValueError("no frames to write")
        pal[0].save(
            out,
            save_all=True,
            append_images=pal[1:],
            duration=max(10, round(1000 / fps)),
            loop=0,
            optimize=False,
            disposal=1,
        )
        return count
    if ext in (".mp4", ".m4v", ".mov", ".mkv"):
        import imageio_ffmpeg

        w, h = size
        import warnings

        warnings.filterwarnings(
            "ignore", message=r"os\.fork\(\) was called", category=RuntimeWarning
        )
        gen = imageio_ffmpeg.write_frames(
            out,
            (w, h),
            fps=float(fps),
            codec="libx264",
            pix_fmt_in="rgb24",
            pix_fmt_out="yuv420p",
            quality=7,
            macro_block_size=16,
            ffmpeg_log_level="error",
        )
        gen.send(None)
        try:
            for im in frames:
                gen.send(np.ascontiguousarray(np.asarray(im.convert("RGB"), np.uint8)).tobytes())
                count += 1
                bar.update(1)
        finally:
            gen.close()
            bar.close()
        return count
    bar.close()
    raise ValueError(f"unknown video format {ext!r}: use .mp4 or .gif")


def render_video(
    run,
    out: str,
    view: str = "both",
    size=None,
    boat: int | None = None,
    stride: int = 1,
    fps: float | None = None,
    start: int = 0,
    stop: int | None = None,
    progress: bool = True,
    grid: int = 160,
    chase_cells: int = 72,
    scenario: str | None = None,
    profile: str | None = None,
) -> dict:
    """Render a trajectory to ``out`` (``.mp4`` or ``.gif``). Frames are steps
    ``start:stop:stride``; ``fps`` defaults to the trajectory's rate ``1 / (dt · stride)``.
    ``scenario`` / ``profile``: see :func:`wavejax.viz.load_run`. Returns a summary dict."""
    run = viz.load_run(run, scenario_file=scenario, profile=profile)
    stride = max(1, int(stride))
    if size is None:
        size = (1280, 640) if view == "both" else (640, 640)
    size = (_even(size[0], 32 if view == "both" else 16), _even(size[1]))
    r = Renderer(run, view=view, size=size, boat=boat, grid=grid, chase_cells=chase_cells)
    idx = list(range(run.num_steps))[start:stop:stride]
    if not idx:
        raise ValueError("no frames selected")
    rate = 1.0 / (run.dt * stride) if fps is None else float(fps)
    t0 = _time.perf_counter()
    n = write_frames(
        (r.frame(i) for i in idx),
        out,
        rate,
        r.size,
        total=len(idx),
        progress=progress,
        desc=os.path.basename(out),
    )
    return {
        "out": out,
        "frames": n,
        "fps": rate,
        "size": list(r.size),
        "view": view,
        "boat": r.boat,
        "seconds": round(_time.perf_counter() - t0, 2),
        "profile": run.profile_source,
        "notes": run.notes,
    }

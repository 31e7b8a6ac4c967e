"""The browser viewer (``wavejax view``), end to end in a real headless Chromium.

The page is driven over the DevTools protocol (``websocket-client``): it loads with no network,
plays, the scrubber moves the boats to the recorded positions, a click selects a boat and shows
its stats, the page's Gerstner height (JavaScript) agrees with :func:`wavejax.waves.height`, a
screenshot is taken, and no console error or exception is logged.

Chromium comes from Debian (``apt-get install -y chromium chromium-driver``). Without it the
browser test is skipped, except where ``CI`` or ``WAVEJAX_REQUIRE_BROWSER`` is set: there it
fails.
"""

from __future__ import annotations

import base64
import json
import os
import shutil
import subprocess
import tempfile
import time
import urllib.request

import numpy as np
import pytest

from wavejax import viewer, viz
from wavejax.io import trajectory

REQUIRE = bool(os.environ.get("CI") or os.environ.get("WAVEJAX_REQUIRE_BROWSER"))
CHROMIUM_FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--disable-extensions",
    "--disable-default-apps",
    "--mute-audio",
    "--enable-unsafe-swiftshader",
    "--remote-allow-origins=*",
    "--window-size=1280,800",
]


def _chromium() -> str | None:
    for name in ("chromium", "chromium-browser", "google-chrome", "chrome"):
        p = shutil.which(name)
        if p:
            return p
    return None


@pytest.fixture(scope="module")
def traj_path(tmp_path_factory):
    arrays, config = viz.demo_trajectory(num_boats=8, steps=120)
    path = str(tmp_path_factory.mktemp("viewer") / "demo.npz")
    trajectory.save_trajectory(path, arrays, config)
    return path


@pytest.fixture(scope="module")
def server(traj_path):
    srv = viewer.ViewerServer(traj_path, port=0).start()
    yield srv
    srv.stop()


def _get(url: str) -> tuple[int, bytes]:
    try:
        with urllib.request.urlopen(url, timeout=30) as r:
            return r.status, r.read()
    except urllib.error.HTTPError as e:
        return e.code, b""


def test_endpoints(server, traj_path):
    arrays, _ = trajectory.load_trajectory(traj_path)
    code, body = _get(server.url)
    assert code == 200 and b"static/viewer.js" in body
    assert b"http://" not in body and b"https://" not in body  # nothing from the network
    code, js = _get(server.url + "static/viewer.js")
    assert code == 200 and b"http://" not in js and b"https://" not in js
    code, body = _get(server.url + "api/meta.json")
    meta = json.loads(body)
    assert meta["num_boats"] == 8 and meta["num_steps"] == 120
    assert len(meta["profile"]["wavelength"]) == 8
    assert meta["profile_source"].endswith("reference.yaml")
    assert meta["types"]["npc"]["size"] == [2.0, 1.0, 4.0]
    code, frames = _get(server.url + "api/frames.bin")
    lay = {x["name"]: x for x in meta["frames"]}
    pos = np.frombuffer(frames, np.float32, 120 * 8 * 3, lay["position"]["offset"])
    np.testing.assert_array_equal(pos.reshape(120, 8, 3), arrays["position"])
    code, body = _get(server.url + "api/boat/3.json")
    ser = json.loads(body)
    assert ser["boat"] == 3 and len(ser["series"]["speed"]) == 120
    assert _get(server.url + "api/boat/99.json")[0] == 404
    assert _get(server.url + "static/../__init__.py")[0] == 404
    from wavejax import cli

    assert cli.main(["view", traj_path + ".missing"]) == 2


class CDP:
    """A minimal DevTools-protocol client over one websocket."""

    def __init__(self, ws_url: str):
        import websocket

        self.ws = websocket.create_connection(ws_url, timeout=60, suppress_origin=True)
        self.next_id = 0
        self.events: list[dict] = []

    def call(self, method: str, **params):
        self.next_id += 1
        mid = self.next_id
        self.ws.send(json.dumps({"id": mid, "method": method, "params": params}))
        while True:
            msg = json.loads(self.ws.recv())
            if msg.get("id") == mid:
                if "error" in msg:
                    raise RuntimeError(f"{method}: {msg['error']}")
                return msg.get("result", {})
            if "method" in msg:
                self.events.append(msg)

    def eval(self, expr: str):
        r = self.call("Runtime.evaluate", expression=expr, returnByValue=True, awaitPromise=True)
        if "exceptionDetails" in r:
            raise RuntimeError(f"{expr}: {r['exceptionDetails']}")
        return r["result"].get("value")

    def wait(self, expr: str, timeout: float = 90.0, interval: float = 0.2):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            v = self.eval(expr)
            if v:
                return v
            time.sleep(interval)
        raise TimeoutError(f"timed out waiting for {expr}")

    def click(self, x: float, y: float):
        for kind in ("mouseMoved", "mousePressed", "mouseReleased"):
            self.call(
                "Input.dispatchMouseEvent",
                type=kind,
                x=x,
                y=y,
                button="left",
                clickCount=1 if kind != "mouseMoved" else 0,
            )

    def errors(self) -> list[str]:
        out = []
        for e in self.events:
            m, p = e.get("method"), e.get("params", {})
            if m == "Runtime.exceptionThrown":
                out.append(json.dumps(p.get("exceptionDetails", {}))[:500])
            elif m == "Runtime.consoleAPICalled" and p.get("type") in ("error", "assert"):
                out.append(
                    " ".join(
                        str(a.get("value", a.get("description", ""))) for a in p.get("args", [])
                    )
                )
            elif m == "Log.entryAdded" and p.get("entry", {}).get("level") == "error":
                out.append(p["entry"].get("text", ""))
        return out


@pytest.fixture(scope="module")
def browser(server):
    exe = _chromium()
    if exe is None:
        if REQUIRE:
            pytest.fail("chromium is not installed: apt-get install -y chromium chromium-driver")
        pytest.skip("chromium is not installed (apt-get install -y chromium chromium-driver)")
    if not REQUIRE:
        pytest.importorskip("websocket")
    profile = tempfile.mkdtemp(prefix="wavejax-chromium-")
    proc = subprocess.Popen(
        [
            exe,
            *CHROMIUM_FLAGS,
            f"--user-data-dir={profile}",
            "--remote-debugging-port=0",
            "about:blank",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        port_file = os.path.join(profile, "DevToolsActivePort")
        end = time.monotonic() + 90
        while not os.path.exists(port_file) or not open(port_file).read().strip():
            if proc.poll() is not None or time.monotonic() > end:
                raise RuntimeError("chromium did not start")
            time.sleep(0.2)
        port = int(open(port_file).read().split()[0])
        targets = json.loads(_get(f"http://127.0.0.1:{port}/json/list")[1])
        page = next(t for t in targets if t.get("type") == "page")
        cdp = CDP(page["webSocketDebuggerUrl"])
        for domain in ("Runtime", "Log", "Page"):
            cdp.call(f"{domain}.enable")
        cdp.call("Page.navigate", url=server.url)
        yield cdp
        cdp.ws.close()
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
        shutil.rmtree(profile, ignore_errors=True)


def test_page_plays_scrubs_selects(browser, traj_path, tmp_path, x64):
    cdp = browser
    arrays, _ = trajectory.load_trajectory(traj_path)
    cdp.wait("window.wavejax && (window.wavejax.ready || window.wavejax.errors.length)")
    assert cdp.eval("wavejax.errors") == []
    assert "WebGL" in cdp.eval("wavejax.glVersion")
    cdp.wait("wavejax.renderCount > 2")

    # play by clicking the button, then pause
    r = cdp.eval(
        "(() => { const b = document.getElementById('play').getBoundingClientRect();"
        " return [b.left + b.width / 2, b.top + b.height / 2]; })()"
    )
    cdp.click(*r)
    assert cdp.wait("wavejax.playing")
    n0 = cdp.eval("wavejax.renderCount")
    cdp.wait("wavejax.frame >= 3", timeout=60)
    cdp.click(*r)
    assert cdp.eval("wavejax.playing") is False
    assert cdp.eval("wavejax.renderCount") > n0

    # the scrubber moves the boats to the recorded positions
    def scrub(f):
        cdp.eval(
            f"(() => {{ const s = document.getElementById('scrubber'); s.value = {f};"
            " s.dispatchEvent(new Event('input')); })()"
        )
        assert cdp.eval("wavejax.frame") == f
        assert cdp.eval("document.getElementById('scrubber').value") == str(f)
        got = np.asarray([cdp.eval(f"wavejax.boatPosition({b})") for b in range(8)])
        np.testing.assert_allclose(got, arrays["position"][f], rtol=0, atol=1e-6)
        return got

    p40, p100 = scrub(40), scrub(100)
    assert np.min(np.linalg.norm(p100 - p40, axis=1)) > 1.0  # every boat moved
    cdp.wait(f"wavejax.renderCount > {cdp.eval('wavejax.renderCount') + 1}")

    # select the boat that stands most apart on screen by clicking it
    scr = np.asarray([cdp.eval(f"wavejax.boatScreen({b})") for b in range(8)])
    vis = [b for b in range(8) if scr[b, 2] > 0 and 0 < scr[b, 0] < 980 and 0 < scr[b, 1] < 744]
    assert vis, "no boat on screen"
    d = np.linalg.norm(scr[vis, None, :2] - scr[None, vis, :2], axis=-1) + 1e9 * np.eye(len(vis))
    b = vis[int(np.argmax(d.min(1)))]
    cdp.click(scr[b, 0], scr[b, 1])
    assert cdp.wait("wavejax.selected >= 0", timeout=10) is not None
    assert cdp.eval("wavejax.selected") == b
    info = cdp.wait(
        "wavejax.info().includes('speed') && !wavejax.info().includes('…') && wavejax.info()",
        timeout=30,
    )
    assert f"boat{b}" in info.replace(" ", "") and "state" in info and "submerged" in info
    assert "mass" in cdp.eval("document.getElementById('stats').textContent")

    # the page's Gerstner height is SPEC §3.3's (waves.height in float64; the tolerance is
    # float64 rounding through a few rounds of 8 layers: the two sum in different orders)
    import jax.numpy as jnp

    from wavejax import waves

    run = viz.load_run(traj_path)
    layers = waves.effective_layers(jax_tree_f64(run.profile))
    pts = np.asarray([[0.0, 0.0], [13.7, -42.1], [250.0, 80.5], [-1234.5, 987.6]])
    for t in (0.0, 1.3, 77.7):
        want = np.asarray(waves.height(layers, jnp.asarray(pts), t, run.sampling()))
        got = np.asarray([cdp.eval(f"wavejax.height({x}, {z}, {t})") for x, z in pts])
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-9)

    # ... and for a profile with a radial layer, curves, clamping and a drifting offset, in the
    # iterate mode (0 and 5 rounds) and the exact (Newton) mode
    prof = waves.make_profile(
        [
            {"wavelength": 40.0, "amplitude": 1.5, "steepness": 0.8, "direction": 35.0},
            {"wavelength": 17.0, "amplitude": 0.6, "steepness": 0.9, "direction": -70.0},
            {
                "wavelength": 9.0,
                "amplitude": 0.3,
                "steepness": 1.0,
                "mode": 1,
                "origin": [20.0, -15.0],
            },
            {"wavelength": 5.0, "amplitude": 0.2, "steepness": 0.5, "direction": 200.0},
        ],
        amplitude_multiplier=1.3,
        wavelength_curve=[[0, 1.0], [1, 0.6]],
        steepness_curve=[
            {"time": 0, "value": 1.2, "in": 0, "out": float("inf")},
            {"time": 0.5, "value": 0.7, "in": 0, "out": 0},
        ],
        position_offset=[3.0, -2.0],
        offset_velocity=[0.4, 0.25],
    )
    prof = prof.replace(enabled=jnp.asarray([True, True, True, False] + [False] * 4))
    pj = json.dumps(viewer._finite(viewer._profile_json(prof)))
    layers = waves.effective_layers(prof)
    pts = np.asarray([[0.0, 0.0], [20.0, -15.0], [21.5, -12.0], [-140.2, 77.3]])
    for cfg in (
        waves.SamplingConfig(height_iterations=0),
        waves.SamplingConfig(height_iterations=5),
        waves.SamplingConfig(height_mode=waves.HEIGHT_EXACT, exact_iterations=12),
    ):
        for t in (0.5, 31.0):
            want = np.asarray(waves.height(layers, jnp.asarray(pts), t, cfg))
            got = np.asarray(
                [
                    cdp.eval(
                        f"wavejax.heightFor({pj}, 1.3, {x}, {z}, {t}, {cfg.height_iterations}, "
                        f"{cfg.height_mode}, {cfg.exact_iterations})"
                    )
                    for x, z in pts
                ]
            )
            np.testing.assert_allclose(got, want, rtol=0, atol=1e-9, err_msg=str(cfg))

    cdp.eval("wavejax.setFrame(60)")
    cdp.wait(f"wavejax.renderCount > {cdp.eval('wavejax.renderCount') + 1}")
    shot = cdp.call("Page.captureScreenshot", format="png")
    png = tmp_path / "viewer.png"
    png.write_bytes(base64.b64decode(shot["data"]))
    out = os.environ.get("WAVEJAX_VIEWER_SCREENSHOT")
    if out:
        shutil.copy(png, out)
    from PIL import Image

    im = np.asarray(Image.open(png).convert("RGB"), float)
    assert im.shape[0] > 500 and im.shape[1] > 1000
    view = im[: im.shape[0] - 60, : im.shape[1] - 300]
    assert view.std(axis=(0, 1)).max() > 8.0  # a rendered scene, not a blank canvas

    time.sleep(0.3)
    cdp.eval("1")  # drain pending events
    assert cdp.eval("wavejax.errors") == []
    assert cdp.errors() == []


def jax_tree_f64(tree):
    """The profile's numbers as the page has them (float32, as the server loaded them), in
    float64: the page computes in doubles, so both sides then evaluate the same numbers."""
    import jax
    import jax.numpy as jnp

    def conv(x):
        a = np.asarray(x)
        if np.issubdtype(a.dtype, np.floating):
            return jnp.asarray(a.astype(np.float32).astype(np.float64))
        return jnp.asarray(a)

    return jax.tree_util.tree_map(conv, tree)

"""Plots (wavejax.viz) and videos (wavejax.render, ``wavejax render``) of a small trajectory.

The trajectory is synthetic (:func:`wavejax.viz.demo_trajectory`, the format ``wavejax run``
writes, with real Gerstner heights under the boats), so these tests do not pay for compiling a
fleet step.
"""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
from PIL import Image

from wavejax import cli, render, viz, waves
from wavejax.io import trajectory

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SIZE = (320, 160)  # one size for every video here: the sea sampler compiles once


@pytest.fixture(scope="module")
def traj(tmp_path_factory):
    arrays, config = viz.demo_trajectory(num_boats=6, steps=12)
    path = str(tmp_path_factory.mktemp("viz") / "demo.npz")
    trajectory.save_trajectory(path, arrays, config)
    return path


def _not_blank(path, min_std=5.0):
    im = np.asarray(Image.open(path).convert("RGB"), float)
    assert im.std(axis=(0, 1)).max() > min_std, path
    return im


def test_load_run_resolves_files(traj):
    run = viz.load_run(traj)
    assert run.num_boats == 6 and run.num_steps == 12 and run.dt == pytest.approx(0.02)
    assert run.profile_source.endswith(os.path.join("waves", "reference.yaml"))
    assert run.types == ["player"] + ["npc"] * 5
    assert run.drivers == ["input"] + ["npc"] * 5
    assert run.hull_size(1) == (2.0, 1.0, 4.0)
    assert run.player == 0 and run.notes == []


def test_missing_profile_falls_back_to_reference(traj, tmp_path):
    arrays, config = trajectory.load_trajectory(traj)
    config["sea"]["profile"] = "waves/no_such_profile.yaml"
    config["boat_types"]["npc"] = "boats/no_such_boat.yaml"
    with pytest.warns(UserWarning, match="not found"):
        run = viz.load_run(arrays, config=config)
    assert run.profile_source == "reference (fallback)"
    assert any("no_such_profile" in n for n in run.notes)
    assert run.hull_size(1) == viz.DEFAULT_HULL_SIZE
    np.testing.assert_array_equal(
        np.asarray(run.profile.amplitude), np.asarray(waves.reference_profile().amplitude)
    )
    # an override wins; calm needs no file
    config["boat_types"]["npc"] = "boats/npc.yaml"
    config["sea"]["profile"] = "calm"
    assert viz.load_run(arrays, config=config).profile_source == "calm"
    run = viz.load_run(
        arrays,
        config=config,
        profile=os.path.join(ROOT, "configs", "unity", "ReferenceWaveProfile.asset"),
    )
    assert run.profile_source.endswith("ReferenceWaveProfile.asset")


def test_boat_layout_follows_the_loader():
    cfg = {
        "boats": [
            {"type": "player", "inputs": {}},
            {"type": "npc", "count": 400, "route": "a"},
            {"type": "big", "count": 300},
            {"type": "npc", "count": 299},
        ]
    }
    types, drivers, notes = viz.boat_layout(cfg, 1000)
    assert notes == [] and types[0] == "player" and drivers[0] == "input"
    assert types.count("npc") == 699 and types.count("big") == 300
    types, drivers, _ = viz.boat_layout(cfg, 50)  # `--boats 50` rescales the count entries
    assert len(types) == 50 and types.count("big") == round(300 * 49 / 999)
    assert drivers[1] == "npc" and drivers[-1] == "none"
    types, _, notes = viz.boat_layout({"boats": [{"type": "a"}]}, 3)
    assert types == [None] * 3 and notes


def test_euler_angles():
    q = viz._quat_from_euler(np.asarray([0.3]), np.asarray([0.2]), np.asarray([-0.1]))
    pitch, roll, yaw = viz.euler(q)
    np.testing.assert_allclose([pitch[0], roll[0], yaw[0]], [0.2, -0.1, 0.3], atol=1e-12)
    # bow up: +Z tips toward +Y; starboard down: +X tips toward -Y
    f = viz._rotate(viz._quat_from_euler(0.0, 0.3, 0.0), (0.0, 0.0, 1.0))
    r = viz._rotate(viz._quat_from_euler(0.0, 0.0, 0.3), (1.0, 0.0, 0.0))
    assert f[1] > 0 and r[1] < 0


def test_plots(traj, tmp_path):
    paths = viz.plot_all(traj, str(tmp_path / "plots"))
    assert set(paths) == {"fleet_map", "boat_series", "npc_timeline", "sea_state"}
    for p in paths.values():
        im = _not_blank(p)
        assert im.shape[0] > 300 and im.shape[1] > 500
    fig = viz.plot_boat_series(traj, boats=[0, 3])
    assert len(fig.axes) == 6
    assert [ax.get_ylabel() for ax in fig.axes][:4] == [
        "heave (m)",
        "pitch (deg)",
        "roll (deg)",
        "speed (m/s)",
    ]
    np.testing.assert_allclose(
        fig.axes[0].lines[1].get_ydata(), trajectory.load_trajectory(traj)[0]["position"][:, 3, 1]
    )


def test_plots_without_optional_arrays(traj, tmp_path):
    arrays, config = trajectory.load_trajectory(traj)
    for k in ("amplitude", "tweener_phase", "npc_state", "force", "velocity"):
        arrays.pop(k, None)
    run = viz.load_run(arrays, config=config)
    for name, fn in (
        ("sea", viz.plot_sea_state),
        ("npc", viz.plot_npc_timeline),
        ("series", viz.plot_boat_series),
        ("map", viz.plot_fleet_map),
    ):
        fig = fn(run, out=str(tmp_path / f"{name}.png"))
        _not_blank(tmp_path / f"{name}.png")
        texts = " ".join(t.get_text() for ax in fig.axes for t in ax.texts)
        if name in ("sea", "npc"):
            assert "not recorded" in texts


def test_video_mp4_and_gif(traj, tmp_path):
    import imageio_ffmpeg

    out = render.render_video(traj, str(tmp_path / "run.mp4"), size=SIZE, progress=False)
    assert out["frames"] == 12 and out["fps"] == pytest.approx(50.0)
    frames, secs = imageio_ffmpeg.count_frames_and_secs(str(tmp_path / "run.mp4"))
    assert frames == 12 and secs == pytest.approx(12 / 50, abs=0.03)
    out = render.render_video(traj, str(tmp_path / "run.gif"), size=SIZE, stride=2, progress=False)
    assert out["frames"] == 6 and out["fps"] == pytest.approx(25.0)
    with Image.open(tmp_path / "run.gif") as im:
        assert im.n_frames == 6 and im.info["duration"] == 40 and im.size == SIZE
    with pytest.raises(ValueError, match="mp4 or .gif"):
        render.render_video(traj, str(tmp_path / "run.avi"), size=SIZE, progress=False)


def test_frame_panes(traj, tmp_path):
    r = render.Renderer(traj, size=SIZE)
    img = r.frame(5)
    assert img.size == SIZE
    img.save(tmp_path / "frame.png")
    a = _not_blank(tmp_path / "frame.png")
    top, chase = a[:, : SIZE[0] // 2], a[:, SIZE[0] // 2 :]
    assert top[..., 2].mean() > top[..., 0].mean()  # a blue sea on the map
    assert chase[:10, :, 2].mean() > 150  # sky above the horizon
    ht, hc, xz, _ = r.heights(5)
    # the chase patch is the sea of wavejax.waves (no wavelength filter there)
    layers = waves.effective_layers(
        r.run.profile.replace(amplitude_multiplier=np.float32(r.amp[5]))
    )
    want = np.asarray(waves.height(layers, xz[::9, ::9], np.float32(r.time[5]), r.run.sampling()))
    np.testing.assert_allclose(hc[::9, ::9], want, atol=2e-5)


def test_cli_render(traj, tmp_path, capsys):
    gif = str(tmp_path / "cli.gif")
    rc = cli.main(
        [
            "render",
            traj,
            "--out",
            gif,
            "--plots",
            str(tmp_path / "p"),
            "--size",
            str(SIZE[0]),
            str(SIZE[1]),
            "--stride",
            "3",
            "--no-progress",
        ]
    )
    assert rc == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["frames"] == 4 and os.path.exists(gif)
    assert sorted(os.listdir(tmp_path / "p")) == [
        "boat_series.png",
        "fleet_map.png",
        "npc_timeline.png",
        "sea_state.png",
    ]
    assert cli.main(["render", str(tmp_path / "missing.npz")]) == 2

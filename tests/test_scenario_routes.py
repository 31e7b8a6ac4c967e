"""SPEC §14's NPC route keys, ``route_waypoints`` and ``ping_pong``, in a scenario boat's
``overrides`` (§13: "any §14 key, for this boat only") and in a boat file: each gives those boats
a route of their own (``FleetParams.route``), read back per boat; bad values and conflicts are
refused naming the file and the key."""

import os

import numpy as np
import pytest
import yaml

from wavejax import drivers, fleet, waves
from wavejax.io import config as cfgio
from wavejax.io import scenario

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CONFIGS = os.path.join(ROOT, "configs")
LOOP = [[0.0, 0.0], [200.0, 0.0], [200.0, 200.0]]
OWN = [[10.0, 0.0], [10.0, 50.0]]


def _data(boats, types=None):
    return {
        "dt": 0.02,
        "steps": 10,
        "seed": 0,
        "sea": {"profile": os.path.join(CONFIGS, "waves", "reference.yaml")},
        "boat_types": types or {"npc": os.path.join(CONFIGS, "boats", "npc.yaml")},
        "routes": {"loop": {"waypoints": LOOP, "ping_pong": False}},
        "boats": boats,
    }


def _route_of(params, i):
    r = params.route
    n = int(np.asarray(r.count)[i])
    return np.asarray(r.waypoints)[i, :n].tolist(), bool(np.asarray(r.ping_pong)[i])


def test_overrides_give_a_boat_its_own_route(tmp_path):
    boats = [
        {
            "type": "npc",
            "position": [0, 0, 0],
            "overrides": {"route_waypoints": OWN, "ping_pong": True},
        },
        {"type": "npc", "position": [5, 0, 0], "route": "loop", "overrides": {"ping_pong": True}},
        {"type": "npc", "position": [9, 0, 0], "route": "loop"},
        {"type": "npc", "position": [9, 0, 9], "overrides": {"route_waypoints": OWN}},
    ]
    config, params, state, _ = scenario.load_data(_data(boats), str(tmp_path / "s.yaml"))
    assert _route_of(params, 0) == (OWN, True)
    assert _route_of(params, 1) == (LOOP, True)  # the loop, ping-ponged for this boat only
    assert _route_of(params, 2) == (LOOP, False)
    assert _route_of(params, 3) == (OWN, False)
    # A route makes the boat an NPC, starting in follow_path at waypoint 0.
    assert np.all(np.asarray(params.driver) == fleet.DRIVER_NPC)
    assert np.all(np.asarray(state.npc.state) == drivers.FOLLOW_PATH)


def test_a_boat_file_route_is_the_default_of_its_type(tmp_path):
    with open(os.path.join(CONFIGS, "boats", "npc.yaml")) as fh:
        npc = yaml.safe_load(fh)
    npc.update(route_waypoints=OWN, ping_pong=True)
    f = tmp_path / "patrol.yaml"
    f.write_text(yaml.safe_dump(npc))
    boats = [
        {"type": "patrol", "position": [0, 0, 0]},
        {"type": "patrol", "position": [3, 0, 0], "route": "loop"},
    ]
    _, params, _, _ = scenario.load_data(_data(boats, {"patrol": str(f)}), str(tmp_path / "s.yaml"))
    assert _route_of(params, 0) == (OWN, True)
    assert _route_of(params, 1) == (LOOP, False)  # the entry's named route wins


@pytest.mark.parametrize("case", ["both", "bad_points", "bad_flag"])
def test_bad_route_keys_are_refused(tmp_path, case):
    ov = {
        "both": {"route_waypoints": OWN},
        "bad_points": {"route_waypoints": [[1.0]]},
        "bad_flag": {"route_waypoints": OWN, "ping_pong": "yes"},
    }[case]
    boat = {"type": "npc", "position": [0, 0, 0], "overrides": ov}
    if case == "both":
        boat["route"] = "loop"
    path = str(tmp_path / "s.yaml")
    with pytest.raises(cfgio.ConfigError) as ei:
        scenario.load_data(_data([boat]), path)
    key = {"both": "route_waypoints", "bad_points": "route_waypoints", "bad_flag": "ping_pong"}
    line = next(ln for ln in str(ei.value).splitlines() if f"boats[0].overrides.{key[case]}" in ln)
    assert line.strip().startswith(path), line
    rule = {"both": "not both", "bad_points": "list of [x, z]", "bad_flag": "true or false"}
    assert rule[case] in line, line


def test_dt_under_sea_or_at_the_top(tmp_path):
    """SPEC §13: the "sea and sampling" keys (dt among them) go under sea:; the example has dt at
    the top. Either is read; two that differ are refused."""
    path = str(tmp_path / "s.yaml")
    boats = [{"type": "npc", "position": [0, 0, 0]}]
    d = _data(boats)
    del d["dt"]
    d["sea"]["dt"] = 0.01
    config, _, _, info = scenario.load_data(d, path)
    assert config.dt == 0.01 and info["dt"] == 0.01
    # The other sampling keys' defaults are SamplingConfig's (docs/waves.md: 4 rounds, 6 Newton
    # steps in the exact mode; the loader used to default to 12).
    assert config.sampling == waves.SamplingConfig()
    assert (config.sampling.height_iterations, config.sampling.exact_iterations) == (4, 6)
    d["dt"] = 0.01
    assert scenario.load_data(d, path)[0].dt == 0.01
    d["dt"] = 0.02
    with pytest.raises(cfgio.ConfigError) as ei:
        scenario.load_data(d, path)
    assert "sea.dt: differs from the top-level dt" in str(ei.value)
    d = _data(boats)
    del d["dt"]
    d["sea"]["dt"] = -1.0
    with pytest.raises(cfgio.ConfigError) as ei:
        scenario.load_data(d, path)
    assert "sea.dt" in str(ei.value) and "> 0" in str(ei.value)


def test_overrides_replace_the_probe_layout(tmp_path):
    """A boat's ``overrides: {probes: ...}`` replaces its file's ``probe_preset`` (npc.yaml has
    square8) instead of being refused as "both"; the weights are normalised (SPEC §4)."""
    probes = [
        {"position": [0.0, 0.0, 1.0], "weight": 1.0},
        {"position": [0.5, 0.0, -1.0], "weight": 3.0},
    ]
    boats = [
        {"type": "npc", "position": [0, 0, 0], "overrides": {"probes": probes}},
        {"type": "npc", "position": [9, 0, 0]},
    ]
    _, params, _, _ = scenario.load_data(_data(boats), str(tmp_path / "s.yaml"))
    w = np.asarray(params.stats.hull.probe_weight)
    pos = np.asarray(params.stats.hull.probe_position)
    np.testing.assert_allclose(w[0][:2], [0.25, 0.75], rtol=1e-6)
    assert np.all(w[0][2:] == 0.0)
    np.testing.assert_allclose(pos[0][:2], [[0.0, 0.0, 1.0], [0.5, 0.0, -1.0]], atol=1e-6)
    assert np.sum(w[1] > 0) == 8  # the other boat keeps square8


def test_ring_buffer_holds_the_fleets_longest_smoothing(tmp_path):
    """The wave-push ring buffer (the largest part of a boat's state) is sized by the fleet's
    largest ``wave_push_smoothing_frames``: npc.yaml smooths over 4 frames, the override 7."""
    with open(os.path.join(CONFIGS, "boats", "npc.yaml")) as fh:
        assert yaml.safe_load(fh)["wave_push_smoothing_frames"] == 4
    boats = [
        {"type": "npc", "position": [0, 0, 0]},
        {"type": "npc", "position": [9, 0, 0], "overrides": {"wave_push_smoothing_frames": 7}},
    ]
    _, params, state, _ = scenario.load_data(_data(boats), str(tmp_path / "s.yaml"))
    assert np.asarray(params.stats.forces.wave_push_smoothing_frames).tolist() == [4, 7]
    assert state.forces.push_buffer_force.shape == (2, 7, 3)
    assert state.forces.push_buffer_torque.shape == (2, 7, 3)

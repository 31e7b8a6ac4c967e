"""Unity interop (wavejax.unity): ScriptableObject .asset files for BoatStats and WaveProfile."""

from __future__ import annotations

import math
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from wavejax import boats, unity, waves
from wavejax.io.config import ConfigError, read_yaml

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
BOAT_ASSET = os.path.join(ROOT, "configs", "unity", "NPCBoatStats.asset")
PROFILE_ASSET = os.path.join(ROOT, "configs", "unity", "ReferenceWaveProfile.asset")


def assert_same_tree(a, b, rtol=1e-11):
    """Every leaf equal: ints and bools exactly, floats to ``rtol`` (the asset writes at most 12
    significant digits, so degrees stored in radians come back as 30, not 29.999999999999996)."""
    la, ta = jax.tree_util.tree_flatten(a)
    lb, tb = jax.tree_util.tree_flatten(b)
    assert ta == tb
    for x, y in zip(la, lb, strict=True):
        x, y = np.asarray(x), np.asarray(y)
        assert x.shape == y.shape
        if np.issubdtype(x.dtype, np.floating):
            np.testing.assert_allclose(x.astype(float), y.astype(float), rtol=rtol, atol=1e-12)
        else:
            np.testing.assert_array_equal(x, y)


def test_sample_boat_asset_loads():
    st = unity.load_boat_asset(BOAT_ASSET)
    d = boats.to_yaml_dict(st)
    assert d["mass"] == 1000 and d["buoyancy_force"] == pytest.approx(19.62)
    assert d["center_of_mass"] == pytest.approx([0.0, -0.1, 0.0])
    assert d["filters"] == ["capsizing_prevention", "vertical_range"]
    assert d["vertical_max_y"] == 8 and d["capsizing_max_angle"] == pytest.approx(70)
    assert d["wave_backside_mode"] == 1 and d["wave_push_clamp_direction"] is True
    assert d["wave_push_angle_enabled"] is True and len(d["wave_push_angle_bands"]) == 2
    assert d["navigation"] is True and d["chase_refresh_interval"] == 1
    assert d["lod_distances"] == [100, 250]
    w = [p["weight"] for p in d["probes"]]
    assert len(w) == 5 and sum(w) == pytest.approx(1.0) and w[-1] == pytest.approx(1 / 9)
    boost = d["acceleration_boost_curve"]
    assert math.isinf(boost[0]["out"]) and math.isinf(boost[1]["in"])  # a stepped key
    props = unity._props_to_file(st)
    assert props[0]["spin_speed"] == pytest.approx(1440)
    assert props[1]["max_angle"] == pytest.approx(35)


def test_sample_profile_asset_is_the_reference():
    prof = unity.load_profile_asset(PROFILE_ASSET)
    assert_same_tree(prof, waves.reference_profile(), rtol=0)
    data = unity.read_profile_asset(PROFILE_ASSET)
    assert [lay["name"] for lay in data["layers"]][:3] == [
        "Major Direction",
        "Interference Wave",
        "Ripples Wave #1",
    ]


@pytest.mark.parametrize("path", [BOAT_ASSET, PROFILE_ASSET])
def test_text_round_trip_is_byte_identical(path):
    text = open(path, encoding="utf-8").read()
    docs = unity.read_asset(path)
    assert docs[0].class_id == 114 and docs[0].file_id == "11400000"
    assert unity.dumps(docs) == text


@pytest.mark.parametrize("source", ["npc", "player", "asset", "all_filters"])
def test_boat_round_trip_keeps_every_value(source, tmp_path):
    if source == "asset":
        st = unity.load_boat_asset(BOAT_ASSET)
    elif source == "all_filters":
        data = dict(read_yaml(os.path.join(ROOT, "configs", "boats", "npc.yaml")))
        data.update(
            filters=["vertical_range", "capsizing_prevention", "clamp_forces"],
            vertical_min_y=-3.5,
            vertical_max_y=12.0,
            vertical_spring=33.0,
            max_force=1.5e5,
            max_torque=2.5e4,
            force_scale=0.8,
            torque_scale=1.25,  # scale_forces is not in the list
            wave_push_angle_enabled=True,
            wave_push_angle_fallback_multiplier=0.7,
            wave_push_angle_bands=[{"dot_min": -1, "dot_max": 0, "multiplier": 0.4}],
            throttle_curve=[
                {"time": 0, "value": 0.1, "in": 0, "out": float("inf")},
                {"time": 0.4, "value": 0.9, "in": float("inf"), "out": 0},
                {"time": 1, "value": 1, "in": 0.2, "out": 0.2},
            ],
            apply_rotation=[True, False, True],
            damping_mode="exponential",
        )
        st = boats.stats_from_dict(data, __import__("wavejax").io.config.Faults("<test>"))
        assert st is not None
    else:
        st = boats.load_boat(os.path.join(ROOT, "configs", "boats", f"{source}.yaml"))
    path = tmp_path / "boat.asset"
    unity.save_boat_asset(path, st, name="RoundTrip")
    back = unity.load_boat_asset(path)
    assert_same_tree(back, st)
    # and the asset text is a fixed point
    again = tmp_path / "again.asset"
    unity.save_boat_asset(again, back, name="RoundTrip")
    assert again.read_text() == path.read_text()
    if source == "all_filters":
        text = path.read_text()
        assert "class: ScaleForces" in text  # kept, with enabled: 0, for its values
        assert boats.to_yaml_dict(back)["filters"] == [
            "vertical_range",
            "capsizing_prevention",
            "clamp_forces",
        ]


def test_profile_round_trip_keeps_every_value(tmp_path):
    prof = waves.make_profile(
        [
            {"wavelength": 40.0, "amplitude": 1.5, "steepness": 0.8, "direction": 35.0},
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
        steepness_clamping=False,
        position_offset=[3.0, -2.0],
        offset_velocity=[0.4, 0.25],
    )
    prof = prof.replace(enabled=jnp.asarray([True, True, False] + [False] * 5))
    path = tmp_path / "sea.asset"
    unity.save_profile_asset(path, prof)
    assert_same_tree(unity.load_profile_asset(path), prof)
    # the file form keeps layer names too
    data = read_yaml(os.path.join(ROOT, "configs", "waves", "reference.yaml"))
    unity.save_profile_asset(path, data, name="Reference")
    back = unity.read_profile_asset(path)
    assert [lay["name"] for lay in back["layers"]] == [lay["name"] for lay in data["layers"]]
    assert_same_tree(unity.load_profile_asset(path), waves.reference_profile(), rtol=0)


def test_convert_yaml_asset_yaml(tmp_path):
    src = os.path.join(ROOT, "configs", "boats", "npc.yaml")
    asset = unity.convert(src, str(tmp_path / "npc.asset"))
    yml = unity.convert(asset, str(tmp_path / "npc.yaml"))
    assert_same_tree(boats.load_boat(yml), boats.load_boat(src))
    prof = unity.convert(
        os.path.join(ROOT, "configs", "waves", "reference.yaml"), str(tmp_path / "ref.asset")
    )
    assert_same_tree(unity.load_profile_asset(prof), waves.reference_profile(), rtol=0)


def _edit(src: str, tmp_path, old: str, new: str) -> str:
    text = open(src, encoding="utf-8").read()
    assert old in text
    p = tmp_path / "bad.asset"
    p.write_text(text.replace(old, new, 1))
    return str(p)


@pytest.mark.parametrize(
    "old,new,expect",
    [
        ("  hullDepth: 1\n", "  hullDepth: -1\n", ["hullDepth (hull_depth)", "must be > 0"]),
        ("  mass: 1000\n", "  mass: heavy\n", ["mass", "must be a number"]),
        (
            "  buoyancyForce: 19.62\n",
            "  buoyancyForse: 19.62\n",
            ["buoyancyForse", "unknown field"],
        ),
        (
            "  scaleForcesWithMass: 1\n",
            "  scaleForcesWithMass: 2\n",
            ["scaleForcesWithMass (scale_forces_with_mass)", "0 or 1"],
        ),
        (
            "  centerOfMass: {x: 0, y: -0.1, z: 0}\n",
            "  centerOfMass: {x: 0, y: -0.1}\n",
            ["centerOfMass (center_of_mass)", "Vector3"],
        ),
        (
            "      weightedMode: 0\n      inWeight: 0.33333334\n",
            "      weightedMode: 3\n      inWeight: 0.5\n",
            ["throttleCurve (throttle_curve).m_Curve[0].weightedMode", "weighted"],
        ),
        ("    m_PreInfinity: 2\n", "    m_PreInfinity: 1\n", ["m_PreInfinity", "clamp"]),
        ("  wavePushMode: 2\n", "  wavePushMode: 7\n", ["wavePushMode (wave_push_mode)", "off"]),
        (
            "class: VerticalRangeFilter",
            "class: WobbleFilter",
            ["forceFilters[1].type.class", "WobbleFilter"],
        ),
        (
            "        maxAngle: 70\n",
            "        maxAngle: 700\n",
            ["CapsizingPreventionFilter.maxAngle (capsizing_max_angle)", "[0,180]"],
        ),
        (
            "  applyPosition: 7\n",
            "  applyPosition: 9\n",
            ["applyPosition (apply_position)", "AxisMask"],
        ),
    ],
)
def test_bad_boat_asset_names_the_field(tmp_path, old, new, expect):
    path = _edit(BOAT_ASSET, tmp_path, old, new)
    with pytest.raises(ConfigError) as exc:
        unity.load_boat_asset(path)
    msg = str(exc.value)
    assert path in msg
    for e in expect:
        assert e in msg, msg


def test_wavelength_zero_in_an_asset_is_a_disabled_layer(tmp_path):
    """SPEC §3.1: a layer with wavelength ≤ 0 counts as disabled; in an asset too."""
    path = _edit(PROFILE_ASSET, tmp_path, "    waveLength: 30\n", "    waveLength: 0\n")
    prof = unity.load_profile_asset(path)
    assert float(np.asarray(prof.wavelength)[1]) == 0.0
    amp = np.asarray(waves.effective_layers(prof).amplitude)
    assert amp[1] == 0.0 and amp[0] > 0 and amp[2] > 0


@pytest.mark.parametrize(
    "old,new,expect",
    [
        ("    amplitude: 0.25\n", "    amplitude: -0.25\n", ["layers[2].amplitude", ">= 0"]),
        ("  steepnessClamping: 1\n", "  steepnessClamping: yes\n", ["steepnessClamping", "0 or 1"]),
        ("    mode: 0\n", "    mode: 3\n", ["layers[0].mode", "directional or radial"]),
        (
            "  amplitudeMultiplier: 1\n",
            "  amplitudeMultiplyer: 1\n",
            ["amplitudeMultiplyer", "unknown field"],
        ),
    ],
)
def test_bad_profile_asset_names_the_field(tmp_path, old, new, expect):
    path = _edit(PROFILE_ASSET, tmp_path, old, new)
    with pytest.raises(ConfigError) as exc:
        unity.load_profile_asset(path)
    msg = str(exc.value)
    for e in expect:
        assert e in msg, msg


def test_not_an_asset(tmp_path):
    p = tmp_path / "x.asset"
    p.write_text("mass: 3\n")
    with pytest.raises(ConfigError, match="not a Unity asset"):
        unity.read_asset(p)
    with pytest.raises(ConfigError, match="file not found"):
        unity.read_asset(tmp_path / "missing.asset")


def test_stripped_documents_and_numbers_parse():
    text = (
        "%YAML 1.1\n%TAG !u! tag:unity3d.com,2011:\n--- !u!1 &100 stripped\nGameObject:\n"
        "  m_CorrespondingSourceObject: {fileID: 1, guid: 00000000000000000000000000000001,"
        " type: 3}\n--- !u!114 &11400000\nMonoBehaviour:\n  a: 1e-05\n  b: -Infinity\n"
        "  c: 7\n  d: NaN\n  e: [1, 2.5]\n  m_Name: 0012\n"
    )
    docs = unity.loads(text)
    assert docs[0].stripped and docs[0].class_id == 1
    assert docs[0].body["m_CorrespondingSourceObject"]["guid"] == "0" * 31 + "1"
    b = docs[1].body
    assert b["a"] == 1e-05 and b["b"] == -math.inf and b["c"] == 7 and math.isnan(b["d"])
    assert b["e"] == [1, 2.5] and b["m_Name"] == "0012"
    assert unity.dumps(docs) == text


def test_docs_table_lists_every_field():
    doc = open(os.path.join(ROOT, "docs", "unity.md"), encoding="utf-8").read()
    for k, u in unity.boat_fields().items():
        assert f"| `{u}` | `{k}` |" in doc, (k, u)
    for k, u in unity.PROFILE_FIELDS.items():
        assert f"| `{u}` | `{k}` |" in doc, (k, u)
    for cls, fields in unity.FILTER_CLASSES.values():
        for k, u in fields.items():
            assert f"`{cls}.{u}`" in doc and f"`{k}`" in doc

"""Wave profile files (SPEC §13, §3.1): the reference file loads to the reference profile, and
every bad-input rule is refused with an error naming the file, the key and the rule."""

import copy

import numpy as np
import pytest
import yaml

from wavejax import waves
from wavejax.io.config import ConfigError, load_profile

REFERENCE = "configs/waves/reference.yaml"


def _base() -> dict:
    with open(REFERENCE) as fh:
        return yaml.safe_load(fh)


def _write(tmp_path, data) -> str:
    p = tmp_path / "waves.yaml"
    p.write_text(yaml.safe_dump(data))
    return str(p)


def test_reference_file_loads_to_the_reference_layers():
    prof = load_profile(REFERENCE)
    ref = waves.reference_profile()
    for name in ("wavelength", "amplitude", "steepness", "direction"):
        np.testing.assert_allclose(
            np.asarray(getattr(prof, name)),
            np.asarray(getattr(ref, name)),
            rtol=0,
            atol=1e-6,
            err_msg=name,
        )


def _layer(data, i, **kv):
    d = copy.deepcopy(data)
    d["layers"][i].update(kv)
    return d


BAD = {
    "negative amplitude": (lambda d: _layer(d, 1, amplitude=-0.5), "layers[1].amplitude", ">= 0"),
    "negative steepness": (lambda d: _layer(d, 3, steepness=-0.1), "layers[3].steepness", ">= 0"),
    "nine layers": (
        lambda d: {**d, "layers": d["layers"] + [d["layers"][0]]},
        "layers",
        "at most 8 layers",
    ),
    "radial without origin": (
        lambda d: _layer(d, 0, mode="radial"),
        "layers[0].origin",
        "needs an origin",
    ),
    "unknown layer key": (
        lambda d: _layer(d, 0, wavelenght=60.0),
        "layers[0].wavelenght",
        "unknown key",
    ),
    "unknown top key": (
        lambda d: {**d, "amplitude_multiplyer": 1.0},
        "amplitude_multiplyer",
        "unknown key",
    ),
    "wrong type": (
        lambda d: _layer(d, 0, amplitude="big"),
        "layers[0].amplitude",
        "must be a finite number",
    ),
    "non-finite": (
        lambda d: _layer(d, 0, wavelength=float("nan")),
        "layers[0].wavelength",
        "must be a finite number",
    ),
    "infinite multiplier": (
        lambda d: {**d, "amplitude_multiplier": float("inf")},
        "amplitude_multiplier",
        "must be a finite number",
    ),
    "negative multiplier": (
        lambda d: {**d, "steepness_multiplier": -1.0},
        "steepness_multiplier",
        ">= 0",
    ),
    "bad mode": (lambda d: _layer(d, 0, mode="spiral"), "layers[0].mode", "directional or radial"),
    "bad offset": (
        lambda d: {**d, "position_offset": [1.0]},
        "position_offset",
        "list of 2 finite numbers",
    ),
    "bad clamping": (
        lambda d: {**d, "steepness_clamping": "yes"},
        "steepness_clamping",
        "true or false",
    ),
    "missing wavelength": (
        lambda d: {**d, "layers": [{"amplitude": 1.0}]},
        "layers[0].wavelength",
        "is required",
    ),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_wave_file_names_file_key_and_rule(tmp_path, case):
    make, key, rule = BAD[case]
    path = _write(tmp_path, make(_base()))
    with pytest.raises(ConfigError) as ei:
        load_profile(path)
    text = str(ei.value)
    line = next((ln.strip() for ln in text.splitlines() if f": {key}: " in ln), None)
    assert line is not None, f"no line names {key!r}:\n{text}"
    assert line.startswith(path), line
    assert rule in line, line


def test_all_faults_reported_together(tmp_path):
    d = _layer(_layer(_base(), 0, steepness=-1.0), 1, amplitude=-1.0)
    with pytest.raises(ConfigError) as ei:
        load_profile(_write(tmp_path, d))
    keys = {k for _, k, _ in ei.value.faults}
    assert {"layers[0].steepness", "layers[1].amplitude"} <= keys


def test_wavelength_zero_or_negative_loads_as_a_disabled_layer(tmp_path):
    """SPEC §3.1: a layer with wavelength ≤ 0 counts as disabled. The file loads, those layers
    get A = 0 with finite k and ω, and the surface equals the reference file's with the same
    layers set ``enabled: false`` (at points and a time away from zero)."""
    d = _layer(_layer(_base(), 0, wavelength=0.0), 2, wavelength=-3.0)
    prof = load_profile(_write(tmp_path, d))
    lay = waves.effective_layers(prof)
    a = np.asarray(lay.amplitude)
    assert a[0] == 0.0 and a[2] == 0.0 and np.all(a[[1, 3, 4, 5, 6, 7]] > 0)
    assert np.all(np.isfinite(np.asarray(lay.k))) and np.all(np.isfinite(np.asarray(lay.omega)))
    # The same file with enabled: false on those layers (their wavelengths left as they were).
    off = _base()
    for i in (0, 2):
        off["layers"][i]["enabled"] = False
    ref = load_profile(_write(tmp_path, off))
    xz = np.array([[3.0, -7.0], [40.0, 12.5], [-150.0, 80.0]])
    h = np.asarray(waves.height(lay, xz, 12.3))
    h_ref = np.asarray(waves.height(waves.effective_layers(ref), xz, 12.3))
    np.testing.assert_allclose(h, h_ref, rtol=0, atol=1e-6)
    assert np.max(np.abs(h)) > 0.05  # the other layers still make waves


def test_a_good_radial_layer_loads(tmp_path):
    d = _layer(_base(), 0, mode="radial", origin=[10.0, -5.0])
    prof = load_profile(_write(tmp_path, d))
    assert int(np.asarray(prof.mode)[0]) == waves.RADIAL
    np.testing.assert_allclose(np.asarray(prof.origin)[0], [10.0, -5.0])
    assert (np.asarray(prof.mode)[1:] == waves.DIRECTIONAL).all()

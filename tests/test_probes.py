"""Probe presets, weights, padding and the submerged ratio (SPEC §4)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from wavejax import probes


def test_presets_match_spec_layouts():
    hx, hz, y0 = 1.5, 3.0, -0.25
    pos, w = probes.preset("cross", (hx, hz), y0)
    np.testing.assert_array_equal(pos, [[0, y0, hz], [0, y0, -hz], [-hx, y0, 0], [hx, y0, 0]])
    pos, w = probes.preset("square", (hx, hz), y0)
    np.testing.assert_array_equal(pos, [[-hx, y0, -hz], [hx, y0, -hz], [-hx, y0, hz], [hx, y0, hz]])
    pos, w = probes.preset("triangle", (hx, hz), y0)
    np.testing.assert_array_equal(pos, [[0, y0, hz], [-hx, y0, -hz], [hx, y0, -hz]])
    pos8, w8 = probes.preset("square8", (hx, hz), y0)
    assert pos8.shape == (8, 3)
    corners = {tuple(p) for p in probes.preset("square", (hx, hz), y0)[0]}
    mids = {tuple(p) for p in probes.preset("cross", (hx, hz), y0)[0]}
    assert {tuple(p) for p in pos8} == corners | mids


@pytest.mark.parametrize("name,n", [("cross", 4), ("square", 4), ("triangle", 3), ("square8", 8)])
def test_preset_weights_normalised_and_symmetric(name, n):
    pos, w = probes.preset(name, (1.0, 2.0), 0.0)
    assert pos.shape == (n, 3) and w.shape == (n,)
    np.testing.assert_allclose(w, 1.0 / n)
    np.testing.assert_allclose(w.sum(), 1.0)
    if name != "triangle":  # symmetric layouts: the weighted centroid is the hull centre
        np.testing.assert_allclose(w @ pos, 0.0, atol=1e-15)


def test_unknown_preset_and_bad_size():
    with pytest.raises(ValueError, match="unknown probe preset"):
        probes.preset("hexagon", (1, 1))
    with pytest.raises(ValueError):
        probes.preset("cross", (1, 2, 3))
    with pytest.raises(ValueError):
        probes.preset("cross", (-1, 2))


def test_normalize_weights():
    np.testing.assert_allclose(probes.normalize_weights([1, 3]), [0.25, 0.75])
    np.testing.assert_allclose(probes.normalize_weights(np.array([2.0, 0.0, 2.0])), [0.5, 0, 0.5])
    for bad in ([0, 0], [1, -1], [np.nan, 1]):
        with pytest.raises(ValueError):
            probes.normalize_weights(bad)
    # traced arrays: divides only
    out = jax.jit(probes.normalize_weights)(jnp.asarray([1.0, 1.0, 2.0]))
    np.testing.assert_allclose(out, [0.25, 0.25, 0.5])


def test_pad():
    pos, w = probes.preset("triangle", (1.0, 2.0), 0.0)
    pp, pw = probes.pad(pos, w, 8)
    assert pp.shape == (8, 3) and pw.shape == (8,)
    np.testing.assert_array_equal(pp[:3], pos)
    np.testing.assert_array_equal(pp[3:], 0.0)
    np.testing.assert_array_equal(pw[3:], 0.0)
    np.testing.assert_allclose(pw.sum(), 1.0)
    with pytest.raises(ValueError, match="capacity"):
        probes.pad(pos, w, 2)
    with pytest.raises(ValueError):
        probes.pad(pos, w[:2], 8)


def test_submerged_ratio():
    w = np.array([0.1, 0.2, 0.3, 0.4, 0.0])
    sub = np.array([True, False, True, False, True])  # a padding probe never adds weight
    np.testing.assert_allclose(probes.submerged_ratio(w, sub), 0.4)
    out = jax.jit(probes.submerged_ratio)(jnp.asarray(w), jnp.asarray(sub))
    np.testing.assert_allclose(out, 0.4, rtol=1e-6)
    # fleet axis
    out = probes.submerged_ratio(np.stack([w, w]), np.stack([sub, ~sub]))
    np.testing.assert_allclose(out, [0.4, 0.6])


def test_hull_params_default_probes_are_the_files_default():
    """HullParams() carries the layout a boat file without probe keys gets (square8 over half
    the default hull), so the Python default and the file default are one boat."""
    from wavejax import boats
    from wavejax.hull import HullParams

    h = HullParams()
    pos, w = probes.preset("square8", np.asarray(h.size)[[0, 2]] / 2.0)
    np.testing.assert_array_equal(np.asarray(h.probe_position), pos)
    np.testing.assert_array_equal(np.asarray(h.probe_weight), w)
    d = boats.default_boat().hull
    np.testing.assert_array_equal(np.asarray(d.probe_position), pos)
    np.testing.assert_array_equal(np.asarray(d.probe_weight), w)

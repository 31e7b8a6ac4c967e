"""The object-size filter in the boat (issue 2): ``ForceParams.min_wavelength`` leaves the wave
layers shorter than it out of every water sample of that boat — the same forces as on a sea whose
short layers are switched off after the steepness clamp — and a fleet switches it on only where a
boat uses it."""

import jax
import jax.numpy as jnp
import numpy as np

from wavejax import boats, body, forces, struct, waves


def _one_boat(fp, layers, features=None):
    st = struct.to_arrays(boats.default_boat())
    b = body.body_at_rest(jnp.asarray([3.0, -0.4, -7.0]), yaw=0.3)
    b = b.replace(
        velocity=jnp.asarray([1.5, -0.2, 2.0]), angular_velocity=jnp.asarray([0.05, 0.2, -0.1])
    )
    return forces.compute_forces(
        st.hull,
        fp,
        st.filters,
        b,
        layers,
        jnp.asarray(4.2),
        forces.init_force_state(),
        body.Pending.zeros(),
        0.02,
        features=features,
    )


def test_boat_min_wavelength_equals_a_sea_without_the_short_layers(x64):
    lay = waves.effective_layers(waves.reference_profile())
    fp = struct.to_arrays(boats.default_boat().forces).replace(
        wave_push_mode=jnp.asarray(forces.PER_PROBE), drag_reference=jnp.asarray(forces.DRAG_WATER)
    )
    short = np.asarray(lay.wavelength) < 10.0
    assert short.sum() == 4  # the reference sea's ripples (8 m, 6 m) and their reserve slots
    no_short = lay.replace(
        amplitude=jnp.where(short, 0.0, lay.amplitude), qa=jnp.where(short, 0.0, lay.qa)
    )
    filtered, _ = _one_boat(fp.replace(min_wavelength=jnp.asarray(10.0)), lay)
    want, _ = _one_boat(fp, no_short)
    full, _ = _one_boat(fp, lay)
    for a, b in zip(
        jax.tree_util.tree_leaves(filtered), jax.tree_util.tree_leaves(want), strict=True
    ):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-12, atol=1e-12)
    # ... and the ripples did matter to this boat: the filter changed its forces.
    assert not np.allclose(np.asarray(full.force), np.asarray(filtered.force), rtol=1e-6)


def test_features_switch_the_filter_on_only_where_used():
    fp = struct.to_arrays(boats.default_boat().forces)
    assert not forces.features_for(fp).min_wavelength
    many = jax.tree_util.tree_map(lambda x: jnp.stack([x, x]), fp)
    many = many.replace(min_wavelength=jnp.asarray([0.0, 12.0]))
    assert forces.features_for(many).min_wavelength

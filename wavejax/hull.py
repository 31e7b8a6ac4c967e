"""Hull parameters: mass, inertia, size, probes, buoyancy (part of BoatStats, SPEC §4, §14 "hull").

Shapes are for one boat; a fleet adds a leading ``N`` axis. ``P`` probes are padded to a static
count with weight-0 probes that never count as submerged.
"""

from __future__ import annotations

import jax.numpy as jnp

from wavejax import struct
from wavejax.struct import param

Array = jnp.ndarray


@struct.dataclass
class HullParams:
    """The hull of a boat.

    ``mass`` (kg), ``size`` ``[3]`` (m, full extents of the hull box, x width, y height, z length),
    ``inertia`` ``[3]`` (m², principal moments per kg of mass in body axes), ``center_of_mass``
    ``[3]`` (m, body frame), ``hull_depth`` (m), ``draft`` (m), ``gravity_multiplier``,
    ``scale_forces_with_mass`` (bool: force parameters of × M terms are per kg),
    ``buoyancy_force`` (N, or N/kg when scaled), ``probe_position`` ``[P, 3]`` (m, body frame),
    ``probe_weight`` ``[P]`` (normalised to sum 1; 0 for padding).
    """

    mass: Array = param(1000.0, unit="kg", rule=">0")
    size: Array = param((2.0, 1.0, 4.0), kind="vec3", unit="m", rule=">0")
    inertia: Array = param((1.4167, 1.6667, 0.4167), kind="vec3", unit="m2", rule=">0")
    center_of_mass: Array = param((0.0, 0.0, 0.0), kind="vec3", unit="m")
    hull_depth: Array = param(1.0, unit="m", rule=">0")
    draft: Array = param(0.0, unit="m")
    gravity_multiplier: Array = param(1.0, rule=">=0")
    scale_forces_with_mass: Array = param(True, kind="bool")
    buoyancy_force: Array = param(19.62, unit="N", rule=">=0")
    # The default layout is the files' (SPEC §4 ``square8`` over half the default hull, at y 0,
    # as wavejax.probes.preset("square8", (1, 2)) gives), so that HullParams() and a boat file
    # without probe keys are the same boat.
    probe_position: Array = struct.field(
        default=(
            (-1.0, 0.0, -2.0),
            (1.0, 0.0, -2.0),
            (-1.0, 0.0, 2.0),
            (1.0, 0.0, 2.0),
            (0.0, 0.0, 2.0),
            (0.0, 0.0, -2.0),
            (-1.0, 0.0, 0.0),
            (1.0, 0.0, 0.0),
        )
    )
    probe_weight: Array = struct.field(default=(0.125,) * 8)

    @property
    def num_probes(self) -> int:
        return self.probe_weight.shape[-1]


def box_inertia_per_kg(size) -> tuple[float, float, float]:
    """Principal moments per kg of a solid box with full extents ``size`` (x, y, z)."""
    x, y, z = (float(s) for s in size)
    return ((y * y + z * z) / 12.0, (x * x + z * z) / 12.0, (x * x + y * y) / 12.0)

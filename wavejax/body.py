"""The rigid-body state, pending external forces and the ForceResult shared by every stage.

Shapes are for one boat; a fleet adds a leading ``N`` axis to every leaf.
"""

from __future__ import annotations

import jax.numpy as jnp

from wavejax import math as wm
from wavejax import struct

Array = jnp.ndarray


@struct.dataclass
class BodyState:
    """``position [3]`` (m, the transform origin), ``rotation [4]`` (w, x, y, z),
    ``velocity [3]`` (m/s, of the centre of mass), ``angular_velocity [3]`` (rad/s, world axes)."""

    position: Array
    rotation: Array
    velocity: Array
    angular_velocity: Array

    def com(self, center_of_mass: Array) -> Array:
        """World centre of mass ``position + rotate(q, center_of_mass)``."""
        return self.position + wm.rotate(self.rotation, center_of_mass)


def body_at_rest(position, yaw: float = 0.0, dtype=None) -> BodyState:
    dtype = dtype or jnp.zeros(()).dtype
    p = jnp.asarray(position, dtype)
    z = jnp.zeros(p.shape, dtype)
    return BodyState(
        position=p,
        rotation=wm.quat_from_yaw(jnp.asarray(yaw, dtype)),
        velocity=z,
        angular_velocity=z,
    )


@struct.dataclass
class Pending:
    """External force (N) and torque (N·m, about the centre of mass) submitted this step
    (AddForce / AddTorque / AddForceAtPosition); drained into the ForceResult."""

    force: Array
    torque: Array

    @staticmethod
    def zeros(shape: tuple[int, ...] = (), dtype=None) -> Pending:
        dtype = dtype or jnp.zeros(()).dtype
        z = jnp.zeros(shape + (3,), dtype)
        return Pending(force=z, torque=z)

    def add_force(self, f: Array) -> Pending:
        return self.replace(force=self.force + f)

    def add_torque(self, tau: Array) -> Pending:
        return self.replace(torque=self.torque + tau)

    def add_force_at_position(self, f: Array, point: Array, com: Array) -> Pending:
        return self.replace(force=self.force + f, torque=self.torque + jnp.cross(point - com, f))


@struct.dataclass
class ForceResult:
    """What WaterForces produces for one boat in one step (SPEC §5).

    ``force [3]`` (N), ``torque [3]`` (N·m about the centre of mass), ``submerged_ratio`` (0..1),
    ``velocity [3]`` and ``angular_velocity [3]`` (of the body state the forces were computed for:
    the "LastVelocity" read next step), ``wave_push_force [3]`` (N, the damped push),
    ``probe_depth [P]`` (m, clamped to [0, hull_depth]), ``probe_submerged [P]`` (bool).
    """

    force: Array
    torque: Array
    submerged_ratio: Array
    velocity: Array
    angular_velocity: Array
    wave_push_force: Array
    probe_depth: Array
    probe_submerged: Array

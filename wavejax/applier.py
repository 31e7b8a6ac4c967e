"""The manual applier: commands, semi-implicit Euler integration and render interpolation (SPEC §7).

This is the integrator of the document's ``ApplyWaterForcesManualBase`` (the kinematic-rigidbody
and transform appliers): the force and torque of a step's ForceResult are integrated about the
centre of mass by hand. Everything here is for ONE boat (shapes without the fleet axis); the fleet
step ``vmap``s it over boats. Collisions (overlap depenetration) are in :mod:`wavejax.collisions`.

Order inside the applier stage of a step::

    body = apply_commands(hull, body, cmd)          # teleport, then impulse
    body = integrate(hull, ap, body, force, torque, dt)
    (fleet-wide) body, stats = collisions.resolve(...)

and, for rendering between two fixed steps, ``interpolate(previous, current, alpha)``.

Units: m, s, kg, N, N·m, rad. Quaternions ``(w, x, y, z)``; angular velocity in world axes.
"""

from __future__ import annotations

import jax.numpy as jnp

from wavejax import math as wm
from wavejax import struct
from wavejax.body import BodyState
from wavejax.hull import HullParams
from wavejax.struct import param

Array = jnp.ndarray

__all__ = [
    "UNITY_STYLE",
    "EXPONENTIAL",
    "ApplierParams",
    "Commands",
    "apply_commands",
    "damping_factor",
    "integrate",
    "interpolate",
    "angular_momentum",
]

# damping_mode codes (SPEC §7).
UNITY_STYLE, EXPONENTIAL = 0, 1


@struct.dataclass
class ApplierParams:
    """Per-boat applier settings (SPEC §14 "applier"); a fleet adds a leading ``N`` axis.

    ``damping_mode`` (int32 enum: ``unity_style=0``: ``v *= max(0, 1 − d dt)``;
    ``exponential=1``: ``v *= exp(−d dt)``), ``damping_epsilon`` (1/s: the tiny velocity decay
    ``d`` that absorbs drift, applied to the linear and the angular velocity alike),
    ``apply_position [3]`` and ``apply_rotation [3]`` (bool world-axis masks: ``False`` zeroes
    that component of the velocity, resp. the angular velocity, after each integration step).
    """

    damping_mode: Array = param(
        UNITY_STYLE,
        kind="enum",
        enum=("unity_style", "exponential"),
        doc="velocity decay law of damping_epsilon",
    )
    damping_epsilon: Array = param(
        0.001, unit="1/s", rule=">=0", doc="tiny velocity decay absorbing floating-point drift"
    )
    apply_position: Array = param(
        (True, True, True), kind="mask3", doc="world axes whose linear velocity is integrated"
    )
    apply_rotation: Array = param(
        (True, True, True), kind="mask3", doc="world axes whose angular velocity is integrated"
    )


@struct.dataclass
class Commands:
    """Commands for one boat, applied at the start of the step (before integration).

    ``teleport`` (bool): move the origin to ``teleport_position [3]`` (m) with rotation
    ``teleport_rotation [4]`` (w, x, y, z; renormalised); with ``reset_momentum`` (bool) the
    velocity and angular velocity are zeroed too (only when teleporting). ``impulse [3]`` (m/s):
    an instantaneous change of the centre-of-mass velocity (``add_impulse``: a velocity change,
    not a momentum, and not masked by ``apply_position``), added after the teleport.
    """

    teleport: Array
    teleport_position: Array
    teleport_rotation: Array
    reset_momentum: Array
    impulse: Array

    @staticmethod
    def none(dtype=None) -> Commands:
        """No command: nothing happens."""
        dtype = dtype or jnp.zeros(()).dtype
        z = jnp.zeros((3,), dtype)
        return Commands(
            teleport=jnp.asarray(False),
            teleport_position=z,
            teleport_rotation=wm.quat_identity((), dtype),
            reset_momentum=jnp.asarray(False),
            impulse=z,
        )

    def with_teleport(self, position, rotation, reset_momentum=False) -> Commands:
        """``Teleport(pos, rot, resetMomentum)``: the same commands with a teleport set."""
        dt = self.teleport_position.dtype
        return self.replace(
            teleport=jnp.ones_like(self.teleport, dtype=bool),
            teleport_position=jnp.broadcast_to(
                jnp.asarray(position, dt), self.teleport_position.shape
            ),
            teleport_rotation=jnp.broadcast_to(
                jnp.asarray(rotation, dt), self.teleport_rotation.shape
            ),
            reset_momentum=jnp.broadcast_to(
                jnp.asarray(reset_momentum, bool), self.reset_momentum.shape
            ),
        )

    def with_impulse(self, delta_v) -> Commands:
        """``AddImpulse(Δv)``: the same commands with ``Δv`` (m/s) added to the impulse."""
        return self.replace(impulse=self.impulse + jnp.asarray(delta_v, self.impulse.dtype))


def apply_commands(hull: HullParams, body: BodyState, cmd: Commands) -> BodyState:
    """Apply one step's commands to one boat: the teleport (with its optional momentum reset),
    then the impulse. ``hull`` is accepted for symmetry with :func:`integrate` (the commands act
    on the origin and the centre-of-mass velocity, so no hull number is needed)."""
    del hull
    tp = cmd.teleport
    position = jnp.where(tp, cmd.teleport_position, body.position)
    rotation = jnp.where(tp, wm.quat_normalize(cmd.teleport_rotation), body.rotation)
    reset = tp & cmd.reset_momentum
    velocity = jnp.where(reset, 0.0, body.velocity) + cmd.impulse
    angular_velocity = jnp.where(reset, 0.0, body.angular_velocity)
    return BodyState(
        position=position, rotation=rotation, velocity=velocity, angular_velocity=angular_velocity
    )


def damping_factor(ap: ApplierParams, dt: Array) -> Array:
    """The per-step velocity factor of ``damping_epsilon`` for the boat's ``damping_mode``."""
    d = ap.damping_epsilon
    unity = jnp.maximum(0.0, 1.0 - d * dt)
    expo = jnp.exp(-d * dt)
    return jnp.where(ap.damping_mode == EXPONENTIAL, expo, unity)


def _inv_world_inertia_apply(q: Array, moments: Array, tau: Array) -> Array:
    """``I_w⁻¹ τ`` with ``I_w = R diag(moments) Rᵀ``: ``R diag(1/moments) Rᵀ τ``."""
    return wm.rotate(q, wm.rotate_inv(q, tau) / moments)


def _world_inertia_apply(q: Array, moments: Array, w: Array) -> Array:
    """``I_w ω`` with ``I_w = R diag(moments) Rᵀ``."""
    return wm.rotate(q, wm.rotate_inv(q, w) * moments)


def integrate(
    hull: HullParams,
    ap: ApplierParams,
    body: BodyState,
    force: Array,
    torque: Array,
    dt: Array,
    *,
    conserve_angular_momentum: bool = False,
) -> BodyState:
    """One semi-implicit Euler step about the centre of mass (SPEC §7), for one boat.

    ``force [3]`` (N) and ``torque [3]`` (N·m about the centre of mass) are world vectors; ``dt``
    (s). With ``m = hull.mass`` and ``I_w = R diag(hull.inertia · m) Rᵀ`` (R the rotation before
    the update)::

        v += F / m · dt;   ω += I_w⁻¹ τ dt;   masked axes of v, ω zeroed
        com += v dt;   q ← normalise(exp(ω dt) ⊗ q);   position = com − rotate(q, center_of_mass)
        v, ω *= damping factor (unity_style: max(0, 1 − d dt); exponential: exp(−d dt))

    This is the document's integrator: it has no gyroscopic term, so a torque-free body keeps its
    world angular *velocity* (and its angular momentum only when it spins about a principal
    axis). ``conserve_angular_momentum=True`` (static; not the document's behaviour) adds the
    gyroscopic effect: the momentum ``L = I_w(q) ω`` after the torque is held while the body
    turns, the rotation uses the angular velocity at the half step (``I_w(q_half)⁻¹ L``, explicit
    midpoint) and the new angular velocity is ``I_w(q_new)⁻¹ L``. A torque-free body then keeps its
    angular momentum exactly (to rounding) at any spin axis, and its kinetic energy to
    second order in ``dt``.
    """
    dtype = body.velocity.dtype
    dt = jnp.asarray(dt, dtype)
    m = hull.mass
    moments = hull.inertia * m
    q0 = body.rotation
    com0 = body.position + wm.rotate(q0, hull.center_of_mass)

    v = body.velocity + force / m * dt
    w = body.angular_velocity + _inv_world_inertia_apply(q0, moments, torque) * dt
    v = jnp.where(ap.apply_position, v, 0.0)
    w = jnp.where(ap.apply_rotation, w, 0.0)

    com = com0 + v * dt
    if conserve_angular_momentum:
        # the momentum after the torque is held while the body turns; the rotation uses the
        # angular velocity at the half step (explicit midpoint) and the new angular velocity is
        # the held momentum seen through the new world inertia
        mom = _world_inertia_apply(q0, moments, w)
        q_half = wm.quat_normalize(wm.quat_mul(wm.quat_from_rotvec(w * (0.5 * dt)), q0))
        w_mid = jnp.where(ap.apply_rotation, _inv_world_inertia_apply(q_half, moments, mom), 0.0)
        q = wm.quat_normalize(wm.quat_mul(wm.quat_from_rotvec(w_mid * dt), q0))
        w = jnp.where(ap.apply_rotation, _inv_world_inertia_apply(q, moments, mom), 0.0)
    else:
        q = wm.quat_normalize(wm.quat_mul(wm.quat_from_rotvec(w * dt), q0))
    position = com - wm.rotate(q, hull.center_of_mass)

    k = damping_factor(ap, dt)
    return BodyState(position=position, rotation=q, velocity=v * k, angular_velocity=w * k)


def angular_momentum(hull: HullParams, body: BodyState) -> Array:
    """World angular momentum about the centre of mass ``I_w ω`` (kg·m²/s), ``[3]``."""
    return _world_inertia_apply(body.rotation, hull.inertia * hull.mass, body.angular_velocity)


def interpolate(previous: BodyState, current: BodyState, alpha: Array) -> BodyState:
    """Render pose between two fixed steps (ApplyWaterForcesToTransform's interpolation).

    ``alpha`` in [0, 1] is the fraction of the fixed step elapsed since ``current`` was computed
    (``alpha = 0`` gives ``previous``, ``1`` gives ``current``). Position and the velocities are
    lerped, the rotation is slerped along the shorter arc.
    """
    a = jnp.asarray(alpha, current.position.dtype)
    return BodyState(
        position=wm.lerp(previous.position, current.position, a),
        rotation=wm.slerp(previous.rotation, current.rotation, a),
        velocity=wm.lerp(previous.velocity, current.velocity, a),
        angular_velocity=wm.lerp(previous.angular_velocity, current.angular_velocity, a),
    )

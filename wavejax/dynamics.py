"""BoatDynamics: thrust, rudder, planing, banking and the anchor (SPEC §8).

One boat per call (shapes without the fleet axis); the fleet step ``vmap``s :func:`boat_dynamics`
once over boats. The kernel reads the previous step's :class:`wavejax.body.ForceResult` (the
document's one-step latency: ``LastVelocity``, ``LastAngularVelocity``, ``SubmergedRatio``) and
returns the forces it submits as a :class:`wavejax.body.Pending` (AddForce / AddTorque), which
WaterForces drains in the same step.

Order inside a step (SPEC §8): the anchor command, the throttle/turning smoothing, the direction
update, then the forces (thrust and anchor at the centre of mass, rudder, planing and banking as
torques about it).

``max_speed`` needs ``forward_drag`` and ``drag_mode``, which belong to the force parameters
(SPEC §14 "drag"); they are taken as plain arguments, or as any object with those two attributes
(a :class:`DragInfo`, or the force parameters themselves), so this module never imports forces.
"""

from __future__ import annotations

from typing import Any

import jax.numpy as jnp

from wavejax import curves, struct
from wavejax import math as wm
from wavejax.body import BodyState, ForceResult, Pending
from wavejax.hull import HullParams
from wavejax.struct import param

Array = jnp.ndarray

# Anchor command codes (SPEC §8).
ANCHOR_KEEP, ANCHOR_DROP, ANCHOR_RAISE = 0, 1, 2
# drag_mode codes (SPEC §5.5).
DRAG_LINEAR, DRAG_QUADRATIC = 0, 1

__all__ = [
    "ANCHOR_KEEP",
    "ANCHOR_DROP",
    "ANCHOR_RAISE",
    "DRAG_LINEAR",
    "DRAG_QUADRATIC",
    "DynamicsParams",
    "DynamicsInputs",
    "DynamicsState",
    "DragInfo",
    "init_dynamics_state",
    "neutral_inputs",
    "max_speed",
    "smooth_throttle",
    "anchor_command",
    "boat_dynamics",
]


@struct.dataclass
class DynamicsParams:
    """The BoatDynamics part of BoatStats (SPEC §14 "dynamics"). Scalars unless noted.

    Forces in N (thrust is never scaled by mass); the rudder, planing and banking torques are
    N·m per kg (always multiplied by mass); the anchor spring and damper are × M (per kg when the
    hull's ``scale_forces_with_mass`` is on, which is the default: the defaults are per kg).
    Rates in 1/s. Curves are evaluated at the normalised speed ``n = speed / max_speed`` except
    ``throttle_curve`` (at |throttle|).
    """

    thrust_force: Array = param(
        6000.0, unit="N", rule=">=0", doc="thrust at full throttle (before throttle_curve)"
    )
    reverse_thrust: Array = param(0.4, rule=">=0", doc="thrust multiplier when reversing")
    throttle_curve: curves.Curve = param(
        [[0.0, 0.0], [1.0, 1.0]], kind="curve", doc="thrust fraction over |throttle|"
    )
    acceleration_boost: Array = param(
        3000.0, unit="N", rule=">=0", doc="extra forward thrust at low speed"
    )
    acceleration_boost_curve: curves.Curve = param(
        [[0.0, 1.0], [0.5, 0.3], [1.0, 0.0]], kind="curve", doc="boost fraction over n"
    )
    rudder_torque: Array = param(2.0, unit="N*m/kg", rule=">=0", doc="yaw torque per kg")
    rudder_curve: curves.Curve = param(
        [[0.0, 0.3], [0.3, 1.0], [1.0, 1.0]], kind="curve", doc="rudder effectiveness over n"
    )
    throttle_turn_boost: Array = param(0.5, rule=">=0", doc="rudder × (1 + boost · |throttle|)")
    planing_torque: Array = param(0.3, unit="N*m/kg", rule=">=0", doc="bow-up torque per kg")
    planing_curve: curves.Curve = param(
        [[0.0, 0.0], [0.6, 1.0], [1.0, 0.6]], kind="curve", doc="planing fraction over n"
    )
    banking_torque: Array = param(0.5, unit="N*m/kg", rule=">=0", doc="roll torque per kg")
    banking_speed: Array = param(3.0, unit="1/s", rule=">=0", doc="bank smoothing rate")
    heading_speed: Array = param(
        4.0, unit="1/s", rule=">=0", doc="rate at which the thrust direction follows the heading"
    )
    throttle_ramp_up: Array = param(1.5, unit="1/s", rule=">=0")
    throttle_ramp_down: Array = param(3.0, unit="1/s", rule=">=0")
    turning_ramp: Array = param(4.0, unit="1/s", rule=">=0")
    anchor_spring: Array = param(2.0, unit="N/m", rule=">=0", doc="× M")
    anchor_slack: Array = param(3.0, unit="m", rule=">=0", doc="free radius around the anchor")
    anchor_damper: Array = param(1.5, unit="N*s/m", rule=">=0", doc="× M")


@struct.dataclass
class DynamicsInputs:
    """Per-step inputs (SPEC §8): ``throttle`` and ``turning`` in [−1, 1] (clipped),
    ``boost_thrust`` (N, ≥ 0), ``boost_torque_reduction`` in [0, 1] (clipped), ``anchor``
    (int32: keep 0, drop 1, raise 2)."""

    throttle: Array
    turning: Array
    boost_thrust: Array
    boost_torque_reduction: Array
    anchor: Array


@struct.dataclass
class DynamicsState:
    """``throttle``, ``turning``: the smoothed inputs; ``direction [3]``: the horizontal unit thrust
    direction that lags the heading; ``bank``: the smoothed bank (N·m per kg); ``anchored`` (bool);
    ``anchor_point [3]`` (m, the origin position when the anchor was dropped)."""

    throttle: Array
    turning: Array
    direction: Array
    bank: Array
    anchored: Array
    anchor_point: Array


@struct.dataclass
class DragInfo:
    """The two drag settings ``max_speed`` needs (SPEC §14 "drag"): ``forward_drag`` and
    ``drag_mode`` (int32: linear 0, quadratic 1). Any object with these attributes will do."""

    forward_drag: Array
    drag_mode: Array


def init_dynamics_state(body: BodyState) -> DynamicsState:
    """Rest state: zero throttle/turning/bank, direction = heading, anchor up at the origin."""
    dt = body.position.dtype
    z = jnp.zeros((), dt)
    return DynamicsState(
        throttle=z,
        turning=z,
        direction=wm.heading(body.rotation),
        bank=z,
        anchored=jnp.zeros((), jnp.bool_),
        anchor_point=body.position,
    )


def neutral_inputs(dtype=None) -> DynamicsInputs:
    """All-zero inputs with anchor ``keep``."""
    dtype = dtype or jnp.zeros(()).dtype
    z = jnp.zeros((), dtype)
    return DynamicsInputs(
        throttle=z,
        turning=z,
        boost_thrust=z,
        boost_torque_reduction=z,
        anchor=jnp.zeros((), jnp.int32),
    )


def _force_scale(hull: HullParams) -> Array:
    """The × M factor: mass when ``scale_forces_with_mass``, else 1."""
    return jnp.where(hull.scale_forces_with_mass, hull.mass, jnp.ones_like(hull.mass))


def max_speed(hull: HullParams, dp: DynamicsParams, forward_drag: Array, drag_mode: Array) -> Array:
    """The document's closed form (SPEC §8), m/s.

    ``T = throttle_curve(1) · thrust_force``, ``c = forward_drag · (mass if scale_forces_with_mass
    else 1)``; linear drag ``T / c``, quadratic ``sqrt(T / c)``. ``c = 0`` gives ``inf`` (then
    ``n = 0``); ``T ≤ 0`` gives 0.
    """
    thrust = curves.evaluate(dp.throttle_curve, 1.0) * dp.thrust_force
    c = forward_drag * _force_scale(hull)
    ratio = wm.safe_div(thrust, c, jnp.inf)
    ratio = jnp.maximum(ratio, 0.0)
    pos = ratio > 0
    root = jnp.where(pos, jnp.sqrt(jnp.where(pos, ratio, 1.0)), 0.0)
    return jnp.where(drag_mode == DRAG_QUADRATIC, root, ratio)


def smooth_throttle(
    current: Array, target: Array, up_rate: Array, down_rate: Array, dt: Array
) -> Array:
    """``move_towards`` with ``up_rate`` when |target| > |current| or the signs are strictly
    opposite, else ``down_rate`` (SPEC §8)."""
    ramp_up = (jnp.abs(target) > jnp.abs(current)) | (target * current < 0)
    rate = jnp.where(ramp_up, up_rate, down_rate)
    return wm.move_towards(current, target, rate * dt)


def anchor_command(anchored: Array, anchor_point: Array, cmd: Array, position: Array):
    """SPEC §8's anchor command: drop stores the current origin position, raise releases, keep
    keeps. ``anchored``, ``cmd`` ``[...]``; ``anchor_point``, ``position`` ``[..., 3]`` (m).
    Returns the new ``(anchored, anchor_point)``."""
    drop = cmd == ANCHOR_DROP
    return (
        jnp.where(drop, True, jnp.where(cmd == ANCHOR_RAISE, False, anchored)),
        jnp.where(drop[..., None], position, anchor_point),
    )


def boat_dynamics(
    hull: HullParams,
    drag: Any,
    dp: DynamicsParams,
    state: DynamicsState,
    inputs: DynamicsInputs,
    body: BodyState,
    last: ForceResult,
    dt: Array,
    pending: Pending | None = None,
) -> tuple[DynamicsState, Pending]:
    """One BoatDynamics fixed step for one boat (SPEC §8).

    ``drag``: anything with ``forward_drag`` and ``drag_mode`` (a :class:`DragInfo` or the force
    parameters). ``last``: the previous step's ForceResult (its ``velocity``,
    ``angular_velocity`` unused here, ``submerged_ratio``). ``pending``: sums to add to (default
    zero). Returns the new state and the pending force (N) and torque (N·m about the centre of
    mass) with the dynamics' contributions added.
    """
    fdt = body.position.dtype
    dt = jnp.asarray(dt, fdt)
    mass = hull.mass
    scale_m = _force_scale(hull)
    q = body.rotation

    # 1. Anchor command.
    anchored, anchor_point = anchor_command(
        state.anchored, state.anchor_point, inputs.anchor, body.position
    )

    # 2. Smoothing.
    th_target = jnp.clip(inputs.throttle, -1.0, 1.0)
    tu_target = jnp.clip(inputs.turning, -1.0, 1.0)
    th = smooth_throttle(state.throttle, th_target, dp.throttle_ramp_up, dp.throttle_ramp_down, dt)
    tu = wm.move_towards(state.turning, tu_target, dp.turning_ramp * dt)

    # 3. Direction: lags the heading.
    hd = wm.heading(q)
    blend = wm.exp_blend(dt, dp.heading_speed)
    direction = wm.safe_normalize(state.direction + (hd - state.direction) * blend, fallback=hd)

    # 4. Forces.
    tu_eff = jnp.where(th < 0, -tu, tu)  # reverse steering
    v_h = wm.flatten_y(last.velocity)
    speed = wm.safe_norm(v_h)
    vmax = max_speed(hull, dp, drag.forward_drag, drag.drag_mode)
    n = wm.safe_div(speed, vmax, 0.0)

    abs_th = jnp.abs(th)
    curved = jnp.sign(th) * curves.evaluate(dp.throttle_curve, abs_th) * dp.thrust_force
    curved = curved * jnp.where(th < 0, dp.reverse_thrust, 1.0)
    accel_boost = (
        curves.evaluate(dp.acceleration_boost_curve, n)
        * dp.acceleration_boost
        * jnp.maximum(th, 0.0)
    )
    boost_thrust = jnp.maximum(inputs.boost_thrust, 0.0)
    thrust_mag = (curved + accel_boost + boost_thrust) * last.submerged_ratio
    thrust = direction * thrust_mag

    btr = jnp.clip(inputs.boost_torque_reduction, 0.0, 1.0)
    rudder = (
        tu_eff
        * dp.rudder_torque
        * curves.evaluate(dp.rudder_curve, n)
        * (1.0 + dp.throttle_turn_boost * abs_th)
        * (1.0 - btr)
        * mass
    )
    rudder_tau = jnp.stack([jnp.zeros_like(rudder), rudder, jnp.zeros_like(rudder)])

    planing_tau = -(curves.evaluate(dp.planing_curve, n) * dp.planing_torque * mass) * wm.right(q)

    bank = state.bank + (tu_eff * n * dp.banking_torque - state.bank) * wm.exp_blend(
        dt, dp.banking_speed
    )
    banking_tau = -(bank * mass) * wm.forward(q)

    offset = wm.flatten_y(anchor_point - body.position)
    dist = wm.safe_norm(offset)
    beyond = anchored & (dist > dp.anchor_slack)
    spring = dp.anchor_spring * (dist - dp.anchor_slack) * wm.safe_normalize(offset)
    anchor_f = jnp.where(beyond, (spring - dp.anchor_damper * v_h) * scale_m, 0.0)

    new_state = DynamicsState(
        throttle=th,
        turning=tu,
        direction=direction,
        bank=bank,
        anchored=anchored,
        anchor_point=anchor_point,
    )
    if pending is None:
        pending = Pending.zeros(dtype=fdt)
    pending = pending.add_force(thrust + anchor_f)
    pending = pending.add_torque(rudder_tau + planing_tau + banking_tau)
    return new_state, pending

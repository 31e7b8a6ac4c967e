"""ForceFilters: post-processors run, in a configured order, on the summed ForceResult (SPEC §6).

A filter is a pure function ``(result, body, params) -> result`` for ONE boat (SPEC's form):
``result`` a :class:`wavejax.body.ForceResult`, ``body`` the :class:`~wavejax.body.BodyState` the
forces were computed for, ``params`` a :class:`FilterArgs` pytree with ``params.hull`` its
:class:`~wavejax.hull.HullParams` (mass, centre of mass, ``scale_forces_with_mass``) and
``params.filt`` its :class:`FilterParams`. It must return a ForceResult of the same shapes and
dtypes. The extended form ``(result, body, hull, filt) -> result`` (the two params passed apart)
is accepted too, and is what the built-ins use; :func:`register_filter` tells the forms apart by
the count of positional parameters without a default (3 or 4) and stores every filter in the
four-argument form.

Each boat has a fixed-capacity order ``filt.filter_order [F]`` of filter codes (``-1`` pads), so a
mixed fleet runs different filter lists in one program: every slot computes each registered
filter and selects the one its code names (``jnp.where``, no Python branching on traced values).

Built-ins (codes): ``capsizing_prevention=0``, ``clamp_forces=1``, ``scale_forces=2``,
``vertical_range=3``. Custom filters are registered by name with :func:`register_filter`
*before tracing*: the registry is read when ``apply_filters`` is traced, so a filter registered
after a function was jitted is not seen by that compiled function (jit it again).

"× M" (SPEC §5/§6): the capsizing and vertical-range terms (spring and damper together) are
multiplied by the mass when ``hull.scale_forces_with_mass`` is true.
"""

from __future__ import annotations

import functools
import inspect
from typing import Any, Callable, NamedTuple, Union

import jax
import jax.numpy as jnp
import numpy as np

from wavejax import math as wm
from wavejax import struct
from wavejax.body import BodyState, ForceResult
from wavejax.hull import HullParams
from wavejax.struct import param

Array = jnp.ndarray

__all__ = [
    "FilterParams",
    "FilterArgs",
    "FilterFn",
    "SpecFilterFn",
    "MAX_FILTERS",
    "CAPSIZING_PREVENTION",
    "CLAMP_FORCES",
    "SCALE_FORCES",
    "VERTICAL_RANGE",
    "NONE",
    "capsizing_prevention",
    "clamp_forces",
    "scale_forces",
    "vertical_range",
    "register_filter",
    "unregister_filter",
    "filter_code",
    "registered_filters",
    "filter_order",
    "filter_order_from_config",
    "apply_filters",
    "validate_filter_params",
]

MAX_FILTERS = 4
NONE = -1
CAPSIZING_PREVENTION, CLAMP_FORCES, SCALE_FORCES, VERTICAL_RANGE = 0, 1, 2, 3


@struct.dataclass
class FilterParams:
    """Per-boat filter settings (SPEC §14 "filters").

    ``filter_order [F]`` int32 filter codes in run order, ``-1`` padding (YAML key ``filters``: a
    list of names, see :func:`filter_order_from_config`). Angles in radians here (degrees in
    files). ``custom_params [C]``: free numbers for custom filters (not a config key; set in code).
    """

    filter_order: Array = struct.field(default=(NONE,) * MAX_FILTERS)
    capsizing_min_angle: Array = param(20.0, unit="deg", rule="[0,180]")
    capsizing_max_angle: Array = param(60.0, unit="deg", rule="[0,180]")
    capsizing_spring: Array = param(10.0, unit="N*m/rad", rule=">=0")
    capsizing_damper: Array = param(2.0, unit="N*m*s/rad", rule=">=0")
    max_force: Array = param(1.0e9, unit="N", rule=">=0")
    max_torque: Array = param(1.0e9, unit="N*m", rule=">=0")
    force_scale: Array = param(1.0)
    torque_scale: Array = param(1.0)
    vertical_min_y: Array = param(-50.0, unit="m")
    vertical_max_y: Array = param(50.0, unit="m")
    vertical_spring: Array = param(50.0, unit="N/m", rule=">=0")
    vertical_damping: Array = param(10.0, unit="N*s/m", rule=">=0")
    custom_params: Array = struct.field(default=(0.0, 0.0, 0.0, 0.0))


class FilterArgs(NamedTuple):
    """The ``params`` of SPEC's filter form ``fn(result, body, params)``: one boat's hull and
    filter params (a pytree, as a NamedTuple is; leaves traced like any other parameter)."""

    hull: HullParams
    filt: FilterParams


#: The four-argument (extended) form ``fn(result, body, hull, filt)``: the built-ins' form and
#: the one the registry stores.
FilterFn = Callable[[ForceResult, BodyState, HullParams, FilterParams], ForceResult]
#: SPEC §6's three-argument form ``fn(result, body, params)``, ``params`` a :class:`FilterArgs`.
SpecFilterFn = Callable[[ForceResult, BodyState, FilterArgs], ForceResult]


def _mass_scale(hull: HullParams) -> Array:
    return jnp.where(hull.scale_forces_with_mass, hull.mass, 1.0)


# ----------------------------------------------------------------------------- built-ins


def capsizing_prevention(
    result: ForceResult, body: BodyState, hull: HullParams, filt: FilterParams
) -> ForceResult:
    """Spring-damper against tilt: ``tilt = ∠(up(q), +Y)``, ``e = smoothstep(min, max, tilt)``,
    ``axis = normalise(up(q) × +Y)`` (``forward(q)`` when exactly upside down),
    ``τ += axis · (spring · tilt − damper · (ω · axis)) · e`` (× M)."""
    q = body.rotation
    u = wm.up(q)
    c = jnp.cross(u, jnp.asarray(wm.UP, u.dtype))
    # atan2(|up × Y|, up·Y): exact at both ends (acos loses ~sqrt(eps) there), finite gradients.
    tilt = wm.atan2(wm.safe_norm(c), u[..., 1])
    e = wm.smoothstep(filt.capsizing_min_angle, filt.capsizing_max_angle, tilt)
    axis = wm.safe_normalize(c)  # exactly upright: 0 (tilt 0, no axis, no torque)
    upside_down = (jnp.sum(c * c) == 0) & (u[..., 1] < 0)
    axis = jnp.where(upside_down, wm.forward(q), axis)
    w_ax = jnp.sum(body.angular_velocity * axis)
    tau = axis * (
        (filt.capsizing_spring * tilt - filt.capsizing_damper * w_ax) * e * _mass_scale(hull)
    )
    return result.replace(torque=result.torque + tau)


def _clamp_len(v: Array, max_len: Array) -> Array:
    n = wm.safe_norm(v)
    return v * jnp.where(n > max_len, wm.safe_div(max_len, n, 1.0), 1.0)


def clamp_forces(
    result: ForceResult, body: BodyState, hull: HullParams, filt: FilterParams
) -> ForceResult:
    """Scale the force down to ``max_force`` and the torque to ``max_torque`` if longer."""
    return result.replace(
        force=_clamp_len(result.force, filt.max_force),
        torque=_clamp_len(result.torque, filt.max_torque),
    )


def scale_forces(
    result: ForceResult, body: BodyState, hull: HullParams, filt: FilterParams
) -> ForceResult:
    """``force *= force_scale``, ``torque *= torque_scale``."""
    return result.replace(
        force=result.force * filt.force_scale, torque=result.torque * filt.torque_scale
    )


def vertical_range(
    result: ForceResult, body: BodyState, hull: HullParams, filt: FilterParams
) -> ForceResult:
    """With ``y`` the centre of mass height: above ``max_y`` ``F.y += −spring (y − max_y) −
    damping v.y``; below ``min_y`` ``F.y += spring (min_y − y) − damping v.y`` (× M)."""
    y = body.com(hull.center_of_mass)[..., 1]
    vy = body.velocity[..., 1]
    above = -filt.vertical_spring * (y - filt.vertical_max_y) - filt.vertical_damping * vy
    below = filt.vertical_spring * (filt.vertical_min_y - y) - filt.vertical_damping * vy
    dy = jnp.where(y > filt.vertical_max_y, above, jnp.where(y < filt.vertical_min_y, below, 0.0))
    dy = dy * _mass_scale(hull)
    f = result.force + jnp.stack([jnp.zeros_like(dy), dy, jnp.zeros_like(dy)], axis=-1)
    return result.replace(force=f)


# ----------------------------------------------------------------------------- registry

_BUILTINS: dict[str, tuple[int, FilterFn]] = {
    "capsizing_prevention": (CAPSIZING_PREVENTION, capsizing_prevention),
    "clamp_forces": (CLAMP_FORCES, clamp_forces),
    "scale_forces": (SCALE_FORCES, scale_forces),
    "vertical_range": (VERTICAL_RANGE, vertical_range),
}
_REGISTRY: dict[str, tuple[int, FilterFn]] = dict(_BUILTINS)


_FORM_RULE = (
    "a filter takes 3 positional parameters without a default, (result, body, params) with "
    "params a FilterArgs(hull, filt) (SPEC §6), or 4, (result, body, hull, filt)"
)


def _required_positional(name: str, fn: Callable) -> int:
    """How many positional parameters of ``fn`` have no default (refusing what cannot be
    called with positionals only)."""
    try:
        sig = inspect.signature(fn)
    except (TypeError, ValueError) as e:
        raise ValueError(
            f"filter {name!r}: cannot read the signature of {fn!r} ({e}); rule: {_FORM_RULE}"
        ) from None
    params = sig.parameters.values()
    kw_only = [p.name for p in params if p.kind is p.KEYWORD_ONLY and p.default is p.empty]
    if kw_only:
        raise ValueError(
            f"filter {name!r} has required keyword-only parameters {kw_only}, which the filter "
            f"pipeline never passes; rule: {_FORM_RULE}"
        )
    return sum(
        1
        for p in params
        if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD) and p.default is p.empty
    )


def _as_extended(name: str, fn: Callable) -> FilterFn:
    """``fn`` in the four-argument form the registry stores (SPEC's form wrapped)."""
    n = _required_positional(name, fn)
    if n == 4:
        return fn
    if n == 3:

        @functools.wraps(fn)
        def extended(result, body, hull, filt):
            return fn(result, body, FilterArgs(hull=hull, filt=filt))

        return extended
    raise ValueError(
        f"filter {name!r} has {n} positional parameters without a default; rule: {_FORM_RULE}"
    )


def register_filter(name: str, fn: Union[SpecFilterFn, FilterFn]) -> int:
    """Register a custom filter under ``name``; returns its code.

    ``fn`` is SPEC §6's form ``fn(result, body, params) -> result``, ``params`` a
    :class:`FilterArgs` (``params.hull``, ``params.filt``), or the extended form
    ``fn(result, body, hull, filt) -> result``. The form is read from ``fn``'s signature here,
    at registration: 3 positional parameters without a default → SPEC's form, 4 → the extended
    one (parameters with defaults are not counted and are left at them); any other count, a
    required keyword-only parameter, or an unreadable signature → ``ValueError`` naming the filter
    and this rule. The registry stores the four-argument form (SPEC's wrapped), so
    :func:`apply_filters` calls every filter alike.

    The code is stable for the process (the next free one, from 4). Registering a name again
    replaces its function and keeps its code. Built-in names cannot be replaced. Register before
    tracing anything that calls :func:`apply_filters`.
    """
    if not isinstance(name, str) or not name:
        raise ValueError("a filter name must be a non-empty string")
    if name in _BUILTINS:
        raise ValueError(f"{name!r} is a built-in filter and cannot be replaced")
    if not callable(fn):
        raise TypeError(f"filter {name!r} must be callable")
    fn4 = _as_extended(name, fn)
    if name in _REGISTRY:
        code = _REGISTRY[name][0]
    else:
        code = max(c for c, _ in _REGISTRY.values()) + 1
    _REGISTRY[name] = (code, fn4)
    return code


def unregister_filter(name: str) -> None:
    """Remove a custom filter (its code is not reused)."""
    if name in _BUILTINS:
        raise ValueError(f"{name!r} is a built-in filter")
    _REGISTRY.pop(name, None)


def filter_code(name: str) -> int:
    if name not in _REGISTRY:
        raise ValueError(f"unknown filter {name!r} (known: {', '.join(_REGISTRY)})")
    return _REGISTRY[name][0]


def registered_filters() -> dict[str, int]:
    """Name → code of every registered filter, built-ins first."""
    return {n: c for n, (c, _) in sorted(_REGISTRY.items(), key=lambda kv: kv[1][0])}


def filter_order(names, capacity: int = MAX_FILTERS) -> np.ndarray:
    """The ``filter_order [capacity]`` int32 array for a list of filter names (or codes)."""
    order, faults = filter_order_from_config(list(names), capacity)
    if faults:
        raise ValueError("; ".join(f"{k}: {r}" for k, r in faults))
    return order


def filter_order_from_config(raw: Any, capacity: int = MAX_FILTERS):
    """Read the YAML ``filters`` key (a list of names or codes).

    Returns ``(order [capacity] int32 or None, faults)`` with ``faults`` a list of
    ``(key, rule)`` for the loader to report with the file name.
    """
    faults: list[tuple[str, str]] = []
    if raw is None:
        raw = []
    if not isinstance(raw, (list, tuple)):
        return None, [("filters", f"must be a list of filter names, got {raw!r}")]
    if len(raw) > capacity:
        faults.append(
            ("filters", f"at most {capacity} filters (the static capacity), got {len(raw)}")
        )
    codes = []
    known = registered_filters()
    for i, item in enumerate(raw[:capacity]):
        if isinstance(item, str) and item in known:
            codes.append(known[item])
        elif (
            isinstance(item, (int, np.integer))
            and not isinstance(item, bool)
            and int(item) in known.values()
        ):
            codes.append(int(item))
        else:
            faults.append((f"filters[{i}]", f"must be one of {', '.join(known)}, got {item!r}"))
    if faults:
        return None, faults
    return np.asarray(codes + [NONE] * (capacity - len(codes)), dtype=np.int32), []


def validate_filter_params(filt: FilterParams) -> list[str]:
    """Cross-field problems of (concrete) filter params, each message naming the key and the
    rule. Arrays may carry a fleet axis; a fault then names the boat."""
    out: list[str] = []
    known = set(registered_filters().values()) | {NONE}

    def per_boat(x):
        return np.asarray(x).reshape(-1)

    order = np.asarray(filt.filter_order)
    order2 = order.reshape(-1, order.shape[-1])
    lo = per_boat(filt.capsizing_min_angle)
    hi = per_boat(filt.capsizing_max_angle)
    ymin = per_boat(filt.vertical_min_y)
    ymax = per_boat(filt.vertical_max_y)
    many = max(len(order2), len(lo), len(ymin)) > 1

    def where(i):
        return f" (boat {i})" if many else ""

    for i, row in enumerate(order2):
        bad = [int(c) for c in row if int(c) not in known]
        if bad:
            out.append(
                f"filters: unknown filter codes {bad}{where(i)} (rule: a registered filter name)"
            )
    for i in range(len(lo)):
        if lo[i] > hi[min(i, len(hi) - 1)]:
            out.append(
                f"capsizing_min_angle: {np.degrees(lo[i]):g} deg > capsizing_max_angle "
                f"{np.degrees(hi[min(i, len(hi) - 1)]):g} deg{where(i)} (rule: "
                f"capsizing_min_angle <= capsizing_max_angle)"
            )
    for i in range(len(ymin)):
        if ymin[i] > ymax[min(i, len(ymax) - 1)]:
            out.append(
                f"vertical_min_y: {ymin[i]:g} > vertical_max_y "
                f"{ymax[min(i, len(ymax) - 1)]:g}{where(i)} (rule: vertical_min_y <= "
                f"vertical_max_y)"
            )
    return out


# ----------------------------------------------------------------------------- running them


def _select(cond: Array, a: ForceResult, b: ForceResult) -> ForceResult:
    return jax.tree_util.tree_map(lambda x, y: jnp.where(cond, x, y), a, b)


def apply_filters(
    result: ForceResult, body: BodyState, hull: HullParams, filt: FilterParams
) -> ForceResult:
    """Run the boat's filter slots in order; slot ``s`` runs the filter whose code is
    ``filt.filter_order[s]`` (``-1``: nothing). One boat; ``vmap`` for a fleet."""
    order = jnp.asarray(filt.filter_order)
    if order.ndim != 1:
        raise ValueError(
            f"apply_filters takes one boat (filter_order [F]); got {order.shape}: vmap it"
        )
    entries = sorted(_REGISTRY.items(), key=lambda kv: kv[1][0])
    with jax.named_scope("force_filters"):
        for s in range(order.shape[0]):
            code = order[s]
            out = result
            for name, (c, fn) in entries:
                with jax.named_scope(name):
                    out = _select(code == c, fn(result, body, hull, filt), out)
            result = out
    return result

"""Tune BoatStats by gradient descent: targets a designer understands, met by ``jax.grad``.

A tuning *problem* is: starting stats (one or many candidate boats), the SPEC §14 keys that are
free (with bounds), and *targets*, each a number measured on a short simulated test of one boat:

=================  ==========  ===============================================================
target kind        unit        test ("lane") and measurement
=================  ==========  ===============================================================
``top_speed``      m/s         straight run at full throttle on calm water: mean horizontal
                               speed over the last ``window`` s
``time_to_90``     s           same run: the time after which the speed stays above
                               ``fraction`` (0.9) of that top speed (smooth, see below)
``planing_pitch``  deg         same run: mean bow-up pitch over the last ``window`` s
``turning_radius`` m           full throttle, full lock (``turning`` 1) on calm water:
                               mean speed / mean yaw rate over the last ``window`` s
``heel_angle``     deg         same turn: |mean roll| over the last ``window`` s
``resting_draft``  m           dropped from ``drop_height`` onto calm water: weighted mean
                               depth of the probes below the surface over the last ``window``
``settling_time``  s           same drop: the time after which the heave stays within
                               ``band`` m of its final rest (smooth, see below)
``heave_rms``      m           adrift (``throttle`` 0) in a sea: RMS of the height about its
                               mean after ``warmup`` s, averaged over ``seas`` random seas
``pitch_rms``      deg         same: RMS of the pitch about its mean
``trajectory``     (none)      replay of a recorded trajectory's inputs: mean squared position
                               error / ``position_scale``² + ``rotation_weight`` × mean squared
                               rotation angle / ``rotation_scale``²
=================  ==========  ===============================================================

Every test of a problem is one *lane*; the lanes run as a ``lax.scan`` over one fleet rollout
(:func:`tune_step`, the sea and physics stages of :func:`wavejax.fleet.step`, scanned), and every
candidate boat is one boat of that fleet (the fleet axis carries the candidates: N boats, each
with its own stats, no collisions). So a
problem traces and compiles one program, whatever its number of targets, candidates or seas; new
target values, weights, bounds, starting stats or recorded trajectories never recompile (they are
traced data); new free keys, target kinds, lane durations, ``dt`` or the candidate count do.

Smooth times. A crossing time is a step function of the parameters when taken literally. Here
``time_to_90`` is ``Σ dt · σ((f · v_top − min_{s≥t} v_s) / w)`` and ``settling_time`` is
``Σ dt · σ((max_{s≥t} |y_s − y_rest| − band) / w)``: the reverse running min / max is continuous
in the parameters and the logistic ``σ`` of width ``w`` smooths the threshold, so both converge to
the literal "last time outside" as ``w → 0`` and are first-order unbiased for a monotone signal.

Parameters. A free key's value ``x`` (internal units: radians) is optimised through a
normalised coordinate ``u``: with both bounds finite ``x = lo + (hi − lo) u`` (``project``: ``u``
is clipped to [0, 1] after each update) or ``x = lo + (hi − lo) sigmoid(u)`` (``sigmoid``), else
``x = s u`` with ``s`` the largest starting magnitude (clipped to the one-sided bound). A learning
rate is therefore a fraction of the range (or of the starting value) per step, the same for every
key. The bounds are the user's intersected with the key's own rule (``thrust_force >= 0``,
``mass > 0``, ...). A curve key frees its key *values* (times fixed); when the curve is piecewise
linear (every tangent the slope of its segment), its tangents follow the values so it stays so.

Gradients are reverse-mode through a checkpointed scan (:func:`scan_checkpointed`): the rollout
is an outer scan over chunks of ``chunk`` steps (default near √T, :func:`default_chunk`), each
chunk under ``jax.checkpoint``, so the backward pass stores one fleet state per chunk plus one
chunk of per-step residuals instead of T steps of them.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import os
import time
from typing import Any, Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from wavejax import boats, curves, drivers, dynamics, fleet, forces, sea, shapes, struct, waves
from wavejax import collisions as coll
from wavejax import math as wm
from wavejax.body import BodyState, Pending
from wavejax.io import config as cfgio

Array = jnp.ndarray

__all__ = [
    "TARGET_KINDS",
    "LANE_KINDS",
    "FreeParam",
    "Target",
    "Lane",
    "Structure",
    "ProblemData",
    "Problem",
    "TuneResult",
    "TuneJob",
    "LBFGS",
    "tunable_keys",
    "param_field",
    "get_value",
    "set_value",
    "free_mask",
    "split",
    "merge",
    "make_world",
    "default_chunk",
    "scan_checkpointed",
    "checkpointed_rollout",
    "soft_stay_time",
    "build_problem",
    "objective",
    "value_and_grad",
    "tune",
    "make_optimizer",
    "load_tune_file",
    "run_job",
    "write_outputs",
    "stats_to_yaml_dict",
    "load_recorded",
    "save_recorded",
]

# ----------------------------------------------------------------------------- targets and lanes

# kind -> (lane kind, unit, default mode)
TARGET_KINDS: dict[str, tuple[str, str, str]] = {
    "top_speed": ("straight", "m/s", "match"),
    "time_to_90": ("straight", "s", "match"),
    "planing_pitch": ("straight", "deg", "match"),
    "turning_radius": ("turn", "m", "match"),
    "heel_angle": ("turn", "deg", "match"),
    "resting_draft": ("drop", "m", "match"),
    "settling_time": ("drop", "s", "match"),
    "heave_rms": ("sea", "m", "match"),
    "pitch_rms": ("sea", "deg", "match"),
    "trajectory": ("trajectory", "", "minimize"),
}

# lane kind -> default lane options (seconds, throttle/turning in [-1, 1], metres)
LANE_KINDS: dict[str, dict[str, Any]] = {
    "straight": {"duration": 20.0, "throttle": 1.0, "turning": 0.0},
    "turn": {"duration": 30.0, "throttle": 1.0, "turning": 1.0},
    "drop": {"duration": 10.0, "drop_height": 0.5},
    "sea": {
        "duration": 20.0,
        "throttle": 0.0,
        "sea": "reference",
        "seas": 4,
        "seed": 0,
        "random": True,
    },
    "trajectory": {"file": None, "boat": 0, "steps": None, "sea": "calm"},
}

# metric options (besides the lane's) and their defaults
METRIC_OPTIONS: dict[str, dict[str, Any]] = {
    "top_speed": {"window": 2.0},
    "time_to_90": {"window": 2.0, "fraction": 0.9, "width": 0.01},
    "planing_pitch": {"window": 2.0},
    "turning_radius": {"window": 5.0},
    "heel_angle": {"window": 5.0},
    "resting_draft": {"window": 2.0},
    "settling_time": {"window": 2.0, "band": 0.05, "width": None},
    "heave_rms": {"warmup": 5.0},
    "pitch_rms": {"warmup": 5.0},
    "trajectory": {"position_scale": 1.0, "rotation_scale": 10.0, "rotation_weight": 1.0},
}

COMMON_TARGET_KEYS = {"kind", "value", "weight", "scale", "mode", "tolerance", "name"}
MODES = ("match", "minimize", "maximize")
OUT_KEYS = ("position", "rotation", "velocity", "angular_velocity")


@dataclasses.dataclass
class Target:
    """One designer target (host side). ``value`` in the kind's unit (file units: degrees for
    angles); ``weight`` multiplies its loss term; ``scale`` normalises it (default ``|value|``,
    so a match term is the squared relative error; 1 for ``trajectory``); ``mode``: ``match``
    (``weight · ((m − value)/scale)²``), ``minimize`` (``weight · m/scale``) or ``maximize``
    (``−weight · m/scale``); ``tolerance``: the relative error reported as met (default 2 %);
    ``options``: the lane's and the measurement's options (see the module table)."""

    kind: str
    value: float = 0.0
    weight: float = 1.0
    scale: float | None = None
    mode: str | None = None
    tolerance: float = 0.02
    options: dict[str, Any] = dataclasses.field(default_factory=dict)
    name: str | None = None

    def label(self) -> str:
        return self.name or self.kind


@dataclasses.dataclass(frozen=True)
class Lane:
    """One simulated test (static): its kind, its length in steps and its options as a sorted
    tuple. All lanes of a problem run together for the longest lane's length."""

    kind: str
    steps: int
    options: tuple[tuple[str, Any], ...]

    def opt(self, name: str, default: Any = None) -> Any:
        return dict(self.options).get(name, default)


@dataclasses.dataclass(frozen=True)
class MetricSpec:
    """One target's measurement (static): kind, the lanes it reads, its options."""

    kind: str
    lanes: tuple[int, ...]
    options: tuple[tuple[str, Any], ...]

    def opt(self, name: str, default: Any = None) -> Any:
        return dict(self.options).get(name, default)


# ----------------------------------------------------------------------------- parameter addressing


def param_field(key: str) -> tuple[str, dict]:
    """``(BoatStats group, field metadata)`` of a SPEC §14 key; ``KeyError`` if unknown."""
    for attr, cls in boats.GROUPS:
        for f in struct.param_fields(cls):
            if f.name == key:
                return attr, f.metadata
    raise KeyError(f"{key!r} is not a BoatStats parameter (see SPEC §14)")


def tunable_keys() -> list[str]:
    """Every BoatStats key with a continuous value (floats, vectors, curves)."""
    out = []
    for _, cls in boats.GROUPS:
        for f in struct.param_fields(cls):
            if f.metadata["kind"] in ("float", "vec2", "vec3", "curve"):
                out.append(f.name)
    return out


def get_value(stats: boats.BoatStats, key: str) -> Any:
    """The leaf of ``key`` (a Curve for curve keys), internal units."""
    attr, _ = param_field(key)
    return getattr(getattr(stats, attr), key)


def set_value(stats: boats.BoatStats, key: str, value: Any) -> boats.BoatStats:
    """``stats`` with the leaf of ``key`` replaced (functional)."""
    attr, _ = param_field(key)
    grp = getattr(stats, attr)
    return stats.replace(**{attr: grp.replace(**{key: value})})


def free_mask(stats: boats.BoatStats, keys: Sequence[str]) -> boats.BoatStats:
    """A BoatStats-shaped pytree of Python bools, ``True`` on the leaves of ``keys``: the mask for
    ``optax.masked`` when a whole BoatStats is optimised (its integer leaves must stay masked)."""
    keys = set(keys)
    for k in keys:
        param_field(k)
    out = {}
    for attr in [f.name for f in dataclasses.fields(stats)]:
        grp = getattr(stats, attr)
        names = {f.name for f in dataclasses.fields(grp)}
        out[attr] = grp.replace(
            **{
                n: jax.tree_util.tree_map(lambda _, on=(n in keys): on, getattr(grp, n))
                for n in names
            }
        )
    return stats.replace(**out)


def split(stats: boats.BoatStats, keys: Sequence[str]) -> tuple[dict[str, Any], boats.BoatStats]:
    """Partition: ``(free, frozen)`` with ``free = {key: leaf}``; ``merge(free, frozen)`` undoes it.
    Differentiate a function of ``merge(free, frozen)`` w.r.t. ``free`` alone."""
    return {k: get_value(stats, k) for k in keys}, stats


def merge(free: dict[str, Any], frozen: boats.BoatStats) -> boats.BoatStats:
    for k, v in free.items():
        frozen = set_value(frozen, k, v)
    return frozen


def _deg(unit: str) -> bool:
    return unit in ("deg", "deg/s")


def _rule_bounds(rule: str) -> tuple[float, float]:
    """The interval a field's rule allows (strict bounds nudged inward by 1e-9 relative)."""
    rule = (rule or "").strip()
    if not rule:
        return -math.inf, math.inf

    def nudge(b, up):
        return b + (1 if up else -1) * max(abs(b), 1.0) * 1e-9

    for op in (">=", "<=", ">", "<"):
        if rule.startswith(op):
            b = float(rule[len(op) :])
            return {
                ">=": (b, math.inf),
                ">": (nudge(b, True), math.inf),
                "<=": (-math.inf, b),
                "<": (-math.inf, nudge(b, False)),
            }[op]
    lo_b, rest = rule[0], rule[1:-1]
    lo, hi = (float(x) for x in rest.split(","))
    return (lo if lo_b == "[" else nudge(lo, True)), (hi if rule[-1] == "]" else nudge(hi, False))


@dataclasses.dataclass(frozen=True)
class FreeParam:
    """A free key (static). ``lower``/``upper``: the effective bounds in file units (the user's
    intersected with the key's rule; ±inf when open); ``transform``: ``linear`` or ``sigmoid``;
    curves: ``curve_keys`` real keys (values freed), ``curve_linear`` (tangents follow)."""

    key: str
    group: str
    kind: str
    unit: str
    lower: float
    upper: float
    transform: str = "linear"
    curve_keys: int = 0
    curve_linear: bool = False

    @property
    def bounded(self) -> bool:
        return math.isfinite(self.lower) and math.isfinite(self.upper)

    def to_internal(self, x):
        return np.radians(x) if _deg(self.unit) else x

    def to_file(self, x):
        return np.degrees(x) if _deg(self.unit) else x


def _real_keys(keys: np.ndarray) -> int:
    """Number of curve keys before the trailing padding (exact repeats of the last key)."""
    n = keys.shape[-2]
    while n > 1 and np.array_equal(keys[..., n - 1, :], keys[..., n - 2, :]):
        n -= 1
    return n


def _is_piecewise_linear(keys: np.ndarray, n: int) -> bool:
    if n < 2:
        return False
    t, v, tin, tout = keys[:n, 0], keys[:n, 1], keys[:n, 2], keys[:n, 3]
    dt = np.diff(t)
    if np.any(dt <= 0):
        return False
    s = np.diff(v) / dt
    sin = np.concatenate([s[:1], s])
    sout = np.concatenate([s, s[-1:]])
    return bool(np.allclose(tin, sin, atol=1e-6) and np.allclose(tout, sout, atol=1e-6))


def _curve_values(keys: Array, n: int) -> Array:
    """``[..., K, 4]`` keys -> the ``n`` real key values ``[..., n]``."""
    return keys[..., :n, 1]


def _set_curve_values(keys: Array, vals: Array, n: int, linear: bool) -> Array:
    """Write ``vals [..., n]`` into ``keys [..., K, 4]``; padding keys repeat the last real key;
    with ``linear`` the tangents are the segment slopes (SPEC §2's ``[time, value]`` form)."""
    k = keys.shape[-2]
    idx = jnp.minimum(jnp.arange(k), n - 1)
    times = keys[..., :n, 0]
    tin, tout = keys[..., :n, 2], keys[..., :n, 3]
    if linear and n >= 2:
        dt = times[..., 1:] - times[..., :-1]
        s = wm.safe_div(vals[..., 1:] - vals[..., :-1], dt)
        tin = jnp.concatenate([s[..., :1], s], axis=-1)
        tout = jnp.concatenate([s, s[..., -1:]], axis=-1)
    real = jnp.stack([times, vals, tin, tout], axis=-1)
    return jnp.take(real, idx, axis=-2)


# ----------------------------------------------------------------------------- coordinates


@struct.dataclass
class Coords:
    """Traced data of the normalised coordinates, per free key (file-unit-free: internal units).
    ``lower``/``upper`` (±inf allowed), ``offset``, ``scale``: ``x = offset + scale · u``
    (linear) or ``x = lower + (upper − lower) · sigmoid(u)`` (sigmoid)."""

    lower: dict
    upper: dict
    offset: dict
    scale: dict


def _decode(free: tuple[FreeParam, ...], coords: Coords, u: dict) -> dict:
    x = {}
    for p in free:
        if p.transform == "sigmoid":
            lo, hi = coords.lower[p.key], coords.upper[p.key]
            x[p.key] = lo + (hi - lo) * jax.nn.sigmoid(u[p.key])
        else:
            x[p.key] = coords.offset[p.key] + coords.scale[p.key] * u[p.key]
    return x


def _encode(free: tuple[FreeParam, ...], coords: Coords, x: dict) -> dict:
    u = {}
    for p in free:
        if p.transform == "sigmoid":
            lo, hi = coords.lower[p.key], coords.upper[p.key]
            f = jnp.clip((x[p.key] - lo) / (hi - lo), 1e-6, 1.0 - 1e-6)
            u[p.key] = jnp.log(f) - jnp.log1p(-f)
        else:
            u[p.key] = (x[p.key] - coords.offset[p.key]) / coords.scale[p.key]
    return u


def _project(free: tuple[FreeParam, ...], coords: Coords, u: dict) -> dict:
    out = dict(u)
    for p in free:
        if p.transform == "linear":
            lo = (coords.lower[p.key] - coords.offset[p.key]) / coords.scale[p.key]
            hi = (coords.upper[p.key] - coords.offset[p.key]) / coords.scale[p.key]
            out[p.key] = jnp.clip(u[p.key], lo, hi)
    return out


def _apply(free: tuple[FreeParam, ...], stats: boats.BoatStats, x: dict) -> boats.BoatStats:
    for p in free:
        if p.kind == "curve":
            c = get_value(stats, p.key)
            keys = _set_curve_values(
                c.keys, x[p.key].astype(c.keys.dtype), p.curve_keys, p.curve_linear
            )
            stats = set_value(stats, p.key, c.replace(keys=keys))
        else:
            leaf = get_value(stats, p.key)
            stats = set_value(stats, p.key, x[p.key].astype(leaf.dtype))
    return stats


# ----------------------------------------------------------------------------- the world


def make_world(
    stats: boats.BoatStats,
    num_boats: int,
    dt: float = 0.02,
    sampling: waves.SamplingConfig | None = None,
    dtype=None,
    sea_params: sea.SeaParams | None = None,
) -> tuple[fleet.FleetConfig, fleet.FleetParams]:
    """A fleet of ``num_boats`` independent boats for tests and tuning: per-boat ``stats``
    (leading axis N, or 1 to broadcast), no routes, no navigation, no obstacles or influence
    areas, no collisions, no LOD, drivers ``none`` (feed inputs with ``override``). ``stats``
    must be concrete here (the static force features are read from it)."""
    fdt = dtype or jnp.zeros(()).dtype
    n = int(num_boats)
    route = drivers.make_route(np.zeros((0, 2)), False, 1, fdt)
    route = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (n,) + x.shape), route)
    big = np.iinfo(np.int32).max
    tracks = fleet.InputTracks(
        throttle_step=jnp.full((n, 1), big, jnp.int32),
        throttle_value=jnp.zeros((n, 1), fdt),
        turning_step=jnp.full((n, 1), big, jnp.int32),
        turning_value=jnp.zeros((n, 1), fdt),
    )
    params = fleet.FleetParams(
        stats=stats,
        driver=jnp.full((n,), fleet.DRIVER_NONE, jnp.int32),
        route=route,
        route_index=jnp.zeros((n,), jnp.int32),
        chase_slot=jnp.full((n,), -1, jnp.int32),
        chase_boats=jnp.zeros((1,), jnp.int32),
        tracks=tracks,
        sea=struct.to_arrays(sea_params or sea.SeaParams(), fdt),
        areas=_cast(shapes.empty_shapes(), fdt),
        obstacles=_cast(shapes.empty_shapes(), fdt),
        collision=struct.to_arrays(coll.CollisionParams(), fdt),
        env=forces.Environment(current=jnp.zeros((3,), fdt), wind=jnp.zeros((3,), fdt)),
        nav_grid=None,
        nav_route_fields=None,
        sea_point=jnp.zeros((3,), fdt),
    )
    config = fleet.FleetConfig(
        dt=float(dt),
        sampling=sampling or waves.SamplingConfig(),
        features=forces.features_for(stats.forces),
    )
    return config, params


def _cast(tree, fdt):
    return jax.tree_util.tree_map(
        lambda x: jnp.asarray(x, fdt) if jnp.issubdtype(jnp.asarray(x).dtype, jnp.floating) else x,
        tree,
    )


def default_chunk(length: int) -> int:
    """The checkpointed chunk for a ``length``-step scan. Reverse-mode memory grows with
    ``k + ⌈length/k⌉`` (the carries kept, plus one chunk's residuals), least near ``k = √length``;
    among the ``k`` within 25 % of that least memory, the one with the fewest padded steps
    (``k·⌈length/k⌉ − length``), then the one nearest ``√length``: 150 steps go in 15 chunks of
    10 (none padded), a prime 151 in 19 chunks of 8 (one padded step)."""
    length = int(length)
    if length <= 0:
        raise ValueError(f"length must be >= 1, got {length}")

    def mem(k):
        return k + -(-length // k)

    ks = range(1, min(length, int(2.5 * math.sqrt(length)) + 2) + 1)  # mem(k) >= k
    least = min(mem(k) for k in ks)
    return min(
        (k for k in ks if mem(k) <= 1.25 * least),
        key=lambda k: (k * -(-length // k) - length, abs(k - math.sqrt(length))),
    )


def _resolved_chunk(chunk: int | None, length: int) -> int:
    """The chunk a ``chunk`` setting means for ``length`` steps: ``-1`` (no checkpointing) for a
    negative one, :func:`default_chunk` for ``None`` or 0, else itself."""
    if chunk is not None and int(chunk) < 0:
        return -1
    return int(chunk) if chunk else default_chunk(length)


def scan_checkpointed(f: Callable, init, xs, length: int, chunk: int | None = None):
    """``lax.scan(f, init, xs, length)`` with gradient checkpointing: an outer scan over
    ``⌈length/chunk⌉`` chunks of ``chunk`` steps (default :func:`default_chunk`; a negative
    chunk: no checkpointing), each chunk's inner scan under ``jax.checkpoint``. The values are
    those of the plain scan; reverse-mode memory is one carry per chunk plus one chunk of
    per-step residuals. ``xs``: a pytree with a leading ``[length]`` axis, or ``None``.

    When ``chunk`` does not divide ``length`` the last chunk is padded: its extra steps run ``f``
    on the last ``x`` and are masked (the carry kept, their outputs dropped), so that ``f`` is
    traced and compiled once. A separate scan for the remainder doubled the program: the tuning
    tests' 150-step lanes in chunks of 13 compiled in 105 s, in chunks of 10 in 49 s. A masked
    step gets zero cotangents; its derivatives must be finite there (they are those of a step
    from the last state), as they are at every other step."""
    length = int(length)
    if length <= 0:
        raise ValueError(f"length must be >= 1, got {length}")
    k = _resolved_chunk(chunk, length)
    if k < 0:  # no checkpointing: the plain scan
        return jax.lax.scan(f, init, xs, length=length)
    k = min(k, length)
    n_chunks = -(-length // k)
    pad = n_chunks * k - length

    def chunks(a):
        if pad:
            a = jnp.concatenate([a, jnp.repeat(a[-1:], pad, axis=0)])
        return a.reshape((n_chunks, k) + a.shape[1:])

    xs_c = None if xs is None else jax.tree_util.tree_map(chunks, xs)
    step = f
    if pad:

        def step(c, x_on):
            x, on = x_on
            c_new, y = f(c, x)
            return jax.tree_util.tree_map(lambda a, b: jnp.where(on, a, b), c_new, c), y

        xs_c = (xs_c, (jnp.arange(n_chunks * k) < length).reshape(n_chunks, k))

    @jax.checkpoint
    def run(c, x):
        return jax.lax.scan(step, c, x, length=k)

    carry, ys = jax.lax.scan(run, init, xs_c, length=n_chunks)
    return carry, jax.tree_util.tree_map(
        lambda y: y.reshape((n_chunks * k,) + y.shape[2:])[:length], ys
    )


def checkpointed_rollout(
    config: fleet.FleetConfig,
    params: fleet.FleetParams,
    state: fleet.FleetState,
    num_steps: int,
    inputs: fleet.FleetInputs | None = None,
    outputs: tuple[str, ...] | None = OUT_KEYS,
    chunk: int | None = None,
):
    """:func:`wavejax.fleet.rollout` through :func:`scan_checkpointed` (same values; memory of
    the gradient O(T/chunk + chunk) steps instead of O(T)). ``inputs``: one FleetInputs for every
    step or one with a leading ``[num_steps]`` axis."""
    n_boats = state.tier.shape[0]
    if inputs is None:
        inputs = fleet.no_inputs(n_boats, state.body.position.dtype)
    per_step = inputs.override.ndim == 2

    def body(s, x):
        s, out = fleet.step(config, params, s, x if per_step else inputs)
        if outputs is not None:
            out = {k: out[k] for k in outputs}
        return s, out

    return scan_checkpointed(body, state, inputs if per_step else None, num_steps, chunk)


# ----------------------------------------------------------------------------- measurements


def _safe_sqrt(x: Array) -> Array:
    ok = x > 0
    return jnp.where(ok, jnp.sqrt(jnp.where(ok, x, 1.0)), 0.0)


def _elevation(v: Array) -> Array:
    """Angle (rad) of a unit vector above the horizontal plane."""
    return jnp.arctan2(v[..., 1], wm.safe_norm(v[..., jnp.asarray([0, 2])]))


def _speed_h(v: Array) -> Array:
    return wm.safe_norm(v[..., jnp.asarray([0, 2])])


def soft_stay_time(
    signal: Array, threshold: Array, width: Array, dt: float, above: bool = True
) -> Array:
    """Smooth "time after which ``signal`` stays above (``above``) or below ``threshold``".

    ``signal [T, ...]``; the envelope ``e_t = min_{s≥t} signal_s`` (above) or ``max_{s≥t}``
    (below) is continuous in the parameters; the result ``Σ_t dt · σ(±(threshold − e_t)/width)``
    tends to the last crossing time as ``width → 0`` (first-order unbiased for monotone
    signals). Rows are the outputs of steps 0..T−1 (stamped (n + 1)·dt), so a signal that is
    inside from the first row gives ≈ 0."""
    # associative_scan, not lax.cummin/cummax: those lower to an O(T²) reduce_window on CPU
    if above:
        env = jax.lax.associative_scan(jnp.minimum, signal, reverse=True, axis=0)
        z = (threshold - env) / width
    else:
        env = jax.lax.associative_scan(jnp.maximum, signal, reverse=True, axis=0)
        z = (env - threshold) / width
    return dt * jnp.sum(jax.nn.sigmoid(z), axis=0)


def _window(o: Array, steps: int, window_s: float, dt: float) -> Array:
    w = max(1, min(steps, int(round(window_s / dt))))
    return o[steps - w : steps]


def _metric(
    spec: MetricSpec,
    lanes: tuple[Lane, ...],
    outs: dict,
    stats: boats.BoatStats,
    dt: float,
    refs: dict,
) -> tuple[Array, dict]:
    """One target's value per candidate ``[N]`` (file units), and extra figures for reports."""
    kind = spec.kind
    lane_i = spec.lanes[0]
    lane = lanes[lane_i]
    T = lane.steps

    def lane_out(i, name):
        return outs[name][i, : lanes[i].steps]

    extra: dict[str, Array] = {}
    if kind in ("top_speed", "time_to_90", "planing_pitch"):
        speed = _speed_h(lane_out(lane_i, "velocity"))  # [T, N]
        if kind == "top_speed":
            return jnp.mean(_window(speed, T, spec.opt("window"), dt), axis=0), extra
        if kind == "time_to_90":
            v_top = jnp.mean(_window(speed, T, spec.opt("window"), dt), axis=0)
            frac = spec.opt("fraction")
            width = jnp.maximum(spec.opt("width") * v_top, 1e-3)
            return soft_stay_time(speed, frac * v_top, width, dt, above=True), extra
        pitch = _elevation(wm.forward(lane_out(lane_i, "rotation")))
        return jnp.degrees(jnp.mean(_window(pitch, T, spec.opt("window"), dt), axis=0)), extra
    if kind == "turning_radius":
        win = spec.opt("window")
        speed = jnp.mean(_window(_speed_h(lane_out(lane_i, "velocity")), T, win, dt), axis=0)
        yaw_rate = jnp.mean(
            _window(lane_out(lane_i, "angular_velocity")[..., 1], T, win, dt), axis=0
        )
        return wm.safe_div(speed, jnp.abs(yaw_rate), 0.0), extra
    if kind == "heel_angle":
        roll = _elevation(wm.right(lane_out(lane_i, "rotation")))
        return jnp.abs(
            jnp.degrees(jnp.mean(_window(roll, T, spec.opt("window"), dt), axis=0))
        ), extra
    if kind in ("resting_draft", "settling_time"):
        pos = lane_out(lane_i, "position")  # [T, N, 3]
        q = lane_out(lane_i, "rotation")
        if kind == "resting_draft":
            pp = stats.hull.probe_position  # [N, P, 3]
            w = stats.hull.probe_weight  # [N, P]
            world_y = pos[..., None, 1] + wm.rotate(q[..., None, :], pp)[..., 1]  # [T, N, P]
            depth = -jnp.sum(world_y * w, axis=-1) / jnp.sum(w, axis=-1)  # calm water: h = 0
            return jnp.mean(_window(depth, T, spec.opt("window"), dt), axis=0), extra
        y = pos[..., 1]
        y_rest = jnp.mean(_window(y, T, spec.opt("window"), dt), axis=0)
        band = spec.opt("band")
        width = spec.opt("width") or band / 10.0
        return soft_stay_time(jnp.abs(y - y_rest), band, width, dt, above=False), extra
    if kind in ("heave_rms", "pitch_rms"):
        vals = []
        for i in spec.lanes:
            ln = lanes[i]
            w0 = min(ln.steps - 1, int(round(spec.opt("warmup") / dt)))
            if kind == "heave_rms":
                sig = lane_out(i, "position")[w0:, :, 1]
            else:
                sig = jnp.degrees(_elevation(wm.forward(lane_out(i, "rotation"))))[w0:]
            dev = sig - jnp.mean(sig, axis=0)
            vals.append(_safe_sqrt(jnp.mean(dev * dev, axis=0)))
        per_sea = jnp.stack(vals)  # [S, N]: the expectation over the random seas is its mean
        return jnp.mean(per_sea, axis=0), {"per_sea": per_sea}
    if kind == "trajectory":
        ref_p, ref_q = refs["position"], refs["rotation"]  # [T, 3], [T, 4]
        p = lane_out(lane_i, "position")
        q = lane_out(lane_i, "rotation")
        d = p - ref_p[:, None, :]
        mse_p = jnp.mean(jnp.sum(d * d, axis=-1), axis=0)
        dq = jnp.sum(q * ref_q[:, None, :], axis=-1)
        ang2 = 4.0 * (1.0 - dq * dq)  # ≈ angle² (rad²) for small angles, sign-invariant
        mse_r = jnp.mean(ang2, axis=0)
        sp = spec.opt("position_scale")
        sr = math.radians(spec.opt("rotation_scale"))
        extra = {
            "position_rms": _safe_sqrt(mse_p),
            "rotation_rms": jnp.degrees(_safe_sqrt(mse_r)),
            "position": p,
            "rotation": q,
        }
        return mse_p / sp**2 + spec.opt("rotation_weight") * mse_r / sr**2, extra
    raise ValueError(f"unknown target kind {kind!r}")


# ----------------------------------------------------------------------------- the problem


@dataclasses.dataclass(frozen=True)
class Structure:
    """Everything static about a problem (hashed by ``jit``; a change recompiles)."""

    config: fleet.FleetConfig
    free: tuple[FreeParam, ...]
    lanes: tuple[Lane, ...]
    metrics: tuple[MetricSpec, ...]
    num_steps: int
    chunk: int
    num_candidates: int


@struct.dataclass
class LaneData:
    """Per-lane traced data, leading axis ``[L]``: the start pose and velocities (all candidates
    alike), the dynamics' smoothed throttle/turning at the start, the per-step inputs
    ``[L, T]`` and the sea profile each lane starts from."""

    position: Array
    rotation: Array
    velocity: Array
    angular_velocity: Array
    throttle0: Array
    turning0: Array
    throttle: Array
    turning: Array
    profile: waves.WaveProfile


@struct.dataclass
class ProblemData:
    """Everything traced about a problem: the frozen stats ``[N]`` (inside ``params``), the lanes,
    the coordinates, the targets (``value``, ``scale``, ``linear``, ``quadratic`` ``[M]``) and the
    recorded trajectories (one ``{position [T, 3], rotation [T, 4]}`` per metric, empty when not a
    trajectory)."""

    params: fleet.FleetParams
    lanes: LaneData
    coords: Coords
    value: Array
    scale: Array
    linear: Array
    quadratic: Array
    refs: tuple


LEAN_STEP = True


def tune_step(
    config: fleet.FleetConfig,
    params: fleet.FleetParams,
    state: fleet.FleetState,
    throttle: Array,
    turning: Array,
) -> tuple[fleet.FleetState, dict[str, Array]]:
    """:func:`wavejax.fleet.step` for a tuning world (:func:`make_world`: drivers ``none``, inputs
    by override ``throttle``/``turning [N]``, no commands, no external forces, no LOD, no
    collisions, manual applier): the sea step and the physics stage (BoatDynamics, water forces,
    integrator), the same functions in the same order. The stages it leaves out do not move such
    a boat (the NPC state machine's output is discarded by the override, props only animate), but
    their gradients would be traced, transposed and compiled; leaving them out makes the
    gradient program several times smaller. Same values as ``fleet.step`` (tested); the returned
    state's ``npc``, ``props``, ``align`` and ``tier`` are carried unchanged."""
    n_boats = state.tier.shape[0]
    dt = config.dt
    fdt = state.body.position.dtype
    n = state.step
    t = n.astype(fdt) * jnp.asarray(dt, fdt)
    stats, s_axis = fleet._boat_axis(params.stats, n_boats)
    ref = params.sea_point
    sea_state = sea.sea_step(params.sea, state.sea, sea.no_commands(fdt), ref, params.areas, dt)
    layers, l_axis = fleet._layers_for(config, params, sea_state, state.body.position)
    zero = jnp.zeros((n_boats,), fdt)
    dyn_inputs = dynamics.DynamicsInputs(
        throttle=throttle.astype(fdt),
        turning=turning.astype(fdt),
        boost_thrust=zero,
        boost_torque_reduction=zero,
        anchor=jnp.zeros((n_boats,), jnp.int32),
    )
    body, fstate, result, dyn = fleet._physics(
        config,
        stats,
        s_axis,
        layers,
        l_axis,
        params,
        state.body,
        state.forces,
        state.last,
        state.dynamics,
        dyn_inputs,
        Pending.zeros((n_boats,), fdt),
        t,
    )
    new = state.replace(
        step=n + 1, body=body, forces=fstate, last=result, dynamics=dyn, sea=sea_state
    )
    return new, {
        "position": body.position,
        "rotation": body.rotation,
        "velocity": body.velocity,
        "angular_velocity": body.angular_velocity,
    }


def _run_lanes(structure: Structure, params: fleet.FleetParams, ld: LaneData) -> dict:
    config = structure.config
    n = structure.num_candidates
    fdt = ld.position.dtype

    def one(_, lane):
        def rep(x):
            return jnp.broadcast_to(x, (n,) + x.shape)

        bodies = BodyState(
            position=rep(lane.position),
            rotation=rep(lane.rotation),
            velocity=rep(lane.velocity),
            angular_velocity=rep(lane.angular_velocity),
        )
        s0 = fleet.init_state(config, params, bodies, lane.profile)
        s0 = s0.replace(
            dynamics=s0.dynamics.replace(throttle=rep(lane.throttle0), turning=rep(lane.turning0))
        )
        base = fleet.no_inputs(n, fdt).replace(override=jnp.ones((n,), bool))

        def f(s, x):
            th, tu = x
            if LEAN_STEP:
                return tune_step(
                    config, params, s, jnp.broadcast_to(th, (n,)), jnp.broadcast_to(tu, (n,))
                )
            inp = base.replace(
                throttle=jnp.broadcast_to(th, (n,)), turning=jnp.broadcast_to(tu, (n,))
            )
            s, out = fleet.step(config, params, s, inp)
            return s, {k: out[k] for k in OUT_KEYS}

        _, ys = scan_checkpointed(
            f, s0, (lane.throttle, lane.turning), structure.num_steps, structure.chunk
        )
        return None, ys

    # A scan over lanes, not a vmap: each lane has its own sea, and under a vmap the wave
    # sampler's lax.cond (directional fast path vs radial general path, waves._dispatch) would
    # get a batched predicate and run both branches; the scan also traces fleet.step once.
    _, outs = jax.lax.scan(one, None, ld)
    return outs


def objective(structure: Structure, u: dict, data: ProblemData):
    """``(total loss, aux)``: ``aux = {metrics [M, N], terms [M, N], loss [N], extra}``. The
    total is the sum over candidates of each candidate's loss (candidates are independent boats,
    so its gradient w.r.t. candidate n's coordinates is candidate n's own gradient)."""
    x = _decode(structure.free, data.coords, u)
    stats = _apply(structure.free, data.params.stats, x)
    params = data.params.replace(stats=stats)
    outs = _run_lanes(structure, params, data.lanes)
    vals, extras = [], []
    for spec, ref in zip(structure.metrics, data.refs, strict=True):
        v, e = _metric(spec, structure.lanes, outs, stats, structure.config.dt, ref)
        vals.append(v)
        extras.append(e)
    m = jnp.stack(vals)  # [M, N]
    rel = (m - data.value[:, None]) / data.scale[:, None]
    terms = data.linear[:, None] * m / data.scale[:, None] + data.quadratic[:, None] * rel * rel
    per = jnp.sum(terms, axis=0)
    return jnp.sum(per), {"metrics": m, "terms": terms, "loss": per, "extra": tuple(extras)}


@functools.partial(jax.jit, static_argnums=0)
def value_and_grad(structure: Structure, u: dict, data: ProblemData):
    """``((loss, aux), grad_u)`` of :func:`objective`, jitted with ``structure`` static: one
    compile per structure (and candidate count, dtype), shared by every problem that has it."""
    return jax.value_and_grad(objective, argnums=1, has_aux=True)(structure, u, data)


@dataclasses.dataclass
class Problem:
    """A tuning problem: the static ``structure``, the traced ``data``, the start ``u0``, and the
    host-side targets (for reports)."""

    structure: Structure
    data: ProblemData
    u0: dict
    targets: tuple[Target, ...]

    # -- coordinates
    def decode(self, u: dict) -> dict:
        return _decode(self.structure.free, self.data.coords, u)

    def encode(self, x: dict) -> dict:
        return _encode(self.structure.free, self.data.coords, x)

    def project(self, u: dict) -> dict:
        return _project(self.structure.free, self.data.coords, u)

    def stats(self, u: dict) -> boats.BoatStats:
        """The candidates' BoatStats ``[N]`` at ``u``."""
        return _apply(self.structure.free, self.data.params.stats, self.decode(u))

    def file_values(self, u: dict) -> dict[str, np.ndarray]:
        """Free values in file units (degrees), ``[N, ...]`` each."""
        x = self.decode(u)
        return {
            p.key: np.asarray(p.to_file(np.asarray(x[p.key], np.float64)))
            for p in self.structure.free
        }

    def value_and_grad(self, u: dict | None = None, data: ProblemData | None = None):
        return value_and_grad(self.structure, self.u0 if u is None else u, data or self.data)

    def with_targets(self, values=None, weights=None) -> Problem:
        """The same problem with new target values (file units) and/or weights (no recompile)."""
        tg = list(self.targets)
        if values is not None:
            tg = [dataclasses.replace(t, value=float(v)) for t, v in zip(tg, values, strict=True)]
        if weights is not None:
            tg = [dataclasses.replace(t, weight=float(w)) for t, w in zip(tg, weights, strict=True)]
        val, scale, lin, quad = _target_arrays(tg, self.data.value.dtype)
        data = self.data.replace(value=val, scale=scale, linear=lin, quadratic=quad)
        return dataclasses.replace(self, data=data, targets=tuple(tg))

    def with_start(self, x: dict) -> Problem:
        """A new start (free values, file units, ``[N, ...]`` or broadcastable)."""
        fdt = self.data.value.dtype
        xi = {}
        for p in self.structure.free:
            a = np.asarray(p.to_internal(np.asarray(x[p.key], np.float64)))
            shape = np.shape(self.u0[p.key])
            xi[p.key] = jnp.asarray(np.broadcast_to(a, shape), fdt)
        return dataclasses.replace(self, u0=self.project(self.encode(xi)))


def _target_arrays(targets: Sequence[Target], fdt):
    val, scale, lin, quad = [], [], [], []
    for t in targets:
        mode = t.mode or TARGET_KINDS[t.kind][2]
        s = (
            t.scale
            if t.scale is not None
            else (1.0 if t.kind == "trajectory" else max(abs(float(t.value)), 1e-6))
        )
        val.append(float(t.value))
        scale.append(float(s))
        lin.append({"match": 0.0, "minimize": 1.0, "maximize": -1.0}[mode] * t.weight)
        quad.append(t.weight if mode == "match" else 0.0)
    return tuple(jnp.asarray(a, fdt) for a in (val, scale, lin, quad))


def _lane_for(target: Target, dt: float) -> tuple[list[Lane], dict[str, Any]]:
    """The lane(s) a target needs, and its metric options."""
    lane_kind = TARGET_KINDS[target.kind][0]
    lopt = dict(LANE_KINDS[lane_kind])
    mopt = dict(METRIC_OPTIONS[target.kind])
    opts = dict(target.options)
    rec_steps = opts.pop("_steps", None)
    for k, v in opts.items():
        if k in lopt:
            lopt[k] = v
        elif k in mopt:
            mopt[k] = v
        else:
            raise ValueError(
                f"target {target.label()}: unknown option {k!r} (known: "
                f"{', '.join(sorted(set(lopt) | set(mopt)))})"
            )
    if lane_kind == "trajectory":
        steps = int(rec_steps)
    else:
        steps = max(2, int(round(float(lopt.pop("duration")) / dt)))
    if lane_kind == "sea":
        count = int(lopt["seas"]) if lopt.get("random", True) else 1
        lanes = [
            Lane("sea", steps, tuple(sorted(dict(lopt, index=i).items()))) for i in range(count)
        ]
    else:
        lanes = [Lane(lane_kind, steps, tuple(sorted(lopt.items(), key=lambda kv: kv[0])))]
    return lanes, mopt


def _calm(lane: Lane) -> bool:
    """Whether a lane runs on flat water (no sea lanes; trajectories with ``sea: calm``)."""
    return lane.kind in ("straight", "turn", "drop") or (
        lane.kind == "trajectory" and lane.opt("sea", "calm") in (None, "calm")
    )


def _profile_for(spec: Any, base_file: str | None) -> waves.WaveProfile:
    if spec in (None, "calm"):
        return waves.calm_profile()
    if spec == "reference":
        return waves.reference_profile()
    if isinstance(spec, waves.WaveProfile):
        return spec
    path = str(spec)
    if base_file is not None:
        from wavejax.io import scenario

        path = scenario.resolve_path(base_file, path)
    return cfgio.load_profile(path)


def build_problem(
    stats: boats.BoatStats | Sequence[boats.BoatStats],
    free: dict | Sequence[str],
    targets: Sequence[Target],
    *,
    num_candidates: int | None = None,
    dt: float = 0.02,
    sampling: waves.SamplingConfig | None = None,
    bounds: str = "project",
    chunk: int | None = None,
    dtype=None,
    base_file: str | None = None,
    recorded: dict | None = None,
) -> Problem:
    """Build a problem (host side; everything is validated here, nothing inside the trace).

    ``stats``: one BoatStats (replicated over ``num_candidates``, default 1) or a list (one per
    candidate, same probe/curve/prop layout). ``free``: keys, or ``{key: {min, max, curve}}``
    (file units; ``curve``: ``auto`` | ``values`` | ``linear``). ``targets``: :class:`Target`
    list. ``bounds``: ``project`` or ``sigmoid``. ``recorded``: ``{target index: load_recorded(...)
    dict}`` for trajectory targets (else their ``file`` option is loaded)."""
    fdt = dtype or jnp.zeros(()).dtype
    if bounds not in ("project", "sigmoid"):
        raise ValueError(f"bounds must be project or sigmoid, got {bounds!r}")
    if isinstance(stats, boats.BoatStats):
        n = int(num_candidates or 1)
        fs = boats.fleet_stats([stats], [0], fdt)
        fs = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (n,) + x.shape[1:]), fs)
    else:
        stats = list(stats)
        n = len(stats)
        if num_candidates is not None and int(num_candidates) != n:
            raise ValueError(f"{n} stats given for {num_candidates} candidates")
        fs = boats.stack_types(stats, fdt)
    fs = jax.tree_util.tree_map(jnp.asarray, fs)
    if isinstance(free, dict):
        free_items = [(k, dict(v or {})) for k, v in free.items()]
    else:
        free_items = [(k, {}) for k in free]
    if not free_items:
        raise ValueError("no free keys: name at least one BoatStats key to tune")

    # ---- free params and coordinates
    fps, lower, upper, offset, scale, x0 = [], {}, {}, {}, {}, {}
    for key, spec in free_items:
        unknown = set(spec) - {"min", "max", "curve"}
        if unknown:
            raise ValueError(f"free.{key}: unknown keys {sorted(unknown)} (known: curve, max, min)")
        group, md = param_field(key)
        kind = md["kind"]
        if kind not in ("float", "vec2", "vec3", "curve"):
            raise ValueError(
                f"free.{key}: a {kind} key cannot be tuned by gradient (only "
                "floats, vectors and curves)"
            )
        rlo, rhi = _rule_bounds(md["rule"]) if kind != "curve" else (-math.inf, math.inf)
        if _deg(md["unit"]):
            rlo, rhi = math.degrees(rlo), math.degrees(rhi)
        ulo = float(spec.get("min", -math.inf))
        uhi = float(spec.get("max", math.inf))
        lo, hi = max(rlo, ulo), min(rhi, uhi)
        if not lo <= hi:
            raise ValueError(
                f"free.{key}: empty bounds [{lo}, {hi}] (the key's rule is {md['rule'] or 'none'})"
            )
        ck, lin = 0, False
        leaf = get_value(fs, key)
        if kind == "curve":
            keys0 = np.asarray(leaf.keys)
            ck = max(_real_keys(k) for k in keys0)
            mode = spec.get("curve", "auto")
            if mode not in ("auto", "values", "linear"):
                raise ValueError(f"free.{key}.curve: must be auto, values or linear, got {mode!r}")
            lin = (mode == "linear") or (mode == "auto" and _is_piecewise_linear(keys0[0], ck))
            val0 = _curve_values(leaf.keys, ck)
        else:
            val0 = leaf
        transform = (
            "sigmoid"
            if (bounds == "sigmoid" and math.isfinite(lo) and math.isfinite(hi) and hi > lo)
            else "linear"
        )
        p = FreeParam(
            key=key,
            group=group,
            kind=kind,
            unit=md["unit"],
            lower=lo,
            upper=hi,
            transform=transform,
            curve_keys=ck,
            curve_linear=lin,
        )
        fps.append(p)
        lo_i, hi_i = p.to_internal(lo), p.to_internal(hi)
        v0 = np.asarray(val0, np.float64)
        lower[key] = jnp.asarray(lo_i, fdt)
        upper[key] = jnp.asarray(hi_i, fdt)
        if p.bounded and hi > lo:
            offset[key] = jnp.asarray(lo_i, fdt)
            scale[key] = jnp.asarray(hi_i - lo_i, fdt)
        else:
            s = float(np.max(np.abs(v0))) if v0.size else 1.0
            offset[key] = jnp.asarray(0.0, fdt)
            scale[key] = jnp.asarray(s if s > 0 else 1.0, fdt)
        x0[key] = jnp.asarray(v0, fdt)
    free_t = tuple(fps)
    coords = Coords(lower=lower, upper=upper, offset=offset, scale=scale)

    # ---- lanes and metrics
    lanes: list[Lane] = []
    lane_extra: list[dict] = []
    metrics, refs = [], []
    recorded = dict(recorded or {})
    for j, t in enumerate(targets):
        if t.kind not in TARGET_KINDS:
            raise ValueError(
                f"target {j}: unknown kind {t.kind!r} (known: {', '.join(TARGET_KINDS)})"
            )
        if t.mode is not None and t.mode not in MODES:
            raise ValueError(f"target {j} ({t.kind}): mode must be one of {MODES}")
        t_opts = dict(t.options)
        extra = None
        if t.kind == "trajectory":
            rec = recorded.get(j)
            if rec is None:
                if not t_opts.get("file"):
                    raise ValueError(
                        f"target {j} (trajectory): needs a file (an npz of the "
                        "wavejax trajectory format)"
                    )
                path = t_opts["file"]
                if base_file is not None:
                    from wavejax.io import scenario

                    path = scenario.resolve_path(base_file, path)
                rec = load_recorded(
                    path, boat=int(t_opts.get("boat", 0)), steps=t_opts.get("steps")
                )
            t_opts["_steps"] = int(rec["position"].shape[0])
            t_opts.setdefault("file", rec.get("file", "<memory>"))
            extra = rec
        t = dataclasses.replace(t, options=t_opts)
        new_lanes, mopt = _lane_for(t, dt)
        idx = []
        for ln in new_lanes:
            if ln in lanes and t.kind != "trajectory":
                idx.append(lanes.index(ln))
            else:
                lanes.append(ln)
                lane_extra.append(extra or {})
                idx.append(len(lanes) - 1)
        metrics.append(MetricSpec(t.kind, tuple(idx), tuple(sorted(mopt.items()))))
        if extra is not None:
            refs.append(
                {
                    "position": jnp.asarray(extra["position"], fdt),
                    "rotation": jnp.asarray(extra["rotation"], fdt),
                }
            )
        else:
            refs.append({})
    num_steps = max(ln.steps for ln in lanes)

    # ---- lane data
    def lane_data(ln: Lane, extra: dict):
        z3 = np.zeros(3)
        pos, rot, vel, avel = z3, np.array([1.0, 0, 0, 0]), z3, z3
        th0 = tu0 = 0.0
        th = np.full(num_steps, float(ln.opt("throttle", 0.0)))
        tu = np.full(num_steps, float(ln.opt("turning", 0.0)))
        prof = waves.calm_profile()
        if ln.kind == "drop":
            pos = np.array([0.0, float(ln.opt("drop_height")), 0.0])
        elif ln.kind == "sea":
            ref = _profile_for(ln.opt("sea"), base_file)
            if ln.opt("random", True):
                key = jax.random.fold_in(
                    jax.random.PRNGKey(int(ln.opt("seed", 0))), int(ln.opt("index", 0))
                )
                prof = sea.random_profile(key, ref, struct.to_arrays(sea.SeaParams()))
            else:
                prof = ref
        elif ln.kind == "trajectory":
            b0 = extra["initial"]
            pos, rot = np.asarray(b0["position"]), np.asarray(b0["rotation"])
            vel, avel = np.asarray(b0["velocity"]), np.asarray(b0["angular_velocity"])
            th0, tu0 = float(b0.get("throttle", 0.0)), float(b0.get("turning", 0.0))
            t_rec = extra["throttle"].shape[0]
            th = np.concatenate(
                [extra["throttle"], np.full(num_steps - t_rec, extra["throttle"][-1])]
            )
            tu = np.concatenate(
                [extra["turning"], np.full(num_steps - t_rec, extra["turning"][-1])]
            )
            prof = _profile_for(ln.opt("sea"), base_file)
        prof = jax.tree_util.tree_map(
            lambda a: (
                jnp.asarray(a, fdt)
                if jnp.issubdtype(jnp.asarray(a).dtype, jnp.floating)
                else jnp.asarray(a)
            ),
            prof,
        )
        return LaneData(
            position=jnp.asarray(pos, fdt),
            rotation=jnp.asarray(rot, fdt),
            velocity=jnp.asarray(vel, fdt),
            angular_velocity=jnp.asarray(avel, fdt),
            throttle0=jnp.asarray(th0, fdt),
            turning0=jnp.asarray(tu0, fdt),
            throttle=jnp.asarray(th, fdt),
            turning=jnp.asarray(tu, fdt),
            profile=prof,
        )

    per_lane = [lane_data(ln, ex) for ln, ex in zip(lanes, lane_extra, strict=True)]
    ld = jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *per_lane)

    config, params = make_world(fs, n, dt, sampling, fdt)
    if all(_calm(ln) for ln in lanes):
        # Flat water: every sampling mode gives height 0, normal +Y and vertical velocity 0, so
        # the wave push and the water-velocity drag are exactly 0: leave their samples out (the
        # same dynamics, a much smaller program) and sample the height naively.
        config = config.replace(
            features=forces.ForceFeatures(False, False, False),
            sampling=waves.SamplingConfig(height_iterations=0, normal_mode=waves.NORMAL_ANALYTIC),
        )
    k = _resolved_chunk(chunk, num_steps)
    structure = Structure(
        config=config,
        free=free_t,
        lanes=tuple(lanes),
        metrics=tuple(metrics),
        num_steps=int(num_steps),
        chunk=k,
        num_candidates=n,
    )
    val, sc, lin, quad = _target_arrays(targets, fdt)
    data = ProblemData(
        params=params,
        lanes=ld,
        coords=coords,
        value=val,
        scale=sc,
        linear=lin,
        quadratic=quad,
        refs=tuple(refs),
    )
    u0 = _project(free_t, coords, _encode(free_t, coords, x0))
    return Problem(structure=structure, data=data, u0=u0, targets=tuple(targets))


# ----------------------------------------------------------------------------- recordings


def load_recorded(
    path: str, boat: int = 0, steps: int | None = None, initial: dict | None = None
) -> dict:
    """One boat of a trajectory ``.npz`` (SPEC §13 format) as a trajectory target's data.

    The start: ``initial`` (``{position, rotation, velocity, angular_velocity}``), else the
    file's ``initial_position [N, 3]``, ``initial_rotation [N, 4]``, ``initial_velocity``,
    ``initial_angular_velocity`` arrays (written by :func:`save_recorded`; the state before the
    first row), else the first row itself (then compared from the second row on). Inputs are the
    recorded smoothed ``throttle``/``turning`` rows: replayed as inputs they reproduce themselves
    (the smoothing moves at most its ramp per step, which the recorded values already obey)."""
    from wavejax.io import trajectory

    arrays, _ = trajectory.load_trajectory(path)
    for k in ("position", "rotation", "throttle", "turning"):
        if k not in arrays:
            raise ValueError(f"{path}: a trajectory target needs {k!r} [T, N, ...]")
    pos = np.asarray(arrays["position"], np.float64)[:, boat]
    rot = np.asarray(arrays["rotation"], np.float64)[:, boat]
    th = np.asarray(arrays["throttle"], np.float64)[:, boat]
    tu = np.asarray(arrays["turning"], np.float64)[:, boat]
    vel = np.asarray(arrays.get("velocity", np.zeros_like(arrays["position"])), np.float64)[:, boat]
    avel = np.asarray(
        arrays.get("angular_velocity", np.zeros_like(arrays["position"])), np.float64
    )[:, boat]
    if initial is not None:
        init = {
            "position": np.asarray(initial.get("position", (0, 0, 0)), float),
            "rotation": np.asarray(initial.get("rotation", (1, 0, 0, 0)), float),
            "velocity": np.asarray(initial.get("velocity", (0, 0, 0)), float),
            "angular_velocity": np.asarray(initial.get("angular_velocity", (0, 0, 0)), float),
        }
    elif "initial_position" in arrays:
        init = {
            k: np.asarray(arrays[f"initial_{k}"], np.float64)[boat]
            for k in ("position", "rotation", "velocity", "angular_velocity")
        }
    else:
        init = {
            "position": pos[0],
            "rotation": rot[0],
            "velocity": vel[0],
            "angular_velocity": avel[0],
            "throttle": th[0],
            "turning": tu[0],
        }
        pos, rot, th, tu = pos[1:], rot[1:], th[1:], tu[1:]
    if steps is not None:
        pos, rot, th, tu = pos[: int(steps)], rot[: int(steps)], th[: int(steps)], tu[: int(steps)]
    if pos.shape[0] < 2:
        raise ValueError(f"{path}: a trajectory target needs at least 2 rows")
    return {
        "position": pos,
        "rotation": rot,
        "throttle": th,
        "turning": tu,
        "initial": init,
        "file": str(path),
    }


def save_recorded(
    path: str,
    position,
    rotation,
    throttle,
    turning,
    velocity=None,
    angular_velocity=None,
    initial: dict | None = None,
    dt: float = 0.02,
) -> None:
    """Write a trajectory ``.npz`` (SPEC §13 arrays, ``[T, N, ...]``; missing ones zero) plus the
    ``initial_*`` arrays of the state before the first row (``initial``: ``{position [N, 3],
    rotation [N, 4], velocity, angular_velocity}``)."""
    from wavejax.io import trajectory

    pos = np.asarray(position)
    t_n = pos.shape[:2]
    z3 = np.zeros(t_n + (3,), pos.dtype)
    arrays = {
        "time": (np.arange(t_n[0]) + 1) * dt,
        "position": pos,
        "rotation": np.asarray(rotation),
        "velocity": z3 if velocity is None else np.asarray(velocity),
        "angular_velocity": z3 if angular_velocity is None else np.asarray(angular_velocity),
        "submerged_ratio": np.zeros(t_n),
        "force": z3,
        "torque": z3,
        "throttle": np.asarray(throttle),
        "turning": np.asarray(turning),
        "npc_state": np.zeros(t_n, np.int32),
        "lod_tier": np.zeros(t_n, np.int32),
    }
    if initial is not None:
        for k, v in initial.items():
            arrays[f"initial_{k}"] = np.asarray(v)
    trajectory.save_trajectory(path, arrays, {"source": "wavejax.tune.save_recorded", "dt": dt})


# ----------------------------------------------------------------------------- optimisation


def make_optimizer(
    name: str = "adam",
    learning_rate: float = 0.05,
    *,
    schedule: str = "constant",
    final_fraction: float = 0.1,
    steps: int | None = None,
    clip: float | None = None,
    **kw,
):
    """An optimizer by name: optax's ``adam`` (``b1``, ``b2``, ``eps``) or ``sgd``
    (``momentum``, ``nesterov``), with ``schedule`` ``constant``, ``cosine`` or ``exponential``
    (the learning rate decays to ``final_fraction`` of it over ``steps``) and ``clip`` (clip the
    global gradient norm first); or ``lbfgs`` (:class:`LBFGS`: ``memory``, ``c1``). Learning
    rates are in normalised coordinates (fractions of a key's range)."""
    import optax

    if schedule == "constant" or not steps:
        lr = learning_rate
    elif schedule == "cosine":
        lr = optax.cosine_decay_schedule(learning_rate, int(steps), alpha=final_fraction)
    elif schedule == "exponential":
        lr = optax.exponential_decay(learning_rate, int(steps), final_fraction)
    else:
        raise ValueError(f"schedule must be constant, cosine or exponential, got {schedule!r}")
    if name == "lbfgs":
        return LBFGS(learning_rate=float(learning_rate), **kw)
    if name == "adam":
        opt = optax.adam(lr, **kw)
    elif name == "sgd":
        opt = optax.sgd(lr, **kw)
    else:
        raise ValueError(f"optimizer must be adam, sgd or lbfgs, got {name!r}")
    return optax.chain(optax.clip_by_global_norm(float(clip)), opt) if clip else opt


@dataclasses.dataclass
class TuneResult:
    """What :func:`tune` returns. ``history``: loss per candidate ``[steps + 1, N]`` (the last
    row at the final parameters); ``metrics_*``: ``[M, N]`` target values (file units);
    ``best``: the candidate with the lowest final loss; ``extra_*``: per-metric extra figures."""

    problem: Problem
    u0: dict
    u: dict
    history: np.ndarray
    metrics_before: np.ndarray
    metrics_after: np.ndarray
    loss_before: np.ndarray
    loss_after: np.ndarray
    extra_before: tuple
    extra_after: tuple
    best: int
    seconds: float
    steps: int

    @property
    def values_before(self) -> dict[str, np.ndarray]:
        return self.problem.file_values(self.u0)

    @property
    def values_after(self) -> dict[str, np.ndarray]:
        return self.problem.file_values(self.u)

    def best_stats(self) -> boats.BoatStats:
        st = self.problem.stats(self.u)
        return jax.tree_util.tree_map(lambda x: np.asarray(x[self.best]), st)


def _check_finite(loss, grads, step):
    if not np.isfinite(float(loss)):
        raise FloatingPointError(f"tune: the loss is not finite at step {step}")
    for k, g in grads.items():
        if not np.all(np.isfinite(np.asarray(g))):
            raise FloatingPointError(f"tune: the gradient of {k!r} is not finite at step {step}")


@dataclasses.dataclass(frozen=True)
class LBFGS:
    """Per-candidate L-BFGS with a backtracking (Armijo) line search, run on the host (beyond
    optax's adam/sgd; a line search needs the loss at trial points, which every gradient call
    gives for all candidates at once). Each candidate keeps its own curvature pairs and step
    length, so candidates never wait for each other: one gradient call per step, as with adam.
    ``learning_rate``: the first step (and any step after a reset) moves the largest coordinate
    by this much (a fraction of a key's range); ``memory``: curvature pairs kept; ``c1``: the
    Armijo constant. Trial points are projected onto the bounds."""

    learning_rate: float = 0.05
    memory: int = 10
    c1: float = 1e-4


class _Flat:
    """Flatten ``{key: [N, ...]}`` coordinates to ``[N, D]`` float64 and back."""

    def __init__(self, u: dict):
        self.keys = list(u)
        self.shapes = {k: tuple(np.shape(v)) for k, v in u.items()}
        self.sizes = {k: int(np.prod(self.shapes[k][1:], dtype=int)) for k in self.keys}
        self.dtype = {k: np.asarray(v).dtype for k, v in u.items()}

    def flat(self, u: dict) -> np.ndarray:
        n = self.shapes[self.keys[0]][0]
        return np.concatenate([np.asarray(u[k], np.float64).reshape(n, -1) for k in self.keys], 1)

    def unflat(self, x: np.ndarray) -> dict:
        out, i = {}, 0
        for k in self.keys:
            j = i + self.sizes[k]
            out[k] = jnp.asarray(x[:, i:j].reshape(self.shapes[k]), self.dtype[k])
            i = j
        return out

    def per_key(self, values: dict) -> np.ndarray:
        """``[D]`` from one number per key."""
        return np.concatenate([np.full(self.sizes[k], values[k], np.float64) for k in self.keys])


class _LBFGSStepper:
    def __init__(self, problem: Problem, cfg: LBFGS, u0: dict, frozen: set):
        self.cfg = cfg
        self.fl = _Flat(u0)
        c = problem.data.coords
        lo, hi = {}, {}
        for p in problem.structure.free:
            if p.transform == "linear":
                off, sc = float(np.asarray(c.offset[p.key])), float(np.asarray(c.scale[p.key]))
                lo[p.key] = (float(np.asarray(c.lower[p.key])) - off) / sc
                hi[p.key] = (float(np.asarray(c.upper[p.key])) - off) / sc
            else:
                lo[p.key], hi[p.key] = -np.inf, np.inf
        self.lo, self.hi = self.fl.per_key(lo), self.fl.per_key(hi)
        self.mask = self.fl.per_key({k: 0.0 if k in frozen else 1.0 for k in self.fl.keys})
        self.n = self.fl.shapes[self.fl.keys[0]][0]
        self.acc_u = None  # accepted points [N, D]
        self.acc_f = None
        self.acc_g = None
        self.hist = [[] for _ in range(self.n)]
        self.d = None
        self.alpha = np.zeros(self.n)

    def _direction(self, i: int) -> np.ndarray:
        g = self.acc_g[i] * self.mask
        q = g.copy()
        hist = self.hist[i]
        alphas = []
        for s, y in reversed(hist):
            a = (s @ q) / (y @ s)
            alphas.append(a)
            q = q - a * y
        if hist:
            s, y = hist[-1]
            q = q * ((s @ y) / (y @ y))
        for (s, y), a in zip(hist, reversed(alphas), strict=True):
            b = (y @ q) / (y @ s)
            q = q + s * (a - b)
        d = -q * self.mask
        if not np.all(np.isfinite(d)) or d @ g >= 0:
            self.hist[i] = []
            d = -g
        return d

    def _start_step(self, i: int) -> None:
        d = self._direction(i)
        self.d[i] = d
        big = np.max(np.abs(d)) if d.size else 0.0
        if big == 0 or self.acc_f[i] == 0:
            self.alpha[i] = 0.0
        elif not self.hist[i]:
            self.alpha[i] = self.cfg.learning_rate / big
        else:
            self.alpha[i] = 1.0

    def _trial(self, i: int) -> np.ndarray:
        return np.clip(self.acc_u[i] + self.alpha[i] * self.d[i], self.lo, self.hi)

    def observe(self, u: dict, f: np.ndarray, g: dict) -> dict:
        x = self.fl.flat(u)
        gx = self.fl.flat(g)
        f = np.asarray(f, np.float64)
        if self.acc_u is None:
            self.acc_u, self.acc_f, self.acc_g = x.copy(), f.copy(), gx.copy()
            self.d = np.zeros_like(x)
            for i in range(self.n):
                self._start_step(i)
        else:
            for i in range(self.n):
                step = x[i] - self.acc_u[i]
                if not np.any(step):
                    self._start_step(i)
                    continue
                ok = (
                    np.isfinite(f[i])
                    and np.all(np.isfinite(gx[i]))
                    and f[i] <= self.acc_f[i] + self.cfg.c1 * (self.acc_g[i] @ step)
                )
                if ok:
                    y = (gx[i] - self.acc_g[i]) * self.mask
                    if step @ y > 1e-12 * np.linalg.norm(step) * np.linalg.norm(y):
                        self.hist[i].append((step, y))
                        self.hist[i] = self.hist[i][-self.cfg.memory :]
                    self.acc_u[i], self.acc_f[i], self.acc_g[i] = x[i], f[i], gx[i]
                    self._start_step(i)
                else:
                    self.alpha[i] *= 0.5
                    if self.alpha[i] * np.max(np.abs(self.d[i])) < 1e-12:
                        self.hist[i] = []
                        self._start_step(i)
        trial = np.stack([self._trial(i) for i in range(self.n)])
        return self.fl.unflat(trial)

    def accepted(self) -> tuple[dict, np.ndarray]:
        return self.fl.unflat(self.acc_u), self.acc_f


class _OptaxStepper:
    def __init__(self, problem: Problem, optimizer, u0: dict, frozen: set):
        import optax

        self.state = optimizer.init(u0)

        @jax.jit
        def update(u, g, state):
            g = {k: (jnp.zeros_like(v) if k in frozen else v) for k, v in g.items()}
            upd, state = optimizer.update(g, state, u)
            return problem.project(optax.apply_updates(u, upd)), state

        self._update = update
        self.u, self.f = u0, None

    def observe(self, u: dict, f: np.ndarray, g: dict) -> dict:
        self.u, self.f = u, np.asarray(f)
        new, self.state = self._update(u, g, self.state)
        return new

    def accepted(self) -> tuple[dict, np.ndarray]:
        return self.u, self.f


def tune(
    problem: Problem,
    optimizer=None,
    steps: int = 100,
    *,
    u0: dict | None = None,
    frozen: Sequence[str] = (),
    progress: bool = True,
    callback: Callable[[int, float, dict], None] | None = None,
) -> TuneResult:
    """Tune ``problem`` from ``u0`` (default ``problem.u0``) with ``steps`` gradient calls.

    ``optimizer``: an optax GradientTransformation (default Adam 0.05; the coordinates are
    projected onto the bounds after each update) or an :class:`LBFGS`. ``frozen``: free keys kept
    at their start (their gradient is zeroed; no recompile). A tqdm bar shows the loss (the sum
    over candidates of each one's current loss); ``callback(step, loss, u)`` after each step.
    Each candidate's result is its accepted point (adam/sgd: the last one)."""
    from tqdm import tqdm

    optimizer = optimizer or make_optimizer()
    u = dict(problem.u0 if u0 is None else u0)
    start = dict(u)
    frozen = set(frozen)
    if isinstance(optimizer, LBFGS):
        stepper = _LBFGSStepper(problem, optimizer, u, frozen)
    else:
        stepper = _OptaxStepper(problem, optimizer, u, frozen)
    t0 = time.perf_counter()
    history = []
    (loss, aux), g = problem.value_and_grad(u)
    _check_finite(loss, g, 0)
    first = jax.device_get(aux)
    history.append(np.asarray(first["loss"]))
    bar = tqdm(total=steps, disable=not progress, desc="tune", unit="step")
    bar.set_postfix(loss=f"{float(loss):.4g}")
    for i in range(steps):
        u = stepper.observe(u, np.asarray(aux["loss"]), g)
        (loss, aux), g = problem.value_and_grad(u)
        per = np.asarray(aux["loss"])
        if not isinstance(optimizer, LBFGS):
            _check_finite(loss, g, i + 1)
        current = (
            per if not isinstance(optimizer, LBFGS) else np.minimum(per, stepper.accepted()[1])
        )
        history.append(current)
        bar.set_postfix(loss=f"{float(np.sum(current)):.4g}")
        bar.update(1)
        if callback is not None:
            callback(i + 1, float(np.sum(current)), u)
    bar.close()
    if isinstance(optimizer, LBFGS) and steps:
        stepper.observe(u, np.asarray(aux["loss"]), g)  # accept the last trial if it is better
        acc, _ = stepper.accepted()
        if any(not np.array_equal(np.asarray(acc[k]), np.asarray(u[k])) for k in u):
            u = acc
            (loss, aux), g = problem.value_and_grad(u)
        history[-1] = np.asarray(aux["loss"])
    last = jax.device_get(aux)
    loss_after = np.asarray(last["loss"])
    return TuneResult(
        problem=problem,
        u0=start,
        u=u,
        history=np.stack(history),
        metrics_before=np.asarray(first["metrics"]),
        metrics_after=np.asarray(last["metrics"]),
        loss_before=np.asarray(first["loss"]),
        loss_after=loss_after,
        extra_before=first["extra"],
        extra_after=last["extra"],
        best=int(np.argmin(loss_after)),
        seconds=time.perf_counter() - t0,
        steps=int(steps),
    )


# ----------------------------------------------------------------------------- files


def stats_to_yaml_dict(stats: boats.BoatStats) -> dict[str, Any]:
    """:func:`wavejax.boats.to_yaml_dict` plus the ``props`` list (which it leaves out), so the
    written file loads back to the same stats."""
    from wavejax import props as props_mod

    out = boats.to_yaml_dict(stats)
    pr = stats.props
    meta = {f.name: f.metadata for f in struct.param_fields(props_mod.PropParams)}
    cols = {k: np.atleast_1d(np.asarray(getattr(pr, k))) for k in meta}
    items = []
    for i in range(len(cols["spin_speed"])):
        d = {}
        for k, md in meta.items():
            v = cols[k][i]
            if md["enum"]:
                d[k] = md["enum"][int(v)]
            else:
                d[k] = float(np.degrees(v)) if _deg(md["unit"]) else float(v)
        items.append(d)
    out["props"] = items
    return out


def _write_yaml(path: str, data: dict, header: str = "") -> None:
    import yaml

    with open(path, "w") as fh:
        if header:
            fh.write("".join(f"# {line}\n" for line in header.splitlines()))
        yaml.safe_dump(data, fh, sort_keys=False, default_flow_style=None, width=100)


def report_dict(result: TuneResult) -> dict[str, Any]:
    """The report's figures (JSON-able): targets before/after per candidate, the free values with
    their bounds, the loss history."""
    pr = result.problem
    b = result.best
    tg = []
    for j, t in enumerate(pr.targets):
        unit = TARGET_KINDS[t.kind][1]
        mode = t.mode or TARGET_KINDS[t.kind][2]
        before = float(result.metrics_before[j, b])
        after = float(result.metrics_after[j, b])
        row = {
            "target": t.label(),
            "kind": t.kind,
            "unit": unit,
            "mode": mode,
            "value": float(t.value),
            "weight": float(t.weight),
            "before": before,
            "after": after,
        }
        if mode == "match":
            denom = abs(float(t.value)) if t.value else 1.0
            row["error_before"] = (before - t.value) / denom
            row["error_after"] = (after - t.value) / denom
            row["tolerance"] = float(t.tolerance)
            row["met"] = bool(abs(row["error_after"]) <= t.tolerance)
        for name in ("position_rms", "rotation_rms"):
            if name in result.extra_after[j]:
                row[f"{name}_before"] = float(np.asarray(result.extra_before[j][name])[b])
                row[f"{name}_after"] = float(np.asarray(result.extra_after[j][name])[b])
        tg.append(row)
    vb, va = result.values_before, result.values_after
    ps = []
    for p in pr.structure.free:
        a = np.asarray(va[p.key][b], float)
        lo, hi = p.lower, p.upper
        tol = 1e-6 * max(
            1.0, abs(lo) if math.isfinite(lo) else 1.0, abs(hi) if math.isfinite(hi) else 1.0
        )
        ps.append(
            {
                "key": p.key,
                "unit": p.unit,
                "lower": lo if math.isfinite(lo) else None,
                "upper": hi if math.isfinite(hi) else None,
                "transform": p.transform,
                "before": np.asarray(vb[p.key][b], float).tolist(),
                "after": a.tolist(),
                "within_bounds": bool(np.all(a >= lo - tol) and np.all(a <= hi + tol)),
                "at_bound": bool(np.any(np.abs(a - lo) <= tol) or np.any(np.abs(a - hi) <= tol)),
            }
        )
    return {
        "best_candidate": b,
        "candidates": pr.structure.num_candidates,
        "steps": result.steps,
        "seconds": round(result.seconds, 3),
        "loss_before": float(result.loss_before[b]),
        "loss_after": float(result.loss_after[b]),
        "loss_after_all": result.loss_after.tolist(),
        "targets": tg,
        "params": ps,
        "history": result.history[:, b].tolist(),
    }


def _fmt(x) -> str:
    if isinstance(x, list):
        return "[" + ", ".join(_fmt(v) for v in x) + "]"
    if x is None:
        return "—"
    return f"{x:.4g}"


def report_markdown(rep: dict) -> str:
    lines = [
        "# Tuning report",
        "",
        f"{rep['candidates']} candidate(s), {rep['steps']} steps in {rep['seconds']:.1f} s; "
        f"best candidate {rep['best_candidate']}: loss {rep['loss_before']:.4g} → "
        f"{rep['loss_after']:.4g}.",
        "",
    ]
    if rep["candidates"] > 1:
        la = rep["loss_after_all"]
        lines += [
            "Final loss per candidate: "
            + ", ".join(f"{x:.3g}" for x in la[:32])
            + (f", … ({len(la)} in all)" if len(la) > 32 else "")
            + ".",
            "",
        ]
    lines += [
        "| target | unit | value | before | after | error before | error after | met |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for t in rep["targets"]:
        if "error_after" in t:
            lines.append(
                f"| {t['target']} | {t['unit']} | {_fmt(t['value'])} | "
                f"{_fmt(t['before'])} | {_fmt(t['after'])} | "
                f"{100 * t['error_before']:+.2f} % | {100 * t['error_after']:+.2f} % | "
                f"{'yes' if t['met'] else 'NO'} (±{100 * t['tolerance']:.3g} %) |"
            )
        else:
            extra = ""
            if "position_rms_after" in t:
                extra = (
                    f" (position RMS {t['position_rms_before']:.4g} → "
                    f"{t['position_rms_after']:.4g} m, rotation RMS "
                    f"{t['rotation_rms_before']:.4g} → {t['rotation_rms_after']:.4g} deg)"
                )
            lines.append(
                f"| {t['target']} ({t['mode']}){extra} | {t['unit']} | — | "
                f"{_fmt(t['before'])} | {_fmt(t['after'])} | — | — | — |"
            )
    lines += [
        "",
        "| parameter | unit | lower | upper | before | after | within bounds | at bound |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for p in rep["params"]:
        lines.append(
            f"| {p['key']} | {p['unit']} | {_fmt(p['lower'])} | {_fmt(p['upper'])} | "
            f"{_fmt(p['before'])} | {_fmt(p['after'])} | "
            f"{'yes' if p['within_bounds'] else 'NO'} | "
            f"{'yes' if p['at_bound'] else 'no'} |"
        )
    lines += ["", "![loss](loss.png)", ""]
    return "\n".join(lines)


def plot_history(result: TuneResult, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    h = result.history
    fig, ax = plt.subplots(figsize=(6, 3.6), dpi=110)
    steps = np.arange(h.shape[0])
    if h.shape[1] > 1:
        for i in range(min(h.shape[1], 64)):
            ax.plot(steps, h[:, i], color="0.75", lw=0.6)
    ax.plot(steps, h[:, result.best], color="C0", lw=1.6, label=f"candidate {result.best}")
    ax.set_yscale("log" if np.all(h > 0) else "symlog")
    ax.set_xlabel("step")
    ax.set_ylabel("loss")
    ax.set_title("wavejax tune: loss")
    ax.grid(True, alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def write_outputs(
    result: TuneResult, out_dir: str, boat_file: str = "tuned_boat.yaml", source: str = ""
) -> dict[str, str]:
    """Write the best candidate's BoatStats YAML, ``report.md``, ``report.json`` and ``loss.png``
    into ``out_dir``; returns their paths."""
    os.makedirs(out_dir, exist_ok=True)
    rep = report_dict(result)
    paths = {
        "boat": os.path.join(out_dir, boat_file),
        "report": os.path.join(out_dir, "report.md"),
        "json": os.path.join(out_dir, "report.json"),
        "plot": os.path.join(out_dir, "loss.png"),
    }
    stats = result.best_stats()
    header = (
        f"Tuned by `wavejax tune {source}` (candidate {result.best}, loss "
        f"{rep['loss_before']:.4g} -> {rep['loss_after']:.4g}).\n"
        f"Free keys: {', '.join(p.key for p in result.problem.structure.free)}."
    )
    _write_yaml(paths["boat"], stats_to_yaml_dict(stats), header)
    with open(paths["json"], "w") as fh:
        json.dump(rep, fh, indent=1)
    with open(paths["report"], "w") as fh:
        fh.write(report_markdown(rep))
    plot_history(result, paths["plot"])
    return paths


# ----------------------------------------------------------------------------- tune files

TUNE_KEYS = {
    "boat",
    "overrides",
    "candidates",
    "dt",
    "dtype",
    "sampling",
    "bounds",
    "free",
    "targets",
    "optimizer",
    "steps",
    "chunk",
    "output",
    "name",
    "description",
}


@dataclasses.dataclass
class TuneJob:
    """A tune file, loaded: the problem, the optimizer, the steps and where to write."""

    problem: Problem
    optimizer: Any
    steps: int
    out_dir: str
    boat_file: str
    path: str
    frozen: tuple[str, ...] = ()


def _candidate_starts(base: dict, cand: Any, faults: cfgio.Faults):
    """Override maps (file units), one per candidate."""
    if cand is None or cand == 1:
        return [dict(base)]
    if isinstance(cand, int) and not isinstance(cand, bool) and cand >= 1:
        cand = {"count": cand}
    if isinstance(cand, list):
        out = []
        for i, c in enumerate(cand):
            if not isinstance(c, dict):
                faults.add(f"candidates[{i}]", "must be a map of boat keys (overrides)")
                continue
            out.append(dict(base, **c))
        return out or [dict(base)]
    if not isinstance(cand, dict):
        faults.add(
            "candidates", "must be a count, a list of override maps or {count, spread, seed, init}"
        )
        return [dict(base)]
    for k in sorted(set(cand) - {"count", "spread", "seed", "init"}):
        faults.add(f"candidates.{k}", "unknown key (known: count, init, seed, spread)")
    count = cand.get("count", 1)
    if not isinstance(count, int) or count < 1:
        faults.add("candidates.count", f"must be a whole number >= 1, got {count!r}")
        return [dict(base)]
    init = cand.get("init", "jitter")
    if init not in ("jitter", "uniform"):
        faults.add("candidates.init", f"must be jitter or uniform, got {init!r}")
        init = "jitter"
    spread = float(cand.get("spread", 0.2))
    rng = np.random.default_rng(int(cand.get("seed", 0)))
    return [
        dict(base, _jitter=(init, spread, int(rng.integers(2**31)))) if i else dict(base)
        for i in range(count)
    ]


def load_tune_file(
    path: str, steps: int | None = None, out_dir: str | None = None, dtype=None
) -> TuneJob:
    """Read and validate a tune file (see ``docs/tune.md``); every fault is reported at once."""
    from wavejax.io import scenario

    path = str(path)
    data = cfgio.read_yaml(path)
    faults = cfgio.Faults(path)
    for k in sorted(set(data) - TUNE_KEYS):
        faults.add(k, f"unknown key (known: {', '.join(sorted(TUNE_KEYS))})")
    boat_rel = data.get("boat")
    if not isinstance(boat_rel, str):
        faults.add("boat", "must name a boat file (e.g. ../boats/npc.yaml)")
        faults.raise_if_any()
    boat_path = scenario.resolve_path(path, boat_rel)
    overrides = data.get("overrides", {}) or {}
    if not isinstance(overrides, dict):
        faults.add("overrides", "must be a map of boat keys")
        overrides = {}
    free = data.get("free")
    if isinstance(free, list):
        free = {k: {} for k in free}
    if not isinstance(free, dict) or not free:
        faults.add("free", "must map the keys to tune to {min, max} (or list them)")
        free = {}
    for k, v in free.items():
        try:
            param_field(k)
        except KeyError as exc:
            faults.add(f"free.{k}", str(exc).strip("'\""))
            continue
        if v is not None and not isinstance(v, dict):
            faults.add(f"free.{k}", "must be a map {min, max, curve} or empty")
        elif v:
            for b in ("min", "max"):
                if b in v and (isinstance(v[b], bool) or not isinstance(v[b], (int, float))):
                    faults.add(f"free.{k}.{b}", f"must be a number, got {v[b]!r}")
            if (
                "min" in v
                and "max" in v
                and isinstance(v["min"], (int, float))
                and isinstance(v["max"], (int, float))
                and v["min"] > v["max"]
            ):
                faults.add(f"free.{k}", "min must not exceed max")
    dt = data.get("dt", 0.02)
    if isinstance(dt, bool) or not isinstance(dt, (int, float)) or not dt > 0:
        faults.add("dt", f"must be a number > 0, got {dt!r}")
        dt = 0.02
    dname = data.get("dtype", "float32")
    if dname not in ("float32", "float64"):
        faults.add("dtype", f"must be float32 or float64, got {dname!r}")
        dname = "float32"
    bounds = data.get("bounds", "project")
    if bounds not in ("project", "sigmoid"):
        faults.add("bounds", f"must be project or sigmoid, got {bounds!r}")
    samp = data.get("sampling", {}) or {}
    skeys = {
        "height_mode",
        "height_iterations",
        "normal_mode",
        "normal_sample_offset",
        "exact_iterations",
        "exact_root",
    }
    if not isinstance(samp, dict):
        faults.add("sampling", "must be a map")
        samp = {}
    for k in sorted(set(samp) - skeys):
        faults.add(f"sampling.{k}", f"unknown key (known: {', '.join(sorted(skeys))})")
    hm = {"iterate": 0, "exact": 1}.get(samp.get("height_mode", 0), samp.get("height_mode", 0))
    nm = {"finite_difference": 0, "analytic": 1}.get(
        samp.get("normal_mode", 0), samp.get("normal_mode", 0)
    )
    sampling = waves.SamplingConfig(
        height_mode=int(hm),
        height_iterations=int(samp.get("height_iterations", 4)),
        normal_mode=int(nm),
        normal_sample_offset=float(samp.get("normal_sample_offset", 0.5)),
        exact_iterations=int(samp.get("exact_iterations", 6)),
        exact_root=samp.get("exact_root", "evaluate"),
    )
    if sampling.exact_root not in waves.EXACT_ROOT_MODES:
        faults.add(
            "sampling.exact_root",
            f"must be one of {', '.join(waves.EXACT_ROOT_MODES)}, got {sampling.exact_root!r}",
        )
    targets = []
    raw_t = data.get("targets")
    if not isinstance(raw_t, list) or not raw_t:
        faults.add("targets", "must be a non-empty list of {kind, value, weight, ...}")
        raw_t = []
    for j, t in enumerate(raw_t):
        key = f"targets[{j}]"
        if not isinstance(t, dict) or t.get("kind") not in TARGET_KINDS:
            faults.add(f"{key}.kind", f"must be one of {', '.join(TARGET_KINDS)}")
            continue
        kind = t["kind"]
        allowed = set(LANE_KINDS[TARGET_KINDS[kind][0]]) | set(METRIC_OPTIONS[kind])
        for k in sorted(set(t) - COMMON_TARGET_KEYS - allowed):
            faults.add(
                f"{key}.{k}",
                f"unknown key for {kind} (known: "
                f"{', '.join(sorted(COMMON_TARGET_KEYS | allowed))})",
            )
        mode = t.get("mode", TARGET_KINDS[kind][2])
        if mode not in MODES:
            faults.add(f"{key}.mode", f"must be one of {', '.join(MODES)}")
        if mode == "match" and "value" not in t:
            faults.add(f"{key}.value", "a match target needs a value")
        for k in ("value", "weight", "scale", "tolerance"):
            if k in t and (isinstance(t[k], bool) or not isinstance(t[k], (int, float))):
                faults.add(f"{key}.{k}", f"must be a number, got {t[k]!r}")
        if "weight" in t and isinstance(t["weight"], (int, float)) and t["weight"] < 0:
            faults.add(f"{key}.weight", "must be >= 0")
        opts = {k: v for k, v in t.items() if k not in COMMON_TARGET_KEYS}
        targets.append(
            Target(
                kind=kind,
                value=float(t.get("value", 0.0)),
                weight=float(t.get("weight", 1.0)),
                scale=None if t.get("scale") is None else float(t["scale"]),
                mode=mode,
                tolerance=float(t.get("tolerance", 0.02)),
                options=opts,
                name=t.get("name"),
            )
        )
    opt_raw = data.get("optimizer", {}) or {}
    if not isinstance(opt_raw, dict):
        faults.add("optimizer", "must be a map {name: adam|sgd, learning_rate, ...}")
        opt_raw = {}
    opt_kw = dict(opt_raw)
    oname = opt_kw.pop("name", "adam")
    lr = opt_kw.pop("learning_rate", 0.05)
    if oname not in ("adam", "sgd", "lbfgs"):
        faults.add("optimizer.name", f"must be adam, sgd or lbfgs, got {oname!r}")
    if isinstance(lr, bool) or not isinstance(lr, (int, float)) or not lr > 0:
        faults.add("optimizer.learning_rate", f"must be a number > 0, got {lr!r}")
        lr = 0.05
    okeys = {
        "adam": {"b1", "b2", "eps", "clip", "schedule", "final_fraction"},
        "sgd": {"momentum", "nesterov", "clip", "schedule", "final_fraction"},
        "lbfgs": {"memory", "c1"},
    }.get(oname, set())
    if opt_kw.get("schedule", "constant") not in ("constant", "cosine", "exponential"):
        faults.add(
            "optimizer.schedule",
            f"must be constant, cosine or exponential, got {opt_kw.get('schedule')!r}",
        )
    for k in sorted(set(opt_kw) - okeys):
        faults.add(
            f"optimizer.{k}",
            f"unknown key for {oname} (known: learning_rate, name, {', '.join(sorted(okeys))})",
        )
    n_steps = data.get("steps", 100) if steps is None else steps
    if not isinstance(n_steps, int) or isinstance(n_steps, bool) or n_steps < 0:
        faults.add("steps", f"must be a whole number >= 0, got {n_steps!r}")
        n_steps = 0
    out = data.get("output", {}) or {}
    if not isinstance(out, dict):
        faults.add("output", "must be a map {dir, boat}")
        out = {}
    for k in sorted(set(out) - {"dir", "boat"}):
        faults.add(f"output.{k}", "unknown key (known: boat, dir)")
    faults.raise_if_any()

    # ---- candidates' stats (each validated by the boat loader)
    starts = _candidate_starts(overrides, data.get("candidates"), faults)
    faults.raise_if_any()
    stats_list = []
    for ov in starts:
        jit_spec = ov.pop("_jitter", None)
        st = boats.load_boat(boat_path, overrides=ov or None)
        if jit_spec is not None:
            st = _jitter(st, free, jit_spec)
        stats_list.append(st)
    fdt = dtype or (jnp.float64 if dname == "float64" else jnp.float32)
    try:
        problem = build_problem(
            stats_list,
            free,
            targets,
            dt=float(dt),
            sampling=sampling,
            bounds=bounds,
            chunk=data.get("chunk"),
            dtype=fdt,
            base_file=path,
        )
    except (ValueError, KeyError) as exc:
        faults.add("", str(exc))
        faults.raise_if_any()
    base_dir = os.path.dirname(os.path.abspath(path))
    od = out_dir or os.path.join(
        base_dir, out.get("dir", os.path.splitext(os.path.basename(path))[0] + "_out")
    )
    return TuneJob(
        problem=problem,
        optimizer=make_optimizer(oname, float(lr), steps=int(n_steps), **opt_kw),
        steps=int(n_steps),
        out_dir=od,
        boat_file=out.get("boat", "tuned_boat.yaml"),
        path=path,
    )


def _jitter(st: boats.BoatStats, free: dict, spec) -> boats.BoatStats:
    """A candidate start: each free value scaled by ``1 + U(−spread, spread)`` (``jitter``) or
    drawn uniformly within its bounds (``uniform``), clipped to its bounds."""
    init, spread, seed = spec
    rng = np.random.default_rng(seed)
    for key, b in free.items():
        b = b or {}
        _, md = param_field(key)
        v = get_value(st, key)
        lo, hi = _rule_bounds(md["rule"]) if md["kind"] != "curve" else (-math.inf, math.inf)
        if _deg(md["unit"]):
            lo, hi = math.radians(lo), math.radians(hi)
        conv = math.radians if _deg(md["unit"]) else float
        lo = max(lo, conv(b["min"])) if "min" in b else lo
        hi = min(hi, conv(b["max"])) if "max" in b else hi
        if md["kind"] == "curve":
            keys = np.array(v.keys, float)
            n = _real_keys(keys)
            vals = keys[:n, 1]
            new = _draw(rng, vals, init, spread, lo, hi)
            lin = _is_piecewise_linear(keys, n)
            keys = np.asarray(_set_curve_values(jnp.asarray(keys), jnp.asarray(new), n, lin))
            st = set_value(st, key, curves.Curve(keys=keys))
        else:
            a = np.asarray(v, float)
            new = _draw(rng, a, init, spread, lo, hi)
            st = set_value(st, key, tuple(new.tolist()) if new.ndim else float(new))
    return st


def _draw(rng, a, init, spread, lo, hi):
    a = np.asarray(a, float)
    if init == "uniform" and math.isfinite(lo) and math.isfinite(hi):
        return rng.uniform(lo, hi, a.shape)
    return np.clip(a * (1.0 + rng.uniform(-spread, spread, a.shape)), lo, hi)


def run_job(job: TuneJob, progress: bool = True, quiet: bool = False) -> dict:
    """Run a loaded tune file and write its outputs; returns a summary (paths and figures)."""
    result = tune(job.problem, job.optimizer, job.steps, frozen=job.frozen, progress=progress)
    paths = write_outputs(result, job.out_dir, job.boat_file, source=os.path.basename(job.path))
    rep = report_dict(result)
    summary = {
        "tune": job.path,
        "steps": job.steps,
        "candidates": job.problem.structure.num_candidates,
        "best": result.best,
        "loss_before": rep["loss_before"],
        "loss_after": rep["loss_after"],
        "targets": {
            t["target"]: {
                "value": t["value"],
                "before": t["before"],
                "after": t["after"],
                **({"met": t["met"]} if "met" in t else {}),
            }
            for t in rep["targets"]
        },
        "seconds": round(result.seconds, 2),
        **paths,
    }
    if not quiet:
        print(json.dumps(summary))
    return summary

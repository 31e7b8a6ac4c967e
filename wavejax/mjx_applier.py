"""The dynamic applier (SPEC §7 ``dynamic``): MuJoCo MJX integrates the water forces.

This is the document's dynamic-rigidbody applier, with MuJoCo MJX in the role of Unity's physics
engine. It is an adapter at the top of the stack (STYLE.md example 13): the core never imports
it; :mod:`wavejax.fleet` and :mod:`wavejax.io.scenario` import it lazily when a scenario says
``applier: dynamic``. It needs the ``mjx`` extra (``pip install mujoco mujoco-mjx``).

The model (one per boat kind, built as an MJCF string by :func:`model_xml`)::

    world: the scenario's static obstacles as geoms (spheres, oriented boxes, capsules)
    boat:  one free body whose frame is the boat's centre of mass, with the hull's mass and
           diagonal inertia (``inertia · mass``, body axes), and one box geom of the hull's half
           size placed at ``−center_of_mass`` (the hull box is centred on the boat's origin,
           as in :mod:`wavejax.collisions`)
    gravity 0 (WaterForces applies gravity), Euler integrator, friction ``collision.friction``,
    the contact ``solref`` from ``collision.bounciness`` (see :func:`contact_solref`).

One step (:func:`fleet_step`), vmapped over the fleet inside the jitted fleet step::

    qpos, qvel  = the MJX state, or re-synced from ``bodies`` where the fleet changed them
    xfrc_applied[boat] = [force, torque] of WaterForces (world frame, at the centre of mass)
    repeat substeps:  mjx.step, then the depenetration cap and the apply_* masks
    qvel *= damping factor of damping_epsilon (as the manual applier)
    BodyState  <- qpos, qvel (origin = com − rotate(q, center_of_mass), world ω)

Batching. MJX simulates one boat plus the obstacles per batch element (``vmap`` over boats of
``mjx.step`` with per-boat Data); boats do not collide with each other in this applier (the
manual applier's boat–boat depenetration is the way to get that). A mixed fleet uses one model
structure: the kinds' models are compiled by MuJoCo on the host, and the model fields that
differ between kinds (mass, inertia, geom size, and what MuJoCo derives from them: ``dof_M0``,
``body_invweight0``, ``geom_rbound``, ...) are stacked ``[K, ...]`` and gathered per boat by its
kind index in the step, every other field is shared (``vmap`` ``in_axes=None``). So the derived
fields are exactly MuJoCo's. The hull numbers MJX uses are those given to :func:`build` (changing
``params.stats.hull`` afterwards needs a rebuild; the centre-of-mass offset for the pose
conversion and ``damping_epsilon`` / ``apply_*`` masks are read from the traced stats).

State and re-sync. :class:`MJXState` keeps ``qpos``/``qvel``/``qacc_warmstart`` per boat (the
only Data fields that carry over between MuJoCo steps; the rest of ``mjx.Data`` is rebuilt from a
constant template each step, so the fleet state stays small and saves/resumes as arrays) and the
BodyState this applier returned last (``last``). MJX's ``qpos``/``qvel`` are the source of truth
between steps; a boat whose incoming ``bodies`` differ in any bit from ``last`` (a teleport or
impulse command, a LOD hand-over from a cheap tier, a user editing the state) is re-synced from
``bodies`` (and its warm start cleared). Boats with ``active`` false (cheap LOD tiers) are not
stepped: they are returned as given and their MJX state follows them.

Depenetration cap (beyond the design, as Unity's ``Rigidbody.maxDepenetrationVelocity``): a soft
contact spring that finds a boat deep inside an obstacle (spawned there, handed over from a cheap
tier) would fling it out at hundreds of m/s. After each MuJoCo substep the boat's speed may exceed
neither its contact-free speed (``|v + F/m h|``, with a rounding slack of ``CAP_ROUNDING``) nor
``max_depenetration_velocity``, whichever is larger; likewise its angular speed against its
contact-free angular speed (MuJoCo's Euler step of the body-frame rate, gyroscopic term
included) and ``max_depenetration_velocity / |size/2|``. A capped or masked boat has its pose
integrated from the capped velocities exactly as MuJoCo's Euler does.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from wavejax import applier as app
from wavejax import math as wm
from wavejax import struct
from wavejax.body import BodyState, ForceResult

try:  # the optional extra
    import mujoco
    from mujoco import mjx
except ImportError as exc:  # pragma: no cover - exercised only without the extra
    raise ImportError(
        "the dynamic applier needs MuJoCo MJX: pip install 'wavejax[mjx]' (mujoco, mujoco-mjx)"
    ) from exc

Array = jnp.ndarray

__all__ = [
    "MJXOptions",
    "MJXStatic",
    "MJXState",
    "options_from_dict",
    "contact_solref",
    "restitution_damping_ratio",
    "model_xml",
    "build",
    "init_state",
    "fleet_step",
    "body_from_qpos",
]

BOAT_BODY = 1  # body id of the boat (0 is the world)
# Relative slack of the contact-free speeds in the depenetration cap: float32 rounding of
# MuJoCo's own step (a few ulps) must not trip the cap of a boat that touches nothing. It
# must stay tiny: a boat kept in contact above max_depenetration_velocity would otherwise
# gain this factor every substep (a 1 % slack let a boat pushed out of a wall ratchet from
# 10.1 to 10.4 m/s in 15 steps).
CAP_ROUNDING = 1e-5


# ----------------------------------------------------------------------------- options


@dataclasses.dataclass(frozen=True)
class MJXOptions:
    """Static options of the MJX applier (a change recompiles). The scenario key ``mjx:`` holds
    them.

    ``substeps``: MuJoCo steps per fleet step (``timestep = dt / substeps``); more substeps give
    stiffer contacts and less penetration at a proportional cost. ``iterations`` /
    ``ls_iterations`` / ``tolerance``: the Newton solver's iterations, line-search iterations and
    relative tolerance per MuJoCo step. The vmapped solver runs until the slowest boat of the
    batch converges or the iterations run out, and MuJoCo's default tolerance 1e-8 is below
    float32 resolution (it never exits early), hence 1e-6; a hull pressed flat on a wall (four
    box–box contacts, 16 pyramid rows) needs 8 iterations to converge here, fewer overshoot
    (4 threw a 12 m/s boat back at 11 m/s), hence 10. ``contact_omega_h``: the contact
    spring's natural frequency times the substep (rad; 0.5 keeps the explicit spring stable and
    the measured restitution within a few per cent of ``bounciness``, see docs/appliers.md).
    ``solimp``: MuJoCo's constraint impedance (its default). ``max_depenetration_velocity`` (m/s,
    Unity's default 10; ``inf`` turns the cap off). ``max_geom_pairs`` / ``max_contact_points``:
    MuJoCo's custom numerics that keep only the nearest pairs / contacts per collision function
    (−1: all); with many obstacles they bound the per-boat collision work.
    """

    substeps: int = 1
    iterations: int = 10
    ls_iterations: int = 10
    tolerance: float = 1e-6
    contact_omega_h: float = 0.5
    solimp: tuple[float, float, float, float, float] = (0.9, 0.95, 0.001, 0.5, 2.0)
    max_depenetration_velocity: float = 10.0
    max_geom_pairs: int = -1
    max_contact_points: int = -1


_OPTION_RULES: dict[str, tuple[type, str]] = {
    "substeps": (int, "[1,64]"),
    "iterations": (int, "[1,100]"),
    "ls_iterations": (int, "[1,50]"),
    "tolerance": (float, ">0"),
    "contact_omega_h": (float, "(0,1]"),
    "max_depenetration_velocity": (float, ">0"),
    "max_geom_pairs": (int, ">=-1"),
    "max_contact_points": (int, ">=-1"),
}


def options_from_dict(raw: dict | MJXOptions | None) -> MJXOptions:
    """Validate the scenario's ``mjx:`` map into :class:`MJXOptions` (``ValueError`` naming every
    bad key and its rule)."""
    if raw is None:
        return MJXOptions()
    if isinstance(raw, MJXOptions):
        return raw
    if not isinstance(raw, dict):
        raise ValueError("mjx: must be a map of MJX applier options")
    bad, out = [], {}
    known = sorted(set(_OPTION_RULES) | {"solimp"})
    for k in sorted(set(raw) - set(known)):
        bad.append(f"mjx.{k}: unknown key (known: {', '.join(known)})")
    for k, (typ, rule) in _OPTION_RULES.items():
        if k not in raw:
            continue
        v = raw[k]
        ok = isinstance(v, (int, float)) and not isinstance(v, bool)
        if ok and typ is int and not float(v).is_integer():
            ok = False
        if ok:
            x = float(v)
            lo_hi = rule.strip("[]()").split(",") if "," in rule else None
            if lo_hi:
                lo, hi = float(lo_hi[0]), float(lo_hi[1])
                ok = (x >= lo if rule[0] == "[" else x > lo) and (
                    x <= hi if rule[-1] == "]" else x < hi
                )
            elif rule.startswith(">="):
                ok = x >= float(rule[2:])
            elif rule.startswith(">"):
                ok = x > float(rule[1:])
        if not ok:
            bad.append(
                f"mjx.{k}: must be {'a whole number' if typ is int else 'a number'} in "
                f"{rule}, got {v!r}"
            )
        else:
            out[k] = int(v) if typ is int else float(v)
    if "solimp" in raw:
        v = raw["solimp"]
        if (
            not isinstance(v, (list, tuple))
            or len(v) != 5
            or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v)
            or not (0 < v[0] < 1 and 0 < v[1] < 1 and v[2] > 0)
        ):
            bad.append(
                f"mjx.solimp: must be [dmin, dmax, width, midpoint, power] with dmin, dmax "
                f"in (0, 1) and width > 0, got {v!r}"
            )
        else:
            out["solimp"] = tuple(float(x) for x in v)
    if bad:
        raise ValueError("invalid MJX options:\n  " + "\n  ".join(bad))
    return MJXOptions(**out)


# ----------------------------------------------------------------------------- contacts


def restitution_damping_ratio(bounciness: float) -> float:
    """The damping ratio ζ of a linear spring–damper whose bounce has restitution ``e``:
    ``e = exp(−ζπ / sqrt(1 − ζ²))``, so ``ζ = −ln e / sqrt(π² + ln² e)``; ``e = 0`` → ζ = 1
    (critically damped)."""
    e = float(bounciness)
    if e <= 0.0:
        return 1.0
    if e >= 1.0:
        return 0.0
    le = math.log(e)
    return -le / math.sqrt(math.pi**2 + le * le)


def contact_solref(bounciness: float, substep: float, omega_h: float = 0.5) -> tuple[float, float]:
    """The MuJoCo contact ``solref`` for a bounciness (SPEC §7 "bounciness maps to a solref").

    MuJoCo's direct form ``solref = (−stiffness, −damping)``: the constraint's reference
    acceleration is ``−damping · v − stiffness · r`` (r the penetration). The spring's natural
    frequency is ``ω = omega_h / substep`` (a fixed fraction of the step, so the explicit spring
    stays stable at any dt) and its damping ratio ``ζ = restitution_damping_ratio(bounciness)``:
    ``stiffness = ω²``, ``damping = 2 ζ ω``."""
    w = float(omega_h) / float(substep)
    z = restitution_damping_ratio(bounciness)
    return (-w * w, -2.0 * z * w)


# ----------------------------------------------------------------------------- the model


def _f(x) -> str:
    return " ".join(repr(float(v)) for v in np.asarray(x, float).reshape(-1))


def _obstacle_geoms(obstacles: list[dict]) -> list[str]:
    out = []
    for i, ob in enumerate(obstacles):
        kind = ob["shape"]
        if kind == "sphere":
            out.append(
                f'<geom name="obstacle{i}" type="sphere" pos="{_f(ob["center"])}" '
                f'size="{_f(ob["radius"])}"/>'
            )
        elif kind == "box":
            q = np.asarray(ob.get("rotation", (1.0, 0.0, 0.0, 0.0)), float)
            q = q / np.linalg.norm(q)
            out.append(
                f'<geom name="obstacle{i}" type="box" pos="{_f(ob["center"])}" '
                f'size="{_f(ob["half_extents"])}" quat="{_f(q)}"/>'
            )
        elif kind == "capsule":
            a, b = np.asarray(ob["a"], float), np.asarray(ob["b"], float)
            if np.linalg.norm(b - a) < 1e-9:  # a degenerate capsule is a sphere
                out.append(
                    f'<geom name="obstacle{i}" type="sphere" pos="{_f(a)}" '
                    f'size="{_f(ob["radius"])}"/>'
                )
            else:
                out.append(
                    f'<geom name="obstacle{i}" type="capsule" fromto="{_f(a)} {_f(b)}" '
                    f'size="{_f(ob["radius"])}"/>'
                )
        else:
            raise ValueError(f"obstacle {i}: unknown shape {kind!r} (sphere, box or capsule)")
    return out


def model_xml(
    hull,
    obstacles: list[dict],
    *,
    dt: float,
    friction: float = 0.1,
    bounciness: float = 0.5,
    options: MJXOptions = MJXOptions(),
    name: str = "boat",
) -> str:
    """The MJCF of one boat kind plus the static obstacles.

    ``hull`` (HullParams, host values): ``mass``, ``size`` (full extents), ``inertia`` (per kg),
    ``center_of_mass``. ``obstacles``: the dicts given to :func:`wavejax.shapes.make_shapes`
    (SI units, box ``half_extents`` and ``rotation`` (w, x, y, z)). ``dt``: the fleet step (s).
    The world axes are wavejax's (+Y up): with gravity 0 MuJoCo has no preferred up axis.
    """
    mass = float(np.asarray(hull.mass))
    size = np.asarray(hull.size, float).reshape(3)
    inertia = np.asarray(hull.inertia, float).reshape(3) * mass
    com = np.asarray(hull.center_of_mass, float).reshape(3)
    h = float(dt) / options.substeps
    solref = contact_solref(bounciness, h, options.contact_omega_h)
    custom = []
    if options.max_geom_pairs >= 0:
        custom.append(f'<numeric name="max_geom_pairs" data="{options.max_geom_pairs}"/>')
    if options.max_contact_points >= 0:
        custom.append(f'<numeric name="max_contact_points" data="{options.max_contact_points}"/>')
    custom_xml = f"<custom>{''.join(custom)}</custom>" if custom else ""
    obst = "\n    ".join(_obstacle_geoms(obstacles))
    return f"""<mujoco model="wavejax_{name}">
  <compiler angle="radian"/>
  <option timestep="{h!r}" gravity="0 0 0" integrator="Euler" solver="Newton" cone="pyramidal"
          iterations="{options.iterations}" ls_iterations="{options.ls_iterations}"
          tolerance="{options.tolerance!r}"/>
  {custom_xml}
  <default>
    <geom condim="3" friction="{float(friction)!r} 0 0" solref="{_f(solref)}"
          solimp="{_f(options.solimp)}" contype="1" conaffinity="1"/>
  </default>
  <worldbody>
    {obst}
    <body name="boat" pos="0 0 0">
      <freejoint name="boat"/>
      <inertial pos="0 0 0" mass="{mass!r}" diaginertia="{_f(inertia)}"/>
      <geom name="hull" type="box" pos="{_f(-com)}" size="{_f(0.5 * size)}" mass="0"/>
    </body>
  </worldbody>
</mujoco>
"""


def _cast(tree, dtype):
    def c(x):
        if isinstance(x, jax.Array) and jnp.issubdtype(x.dtype, jnp.floating):
            return x.astype(dtype)
        return x

    return jax.tree_util.tree_map(c, tree)


class MJXStatic:
    """Everything static about the MJX applier; it sits in the static ``FleetConfig.mjx`` and is
    hashed by identity (two builds never share a compiled program by accident).

    ``model``: the mjx.Model (per-kind fields stacked ``[K, ...]`` where kinds differ);
    ``model_axes``: the matching ``vmap`` in_axes (0 for stacked fields, None for shared ones);
    ``kind_index [N]`` (numpy int32) or None for a single kind; ``template``: an unbatched
    mjx.Data; ``options``; ``dt`` (s, the fleet step); ``collisions`` (obstacles in the model);
    ``num_boats``; ``xml`` (the MJCF per kind); ``mj_models`` (the host MjModels, for tools).
    """

    def __init__(
        self,
        *,
        model,
        model_axes,
        kind_index,
        template,
        options: MJXOptions,
        dt: float,
        collisions: bool,
        num_boats: int,
        xml: list[str],
        mj_models: list,
        dtype,
    ):
        self.model = model
        self.model_axes = model_axes
        self.kind_index = kind_index
        self.template = template
        self.options = options
        self.dt = float(dt)
        self.collisions = bool(collisions)
        self.num_boats = int(num_boats)
        self.xml = xml
        self.mj_models = mj_models
        self.dtype = dtype

    __hash__ = object.__hash__

    def __eq__(self, other):
        return self is other

    def __repr__(self):
        return (
            f"MJXStatic(kinds={len(self.xml)}, boats={self.num_boats}, dt={self.dt}, "
            f"collisions={self.collisions}, options={self.options})"
        )

    @property
    def ncon(self) -> int:
        """Contact slots per boat (MuJoCo's candidate contacts against the obstacles)."""
        return int(self.template._impl.ncon)


@struct.dataclass
class MJXState:
    """Per-boat MJX state, leading axis N.

    ``qpos [N, 7]``: centre of mass (m, world) and rotation (w, x, y, z); ``qvel [N, 6]``: centre
    of mass velocity (m/s, world) and angular velocity (rad/s, body axes); ``qacc_warmstart
    [N, 6]``: the solver's warm start; ``last`` (BodyState [N]): what :func:`fleet_step` returned
    last (a boat whose incoming body differs from it is re-synced); ``contacts [N]`` (int32):
    penetrating contacts in the last step (the most over its substeps).
    """

    qpos: Array
    qvel: Array
    qacc_warmstart: Array
    last: BodyState
    contacts: Array


def _static_difference(a, b, path: str = "") -> str:
    """The path of the first static (non-traced) field that differs between two MJX models."""
    if isinstance(a, jax.Array):
        return ""
    if dataclasses.is_dataclass(a) and not isinstance(a, type):
        for f in dataclasses.fields(a):
            w = _static_difference(getattr(a, f.name), getattr(b, f.name), f"{path}.{f.name}")
            if w:
                return w
        return ""
    if isinstance(a, (tuple, list)):
        if len(a) != len(b):
            return path
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            w = _static_difference(x, y, f"{path}[{i}]")
            if w:
                return w
        return ""
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return "" if np.array_equal(np.asarray(a), np.asarray(b)) else path
    try:
        return "" if bool(a == b) else path
    except Exception:  # noqa: BLE001 - objects without a usable ==
        return path


def _stack_models(models: list) -> tuple[Any, Any]:
    """One model whose per-kind differing leaves are stacked ``[K, ...]``, and its in_axes."""
    # The one static (numpy) field that differs between kinds is ``geom_rbound_hfield``, read
    # only by height-field collisions (none here): take the first kind's everywhere.
    hf = models[0]._impl.geom_rbound_hfield
    models = [m.replace(_impl=m._impl.replace(geom_rbound_hfield=hf)) for m in models]
    leaves0, tdef = jax.tree_util.tree_flatten(models[0])
    all_leaves = [leaves0]
    for m in models[1:]:
        lv, _ = jax.tree_util.tree_flatten(m)
        where = _static_difference(models[0], m)
        if (
            where
            or len(lv) != len(leaves0)
            or any(np.shape(x) != np.shape(y) for x, y in zip(lv, leaves0, strict=True))
        ):
            raise ValueError(
                f"boat kinds give MJX models of different static structure "
                f"({where or 'leaf shapes'}); this applier needs one structure for "
                f"every kind"
            )
        all_leaves.append(lv)
    leaves, axes = [], []
    for i, x0 in enumerate(leaves0):
        xs = [lv[i] for lv in all_leaves]
        same = all(np.array_equal(np.asarray(x0), np.asarray(x)) for x in xs[1:])
        if same:
            leaves.append(x0)
            axes.append(None)
        else:
            leaves.append(jnp.stack(xs))
            axes.append(0)
    return tdef.unflatten(leaves), tdef.unflatten(axes)


def init_state(bodies: BodyState, center_of_mass) -> MJXState:
    """The MJX state of a fleet at rest in ``bodies`` [N]; ``center_of_mass`` ``[N, 3]`` or
    ``[3]`` (body frame)."""
    dtype = bodies.position.dtype
    n = bodies.position.shape[0]
    com = jnp.broadcast_to(jnp.asarray(center_of_mass, dtype), (n, 3))
    q = bodies.rotation
    qpos = jnp.concatenate([bodies.position + wm.rotate(q, com), q], -1)
    qvel = jnp.concatenate([bodies.velocity, wm.rotate_inv(q, bodies.angular_velocity)], -1)
    return MJXState(
        qpos=qpos,
        qvel=qvel,
        qacc_warmstart=jnp.zeros((n, 6), dtype),
        last=bodies,
        contacts=jnp.zeros((n,), jnp.int32),
    )


def build(
    kind_stats: list,
    type_index,
    bodies: BodyState,
    obstacles: list[dict],
    collision_params,
    dt: float,
    *,
    collisions: bool = True,
    options: MJXOptions | dict | None = None,
) -> tuple[MJXStatic, MJXState]:
    """Build the MJX applier for a fleet: ``(mjx_static, mjx_state)``.

    ``kind_stats``: the BoatStats of each boat kind (host values, as the scenario loader keeps
    them); ``type_index [N]``: each boat's kind; ``bodies`` (BodyState [N]): the initial poses;
    ``obstacles``: the dicts given to :func:`wavejax.shapes.make_shapes`; ``collision_params``
    (CollisionParams: scalar ``friction`` and ``bounciness``; ``skin_width`` is not used, MuJoCo
    contacts have no skin); ``dt`` (s): the fleet step. ``collisions=False`` leaves the obstacles
    out of the model (no contacts at all). ``options``: :class:`MJXOptions` or the scenario's
    ``mjx:`` map.
    """
    opts = options_from_dict(options)
    dtype = bodies.position.dtype
    n = int(bodies.position.shape[0])
    type_index = np.asarray(type_index, np.int32).reshape(-1)
    if type_index.shape[0] != n:
        raise ValueError(f"type_index has {type_index.shape[0]} boats, bodies {n}")
    if n and (type_index.min() < 0 or type_index.max() >= len(kind_stats)):
        raise ValueError("type_index must index kind_stats")

    def scalar(name):
        v = np.asarray(getattr(collision_params, name), float).reshape(-1)
        if v.size != 1:
            raise ValueError(
                f"the MJX applier takes one collision.{name} for the scene, got {v.size} values"
            )
        return float(v[0])

    friction, bounciness = scalar("friction"), scalar("bounciness")
    obs = list(obstacles) if collisions else []
    xmls = [
        model_xml(st.hull, obs, dt=dt, friction=friction, bounciness=bounciness, options=opts)
        for st in kind_stats
    ]
    mj_models = [mujoco.MjModel.from_xml_string(x) for x in xmls]
    models = [_cast(mjx.put_model(m), dtype) for m in mj_models]
    model, axes = _stack_models(models)
    template = _cast(mjx.make_data(models[0]), dtype)
    kind_index = type_index if len(models) > 1 else None
    static = MJXStatic(
        model=model,
        model_axes=axes,
        kind_index=kind_index,
        template=template,
        options=opts,
        dt=dt,
        collisions=bool(obs),
        num_boats=n,
        xml=xmls,
        mj_models=mj_models,
        dtype=jnp.dtype(dtype),
    )
    coms = np.stack([np.asarray(st.hull.center_of_mass, float).reshape(3) for st in kind_stats])
    state = init_state(bodies, coms[type_index] if n else np.zeros((0, 3)))
    return static, state


# ----------------------------------------------------------------------------- the step


def body_from_qpos(qpos: Array, qvel: Array, center_of_mass: Array) -> BodyState:
    """The BodyState of one boat from its MuJoCo free-joint ``qpos [7]`` / ``qvel [6]``."""
    q = qpos[3:7]
    return BodyState(
        position=qpos[:3] - wm.rotate(q, center_of_mass),
        rotation=q,
        velocity=qvel[:3],
        angular_velocity=wm.rotate(q, qvel[3:6]),
    )


def _differs(a: BodyState, b: BodyState) -> Array:
    return (
        jnp.any(a.position != b.position)
        | jnp.any(a.rotation != b.rotation)
        | jnp.any(a.velocity != b.velocity)
        | jnp.any(a.angular_velocity != b.angular_velocity)
    )


def _boat_step(
    static: MJXStatic,
    model,
    hull,
    ap,
    st: MJXState,
    body: BodyState,
    force: Array,
    torque: Array,
    active: Array,
    dt: float,
):
    """One boat (no fleet axis): re-sync, MuJoCo substeps with the cap and masks, damping."""
    dtype = body.position.dtype
    opts = static.options
    h = jnp.asarray(dt / opts.substeps, dtype)
    com_off = jnp.asarray(hull.center_of_mass, dtype)

    changed = _differs(body, st.last)
    q_b = body.rotation
    qpos_b = jnp.concatenate([body.position + wm.rotate(q_b, com_off), q_b])
    qvel_b = jnp.concatenate([body.velocity, wm.rotate_inv(q_b, body.angular_velocity)])
    qpos = jnp.where(changed, qpos_b, st.qpos)
    qvel = jnp.where(changed, qvel_b, st.qvel)
    warm = jnp.where(changed, 0.0, st.qacc_warmstart)

    mass = model.body_mass[BOAT_BODY]
    moments = model.body_inertia[BOAT_BODY]
    vcap = jnp.asarray(opts.max_depenetration_velocity, dtype)
    wcap = vcap / wm.safe_norm(0.5 * jnp.asarray(hull.size, dtype))
    mask_p = jnp.asarray(ap.apply_position, bool)
    mask_r = jnp.asarray(ap.apply_rotation, bool)
    all_masks = jnp.all(mask_p) & jnp.all(mask_r)

    xfrc = jnp.zeros(static.template.xfrc_applied.shape, dtype)
    xfrc = xfrc.at[BOAT_BODY].set(jnp.concatenate([force, torque]).astype(dtype))
    d0 = static.template.replace(qpos=qpos, qvel=qvel, qacc_warmstart=warm, xfrc_applied=xfrc)

    def substep(carry):
        d, ncon = carry
        p0, v0 = d.qpos, d.qvel
        q0 = p0[3:7]
        v_free = v0[:3] + force / mass * h
        # MuJoCo's Euler step of the body-frame rate without contacts, gyroscopic bias included
        wb0 = v0[3:6]
        wb_free = wb0 + (wm.rotate_inv(q0, torque) - wm.cross(wb0, moments * wb0)) / moments * h
        d = mjx.step(model, d)
        q1 = d.qpos[3:7]
        v1 = d.qvel[:3]
        w1 = wm.rotate(q1, d.qvel[3:6])
        vlim = jnp.maximum(wm.safe_norm(v_free) * (1.0 + CAP_ROUNDING), vcap)
        wlim = jnp.maximum(wm.safe_norm(wb_free) * (1.0 + CAP_ROUNDING), wcap)
        sv = jnp.minimum(1.0, wm.safe_div(vlim, wm.safe_norm(v1), 1.0))
        sw = jnp.minimum(1.0, wm.safe_div(wlim, wm.safe_norm(w1), 1.0))
        v1 = jnp.where(mask_p, v1 * sv, 0.0)
        w1 = jnp.where(mask_r, w1 * sw, 0.0)
        fix = (sv < 1.0) | (sw < 1.0) | ~all_masks
        com1 = p0[:3] + v1 * h
        qf = wm.quat_normalize(wm.quat_mul(wm.quat_from_rotvec(w1 * h), q0))
        qpos1 = jnp.where(fix, jnp.concatenate([com1, qf]), d.qpos)
        qvel1 = jnp.where(fix, jnp.concatenate([v1, wm.rotate_inv(qpos1[3:7], w1)]), d.qvel)
        if static.ncon:
            n_pen = jnp.sum(d._impl.contact.dist < 0).astype(jnp.int32)
        else:
            n_pen = jnp.zeros((), jnp.int32)
        return d.replace(qpos=qpos1, qvel=qvel1), jnp.maximum(ncon, n_pen)

    carry = (d0, jnp.zeros((), jnp.int32))
    if opts.substeps == 1:
        carry = substep(carry)
    else:
        carry = jax.lax.fori_loop(0, opts.substeps, lambda _, c: substep(c), carry)
    d, ncon = carry
    k = app.damping_factor(ap, jnp.asarray(dt, dtype))
    qpos1 = d.qpos.astype(dtype)
    qvel1 = (d.qvel * k).astype(dtype)
    warm1 = d.qacc_warmstart.astype(dtype)
    out = body_from_qpos(qpos1, qvel1, com_off)

    out = jax.tree_util.tree_map(lambda a, b: jnp.where(active, a, b), out, body)
    new = MJXState(
        qpos=jnp.where(active, qpos1, qpos),
        qvel=jnp.where(active, qvel1, qvel),
        qacc_warmstart=jnp.where(active, warm1, warm),
        last=out,
        contacts=jnp.where(active, ncon, 0),
    )
    return out, new


def fleet_step(
    mjx_static: MJXStatic,
    stats,
    stats_axis,
    mjx_state: MJXState,
    bodies: BodyState,
    result: ForceResult,
    active: Array,
    dt: float,
) -> tuple[BodyState, MJXState]:
    """Integrate one fleet step with MJX: ``(bodies [N], mjx_state)``.

    ``stats``: BoatStats with a leading fleet axis (``stats_axis = 0``) or one broadcast boat
    (``stats_axis = None``); ``bodies`` [N]: the poses at the start of the step (after the
    step's commands); ``result`` [N]: WaterForces' ForceResult (its ``force``/``torque`` go into
    ``xfrc_applied``); ``active [N]`` (bool): boats MJX steps (full-physics LOD tier); ``dt``
    (s): the fleet step, equal to the one given to :func:`build`.
    """
    if abs(float(dt) - mjx_static.dt) > 1e-9 * max(1.0, abs(float(dt))):
        raise ValueError(f"fleet dt {dt} differs from the MJX model's dt {mjx_static.dt}: rebuild")
    n = bodies.position.shape[0]
    if n != mjx_static.num_boats:
        raise ValueError(f"the MJX applier was built for {mjx_static.num_boats} boats, got {n}")
    model, axes = mjx_static.model, mjx_static.model_axes
    if mjx_static.kind_index is not None:
        idx = jnp.asarray(mjx_static.kind_index)
        leaves, tdef = jax.tree_util.tree_flatten(model)
        ax = jax.tree_util.tree_flatten(axes, is_leaf=lambda x: x is None)[0]
        model = tdef.unflatten(
            [x if a is None else jnp.take(x, idx, axis=0) for x, a in zip(leaves, ax, strict=True)]
        )
    dtype = bodies.position.dtype
    force = result.force.astype(dtype)
    torque = result.torque.astype(dtype)
    active = jnp.broadcast_to(jnp.asarray(active, bool), (n,))

    def one(m, hull, ap, st, b, f, tq, act):
        return _boat_step(mjx_static, m, hull, ap, st, b, f, tq, act, dt)

    return jax.vmap(one, in_axes=(axes, stats_axis, stats_axis, 0, 0, 0, 0, 0))(
        model, stats.hull, stats.applier, mjx_state, bodies, force, torque, active
    )

"""Pytree dataclasses, and the parameter fields that config files fill.

Every state, parameter and input container in wavejax is a frozen dataclass registered as a JAX
pytree. Fields are traced arrays unless declared ``static`` (Python ints, enums, tuples: they are
hashed by ``jit``, so changing one recompiles; changing a traced field never does).

Parameter fields additionally carry what the YAML loader (``wavejax.io``) needs to read and refuse
them: the default (in file units), the kind (``float``, ``int``, ``bool``, ``enum``, ``vec2``,
``vec3``, ``curve``, ``mask3``), the unit (``deg`` and ``deg/s`` are converted to radians at load)
and a rule (``>0``, ``>=0``, ``[0,1]``, ...). The loader is the only place that reads them.
"""

from __future__ import annotations

import dataclasses
from typing import Any, TypeVar

import jax

T = TypeVar("T")

__all__ = ["dataclass", "field", "param", "replace", "param_fields", "to_arrays"]


def dataclass(cls: type[T]) -> type[T]:
    """Frozen dataclass registered as a pytree; ``static`` fields are pytree metadata."""
    cls = dataclasses.dataclass(frozen=True)(cls)
    data, meta = [], []
    for f in dataclasses.fields(cls):
        (meta if f.metadata.get("static", False) else data).append(f.name)
    jax.tree_util.register_dataclass(cls, data_fields=data, meta_fields=meta)

    def _replace(self, **changes):
        return dataclasses.replace(self, **changes)

    cls.replace = _replace  # type: ignore[attr-defined]
    return cls


def field(*, static: bool = False, default: Any = dataclasses.MISSING, **kwargs) -> Any:
    """A dataclass field; ``static=True`` makes it hashed metadata instead of a traced leaf."""
    md = dict(kwargs.pop("metadata", {}))
    md["static"] = static
    if default is dataclasses.MISSING:
        return dataclasses.field(metadata=md, **kwargs)
    return dataclasses.field(default=default, metadata=md, **kwargs)


def param(
    default: Any,
    *,
    kind: str = "float",
    unit: str = "",
    rule: str = "",
    enum: tuple[str, ...] | None = None,
    doc: str = "",
) -> Any:
    """A traced parameter field with its config metadata.

    ``default`` is in file units (degrees for angles). The dataclass default is the converted
    value (radians; a :class:`wavejax.curves.Curve` for curves) so that ``Cls()`` is usable
    directly; pass it through :func:`to_arrays` before tracing.
    """
    import math

    md = {
        "static": False,
        "param": True,
        "kind": kind,
        "unit": unit,
        "rule": rule,
        "enum": enum,
        "doc": doc,
        "file_default": default,
    }
    if kind == "curve":

        def _make_curve(spec=default):
            from wavejax import curves  # lazy: curves itself builds on this module

            return curves.from_spec(spec)

        return dataclasses.field(default_factory=_make_curve, metadata=md)
    if unit in ("deg", "deg/s"):
        if isinstance(default, (tuple, list)):
            default = tuple(math.radians(x) for x in default)
        else:
            default = math.radians(default)
    return dataclasses.field(default=default, metadata=md)


def to_arrays(tree: T, dtype=None) -> T:
    """Turn every leaf into a ``jnp`` array with a fixed dtype (no weak types, so no recompiles).

    Python floats become ``dtype`` (default: JAX's default float), ints int32, bools bool.
    """
    import jax.numpy as jnp
    import numpy as np

    fdt = dtype or jnp.zeros(()).dtype

    def conv(x):
        if isinstance(x, jax.Array):  # already an array (maybe a tracer): fix the dtype only
            if x.dtype == jnp.bool_ or jnp.issubdtype(x.dtype, jnp.integer):
                return (
                    x
                    if x.dtype in (jnp.bool_, jnp.int32) or x.dtype == jnp.uint32
                    else x.astype(jnp.int32)
                )
            return x.astype(fdt)
        a = np.asarray(x)
        if a.dtype == np.bool_:
            return jnp.asarray(a, jnp.bool_)
        if np.issubdtype(a.dtype, np.integer):
            return jnp.asarray(a, jnp.int32)
        return jnp.asarray(a, fdt)

    def numeric_seq(x):
        if not isinstance(x, (list, tuple)):
            return False
        try:
            a = np.asarray(x)
        except (ValueError, TypeError):
            return False
        return a.dtype != object and (a.dtype.kind in "biuf")

    return jax.tree_util.tree_map(conv, tree, is_leaf=numeric_seq)


def replace(obj: T, **changes) -> T:
    return dataclasses.replace(obj, **changes)


def param_fields(cls) -> list[dataclasses.Field]:
    """The parameter fields of a dataclass (those declared with :func:`param`)."""
    return [f for f in dataclasses.fields(cls) if f.metadata.get("param", False)]

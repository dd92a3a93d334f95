"""A tiny helper to declare frozen dataclasses as JAX pytrees.

Fields are leaves unless declared with ``static_field()``: static fields are part of the
tree structure (hashed by ``jit``), leaves are traced (so ``grad`` and ``vmap`` see them).
Unflattening bypasses ``__init__``/``__post_init__``: JAX rebuilds trees with tracers or
placeholder objects as leaves, which a validating constructor must not look at.

Every such class gets ``obj.replace(**changes)`` (unless it defines its own): a copy with
some fields changed, e.g. ``FSMCGains().replace(kf=1.2)``; unknown names are an error.
"""

from __future__ import annotations

import dataclasses
import sys
from typing import Any, TypeVar

if sys.version_info >= (3, 11):  # it only informs type checkers
    from typing import dataclass_transform
else:  # pragma: no cover
    def dataclass_transform(**kwargs: Any) -> Any:
        return lambda f: f

import jax
import numpy as np

__all__ = ["is_concrete", "pytree_dataclass", "static_field"]

T = TypeVar("T")


def static_field(**kwargs: Any) -> Any:
    """A dataclass field that is static structure, not a pytree leaf."""
    metadata = dict(kwargs.pop("metadata", {}))
    metadata["static"] = True
    return dataclasses.field(metadata=metadata, **kwargs)


def is_concrete(x: Any) -> bool:
    """True when ``x`` holds numbers we can check now (not a tracer or a placeholder)."""
    if isinstance(x, jax.core.Tracer):
        return False
    try:
        np.asarray(x, dtype=float)
    except (TypeError, ValueError):
        return False
    return True


@dataclass_transform(frozen_default=True, field_specifiers=(dataclasses.field, static_field))
def pytree_dataclass(cls: type[T]) -> type[T]:
    """Make ``cls`` a frozen dataclass registered as a pytree (see the module docstring)."""
    cls = dataclasses.dataclass(frozen=True)(cls)
    fields = dataclasses.fields(cls)  # type: ignore[arg-type]
    leaf_names = tuple(f.name for f in fields if not f.metadata.get("static", False))
    static_names = tuple(f.name for f in fields if f.metadata.get("static", False))

    def flatten(obj: Any) -> tuple[tuple[Any, ...], tuple[Any, ...]]:
        return tuple(getattr(obj, n) for n in leaf_names), tuple(
            getattr(obj, n) for n in static_names
        )

    def flatten_with_keys(obj: Any) -> tuple[tuple[Any, ...], tuple[Any, ...]]:
        children = tuple((jax.tree_util.GetAttrKey(n), getattr(obj, n)) for n in leaf_names)
        return children, tuple(getattr(obj, n) for n in static_names)

    def unflatten(aux: tuple[Any, ...], children: Any) -> Any:
        obj = object.__new__(cls)
        for n, v in zip(leaf_names, children):
            object.__setattr__(obj, n, v)
        for n, v in zip(static_names, aux):
            object.__setattr__(obj, n, v)
        return obj

    if "replace" not in cls.__dict__:
        field_names = tuple(f.name for f in fields)

        def replace(self: Any, **changes: Any) -> Any:
            """A copy with the named fields changed (through the constructor, so a class
            that validates its fields validates the new values too)."""
            unknown = sorted(set(changes) - set(field_names))
            if unknown:
                raise ValueError(f"{cls.__name__}.replace: unknown field(s) {unknown}; "
                                 f"allowed: {', '.join(field_names)}")
            return dataclasses.replace(self, **changes)

        replace.__qualname__ = f"{cls.__qualname__}.replace"
        cls.replace = replace  # type: ignore[attr-defined]

    jax.tree_util.register_pytree_with_keys(cls, flatten_with_keys, unflatten, flatten)
    return cls

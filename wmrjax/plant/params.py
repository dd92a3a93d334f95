"""Physical parameters of the robot, as a JAX pytree.

Notation (see ``MODEL.md`` of the project and the module docstring of
:mod:`wmrjax.plant.dynamics`): the robot is a differential drive whose centre of mass
(CoM) sits a distance ``a`` ahead of the wheel-axle midpoint.

======  =====================================================  =========  ============
field   meaning                                                unit       default
======  =====================================================  =========  ============
M       total mass                                             kg         10
Iz      body inertia about the vertical axis through the CoM   kg m^2     1.0
Iw      spin inertia of one wheel (the paper's ``I``)           kg m^2     0.005
R       wheel radius                                           m          0.05
l       half the distance between the wheels (paper's ``b``)   m          3.9596 R
a       CoM distance ahead of the axle midpoint                m          0.1
c_w     viscous friction of each wheel, torque = -c_w * phidot N m s/rad  0.01
======  =====================================================  =========  ============

The defaults of M, Iz, Iw, R, l and a are those of ``MODEL.md`` (the paper gives none);
``l = 3.9596 R`` makes the paper's reference (eq. 34) use exactly ``A = a``. The friction
default is ours: small (0.14 N m per wheel at the reference's top speed of 0.72 m/s).

Every field is a pytree leaf, so ``jax.vmap`` can randomise any of them and ``jax.grad``
reaches all of them. Leaves may be Python floats, NumPy or JAX arrays (a batch of
parameter sets is a ``RobotParams`` whose leaves have a leading batch axis).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from wmrjax.pytree import is_concrete, pytree_dataclass

__all__ = ["PARAM_BOUNDS", "RobotParams"]

# field -> (lower bound, lower bound inclusive?, human description of the allowed range)
PARAM_BOUNDS: dict[str, tuple[float, bool, str]] = {
    "M": (0.0, False, "> 0 kg"),
    "Iz": (0.0, False, "> 0 kg m^2"),
    "Iw": (0.0, False, "> 0 kg m^2"),
    "R": (0.0, False, "> 0 m"),
    "l": (0.0, False, "> 0 m"),
    "a": (0.0, False, "!= 0 m (a = 0 makes the mass matrix singular)"),
    "c_w": (0.0, True, ">= 0 N m s/rad"),
}



@pytree_dataclass
class RobotParams:
    """Physical parameters of the wheeled mobile robot (SI units, see the module docstring).

    Raises:
        ValueError: at construction, when a concrete value is non-finite or out of its
            allowed range (the message names the field, the value and the range).
    """

    M: Any = 10.0
    Iz: Any = 1.0
    Iw: Any = 0.005
    R: Any = 0.05
    l: Any = 3.9596 * 0.05
    a: Any = 0.1
    c_w: Any = 0.01

    def __post_init__(self) -> None:
        for name, (lo, inclusive, allowed) in PARAM_BOUNDS.items():
            value = getattr(self, name)
            if not is_concrete(value):
                continue
            arr = np.asarray(value, dtype=float)
            if not np.all(np.isfinite(arr)):
                raise ValueError(f"RobotParams.{name}={value!r} is not finite; allowed: {allowed}")
            if name == "a":
                bad = arr == 0.0
            elif inclusive:
                bad = arr < lo
            else:
                bad = arr <= lo
            if np.any(bad):
                raise ValueError(
                    f"RobotParams.{name}={value!r} is out of range; allowed: {allowed}"
                )

    def replace(self, **changes: Any) -> RobotParams:
        """A copy with some fields changed (validated like the constructor)."""
        return dataclasses.replace(self, **changes)

    def as_dict(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}

    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in dataclasses.fields(cls))

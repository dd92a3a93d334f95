"""Open-loop torque, for system tests: a constant torque or a function of time."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, ClassVar

import jax.numpy as jnp
import numpy as np

from wmrjax.controllers.base import Controller
from wmrjax.pytree import is_concrete, pytree_dataclass

__all__ = ["OpenLoopTorque", "TorqueGains"]


@pytree_dataclass
class TorqueGains:
    """``torque``: the constant wheel torques ``(T_R, T_L)`` in N m, shape (2,)."""

    torque: Any = (0.0, 0.0)

    def __post_init__(self) -> None:
        if is_concrete(self.torque):
            arr = np.asarray(self.torque, dtype=float)
            if arr.shape[-1:] != (2,) or not np.all(np.isfinite(arr)):
                raise ValueError(
                    f"TorqueGains.torque={self.torque!r} is not allowed; allowed: two finite "
                    "numbers (T_R, T_L) in N m"
                )
            if isinstance(self.torque, (tuple, list)):
                object.__setattr__(self, "torque", arr)


@dataclasses.dataclass(frozen=True)
class OpenLoopTorque(Controller):
    """Applies ``gains.torque`` plus, if given, ``torque_fn(t)`` (a static function of the
    sample time in s returning shape (2,) in N m). The measurement is ignored."""

    name: ClassVar[str] = "torque"
    tracks_reference: ClassVar[bool] = False
    torque_fn: Callable[[Any], Any] | None = None

    def default_gains(self) -> TorqueGains:
        return TorqueGains()

    def step(self, gains: TorqueGains, cstate: Any, nominal: Any, meas: Any, ref: Any, dt: float):
        torque = jnp.asarray(gains.torque, dtype=meas.dtype)
        if self.torque_fn is not None:
            torque = torque + jnp.asarray(self.torque_fn(ref.t), dtype=meas.dtype)
        return torque, cstate, {}

"""Feedback linearization (computed torque with PD), the paper's eqs. 11-13, corrected.

``T = M^(qddot_d + k_d edot + k_p e) + V^ + F^`` with ``e = q_d - q`` (the paper's eq. 12
prints ``-k_p e - k_d edot``, which is the sign for ``e = q - q_d``). On the nominal
plant, sampled continuously, the error obeys ``eddot + k_d edot + k_p e = 0`` per axis.
"""

from __future__ import annotations

import dataclasses
from typing import Any, ClassVar

from wmrjax.controllers.base import Controller, check_gains, computed_torque, tracking_errors
from wmrjax.pytree import pytree_dataclass

__all__ = ["FLGains", "FeedbackLinearization"]


@pytree_dataclass
class FLGains:
    """PD gains per axis (X, Y): ``kp`` in 1/s^2, ``kd`` in 1/s (scalars or shape (2,)).

    Defaults ``kp = 25``, ``kd = 10``: a critically damped error with natural frequency
    5 rad/s, settling in about 1 s, fast against the reference (one loop in 40 s) and slow
    against the 1 kHz control rate.
    """

    kp: Any = (25.0, 25.0)
    kd: Any = (10.0, 10.0)

    def __post_init__(self) -> None:
        check_gains(self, "FLGains", ("kp", "kd"))


@dataclasses.dataclass(frozen=True)
class FeedbackLinearization(Controller):
    """Computed-torque controller on the nominal model (see the module docstring)."""

    name: ClassVar[str] = "fl"

    def default_gains(self) -> FLGains:
        return FLGains()

    def step(self, gains: FLGains, cstate: Any, nominal: Any, meas: Any, ref: Any, dt: float):
        e, edot = tracking_errors(meas, ref)
        qdd_cmd = ref.qdd + gains.kd * edot + gains.kp * e
        return computed_torque(nominal, meas, qdd_cmd), cstate, {}

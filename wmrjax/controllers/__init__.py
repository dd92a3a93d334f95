"""Controllers and their registry (``--ctrl fl|smc|fsmc|torque``).

See :mod:`wmrjax.controllers.base` for the interface every controller follows.
"""

from __future__ import annotations

from typing import Any

from wmrjax.controllers.base import Controller, computed_torque, tracking_errors
from wmrjax.controllers.feedback_linearization import FeedbackLinearization, FLGains
from wmrjax.controllers.fsmc import FSMCGains, FuzzySlidingModeController
from wmrjax.controllers.open_loop import OpenLoopTorque, TorqueGains
from wmrjax.controllers.smc import SlidingModeController, SMCGains

__all__ = [
    "CONTROLLERS",
    "Controller",
    "FLGains",
    "FSMCGains",
    "FeedbackLinearization",
    "FuzzySlidingModeController",
    "OpenLoopTorque",
    "SMCGains",
    "SlidingModeController",
    "TorqueGains",
    "computed_torque",
    "get_controller",
    "tracking_errors",
]

CONTROLLERS: dict[str, Any] = {
    "fl": FeedbackLinearization,
    "smc": SlidingModeController,
    "fsmc": FuzzySlidingModeController,
    "torque": OpenLoopTorque,
}


def get_controller(name: str, **options: Any) -> Controller:
    """A controller by registry name, with its static options (e.g. ``switch="sign"``)."""
    if name not in CONTROLLERS:
        raise ValueError(f"unknown controller {name!r}; allowed: {', '.join(CONTROLLERS)}")
    try:
        return CONTROLLERS[name](**options)
    except TypeError as err:
        raise ValueError(f"controller {name!r}: bad options {options}: {err}") from None

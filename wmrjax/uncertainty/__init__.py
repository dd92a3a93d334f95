"""Uncertainty: scenarios (model errors, torque disturbance, measurement noise, initial
offsets), their files and built-in registry, and how their draws reach the time loop:
drawn before it (:class:`Drawn`) or streamed inside it (:class:`Streamed`, :class:`InputStream`)."""

from wmrjax.uncertainty.inputs import INPUTS, Drawn, Streamed
from wmrjax.uncertainty.scenarios import (
    PAPER,
    SCENARIOS,
    ParamSpread,
    Realisation,
    Scenario,
    get_scenario,
    load_scenario,
    resolve_scenario,
    save_scenario,
)
from wmrjax.uncertainty.streams import InputStream

__all__ = ["INPUTS", "PAPER", "SCENARIOS", "Drawn", "InputStream", "ParamSpread", "Realisation",
           "Scenario", "Streamed", "get_scenario", "load_scenario", "resolve_scenario",
           "save_scenario"]

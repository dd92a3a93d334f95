"""Uncertainty: scenarios (model errors, torque disturbance, measurement noise, initial
offsets), their files and built-in registry, and the in-loop streams of their draws."""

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

__all__ = ["PAPER", "SCENARIOS", "InputStream", "ParamSpread", "Realisation", "Scenario",
           "get_scenario", "load_scenario", "resolve_scenario", "save_scenario"]

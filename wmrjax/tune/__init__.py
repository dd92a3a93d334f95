"""Gain tuning as a library call::

    from wmrjax.tune import TuneConfig, tune
    result = tune(TuneConfig(ctrl="fsmc", iters=24, batch=8))
    result.gains, result.heldout_before["cost"], result.heldout_after["cost"]

The module itself is callable: ``wmrjax.tune(config)`` is :func:`tune` (so the top-level
name is both the function and this package, and ``import wmrjax.tune.cost`` still works).

The pieces: :class:`TuneConfig` (:mod:`~wmrjax.tune.config`: the validated run), the cost
(:mod:`~wmrjax.tune.cost`), the unconstrained gain space (:mod:`~wmrjax.tune.gain_space`),
the compiled functions (:class:`Tuner`, :mod:`~wmrjax.tune.tuner`), the methods and the run
folder (:func:`tune`, :mod:`~wmrjax.tune.run`), checkpoints
(:mod:`~wmrjax.tune.checkpoint`: JSON and ``.npz``, no pickle) and the trade-off front of
one weight (:func:`pareto_front`, :mod:`~wmrjax.tune.pareto`: one run per weight).
"""

import sys
import types
from typing import Any

from wmrjax.tune.config import CONTROLLER_DEFAULTS, ConfigError, TuneConfig
from wmrjax.tune.cost import TERMS, CostWeights
from wmrjax.tune.gain_space import TUNED, GainSpace, gain_space_for
from wmrjax.tune.pareto import ParetoResult, pareto_front
from wmrjax.tune.run import Interrupted, TuneResult, tune
from wmrjax.tune.tuner import Tuner

__all__ = ["CONTROLLER_DEFAULTS", "TERMS", "TUNED", "ConfigError", "CostWeights",
           "GainSpace", "Interrupted", "ParetoResult", "TuneConfig", "TuneResult", "Tuner",
           "gain_space_for", "pareto_front", "tune"]


class _CallableModule(types.ModuleType):
    """This package, callable as :func:`tune`."""

    def __call__(self, *args: Any, **kwargs: Any) -> TuneResult:
        return tune(*args, **kwargs)


sys.modules[__name__].__class__ = _CallableModule

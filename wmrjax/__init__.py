"""wmrjax: a differentiable JAX simulator of a non-holonomic wheeled mobile robot.

The robot, the paper's controllers (feedback linearization, sliding mode, fuzzy sliding
mode) and the tools to tune and stress them. The names below are the curated surface
(``docs/api.md`` lists them); each concept has its own subpackage:

========================  ==========================================================
``wmrjax.plant``          robot parameters, dynamics (conventions stated once), actuators,
                          references, paths from files
``wmrjax.robots``         robot files (TOML/JSON) and the built-in robots
``wmrjax.sim``            time grid, RK4 rollout, trajectory record, in-loop cost sums
``wmrjax.controllers``    FL, SMC, FSMC, open loop; the registry
``wmrjax.fuzzy``          the Mamdani engine (exact and smooth)
``wmrjax.uncertainty``    scenarios, their files, the in-loop streams of their draws
``wmrjax.sensing``        sensors (encoders, gyro, position fix), estimators (alpha-beta,
                          EKF), measurement delay and held command: what the controller sees
``wmrjax.montecarlo``     ensembles under ``vmap``, chunked and sharded: ``evaluate``
``wmrjax.analysis``       metrics, statistics, the paper's claims and its reproduction
``wmrjax.tune``           cost, gain space, the tuner: ``TuneConfig``, ``tune``,
                          ``pareto_front``
``wmrjax.plots``          figures of results (matplotlib ``Figure`` objects)
``wmrjax.io``             atomic files, gains files, trajectory tables
``wmrjax.runtime``        devices, processes, compilation cache, XLA-CPU flags
``wmrjax.cli``            what the command-line programs share (argparse lives here only)
========================  ==========================================================

``wmrjax.tune`` is the tuning package and, called, its :func:`~wmrjax.tune.tune`.
"""

from wmrjax import _moved, tune
from wmrjax._version import __version__
from wmrjax.controllers import CONTROLLERS, Controller, get_controller
from wmrjax.montecarlo import EnsembleResult, evaluate
from wmrjax.plant import (
    REFERENCES,
    Actuators,
    Reference,
    RobotParams,
    dynamics,
    get_reference,
    paper_reference,
    reference,
)
from wmrjax.robots import Robot, load_robot
from wmrjax.sensing import Sensing
from wmrjax.sim import DivergenceBound, RunTerms, Trajectory, make_time_grid, rollout, rollout_terms
from wmrjax.tune import CostWeights, TuneConfig, TuneResult, pareto_front
from wmrjax.uncertainty import PAPER, SCENARIOS, Scenario, get_scenario, load_scenario

_moved.install()

__all__ = [
    "CONTROLLERS",
    "PAPER",
    "REFERENCES",
    "SCENARIOS",
    "Actuators",
    "Controller",
    "CostWeights",
    "DivergenceBound",
    "EnsembleResult",
    "Reference",
    "Robot",
    "RobotParams",
    "RunTerms",
    "Scenario",
    "Sensing",
    "Trajectory",
    "TuneConfig",
    "TuneResult",
    "__version__",
    "dynamics",
    "evaluate",
    "get_controller",
    "get_reference",
    "get_scenario",
    "load_robot",
    "load_scenario",
    "make_time_grid",
    "paper_reference",
    "pareto_front",
    "reference",
    "rollout",
    "rollout_terms",
    "tune",
]

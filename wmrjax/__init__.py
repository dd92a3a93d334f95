"""wmrjax: a differentiable JAX simulator of a non-holonomic wheeled mobile robot.

The robot, the paper's controllers (feedback linearization, sliding mode, fuzzy sliding
mode) and the tools to tune and stress them. Conventions are stated once in
:mod:`wmrjax.dynamics`.
"""

from wmrjax import controllers, dynamics, reference
from wmrjax.controllers import CONTROLLERS, get_controller
from wmrjax.params import RobotParams
from wmrjax.reference import get_reference, paper_reference
from wmrjax.rollout import DivergenceBound, rollout, rollout_terms
from wmrjax.running import RunTerms
from wmrjax.trajectory import Trajectory

__version__ = "0.1.0"

__all__ = [
    "CONTROLLERS",
    "DivergenceBound",
    "RobotParams",
    "RunTerms",
    "Trajectory",
    "__version__",
    "controllers",
    "dynamics",
    "get_controller",
    "get_reference",
    "paper_reference",
    "reference",
    "rollout",
    "rollout_terms",
]

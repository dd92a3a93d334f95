"""wmrjax: a differentiable JAX simulator of a non-holonomic wheeled mobile robot.

The robot, the paper's controllers (feedback linearization, sliding mode, fuzzy sliding
mode) and the tools to tune and stress them. The curated surface is below (``docs/api.md``
lists it); each concept has its own subpackage:

========================  ==========================================================
``wmrjax.plant``          robot parameters, dynamics (conventions stated once), references
``wmrjax.sim``            time grid, RK4 rollout, trajectory record, in-loop cost sums
``wmrjax.controllers``    FL, SMC, FSMC, open loop; the registry
``wmrjax.fuzzy``          the Mamdani engine (exact and smooth)
``wmrjax.uncertainty``    scenarios, their files, the in-loop streams of their draws
``wmrjax.montecarlo``     ensembles under ``vmap``, chunked and sharded: ``evaluate``
``wmrjax.analysis``       metrics, statistics, the paper's claims
``wmrjax.tune``           cost, gain space, the tuner: ``TuneConfig``, ``tune``
``wmrjax.plots``          figures of results
``wmrjax.io``             atomic files, gains files
``wmrjax.runtime``        devices, processes, compilation cache, XLA-CPU flags
``wmrjax.cli``            what the command-line programs share (argparse lives here only)
========================  ==========================================================
"""

from wmrjax import _moved
from wmrjax.controllers import CONTROLLERS, get_controller
from wmrjax.plant import RobotParams, dynamics, get_reference, paper_reference, reference
from wmrjax.sim import DivergenceBound, RunTerms, Trajectory, rollout, rollout_terms

_moved.install()

__version__ = "0.1.0"

__all__ = [
    "CONTROLLERS",
    "DivergenceBound",
    "RobotParams",
    "RunTerms",
    "Trajectory",
    "__version__",
    "dynamics",
    "get_controller",
    "get_reference",
    "paper_reference",
    "reference",
    "rollout",
    "rollout_terms",
]

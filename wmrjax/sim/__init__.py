"""Simulation: the time grid, the RK4 closed-loop rollout (``lax.scan``), its record
(:class:`Trajectory`) and the cost terms accumulated in the loop (:class:`RunTerms`)."""

from wmrjax.sim.rollout import (
    DivergenceBound,
    TimeGrid,
    make_time_grid,
    rk4_step,
    rollout,
    rollout_terms,
)
from wmrjax.sim.running import RunTerms
from wmrjax.sim.trajectory import Trajectory

__all__ = ["DivergenceBound", "RunTerms", "TimeGrid", "Trajectory", "make_time_grid",
           "rk4_step", "rollout", "rollout_terms"]

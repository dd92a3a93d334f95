"""Monte-Carlo robustness evaluation of one controller as one library call: :func:`evaluate`.

``evaluate(controller, gains, scenario, n=..., seed=...)`` checks every argument (a
``ValueError`` naming the argument, its value and what is allowed, before anything is
compiled), then runs the ``n`` realisations of the scenario drawn from the keys
``jax.random.split(jax.random.PRNGKey(seed), n)`` through the chunked, sharded engine of
:mod:`wmrjax.montecarlo.chunks` and returns an :class:`~wmrjax.montecarlo.result.EnsembleResult`:
the per-run metrics of :func:`wmrjax.analysis.metrics.summarise` as NumPy arrays (run
``i`` used key ``i``; the same seed gives every controller the same realisations),
the work split and timings, and optionally the full trajectories of the first ``keep``
runs. Diverged runs are counted and listed by
:meth:`~wmrjax.montecarlo.result.EnsembleResult.summary`, never averaged in.

Units: ``horizon``, ``dt``, ``control_period`` and ``settle_time`` in seconds. Nothing is
written to disk.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from typing import Any

from wmrjax.controllers import Controller, get_controller
from wmrjax.montecarlo.chunks import (
    DEFAULT_CHUNK,
    ensemble_metrics,
    make_keys,
    simulate_subset,
)
from wmrjax.montecarlo.result import EnsembleResult
from wmrjax.plant.params import RobotParams
from wmrjax.plant.reference import REFERENCES, Reference, get_reference
from wmrjax.sim.rollout import DivergenceBound, make_time_grid
from wmrjax.uncertainty.scenarios import resolve_scenario

__all__ = ["evaluate"]


def _is_int(x: Any) -> bool:
    return isinstance(x, numbers.Integral) and not isinstance(x, bool)


def _is_number(x: Any) -> bool:
    return isinstance(x, numbers.Real) and not isinstance(x, bool) and math.isfinite(x)


def _controller(controller: Any) -> Controller:
    if isinstance(controller, str):
        try:
            return get_controller(controller)
        except ValueError as err:
            raise ValueError(f"controller={controller!r}: {err}") from None
    if not isinstance(controller, Controller):
        raise ValueError(f"controller={controller!r} is not allowed; allowed: a Controller or "
                         "a registry name (fl, smc, fsmc)")
    return controller


def evaluate(controller: Controller | str, gains: Any = None, scenario: Any = "paper", *,
             n: int, seed: int = 0, robot: RobotParams | None = None,
             reference: str | Reference = "paper", horizon: float = 40.0, dt: float = 1e-3,
             control_period: float | None = None, settle_time: float = 5.0,
             chunk: int | None = None, devices: int | None = None, mesh: Any = None,
             keep: int = 0, bound: DivergenceBound | None = None,
             progress: bool | str = False) -> EnsembleResult:
    """Per-run metrics of ``controller`` over ``n`` realisations of ``scenario``.

    Args:
        controller: a :class:`~wmrjax.controllers.Controller`, or a registry name
            (``"fl"``, ``"smc"``, ``"fsmc"``: :func:`wmrjax.controllers.get_controller`
            with its default options).
        gains: the controller's gains; ``None`` for its ``default_gains()``.
        scenario: a built-in scenario name, a ``.toml``/``.json`` scenario file, or a
            :class:`~wmrjax.uncertainty.scenarios.Scenario`.
        n: runs (>= 1). Run ``i`` uses key ``i`` of
            ``jax.random.split(jax.random.PRNGKey(seed), n)``.
        seed: integer >= 0.
        robot: the nominal model the controller uses and the scenario perturbs
            (default ``RobotParams()``).
        reference: a built-in reference name (:func:`wmrjax.plant.get_reference` with
            ``robot``) or a :class:`~wmrjax.plant.reference.Reference`.
        horizon: simulated time per run, s; with ``dt`` (RK4 step, s) and
            ``control_period`` (controller sample period, s, a whole multiple of ``dt``;
            ``None``: ``dt``) it makes the time grid (:func:`wmrjax.sim.make_time_grid`).
        settle_time: start of the window of the ``*_settled`` metrics, s,
            ``0 <= settle_time < horizon``.
        chunk: runs per compiled call, split over the devices (rounded up to a multiple
            of their count); ``None``: :data:`~wmrjax.montecarlo.chunks.DEFAULT_CHUNK` per
            device.
        devices: split the runs over the first ``devices`` devices JAX sees (``None``:
            all); or give the ``mesh`` itself (:func:`wmrjax.runtime.sharding.ensemble_mesh`).
        keep: re-simulate the first ``keep`` runs (0 .. n) with their full trajectories
            (:attr:`EnsembleResult.trajectories`, host NumPy arrays).
        bound: the divergence bound (default :class:`~wmrjax.sim.DivergenceBound`).
        progress: show a progress bar on stderr (a string is its label; off when stderr
            is not a terminal or ``WMRJAX_NO_PROGRESS=1``).

    Returns:
        An :class:`~wmrjax.montecarlo.result.EnsembleResult`.

    Raises:
        ValueError: naming the argument, before anything is compiled.
    """
    controller = _controller(controller)
    defaults = controller.default_gains()
    if gains is None:
        gains = defaults
    elif not isinstance(gains, type(defaults)):
        raise ValueError(f"gains={gains!r} is not allowed for controller {controller.name!r}; "
                         f"allowed: {type(defaults).__name__} or None")
    try:
        scenario = resolve_scenario(scenario)
    except ValueError as err:
        raise ValueError(f"scenario: {err}") from None
    if not _is_int(n) or n < 1:
        raise ValueError(f"n={n!r} is not allowed; allowed: an integer >= 1")
    if not _is_int(seed) or seed < 0:
        raise ValueError(f"seed={seed!r} is not allowed; allowed: an integer >= 0")
    if robot is None:
        robot = RobotParams()
    elif not isinstance(robot, RobotParams):
        raise ValueError(f"robot={robot!r} is not allowed; allowed: a RobotParams or None")
    if isinstance(reference, str):
        if reference not in REFERENCES:
            raise ValueError(f"reference={reference!r} is not allowed; allowed: "
                             f"{', '.join(REFERENCES)} or a Reference")
    elif not isinstance(reference, Reference):
        raise ValueError(f"reference={reference!r} is not allowed; allowed: "
                         f"{', '.join(REFERENCES)} or a Reference")
    for name, value in (("horizon", horizon), ("dt", dt)):
        if not _is_number(value) or value <= 0:
            raise ValueError(f"{name}={value!r} is not allowed; allowed: a finite number > 0 s")
    try:
        grid = make_time_grid(float(horizon), float(dt),
                              None if control_period is None else control_period)
    except ValueError as err:
        raise ValueError(f"horizon/dt/control_period: {err} (t_final is the horizon)") from None
    if not _is_number(settle_time) or not (0.0 <= settle_time < grid.t_final):
        raise ValueError(f"settle_time={settle_time!r} is not allowed; allowed: "
                         f"0 <= settle_time < horizon = {grid.t_final:g} s")
    scenario.check_control_period(grid.control_period)
    if chunk is not None and (not _is_int(chunk) or chunk < 1):
        raise ValueError(f"chunk={chunk!r} is not allowed; allowed: an integer >= 1, or None "
                         f"for {DEFAULT_CHUNK} per device")
    if devices is not None and (not _is_int(devices) or devices < 1):
        raise ValueError(f"devices={devices!r} is not allowed; allowed: an integer >= 1 or "
                         "None (all)")
    if devices is not None and mesh is not None:
        raise ValueError("devices and mesh are both given; allowed: one of them")
    if not _is_int(keep) or not (0 <= keep <= n):
        raise ValueError(f"keep={keep!r} is not allowed; allowed: an integer 0 .. n = {n}")
    if bound is not None and not isinstance(bound, DivergenceBound):
        raise ValueError(f"bound={bound!r} is not allowed; allowed: a DivergenceBound or None")
    if not isinstance(progress, (bool, str)):
        raise ValueError(f"progress={progress!r} is not allowed; allowed: a bool or a label")
    if isinstance(reference, str):
        reference = get_reference(reference, robot)

    keys = make_keys(int(seed), int(n))
    label = progress if isinstance(progress, str) else (controller.name if progress else False)
    result = ensemble_metrics(controller, gains, scenario, keys, robot, reference,
                              t_final=grid.t_final, dt=grid.dt, control_period=control_period,
                              settle_time=float(settle_time), chunk=chunk, bound=bound,
                              progress=label, devices=devices, mesh=mesh)
    if keep == 0:
        return result
    trajectories = simulate_subset(controller, gains, scenario, keys[:keep], robot, reference,
                                   t_final=grid.t_final, dt=grid.dt,
                                   control_period=control_period, bound=bound)
    return dataclasses.replace(result, trajectories=trajectories)

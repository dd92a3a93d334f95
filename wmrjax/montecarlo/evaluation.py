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
    static_offset,
)
from wmrjax.montecarlo.result import EnsembleResult
from wmrjax.plant.paths import check_path as check_path_
from wmrjax.plant.reference import REFERENCES, Reference
from wmrjax.robots.scaling import robot_gains, robot_reference
from wmrjax.robots.select import controller_for_robot, resolve_robot
from wmrjax.sensing.loop import Sensing
from wmrjax.sim.rollout import HEADING_MODELS, DivergenceBound, make_time_grid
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
             n: int, seed: int = 0, robot: Any = None,
             reference: str | Reference = "paper", horizon: float = 40.0, dt: float = 1e-3,
             control_period: float | None = None, settle_time: float = 5.0,
             chunk: int | None = None, devices: int | None = None, mesh: Any = None,
             keep: int = 0, bound: DivergenceBound | None = None,
             progress: bool | str = False, heading_model: str = "plant",
             check_path: bool = True, offset0: Any = None,
             sensing: Any = None) -> EnsembleResult:
    """Per-run metrics of ``controller`` over ``n`` realisations of ``scenario``.

    Args:
        controller: a :class:`~wmrjax.controllers.Controller`, or a registry name
            (``"fl"``, ``"smc"``, ``"fsmc"``: :func:`wmrjax.controllers.get_controller`
            with its default options).
        gains: the controller's gains; ``None`` for its defaults scaled to the robot
            (:func:`wmrjax.robots.robot_gains`; the paper's robot: ``default_gains()``).
        scenario: a built-in scenario name, a ``.toml``/``.json`` scenario file, or a
            :class:`~wmrjax.uncertainty.scenarios.Scenario`.
        n: runs (>= 1). Run ``i`` uses key ``i`` of
            ``jax.random.split(jax.random.PRNGKey(seed), n)``.
        seed: integer >= 0.
        robot: the robot: a built-in name (``"paper"``, ``"turtlebot3_burger"``,
            ``"pioneer3dx"``), a robot file, a :class:`wmrjax.robots.Robot` or bare
            :class:`~wmrjax.plant.params.RobotParams`; ``None``: the paper's. Its
            parameters are the nominal model the controller uses and the scenario
            perturbs; its actuators limit the torque the plant gets; its sensing
            chain is what the controller sees; its ``control_period`` is the default
            control period.
        reference: a built-in reference name (:func:`wmrjax.robots.robot_reference`:
            scaled to the robot) or a :class:`~wmrjax.plant.reference.Reference`.
        horizon: simulated time per run, s; with ``dt`` (RK4 step, s) and
            ``control_period`` (controller sample period, s, a whole multiple of ``dt``;
            ``None``: the robot's, else ``dt``) it makes the time grid
            (:func:`wmrjax.sim.make_time_grid`).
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
        heading_model: ``"plant"`` or ``"nominal"``: the model heading the heading error is
            measured against (:data:`wmrjax.sim.rollout.HEADING_MODELS`).
        offset0: a deterministic initial-state offset ``(dX, dY, dtheta, dXdot, dYdot)``
            (m, rad, m/s) added to every run's (on top of the scenario's own draw).
        sensing: what the controller sees (:class:`wmrjax.sensing.Sensing`: sensors,
            estimator, delay, hold); ``None``: the robot's (ideal for the paper's). The
            runs' metrics then include the estimate's errors (``rms_estimate_pos``...).
        check_path: before simulating, check that the robot can follow the reference
            under its actuator limits (:func:`wmrjax.plant.paths.check_path`); a path it
            cannot follow is a ``ValueError`` naming what it needs and what is available.

    Returns:
        An :class:`~wmrjax.montecarlo.result.EnsembleResult`.

    Raises:
        ValueError: naming the argument, before anything is compiled.
    """
    controller = _controller(controller)
    defaults = controller.default_gains()
    try:
        robot_ = resolve_robot(robot)
    except ValueError as err:
        raise ValueError(f"robot={robot!r}: {err}") from None
    if gains is None:
        gains = robot_gains(controller, robot_)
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
    robot = robot_.params
    controller = controller_for_robot(controller, robot_)
    if control_period is None:
        control_period = robot_.control_period
    if heading_model not in HEADING_MODELS:
        raise ValueError(f"heading_model={heading_model!r} is not allowed; allowed: "
                         f"{', '.join(HEADING_MODELS)}")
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
    static_offset(offset0)  # checked now, not when compiling
    if bound is not None and not isinstance(bound, DivergenceBound):
        raise ValueError(f"bound={bound!r} is not allowed; allowed: a DivergenceBound or None")
    if not isinstance(progress, (bool, str)):
        raise ValueError(f"progress={progress!r} is not allowed; allowed: a bool or a label")
    if isinstance(reference, str):
        reference = robot_reference(reference, robot_)
    if check_path:
        check_path_(robot, robot_.actuators, reference, grid.t_final,
                    where=f"reference for robot {robot_.name!r}")
    actuators = None if robot_.actuators.ideal else robot_.actuators
    sensing = robot_.sensing if sensing is None else sensing
    if not isinstance(sensing, Sensing):
        raise ValueError(f"sensing={sensing!r} is not allowed; allowed: a "
                         "wmrjax.sensing.Sensing or None (the robot's)")
    try:
        sensing.check(grid.control_period)
    except ValueError as err:
        raise ValueError(f"sensing: {err}") from None

    keys = make_keys(int(seed), int(n))
    label = progress if isinstance(progress, str) else (controller.name if progress else False)
    result = ensemble_metrics(controller, gains, scenario, keys, robot, reference,
                              t_final=grid.t_final, dt=grid.dt, control_period=control_period,
                              settle_time=float(settle_time), chunk=chunk, bound=bound,
                              progress=label, devices=devices, mesh=mesh, actuators=actuators,
                              heading_model=heading_model, offset0=offset0,
                              sensing=sensing)
    if keep == 0:
        return result
    trajectories = simulate_subset(controller, gains, scenario, keys[:keep], robot, reference,
                                   t_final=grid.t_final, dt=grid.dt,
                                   control_period=control_period, bound=bound,
                                   actuators=actuators, heading_model=heading_model,
                                   offset0=offset0, sensing=sensing)
    return dataclasses.replace(result, trajectories=trajectories)

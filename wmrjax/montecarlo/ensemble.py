"""Ensembles of noisy rollouts: one scenario realisation per PRNG key, under ``vmap``.

``ensemble_rollout(controller, gains, scenario, keys, ...)`` draws, for each key, the
true plant, the torque disturbance, the measurement noise and the initial-state offset
from :mod:`wmrjax.uncertainty.scenarios`, and simulates the closed loop with the controller keeping
the ``nominal`` model. Keys, not arrays of draws, go through ``vmap``: nothing of size
``n_runs x N`` is made before the loop needs it.

The initial state of a run is at rest on ``q_d(0)`` with the reference heading, plus the
realisation's offset (and ``offset0``, a deterministic offset shared by all runs).

``ensemble_terms`` is the same ensemble through :func:`wmrjax.sim.rollout.rollout_terms`: only
the tuning cost's terms, accumulated in the loop (what the tuner differentiates).
``inputs`` chooses how the noise and disturbance reach the loop
(:mod:`wmrjax.uncertainty.inputs`): :class:`~wmrjax.uncertainty.inputs.Drawn` arrays (the
default, and the only choice for the recorded rollouts) or
:class:`~wmrjax.uncertainty.inputs.Streamed`, made in the loop.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

from wmrjax.plant.actuators import Actuators
from wmrjax.plant.params import RobotParams
from wmrjax.plant.reference import Reference
from wmrjax.sensing.loop import Sensing, sensor_key
from wmrjax.sim.rollout import DivergenceBound, make_time_grid, rollout, rollout_terms
from wmrjax.sim.running import RunTerms
from wmrjax.sim.trajectory import Trajectory
from wmrjax.uncertainty.inputs import Drawn, Streamed, check_inputs

__all__ = ["ensemble_rollout", "ensemble_terms", "initial_state", "run_one", "run_one_terms"]

DEFAULT_BOUND = DivergenceBound()
DEFAULT_INPUTS = Drawn()

Array = Any


def initial_state(reference: Reference, offset: Array) -> Array:
    """At rest on ``q_d(0)`` with the reference heading, plus ``offset`` (5,)."""
    s = reference.sample(jnp.zeros(1))
    base = jnp.concatenate([s.q[0], s.heading, s.qd[0]])
    return base + offset


def _run(simulate: Any, controller: Any, gains: Any, scenario: Any, key: Array,
         nominal: RobotParams, reference: Reference, *, t_final: float, dt: float,
         control_period: float | None, offset0: Array | None, bound: DivergenceBound,
         checkpoint_every: int | None, inputs: Drawn | Streamed,
         actuators: Actuators | None = None, heading_model: str = "plant",
         sensing: Sensing | None = None) -> Any:
    """``simulate`` (:func:`rollout` or :func:`rollout_terms`) on the realisation of ``key``,
    its noise and disturbance as ``inputs`` says (checked by the caller); the sensors'
    noise from :func:`wmrjax.sensing.sensor_key` of ``key``."""
    grid = make_time_grid(t_final, dt, control_period)
    if isinstance(inputs, Streamed):
        plant, offset, stream = scenario.stream(key, nominal, grid.n_samples,
                                                grid.control_period)
        arrays: dict[str, Any] = dict(stream=stream)
    else:
        real = scenario.sample(key, nominal, grid.n_samples, grid.control_period)
        plant, offset = real.plant, real.state_offset
        arrays = dict(disturbance=real.disturbance, measurement_noise=real.measurement_noise)
    offset = offset if offset0 is None else offset + offset0
    return simulate(
        controller, gains, plant, reference, nominal, t_final=t_final, dt=dt,
        control_period=control_period, state0=initial_state(reference, offset), bound=bound,
        checkpoint_every=checkpoint_every, actuators=actuators, heading_model=heading_model,
        sensing=sensing, sensor_key=None if sensing is None else sensor_key(key), **arrays,
    )


def run_one(controller: Any, gains: Any, scenario: Any, key: Array, nominal: RobotParams,
            reference: Reference, *, t_final: float, dt: float,
            control_period: float | None = None, offset0: Array | None = None,
            bound: DivergenceBound = DEFAULT_BOUND, checkpoint_every: int | None = None,
            inputs: Drawn = DEFAULT_INPUTS, actuators: Actuators | None = None,
            heading_model: str = "plant", sensing: Sensing | None = None) -> Trajectory:
    """One run of the ensemble: the realisation drawn from ``key``, recorded.

    ``actuators``, ``heading_model`` and ``sensing``: as :func:`wmrjax.sim.rollout.rollout`
    (the robot's actuator limits; which model heading the heading error is measured
    against; what the controller sees, its sensors' noise drawn from the run's key).

    ``inputs`` must be :class:`~wmrjax.uncertainty.inputs.Drawn` (the recorded rollout
    reads its noise and disturbance from arrays; ``Streamed()`` is a ``ValueError``)."""
    check_inputs(inputs, (Drawn,))
    return _run(rollout, controller, gains, scenario, key, nominal, reference,
                t_final=t_final, dt=dt, control_period=control_period, offset0=offset0,
                bound=bound, checkpoint_every=checkpoint_every, inputs=inputs,
                actuators=actuators, heading_model=heading_model, sensing=sensing)


def run_one_terms(controller: Any, gains: Any, scenario: Any, key: Array,
                  nominal: RobotParams, reference: Reference, *, t_final: float, dt: float,
                  control_period: float | None = None, offset0: Array | None = None,
                  bound: DivergenceBound = DEFAULT_BOUND,
                  checkpoint_every: int | None = None,
                  inputs: Drawn | Streamed = DEFAULT_INPUTS,
                  actuators: Actuators | None = None,
                  heading_model: str = "plant", sensing: Sensing | None = None) -> RunTerms:
    """:func:`run_one` through :func:`~wmrjax.sim.rollout.rollout_terms`: the tuning cost's
    terms of the run, with no per-sample record (same keyword arguments).

    ``inputs=Streamed()``: the noise and disturbance are made inside the loop, a segment
    at a time (:meth:`~wmrjax.uncertainty.scenarios.Scenario.stream`), and so is the
    reference: nothing of size ``N`` exists, and forward-mode memory does not depend on
    the horizon (see :mod:`wmrjax.uncertainty.streams`). It needs Threefry keys under
    ``jax_threefry_partitionable`` (JAX's default): any other key is a ``ValueError``.
    ``Drawn()`` (the default): arrays drawn before the loop, any key.
    """
    check_inputs(inputs)
    return _run(rollout_terms, controller, gains, scenario, key, nominal, reference,
                t_final=t_final, dt=dt, control_period=control_period, offset0=offset0,
                bound=bound, checkpoint_every=checkpoint_every, inputs=inputs,
                actuators=actuators, heading_model=heading_model, sensing=sensing)


def ensemble_rollout(controller: Any, gains: Any, scenario: Any, keys: Array,
                     nominal: RobotParams, reference: Reference, **kwargs: Any) -> Trajectory:
    """``vmap`` of :func:`run_one` over ``keys`` (shape (n, 2) or typed keys (n,)).

    Returns a batched :class:`Trajectory` (leading axis n). Keyword arguments are those of
    :func:`run_one`. Gains, nominal parameters and the reference are shared by all runs.
    """
    make_time_grid(kwargs["t_final"], kwargs["dt"], kwargs.get("control_period"))
    check_inputs(kwargs.get("inputs", DEFAULT_INPUTS), (Drawn,))
    return jax.vmap(lambda k: run_one(controller, gains, scenario, k, nominal, reference,
                                      **kwargs))(keys)


def ensemble_terms(controller: Any, gains: Any, scenario: Any, keys: Array,
                   nominal: RobotParams, reference: Reference, **kwargs: Any) -> RunTerms:
    """``vmap`` of :func:`run_one_terms` over ``keys``: batched :class:`RunTerms` (leading
    axis n), with no per-sample record (``inputs=Streamed()``: none of the inputs either,
    so memory independent of the horizon). What the tuner differentiates."""
    make_time_grid(kwargs["t_final"], kwargs["dt"], kwargs.get("control_period"))
    check_inputs(kwargs.get("inputs", DEFAULT_INPUTS))
    return jax.vmap(lambda k: run_one_terms(controller, gains, scenario, k, nominal,
                                            reference, **kwargs))(keys)

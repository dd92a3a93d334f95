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
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

from wmrjax.plant.params import RobotParams
from wmrjax.plant.reference import Reference
from wmrjax.sim.rollout import DivergenceBound, make_time_grid, rollout, rollout_terms
from wmrjax.sim.running import RunTerms
from wmrjax.sim.trajectory import Trajectory

__all__ = ["ensemble_rollout", "ensemble_terms", "initial_state", "run_one", "run_one_terms"]

DEFAULT_BOUND = DivergenceBound()

Array = Any


def initial_state(reference: Reference, offset: Array) -> Array:
    """At rest on ``q_d(0)`` with the reference heading, plus ``offset`` (5,)."""
    s = reference.sample(jnp.zeros(1))
    base = jnp.concatenate([s.q[0], s.heading, s.qd[0]])
    return base + offset


def _run(simulate: Any, controller: Any, gains: Any, scenario: Any, key: Array,
         nominal: RobotParams, reference: Reference, *, t_final: float, dt: float,
         control_period: float | None = None, offset0: Array | None = None,
         bound: DivergenceBound = DEFAULT_BOUND, checkpoint_every: int | None = None,
         stream: bool = False) -> Any:
    """``simulate`` (:func:`rollout` or :func:`rollout_terms`) on the realisation of ``key``;
    ``stream``: its inputs as an :class:`~wmrjax.uncertainty.streams.InputStream` when the key allows
    (only :func:`rollout_terms` takes one), else as arrays."""
    grid = make_time_grid(t_final, dt, control_period)
    drawn = scenario.stream(key, nominal, grid.n_samples, grid.control_period) \
        if stream else None
    if drawn is None:
        real = scenario.sample(key, nominal, grid.n_samples, grid.control_period)
        plant, offset = real.plant, real.state_offset
        inputs: dict[str, Any] = dict(disturbance=real.disturbance,
                                      measurement_noise=real.measurement_noise)
    else:
        plant, offset, streamed = drawn
        inputs = dict(inputs=streamed)
    offset = offset if offset0 is None else offset + offset0
    return simulate(
        controller, gains, plant, reference, nominal, t_final=t_final, dt=dt,
        control_period=control_period, state0=initial_state(reference, offset), bound=bound,
        checkpoint_every=checkpoint_every, **inputs,
    )


def run_one(controller: Any, gains: Any, scenario: Any, key: Array, nominal: RobotParams,
            reference: Reference, *, t_final: float, dt: float,
            control_period: float | None = None, offset0: Array | None = None,
            bound: DivergenceBound = DEFAULT_BOUND,
            checkpoint_every: int | None = None) -> Trajectory:
    """One run of the ensemble: the realisation drawn from ``key``."""
    return _run(rollout, controller, gains, scenario, key, nominal, reference,
                t_final=t_final, dt=dt, control_period=control_period, offset0=offset0,
                bound=bound, checkpoint_every=checkpoint_every)


def run_one_terms(controller: Any, gains: Any, scenario: Any, key: Array,
                  nominal: RobotParams, reference: Reference, *, t_final: float, dt: float,
                  control_period: float | None = None, offset0: Array | None = None,
                  bound: DivergenceBound = DEFAULT_BOUND,
                  checkpoint_every: int | None = None, stream: bool = False) -> RunTerms:
    """:func:`run_one` through :func:`~wmrjax.sim.rollout.rollout_terms`: the tuning cost's
    terms of the run, with no per-sample record (same keyword arguments).

    ``stream=True``: the noise and disturbance are made inside the loop, a segment at a
    time (:meth:`~wmrjax.uncertainty.scenarios.Scenario.stream`), and so is the reference: nothing of
    size ``N`` exists, and forward-mode memory does not depend on the horizon (rollouts
    as fast as with the arrays; see :mod:`wmrjax.uncertainty.streams`). With keys
    :mod:`wmrjax.uncertainty._threefry` cannot slice, the arrays are used.
    """
    return _run(rollout_terms, controller, gains, scenario, key, nominal, reference,
                t_final=t_final, dt=dt, control_period=control_period, offset0=offset0,
                bound=bound, checkpoint_every=checkpoint_every, stream=stream)


def ensemble_rollout(controller: Any, gains: Any, scenario: Any, keys: Array,
                     nominal: RobotParams, reference: Reference, **kwargs: Any) -> Trajectory:
    """``vmap`` of :func:`run_one` over ``keys`` (shape (n, 2) or typed keys (n,)).

    Returns a batched :class:`Trajectory` (leading axis n). Keyword arguments are those of
    :func:`run_one`. Gains, nominal parameters and the reference are shared by all runs.
    """
    make_time_grid(kwargs["t_final"], kwargs["dt"], kwargs.get("control_period"))
    return jax.vmap(lambda k: run_one(controller, gains, scenario, k, nominal, reference,
                                      **kwargs))(keys)


def ensemble_terms(controller: Any, gains: Any, scenario: Any, keys: Array,
                   nominal: RobotParams, reference: Reference, **kwargs: Any) -> RunTerms:
    """``vmap`` of :func:`run_one_terms` over ``keys``: batched :class:`RunTerms` (leading
    axis n), with no per-sample record (``stream=True``: none of the inputs either, so
    memory independent of the horizon). What the tuner differentiates."""
    make_time_grid(kwargs["t_final"], kwargs["dt"], kwargs.get("control_period"))
    return jax.vmap(lambda k: run_one_terms(controller, gains, scenario, k, nominal,
                                            reference, **kwargs))(keys)

"""The tuning cost: tracking error, heading error, chattering and effort, per run, and its
reduction over a batch (mean or CVaR).

Per run, over the whole horizon (the four terms are defined once, in
:mod:`wmrjax.sim.running`: summed in the loop or over a recorded trajectory)::

    track   = RMS |q_d - q|                                  m
    heading = RMS wrap(theta_model - theta)                   rad   (the model's heading)
    chatter = torque total variation per second, mean wheel   N m / s
    effort  = RMS torque, mean over the wheels                N m

    cost = w_track track/n_track + w_heading heading/n_heading
         + w_chatter chatter/n_chatter + w_effort effort/n_effort

The normalisers ``n_*`` are the batch means of each term for the *initial* gains (each
normalised term starts at 1), so the weights say how much a relative improvement of one
term is worth against another, whatever the units. A diverged run (see
:class:`~wmrjax.sim.rollout.DivergenceBound`) costs a finite ``penalty`` with a stopped gradient
instead of its (meaningless) terms: it pushes the mean up and never sends NaN into the
optimiser.

Batch reduction: ``mean``, or ``cvar`` at level ``alpha``: the mean of the worst
``ceil((1 - alpha) n)`` runs, to tune for the bad cases rather than the average.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax
import jax.numpy as jnp

from wmrjax.analysis import metrics
from wmrjax.pytree import pytree_dataclass
from wmrjax.sim import running

__all__ = ["TERMS", "CostWeights", "reduce_batch", "run_cost", "run_terms"]

Array = Any
TERMS = ("track", "heading", "chatter", "effort")


@pytree_dataclass
class CostWeights:
    """Weights of the normalised terms (dimensionless, >= 0, not all zero).

    Defaults: tracking matters most; chattering is what the fuzzy controller is for;
    heading and effort are kept in view but lightly. A pytree whose leaves are the
    weights: jitted costs take them as traced arguments, so new weights never recompile.
    """

    track: float = 1.0
    heading: float = 0.1
    chatter: float = 0.5
    effort: float = 0.1
    penalty: float = 100.0

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(
                    v) or v < 0:
                raise ValueError(f"cost weight {f.name}={v!r} is not allowed; allowed: a finite "
                                 "number >= 0")
        if all(getattr(self, t) == 0 for t in TERMS):
            raise ValueError("cost weights: at least one of track, heading, chatter, effort "
                             "must be > 0")


def run_terms(traj: Any) -> dict[str, Array]:
    """The raw (unnormalised) terms of each run of a recorded trajectory, each of the batch
    shape (needs N >= 2 samples, for the control period).

    The contributions and the terms are those :func:`wmrjax.sim.rollout.rollout_terms`
    accumulates inside the loop (:func:`wmrjax.montecarlo.ensemble.ensemble_terms`, what
    the tuner differentiates, without the O(N) record): :mod:`wmrjax.sim.running` defines
    them once, here summed over the record.
    """
    t = jnp.asarray(traj.t)
    if t.ndim < 1 or t.shape[-1] < 2:
        raise ValueError(f"traj.t has shape {t.shape}; allowed: (..., N) with N >= 2 samples")
    position_error = jnp.asarray(traj.reference.q) - jnp.asarray(traj.state)[..., 0:2]
    return running.recorded_terms(position_error, metrics.heading_error(traj, heading="model"),
                                  jnp.asarray(traj.torque), t[..., 1] - t[..., 0])


def run_cost(terms: dict[str, Array], diverged: Array, weights: CostWeights,
             norms: dict[str, Array]) -> Array:
    """Per-run cost from the raw terms (see the module docstring)."""
    cost = sum(getattr(weights, t) * terms[t] / norms[t] for t in TERMS)
    safe = jnp.where(diverged, 0.0, cost)  # keeps NaN out of the gradient of kept runs
    return jnp.where(diverged, jax.lax.stop_gradient(jnp.asarray(weights.penalty, safe.dtype)),
                     safe)


def reduce_batch(costs: Array, objective: str = "mean", alpha: float = 0.9) -> Array:
    """``mean`` or ``cvar`` (mean of the worst ``ceil((1 - alpha) n)``) of a 1-D batch."""
    if objective == "mean":
        return jnp.mean(costs)
    if objective == "cvar":
        if not 0.0 <= alpha < 1.0:
            raise ValueError(f"--alpha={alpha!r} is not allowed; allowed: 0 <= alpha < 1")
        k = max(1, math.ceil((1.0 - alpha) * costs.shape[0] - 1e-9))
        return jnp.mean(jax.lax.top_k(costs, k)[0])
    raise ValueError(f"--objective={objective!r} is not allowed; allowed: mean, cvar")

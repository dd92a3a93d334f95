"""The tuning cost's per-run terms, accumulated inside the time loop (no per-sample record).

:func:`wmrjax.tune.cost.run_terms` computes the four terms of the tuning cost from a
recorded :class:`~wmrjax.sim.trajectory.Trajectory`. That record is ``O(N)`` memory per run
and, under forward-mode differentiation, ``O(N)`` per tangent direction too.
:func:`wmrjax.sim.rollout.rollout_terms` instead carries running sums through the loop and
returns the same numbers (equal to rounding, tested in float64) with memory independent of
the horizon: flat for forward mode, ``O(sqrt N)`` for checkpointed reverse mode.

Notation (one run, ``k = 0 .. N-1`` the control samples, ``Δ`` the control period, s)::

    e_k = q_d(t_k) - q(t_k)                   position error of the CoM, m (2,)
    h_k = wrap(θ_model(t_k) - θ(t_k))          heading error against the model heading, rad
    T_k = (T_R, T_L)                           torque held from t_k on (0 once diverged), N m

    track   = sqrt(sum_k |e_k|^2 / N)                              m
    heading = sqrt(sum_k h_k^2 / N)                                rad
    chatter = mean over wheels of sum_{k>=1} |T_k - T_{k-1}| / (N Δ)   N m / s
    effort  = mean over wheels of sqrt(sum_k T_k^2 / N)            N m

(:mod:`wmrjax.analysis.metrics` defines each; the state is the one at the start of sample ``k``,
exactly what the trajectory records.) The sums are compensated (Kahan): a float32 sum of
40 000 positive terms would otherwise carry up to ~1e-3 relative error, where XLA's own
reductions over a recorded array stay near 1e-6.
"""

from __future__ import annotations

from typing import Any

import jax.numpy as jnp

from wmrjax.analysis.metrics import safe_sqrt
from wmrjax.pytree import pytree_dataclass

__all__ = ["RunTerms", "RunningSums", "finish", "start", "update"]

Array = Any

# The running sums, in this order: |e|^2, h^2, |dT_R|, |dT_L|, T_R^2, T_L^2.
_N_SUMS = 6


@pytree_dataclass
class RunningSums:
    """Compensated running sums carried by the loop (each leaf (6,) per run, see the
    module docstring for their order), the previous torque (2,) and whether there is one."""

    total: Array
    compensation: Array
    last_torque: Array
    started: Array


@pytree_dataclass
class RunTerms:
    """What :func:`wmrjax.sim.rollout.rollout_terms` returns for one run (a batch adds axes).

    Attributes:
        terms: ``{"track", "heading", "chatter", "effort"}``, each (), units in the module
            docstring; the keys of :data:`wmrjax.tune.cost.TERMS`.
        final_state: (5,) state at ``t = N Δ``.
        diverged: () bool, as :attr:`wmrjax.sim.trajectory.Trajectory.diverged`.
        diverged_at: () s, as :attr:`wmrjax.sim.trajectory.Trajectory.diverged_at`.
    """

    terms: dict
    final_state: Array
    diverged: Array
    diverged_at: Array


def start(dtype: Any) -> RunningSums:
    """All sums zero, no previous torque."""
    zeros = jnp.zeros(_N_SUMS, dtype)
    return RunningSums(total=zeros, compensation=zeros, last_torque=jnp.zeros(2, dtype),
                       started=jnp.asarray(False))


def update(acc: RunningSums, position_error: Array, heading_error: Array,
           torque: Array) -> RunningSums:
    """Add sample ``k``: ``position_error`` (2,) m, ``heading_error`` () rad (already
    wrapped, :func:`wmrjax.analysis.metrics.wrap_angle`), ``torque`` (2,) N m as recorded (0 once
    diverged)."""
    jump = jnp.where(acc.started, jnp.abs(torque - acc.last_torque), 0.0)
    x = jnp.stack([position_error[0] ** 2 + position_error[1] ** 2, heading_error**2,
                   jump[0], jump[1], torque[0] ** 2, torque[1] ** 2])
    # Kahan: y is x less the error of the sums so far; c the error of this addition.
    y = x - acc.compensation
    t = acc.total + y
    c = (t - acc.total) - y
    return RunningSums(total=t, compensation=c, last_torque=torque,
                       started=jnp.asarray(True))


def finish(acc: RunningSums, n_samples: int, period: Array) -> dict[str, Array]:
    """The four terms from the sums over ``n_samples`` samples of ``period`` seconds."""
    mean = acc.total / n_samples
    duration = n_samples * period
    return {
        "track": safe_sqrt(mean[0]),
        "heading": safe_sqrt(mean[1]),
        "chatter": 0.5 * (acc.total[2] + acc.total[3]) / duration,
        "effort": 0.5 * (safe_sqrt(mean[4]) + safe_sqrt(mean[5])),
    }

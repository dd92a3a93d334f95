"""The tuning cost's four per-run terms, defined once: per-sample contributions, their sums,
and the terms from the sums.

Two callers sum the same contributions (:func:`sample_contributions`) and turn the sums
into the terms with the same :func:`finish`:

* :func:`wmrjax.sim.rollout.rollout_terms` adds them inside the time loop as running
  (compensated) sums (:func:`start`, :func:`update`), so nothing per sample is kept:
  memory independent of the horizon, flat for forward mode, ``O(sqrt N)`` for
  checkpointed reverse mode;
* :func:`wmrjax.tune.cost.run_terms` adds them over a recorded
  :class:`~wmrjax.sim.trajectory.Trajectory` (:func:`recorded_terms`).

The two agree to rounding (tested in float64).

Notation (one run, ``k = 0 .. N-1`` the control samples, ``Δ`` the control period, s)::

    e_k = q_d(t_k) - q(t_k)                   position error of the CoM, m (2,)
    h_k = wrap(θ_model(t_k) - θ(t_k))          heading error against the model heading, rad
    T_k = (T_R, T_L)                           torque held from t_k on (0 once diverged), N m

    track   = sqrt(sum_k |e_k|^2 / N)                              m
    heading = sqrt(sum_k h_k^2 / N)                                rad
    chatter = mean over wheels of sum_{k>=1} |T_k - T_{k-1}| / (N Δ)   N m / s
    effort  = mean over wheels of sqrt(sum_k T_k^2 / N)            N m

``wrap`` is :func:`wmrjax.plant.angles.wrap_angle`, to ``(-π, π]``; the state is the one
at the start of sample ``k``, exactly what the trajectory records. The sums, in this
order (:data:`SUMS`): ``|e|^2, h^2, |dT_R|, |dT_L|, T_R^2, T_L^2``.

The running sums are compensated (Kahan): a float32 running sum of 40 000 positive terms
would otherwise carry up to ~1e-3 relative error, where a reduction over a recorded array
(pairwise inside XLA) stays near float32 rounding.
"""

from __future__ import annotations

from typing import Any

import jax.numpy as jnp

from wmrjax.pytree import pytree_dataclass

__all__ = ["SUMS", "RunTerms", "RunningSums", "finish", "recorded_terms", "safe_sqrt",
           "sample_contributions", "start", "update"]

Array = Any

#: Names of the per-sample contributions, in the order of the sums' last axis.
SUMS = ("position_error_sq", "heading_error_sq", "jump_R", "jump_L", "torque_R_sq",
        "torque_L_sq")


@pytree_dataclass
class RunningSums:
    """Compensated running sums carried by the loop (``total`` and ``compensation`` (6,)
    per run, in the order of :data:`SUMS`), the previous torque (2,) and whether there is
    one."""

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
        saturated: () the fraction of samples at which an actuator limit bound
            (:mod:`wmrjax.plant.actuators`; 0 with ideal actuators).
        estimate_error: () RMS ``|q̂ - q|`` (m) of the sensing chain's position estimate
            (:mod:`wmrjax.sensing`); ``None`` with ideal sensing.
    """

    terms: dict
    final_state: Array
    diverged: Array
    diverged_at: Array
    saturated: Array = None
    estimate_error: Array = None


def safe_sqrt(x: Array) -> Array:
    """``sqrt`` whose gradient at 0 is 0 (not inf or nan); ``nan`` passes through."""
    pos = x > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, x, 1.0)), jnp.where(jnp.isnan(x), x, 0.0))


def sample_contributions(position_error: Array, heading_error: Array, torque: Array,
                         previous_torque: Array, has_previous: Array) -> tuple[Array, ...]:
    """What sample ``k`` adds to each sum, in the order of :data:`SUMS`, each of shape
    ``(...)``.

    Args:
        position_error: (..., 2) ``e_k``, m.
        heading_error: (...) ``h_k``, rad, already wrapped
            (:func:`wmrjax.plant.angles.wrap_angle`).
        torque: (..., 2) ``T_k`` as recorded (0 once diverged), N m.
        previous_torque: (..., 2) ``T_{k-1}`` (any value where ``has_previous`` is False).
        has_previous: bool, broadcast against ``(..., 1)``: whether ``k >= 1`` (the first
            sample has no jump).
    """
    jump = jnp.where(has_previous, jnp.abs(torque - previous_torque), 0.0)
    return (position_error[..., 0] ** 2 + position_error[..., 1] ** 2, heading_error**2,
            jump[..., 0], jump[..., 1], torque[..., 0] ** 2, torque[..., 1] ** 2)


def start(dtype: Any) -> RunningSums:
    """All sums zero, no previous torque."""
    zeros = jnp.zeros(len(SUMS), dtype)
    return RunningSums(total=zeros, compensation=zeros, last_torque=jnp.zeros(2, dtype),
                       started=jnp.asarray(False))


def update(acc: RunningSums, position_error: Array, heading_error: Array,
           torque: Array) -> RunningSums:
    """Add sample ``k`` (the arguments of :func:`sample_contributions` for one sample: (2,),
    () and (2,))."""
    x = jnp.stack(sample_contributions(position_error, heading_error, torque,
                                       acc.last_torque, acc.started))
    # Kahan: y is x less the error of the sums so far; c the error of this addition.
    y = x - acc.compensation
    t = acc.total + y
    c = (t - acc.total) - y
    return RunningSums(total=t, compensation=c, last_torque=torque,
                       started=jnp.asarray(True))


def finish(totals: Array, n_samples: int, period: Array) -> dict[str, Array]:
    """The four terms from the sums ``totals`` (..., 6) (order :data:`SUMS`) over
    ``n_samples`` samples of ``period`` seconds (shape broadcast against ``(...)``)."""
    mean = totals / n_samples
    duration = n_samples * period
    return {
        "track": safe_sqrt(mean[..., 0]),
        "heading": safe_sqrt(mean[..., 1]),
        "chatter": 0.5 * (totals[..., 2] + totals[..., 3]) / duration,
        "effort": 0.5 * (safe_sqrt(mean[..., 4]) + safe_sqrt(mean[..., 5])),
    }


def recorded_terms(position_error: Array, heading_error: Array, torque: Array,
                   period: Array) -> dict[str, Array]:
    """The four terms from a record of ``N`` samples: :func:`sample_contributions` summed
    over time, then :func:`finish`.

    Args:
        position_error: (..., N, 2) m; heading_error: (..., N) rad, wrapped;
        torque: (..., N, 2) N m; period: the control period ``Δ``, s, shape (...) or ().
    """
    n = torque.shape[-2]
    previous = jnp.concatenate([jnp.zeros_like(torque[..., :1, :]), torque[..., :-1, :]],
                               axis=-2)
    has_previous = (jnp.arange(n) >= 1)[:, None]
    parts = sample_contributions(position_error, heading_error, torque, previous,
                                 has_previous)
    totals = jnp.stack([jnp.sum(p, axis=-1) for p in parts], axis=-1)
    return finish(totals, n, period)

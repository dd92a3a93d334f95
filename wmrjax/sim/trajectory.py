"""The result of a rollout: a pytree of time series on the control grid."""

from __future__ import annotations

from typing import Any

from wmrjax.pytree import pytree_dataclass

__all__ = ["Trajectory"]

Array = Any


@pytree_dataclass
class Trajectory:
    """A closed-loop run sampled at the control instants ``t_k = k * control_period``.

    ``N`` is the number of control samples; a batched rollout adds leading axes.

    Attributes:
        t: (N,) sample times, s, from 0.
        state: (N, 5) true state ``(X, Y, theta, Xdot, Ydot)`` at each sample.
        reference: :class:`~wmrjax.plant.reference.RefSample` with (N, ...) leaves.
        heading_model: (N,) the heading consistent with the model for this reference
            (rad, see :func:`wmrjax.plant.reference.model_heading`).
        torque: (N, 2) wheel torques ``(T_R, T_L)`` applied from each sample on, N m.
        signals: dict of the controller's internal signals, each (N, ...).
        final_state: (5,) state at ``t = N * control_period``.
        diverged: () bool, the run left the divergence bound (see
            :class:`~wmrjax.sim.rollout.DivergenceBound`) or became non-finite. From then on the
            state is frozen and the torque recorded as 0, so nothing non-finite leaks out.
        diverged_at: () time of the first divergent sample, s (``inf`` if it never diverged).
    """

    t: Array
    state: Array
    reference: Any
    heading_model: Array
    torque: Array
    signals: dict
    final_state: Array
    diverged: Array
    diverged_at: Array

    @property
    def n_samples(self) -> int:
        return int(self.t.shape[-1])

    @property
    def position_error(self) -> Array:
        """(N, 2) ``q_d - q``, m."""
        return self.reference.q - self.state[..., 0:2]

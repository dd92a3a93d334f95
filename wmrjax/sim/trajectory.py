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
        torque_cmd: (N, 2) the torques the controller commanded (N m); equal to ``torque``
            with ideal actuators, else ``torque`` is what the actuators applied
            (:mod:`wmrjax.plant.actuators`). ``None`` in a hand-made trajectory.
        saturated: (N,) bool, an actuator limit bound at the sample (``None`` likewise).
        estimate: (N, 5) the sensing chain's estimate of the state at each sample
            (:mod:`wmrjax.sensing`; before any measurement delay; 0 once diverged).
            ``None`` with ideal sensing (the controller then saw ``state`` plus the
            scenario's noise).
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
    torque_cmd: Array = None
    saturated: Array = None
    estimate: Array = None

    @property
    def n_samples(self) -> int:
        return int(self.t.shape[-1])

    @property
    def saturated_fraction(self) -> Array:
        """() the fraction of samples at which an actuator limit bound (0 if unrecorded)."""
        import jax.numpy as jnp

        if self.saturated is None:
            return jnp.zeros(self.t.shape[:-1])
        return jnp.mean(self.saturated.astype(jnp.result_type(float)), axis=-1)

    @property
    def position_error(self) -> Array:
        """(N, 2) ``q_d - q``, m."""
        return self.reference.q - self.state[..., 0:2]

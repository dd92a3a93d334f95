"""The figure of one closed-loop run: path, position error, heading errors, wheel torques.

Units: m, s, rad, N m. Heading errors are wrapped to ``(-π, π]`` by
:func:`wmrjax.analysis.metrics.wrap_angle`, the convention of the metrics.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from matplotlib.figure import Figure

from wmrjax.analysis.metrics import wrap_angle

__all__ = ["plot_trajectory"]


def plot_trajectory(traj: Any, title: str = "") -> Figure:
    """A 2x2 figure of the run ``traj`` (a :class:`~wmrjax.sim.trajectory.Trajectory`):
    the path of the centre of mass against the reference, ``q_d - q`` per axis, the
    heading errors ``psi_d - theta`` (the paper's) and ``theta_model - theta``, and the
    torques ``T_R, T_L``. Built without pyplot; save it with ``fig.savefig(path)``."""
    t = np.asarray(traj.t)
    fig = Figure(figsize=(10, 8))
    ax = fig.subplots(2, 2)
    ax[0, 0].plot(traj.reference.q[:, 0], traj.reference.q[:, 1], "k--", label="reference")
    ax[0, 0].plot(traj.state[:, 0], traj.state[:, 1], label="robot (CoM)")
    ax[0, 0].set(xlabel="X [m]", ylabel="Y [m]", title="path", aspect="equal")
    ax[0, 0].legend()
    err = np.asarray(traj.position_error)
    ax[0, 1].plot(t, err[:, 0], label="X_d - X")
    ax[0, 1].plot(t, err[:, 1], label="Y_d - Y")
    ax[0, 1].set(xlabel="t [s]", ylabel="error [m]", title="position error")
    ax[0, 1].legend()
    theta = traj.state[:, 2]
    ax[1, 0].plot(t, np.asarray(wrap_angle(traj.reference.heading - theta)),
                  label="psi_d - theta (paper)")
    ax[1, 0].plot(t, np.asarray(wrap_angle(traj.heading_model - theta)),
                  label="theta_model - theta")
    ax[1, 0].set(xlabel="t [s]", ylabel="[rad]", title="orientation error")
    ax[1, 0].legend()
    ax[1, 1].plot(t, traj.torque[:, 0], label="T_R")
    ax[1, 1].plot(t, traj.torque[:, 1], label="T_L", alpha=0.7)
    ax[1, 1].set(xlabel="t [s]", ylabel="[N m]", title="wheel torques")
    ax[1, 1].legend()
    fig.suptitle(title)
    fig.tight_layout()
    return fig

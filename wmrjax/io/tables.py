"""Tables of results as CSV files, written atomically (:mod:`wmrjax.io.atomic`).

:func:`trajectory_table` lays a :class:`~wmrjax.sim.trajectory.Trajectory` out as one row per
control sample from t = 0, columns (SI units)::

    t          s      sample time
    X, Y       m      centre of mass
    theta      rad    heading
    Xdot, Ydot m/s    velocity of the centre of mass
    T_R, T_L   N m    wheel torques the actuators apply at that sample (held from it
                      on with ideal actuators; wmrjax.plant.actuators)
    T_R_cmd, T_L_cmd N m  wheel torques the controller commanded (equal to T_R, T_L with
                      ideal actuators)
    saturated  1      1 where an actuator limit bound at that sample, else 0
    X_d, Y_d   m      reference position q_d(t)
    psi_d      rad    the reference's own heading (the paper's psi_d on its path)
    theta_model rad   the heading consistent with the model for this reference
                      (wmrjax.plant.reference.model_heading)

then, when a sensing chain was in the loop (``traj.estimate``, :mod:`wmrjax.sensing`),
``X_hat, Y_hat, theta_hat, Xdot_hat, Ydot_hat``, its estimate of the state (same units),
followed by the controller's signals (``traj.signals``) in their order; a per-axis signal of
shape ``(N, 2)`` becomes two columns ``<name>_X, <name>_Y``. Numbers are written with 17
significant digits, so a float64 value reads back exactly.
"""

from __future__ import annotations

import csv
import io
import os
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

from wmrjax.io.atomic import atomic_write_text

__all__ = ["ESTIMATE_COLUMNS", "TRAJECTORY_COLUMNS", "trajectory_table", "write_csv",
           "write_trajectory_csv"]

#: The first columns of :func:`trajectory_table` (the controller's signals follow).
TRAJECTORY_COLUMNS = ("t", "X", "Y", "theta", "Xdot", "Ydot", "T_R", "T_L", "T_R_cmd",
                      "T_L_cmd", "saturated", "X_d", "Y_d", "psi_d", "theta_model")
#: The estimate's columns, after :data:`TRAJECTORY_COLUMNS` when a sensing chain ran.
ESTIMATE_COLUMNS = ("X_hat", "Y_hat", "theta_hat", "Xdot_hat", "Ydot_hat")


def trajectory_table(traj: Any) -> tuple[list[str], np.ndarray]:
    """``(header, data)`` of one trajectory: the column names (module docstring) and a
    float array of shape ``(N, len(header))``, one row per control sample."""
    cmd = traj.torque if traj.torque_cmd is None else traj.torque_cmd
    saturated = np.zeros(np.shape(traj.t)) if traj.saturated is None else traj.saturated
    cols = {
        "t": traj.t, "X": traj.state[:, 0], "Y": traj.state[:, 1], "theta": traj.state[:, 2],
        "Xdot": traj.state[:, 3], "Ydot": traj.state[:, 4], "T_R": traj.torque[:, 0],
        "T_L": traj.torque[:, 1], "T_R_cmd": cmd[:, 0], "T_L_cmd": cmd[:, 1],
        "saturated": saturated,
        "X_d": traj.reference.q[:, 0], "Y_d": traj.reference.q[:, 1],
        "psi_d": traj.reference.heading, "theta_model": traj.heading_model,
    }
    if getattr(traj, "estimate", None) is not None:
        for i, name in enumerate(ESTIMATE_COLUMNS):
            cols[name] = traj.estimate[:, i]
    for name, sig in traj.signals.items():
        sig = np.asarray(sig)
        if sig.ndim == 2 and sig.shape[1] == 2:
            cols[f"{name}_X"], cols[f"{name}_Y"] = sig[:, 0], sig[:, 1]
        else:
            cols[name] = sig
    data = np.stack([np.asarray(v, dtype=float) for v in cols.values()], -1)
    return list(cols), data


def write_csv(path: str | os.PathLike[str], header: Sequence[str],
              rows: Iterable[Sequence[Any]]) -> None:
    """Write ``header`` and ``rows`` as a CSV file, atomically (a reader sees the old file or
    the whole new one). The cells are written as given (``str`` of each)."""
    buf = io.StringIO()
    writer = csv.writer(buf)
    writer.writerow(header)
    writer.writerows(rows)
    atomic_write_text(path, buf.getvalue())


def write_trajectory_csv(path: str | os.PathLike[str], traj: Any) -> None:
    """Write :func:`trajectory_table` of ``traj`` to ``path`` (17 significant digits)."""
    header, data = trajectory_table(traj)
    write_csv(path, header, ([f"{v:.17g}" for v in row] for row in data))

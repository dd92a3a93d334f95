"""Figures of a tuning run: the cost along the run, and one held-out run before and after.

Each function returns a :class:`matplotlib.figure.Figure` (no pyplot state); save it with
``fig.savefig(path)`` or let a notebook show it.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from matplotlib.figure import Figure

__all__ = ["before_after", "cost_history"]


def cost_history(history: Sequence[Mapping[str, Any]],
                 heldout_curve: Sequence[Mapping[str, Any]]) -> Figure:
    """Training cost per iteration (left) and held-out cost (exact controller) against
    rollouts used (right); ``heldout_curve`` as :attr:`wmrjax.tune.TuneResult.heldout_curve`
    (its first row, at 0 rollouts, is the initial gains)."""
    fig = Figure(figsize=(10, 4))
    ax = fig.subplots(1, 2)
    ax[0].plot([h["iteration"] for h in history], [h["loss"] for h in history])
    ax[0].set(xlabel="iteration", ylabel="training cost", title="training cost")
    ax[1].plot([h["rollouts"] for h in heldout_curve], [h["cost"] for h in heldout_curve],
               "o-")
    ax[1].set(xlabel="rollouts used", ylabel="held-out cost (exact controller)",
              title="held-out cost")
    fig.tight_layout()
    return fig


def before_after(runs: Mapping[str, Any]) -> Figure:
    """Path, position-error norm and right-wheel torque of one run per label (e.g.
    ``{"initial": traj, "tuned": traj}``, unbatched :class:`~wmrjax.sim.Trajectory`)."""
    fig = Figure(figsize=(15, 4))
    ax = fig.subplots(1, 3)
    first = next(iter(runs.values()))
    ref = np.asarray(first.reference.q)
    ax[0].plot(ref[:, 0], ref[:, 1], "k--", label="reference")
    for label, tr in runs.items():
        ax[0].plot(tr.state[:, 0], tr.state[:, 1], label=label)
        err = np.hypot(*np.asarray(tr.position_error).T)
        ax[1].semilogy(tr.t, np.maximum(err, 1e-9), label=label)
        ax[2].plot(tr.t, tr.torque[:, 0], label=f"{label} T_R", alpha=0.7)
    ax[0].set(xlabel="X [m]", ylabel="Y [m]", aspect="equal", title="path (held-out run 0)")
    ax[1].set(xlabel="t [s]", ylabel="|q_d - q| [m]", title="position error")
    ax[2].set(xlabel="t [s]", ylabel="T_R [N m]", title="right-wheel torque")
    for a in ax:
        a.legend()
    fig.tight_layout()
    return fig

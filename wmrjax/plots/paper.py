"""The paper's figures (Keighobadi & Mohamadi 2011, Figs. 5-14) from our runs, and the
error distributions of the ``paper`` ensemble. Each function returns
:class:`matplotlib.figure.Figure` objects made without pyplot (no global state), keyed by
the file name stem the reproduction writes them under (``fig.savefig(f"{stem}.png",
dpi=100)``).

Inputs are single-run :class:`~wmrjax.sim.trajectory.Trajectory` records (host arrays),
one per controller, keyed ``"fl"``, ``"smc"``, ``"fsmc"``:

* :func:`nominal_figures` -- Figs. 5-9, the ``nominal`` scenario: all three controllers
  in one panel each: ``fig05_paths`` (paths, and the distance to the reference ``|q_d -
  q|`` in m, log scale), ``fig06_x_error`` (``X_d - X``, m), ``fig07_y_error``
  (``Y_d - Y``, m), ``fig08_torque_right`` (``T_R``, N m) and
  ``fig09_orientation_error``: ``wrap(ψ_d - θ)`` (the paper's heading, which this model
  cannot reach: a perfect tracker settles at +0.080 rad, MODEL.md) and
  ``wrap(θ_model - θ)`` (the heading consistent with the model), rad;
* :func:`paper_figures` -- Figs. 10-14, the ``paper`` scenario, one representative run
  per controller: (a) FL, (b) SMC dotted and FSMC solid: ``fig10_paths``,
  ``fig11_x_error``, ``fig12_y_error``, ``fig13_orientation_error``,
  ``fig14_torque_right``;
* :func:`error_histogram` -- the ensemble's distributions (non-diverged runs) of the
  settled RMS position error, the RMS model-heading error and the RMS right-wheel torque.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from wmrjax.analysis.metrics import wrap_angle
from wmrjax.plots.montecarlo import log_histogram

__all__ = ["LABELS", "SERIES", "STYLE", "error_histogram", "nominal_figures",
           "paper_figures", "series"]

#: Legend label of each controller.
LABELS = {"fl": "FL", "smc": "SMC (sign)", "fsmc": "FSMC (exact)"}

#: Line style of each controller (the paper's: SMC dotted, FSMC solid).
STYLE: dict[str, dict[str, Any]] = {
    "fl": dict(color="tab:blue", ls="-"),
    "smc": dict(color="tab:orange", ls=":"),
    "fsmc": dict(color="tab:green", ls="-"),
}

_YLABEL = {"x_error": "X_d - X [m]", "y_error": "Y_d - Y [m]",
           "torque_right": "T_R [N m]", "heading_paper": "ψ_d - θ [rad]",
           "heading_model": "θ_model - θ [rad]"}

#: The series :func:`series` knows.
SERIES = tuple(_YLABEL)


def series(tr: Any, what: str) -> np.ndarray:
    """One plotted signal of a single run: ``"x_error"`` (X_d - X, m), ``"y_error"``
    (Y_d - Y, m), ``"torque_right"`` (T_R, N m), ``"heading_paper"`` (wrap(ψ_d - θ),
    rad) or ``"heading_model"`` (wrap(θ_model - θ), rad)."""
    if what == "x_error":
        return tr.reference.q[:, 0] - tr.state[:, 0]
    if what == "y_error":
        return tr.reference.q[:, 1] - tr.state[:, 1]
    if what == "torque_right":
        return tr.torque[:, 0]
    if what == "heading_paper":
        return np.asarray(wrap_angle(tr.reference.heading - tr.state[:, 2]))
    if what == "heading_model":
        return np.asarray(wrap_angle(tr.heading_model - tr.state[:, 2]))
    raise ValueError(f"what={what!r} is not allowed; allowed: {', '.join(SERIES)}")


def nominal_figures(trajs: Mapping[str, Any]) -> dict[str, Figure]:
    """Figs. 5-9 (nominal scenario): all three controllers in one panel each."""
    figs: dict[str, Figure] = {}
    ref = next(iter(trajs.values())).reference.q
    fig = Figure(figsize=(12, 5.4))
    ax = fig.subplots(1, 2)
    ax[0].plot(ref[:, 0], ref[:, 1], "k--", lw=1.2, label="reference (eq. 34)")
    for c, tr in trajs.items():
        ax[0].plot(tr.state[:, 0], tr.state[:, 1], lw=1.0, label=LABELS[c], **STYLE[c])
        err = np.hypot(*(tr.reference.q - tr.state[:, :2]).T)
        ax[1].semilogy(tr.t, np.maximum(err, 1e-12), lw=0.8, label=LABELS[c], **STYLE[c])
    ax[0].set(xlabel="X [m]", ylabel="Y [m]", aspect="equal", title="tracked paths")
    ax[0].legend(fontsize=8)
    ax[1].set(xlabel="t [s]", ylabel="|q_d - q| [m]",
              title="distance to the reference (the paths overlap at this scale)")
    ax[1].legend(fontsize=8)
    fig.suptitle("Fig. 5 analogue: nominal scenario")
    fig.tight_layout()
    figs["fig05_paths"] = fig

    for num, what, title in ((6, "x_error", "tracking error of X (X_d - X)"),
                             (7, "y_error", "tracking error of Y (Y_d - Y)"),
                             (8, "torque_right", "input torque to the right wheel")):
        fig = Figure(figsize=(9, 4.4))
        ax1 = fig.subplots()
        for c, tr in trajs.items():
            ax1.plot(tr.t, series(tr, what), lw=0.7, label=LABELS[c], **STYLE[c])
        ax1.set(xlabel="t [s]", ylabel=_YLABEL[what],
                title=f"Fig. {num} analogue, nominal: {title}")
        ax1.legend(fontsize=8)
        ax1.grid(alpha=0.3)
        fig.tight_layout()
        figs[f"fig{num:02d}_{what}"] = fig

    fig = Figure(figsize=(9, 7))
    ax = fig.subplots(2, 1, sharex=True)
    for c, tr in trajs.items():
        ax[0].plot(tr.t, series(tr, "heading_paper"), lw=0.8, label=LABELS[c], **STYLE[c])
        ax[1].plot(tr.t, series(tr, "heading_model"), lw=0.8, label=LABELS[c], **STYLE[c])
    ax[0].axhline(0.07996, color="grey", lw=0.6, ls="--",
                  label="+0.080 rad: where a perfect tracker settles")
    ax[0].set(ylabel=_YLABEL["heading_paper"],
              title="Fig. 9 analogue, nominal: orientation error against the paper's ψ_d")
    ax[1].set(xlabel="t [s]", ylabel=_YLABEL["heading_model"],
              title="... and against the heading consistent with the model")
    for a in ax:
        a.legend(fontsize=8)
        a.grid(alpha=0.3)
    fig.tight_layout()
    figs["fig09_orientation_error"] = fig
    return figs


def paper_figures(trajs: Mapping[str, Any], indices: Mapping[str, int]) -> dict[str, Figure]:
    """Figs. 10-14 (``paper`` scenario): (a) FL, (b) SMC dotted and FSMC solid, for the
    runs ``indices`` (run index per controller, named in the titles)."""
    figs: dict[str, Figure] = {}
    run_txt = ", ".join(f"{LABELS[c]} run {indices[c]}" for c in trajs)
    groups = (("fl",), ("smc", "fsmc"))

    fig = Figure(figsize=(12, 5.6))
    ax = fig.subplots(1, 2)
    for a, grp in zip(ax, groups):
        tr0 = trajs[grp[0]]
        a.plot(tr0.reference.q[:, 0], tr0.reference.q[:, 1], "k--", lw=1.0,
               label="reference")
        for c in grp:
            tr = trajs[c]
            a.plot(tr.state[:, 0], tr.state[:, 1], lw=1.0, label=LABELS[c], **STYLE[c])
        a.set(xlabel="X [m]", ylabel="Y [m]", aspect="equal")
        a.legend(fontsize=8)
    ax[0].set_title("(a) FL")
    ax[1].set_title("(b) SMC dotted, FSMC solid")
    fig.suptitle(f"Fig. 10 analogue, 'paper' scenario (median runs: {run_txt})", fontsize=10)
    fig.tight_layout()
    figs["fig10_paths"] = fig

    panels = ((11, ("x_error",), "tracking error of X (X_d - X)"),
              (12, ("y_error",), "tracking error of Y (Y_d - Y)"),
              (13, ("heading_paper", "heading_model"), "orientation error"),
              (14, ("torque_right",), "input torque to the right wheel"))
    for num, whats, title in panels:
        fig = Figure(figsize=(12, 3.9 * len(whats)))
        ax2 = fig.subplots(len(whats), 2, squeeze=False, sharex=True)
        for r, what in enumerate(whats):
            for col, grp in enumerate(groups):
                a = ax2[r, col]
                for c in grp:
                    tr = trajs[c]
                    a.plot(tr.t, series(tr, what), lw=0.7, label=LABELS[c], **STYLE[c])
                a.set(ylabel=_YLABEL[what])
                a.grid(alpha=0.3)
                a.legend(fontsize=8)
                if r == 0:
                    a.set_title("(a) FL" if col == 0 else "(b) SMC dotted, FSMC solid")
        for a in ax2[-1]:
            a.set_xlabel("t [s]")
        fig.suptitle(f"Fig. {num} analogue, 'paper' scenario: {title} ({run_txt})",
                     fontsize=10)
        fig.tight_layout()
        figs[f"fig{num}_{whats[0] if len(whats) == 1 else 'orientation_error'}"] = fig
    return figs


def error_histogram(results: Mapping[str, Any]) -> Figure:
    """The ``paper`` ensemble's error, heading and torque distributions (``error_hist``):
    ``results`` maps each controller to its result (anything with ``.metrics`` and
    ``.n_runs``)."""
    fig = Figure(figsize=(15, 4.2))
    ax = fig.subplots(1, 3)
    for a, (key, label) in zip(ax, (("rms_pos_settled", "RMS |q_d - q|, t >= 5 s [m]"),
                                    ("rms_heading_model", "RMS θ_model - θ [rad]"),
                                    ("rms_torque_R", "RMS T_R [N m]"))):
        vals, edges = log_histogram(results, key, 40)
        for c, v in vals.items():
            nd = int(np.sum(results[c].metrics["diverged"]))
            a.hist(v, bins=edges, histtype="step", lw=1.5, color=STYLE[c]["color"],
                   label=f"{LABELS[c]} ({v.size} runs, {nd} diverged)")
        a.set(xscale="log", xlabel=label, ylabel="runs")
        a.legend(fontsize=8)
    n = next(iter(results.values())).n_runs
    fig.suptitle(f"'paper' scenario, {n} runs per controller (same keys for all)")
    fig.tight_layout()
    return fig

"""The tracking–chattering front as a figure: :func:`pareto_figure`.

Two panels, held-out means of the exact controllers (:mod:`wmrjax.tune.pareto`): the RMS
position error (mm) against the chattering index (torque total variation per second,
N m/s, left) and against the RMS torque (N m, right). The tuned gains of each weight are
connected points in the order of the weight, each labelled with it; FL, SMC and FSMC at
their initial gains are marked. An axis is logarithmic where its values are > 0 and span
more than a decade.
Returns a :class:`matplotlib.figure.Figure` (no pyplot state).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from matplotlib.figure import Figure

__all__ = ["pareto_figure"]

_MARKERS = {"fl": ("s", "tab:blue", "FL"), "smc": ("^", "tab:red", "SMC"),
            "fsmc": ("D", "tab:green", "FSMC")}
_X = (("chatter", "chattering index (N m/s)"), ("effort", "RMS torque (N m)"))


def _log_if_wide(ax: Any, xs: np.ndarray, ys: np.ndarray) -> None:
    for values, axis in ((xs, "x"), (ys, "y")):
        finite = values[np.isfinite(values)]
        if finite.size and np.all(finite > 0) and finite.max() > 10 * finite.min():
            getattr(ax, f"set_{axis}scale")("log")


def pareto_figure(result: Any) -> Figure:
    """The figure of a :class:`wmrjax.tune.pareto.ParetoResult` (module docstring): any
    object with ``weight``, ``rows`` (``value``, ``<term>_after``) and ``reference``
    (``ctrl`` and the terms) will do; ``config`` (if present) names the controller."""
    rows = sorted(result.rows, key=lambda r: float(r["value"]))
    weight = result.weight
    config = getattr(result, "config", None)
    fig = Figure(figsize=(11, 4.5))
    axes = fig.subplots(1, 2)
    track = 1e3 * np.array([float(r["track_after"]) for r in rows])
    ref_track = 1e3 * np.array([float(p["track"]) for p in result.reference])
    for ax, (term, label) in zip(axes, _X):
        xs = np.array([float(r[f"{term}_after"]) for r in rows])
        ctrl = "" if config is None else f"{config.ctrl.upper()} "
        ax.plot(xs, track, "o-", color="k", ms=6, label=f"{ctrl}tuned, per w_{weight}")
        for r, x, y in zip(rows, xs, track):
            ax.annotate(f"w_{weight}={float(r['value']):g}", (x, y), textcoords="offset points",
                        xytext=(6, 4), fontsize=8)
        ref_x = np.array([float(p[term]) for p in result.reference])
        for p, x, y in zip(result.reference, ref_x, ref_track):
            marker, colour, name = _MARKERS.get(p["ctrl"], ("x", "0.4", str(p["ctrl"])))
            ax.plot([x], [y], marker, color=colour, ms=9, mec="k", ls="none",
                    label=f"{name} at initial gains")
        _log_if_wide(ax, np.concatenate([xs, ref_x]), np.concatenate([track, ref_track]))
        ax.set(xlabel=f"held-out {label}", ylabel="held-out RMS position error (mm)",
               title=f"tracking vs {label.split(' (')[0]}")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    if config is not None:
        fig.suptitle(f"{config.ctrl.upper()} front over w_{weight} ({config.heldout} held-out "
                     f"runs, {config.horizon:g} s, exact controllers)", fontsize=10)
    fig.tight_layout()
    return fig

"""Figures of results, as library functions: each takes results (trajectories, ensemble
results, tuning histories) and returns a :class:`matplotlib.figure.Figure` (no pyplot
state, so they work the same in a notebook and in a program, which saves them).

* :mod:`~wmrjax.plots.trajectory`: one run (path, errors, torques);
* :mod:`~wmrjax.plots.montecarlo`: ensembles (envelopes, error histograms, spectra);
* :mod:`~wmrjax.plots.paper`: the paper's Figs. 5-14 from a reproduction;
* :mod:`~wmrjax.plots.tune`: a tuning run (cost history, before/after);
* :mod:`~wmrjax.plots.pareto`: a tracking-chattering front (one tuning run per weight).
"""

from wmrjax.plots import montecarlo, paper, pareto, trajectory, tune
from wmrjax.plots.pareto import pareto_figure
from wmrjax.plots.trajectory import plot_trajectory

__all__ = ["montecarlo", "paper", "pareto", "pareto_figure", "plot_trajectory", "trajectory",
           "tune"]

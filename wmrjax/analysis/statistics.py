"""Statistics of per-run metrics over an ensemble, with diverged runs counted apart.

Input: ``metrics`` maps each key of :func:`wmrjax.analysis.metrics.summarise` to a (n,)
array, one entry per run (what :func:`wmrjax.montecarlo.evaluate` returns). A run whose
``diverged`` flag is set was frozen by the rollout from its first divergent sample on: its
metrics are finite but describe a frozen robot, not the controller, so it is counted
(``n_diverged``, its index in ``diverged_runs``) and left out of every statistic, never
averaged in.

Statistics (:data:`STAT_NAMES`): mean, standard deviation with ``ddof = 1`` (0 for a
single value), median, 95th percentile (linear interpolation between order statistics,
NumPy's default) and worst (the maximum: every metric is "smaller is better"). Non-finite
results and the statistics of an empty set are ``None``, so the output is valid JSON.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

__all__ = ["NOT_STATISTICS", "STAT_NAMES", "describe", "stats_over_runs"]

#: Order of the statistics of :func:`describe`.
STAT_NAMES = ("mean", "std", "median", "p95", "worst")

#: Metrics that are flags or event times, not quantities to take statistics of.
NOT_STATISTICS = ("diverged", "diverged_at")


def _finite_or_none(x: Any) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None


def describe(values: Any) -> dict[str, float | None]:
    """mean, std (ddof = 1; 0 for one value), median, 95th percentile (linear
    interpolation) and worst (maximum) of ``values``; ``None`` for each when empty, and
    non-finite results become ``None`` (JSON has no NaN)."""
    v = np.asarray(values, dtype=np.float64).ravel()
    if v.size == 0:
        return dict.fromkeys(STAT_NAMES)
    return {
        "mean": _finite_or_none(np.mean(v)),
        "std": _finite_or_none(np.std(v, ddof=1) if v.size > 1 else 0.0),
        "median": _finite_or_none(np.median(v)),
        "p95": _finite_or_none(np.percentile(v, 95)),
        "worst": _finite_or_none(np.max(v)),
    }


def stats_over_runs(metrics: Mapping[str, Any]) -> dict[str, Any]:
    """Statistics of every metric over the non-diverged runs, and the divergence count.

    Returns ``{"n_runs", "n_diverged", "n_used", "diverged_runs" (indices),
    "first_divergence_s" (the earliest ``diverged_at``, ``None`` if no run diverged),
    "stats": {metric: describe(...)}}``; the flags of :data:`NOT_STATISTICS` get no
    statistics.
    """
    diverged = np.asarray(metrics["diverged"], dtype=bool).ravel()
    n = int(diverged.size)
    ok = ~diverged
    out: dict[str, Any] = {
        "n_runs": n,
        "n_diverged": int(diverged.sum()),
        "n_used": int(ok.sum()),
        "diverged_runs": [int(i) for i in np.flatnonzero(diverged)],
        "first_divergence_s": (_finite_or_none(np.min(np.asarray(metrics["diverged_at"])))
                               if diverged.any() else None),
        "stats": {},
    }
    for key, values in metrics.items():
        if key in NOT_STATISTICS:
            continue
        out["stats"][key] = describe(np.asarray(values).ravel()[ok])
    return out

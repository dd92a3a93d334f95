"""Reports of Monte-Carlo results: the summary record, the per-run CSV and the printed table.

* :func:`build_summary` -- the deterministic part of a ``summary.json`` (format
  ``wmrjax-montecarlo/1``): the configuration, the metric descriptions and, per
  controller, its options, gains, where the gains came from, and
  :func:`wmrjax.analysis.statistics.stats_over_runs` of its runs (statistics over the
  non-diverged runs only). A pure function of its inputs: the same options and seed give
  the same bytes.
* :func:`runs_csv` -- ``controller,run,<every metric>``, one row per (controller, run).
* :func:`format_table` -- the table a program prints per controller (rows
  :data:`TABLE_METRICS`, columns :data:`~wmrjax.analysis.statistics.STAT_NAMES`).
* :func:`machine_info`, :func:`controller_options` -- plain-value descriptions for reports.

Units are those of :data:`wmrjax.analysis.metrics.METRIC_DOCS`; times in seconds.
"""

from __future__ import annotations

import dataclasses
import os
import platform
from collections.abc import Mapping
from typing import Any

import numpy as np

from wmrjax.analysis.metrics import ESTIMATE_METRIC_DOCS, METRIC_DOCS
from wmrjax.analysis.statistics import STAT_NAMES, stats_over_runs
from wmrjax.io.gains import gains_to_dict

__all__ = ["TABLE_METRICS", "build_summary", "controller_options", "format_table",
           "machine_info", "runs_csv"]

#: Rows of the printed table: (metric key of ``summarise``, label, unit).
TABLE_METRICS: tuple[tuple[str, str, str], ...] = (
    ("rms_pos", "RMS position error", "m"),
    ("max_pos", "max position error", "m"),
    ("rms_pos_settled", "RMS pos. error t>=settle", "m"),
    ("max_pos_settled", "max pos. error t>=settle", "m"),
    ("rms_heading_model", "RMS heading err (model)", "rad"),
    ("rms_heading_paper", "RMS heading err (paper)", "rad"),
    ("rms_torque_R", "RMS torque right", "N m"),
    ("rms_torque_L", "RMS torque left", "N m"),
    ("peak_torque_R", "peak |torque| right", "N m"),
    ("peak_torque_L", "peak |torque| left", "N m"),
    ("chattering_index", "chattering index", "N m/s"),
    # with a sensing chain in the loop (wmrjax.sensing): the estimate's own errors
    ("rms_estimate_pos", "RMS estimate error pos.", "m"),
    ("rms_estimate_heading", "RMS estimate err heading", "rad"),
    ("rms_estimate_speed", "RMS estimate err speed", "m/s"),
)


def controller_options(controller: Any) -> dict[str, Any]:
    """The static options of a controller that are plain values (for reports); its
    actuator ``limits`` are the robot's, reported with the robot."""
    out = {}
    for f in dataclasses.fields(controller):
        if f.name == "limits":
            continue
        v = getattr(controller, f.name)
        if isinstance(v, (str, bool, int, float)) or v is None:
            out[f.name] = v
    return out


def build_summary(config: Mapping[str, Any], results: Mapping[str, Any],
                  entries: Mapping[str, tuple[Any, Any, str]]) -> dict[str, Any]:
    """The deterministic part of ``summary.json`` (no timings): a pure function of the
    configuration and the per-run metrics.

    Args:
        config: the run's configuration (recorded as given).
        results: ``{name: EnsembleResult}`` (anything with ``.metrics``).
        entries: ``{name: (controller, gains, source)}``; ``source`` says where the gains
            came from (e.g. ``"default"``, ``"gains file"``).
    """
    ctrls = {}
    for name, res in results.items():
        controller, gains, source = entries[name]
        ctrls[name] = {
            "options": controller_options(controller),
            "gains": gains_to_dict(gains),
            "gains_source": source,
            **stats_over_runs(res.metrics),
        }
    return {
        "format": "wmrjax-montecarlo/1",
        "config": dict(config),
        "statistics": "over the non-diverged runs only; std with ddof=1; p95 = 95th "
                      "percentile (linear interpolation); worst = maximum",
        "metric_docs": {**METRIC_DOCS, **{
            k: v for k, v in ESTIMATE_METRIC_DOCS.items()
            if any(k in res.metrics for res in results.values())}},
        "controllers": ctrls,
    }


def _fmt(x: float | None) -> str:
    return "-" if x is None else f"{x:.4g}"


def format_table(name: str, summary_entry: Mapping[str, Any], throughput: Mapping[str, Any]
                 | None = None, label: str | None = None) -> str:
    """The printed table of one controller: ``summary_entry`` is its entry of
    :func:`build_summary` (or :func:`~wmrjax.analysis.statistics.stats_over_runs`),
    ``throughput`` its :meth:`~wmrjax.montecarlo.result.EnsembleResult.throughput`."""
    n, nd = summary_entry["n_runs"], summary_entry["n_diverged"]
    head = label or name
    lines = [f"{head}: {n} runs, {nd} diverged"
             + (f" (first at t = {summary_entry['first_divergence_s']:.3f} s)" if nd else "")
             + f"; statistics over the {n - nd} non-diverged runs"]
    lines.append(f"  {'metric':<26}{'unit':>6}" + "".join(f"{s:>11}" for s in STAT_NAMES))
    for key, text, unit in TABLE_METRICS:
        st = summary_entry["stats"].get(key)
        if st is None:
            continue
        lines.append(f"  {text:<26}{unit:>6}" + "".join(f"{_fmt(st[s]):>11}"
                                                         for s in STAT_NAMES))
    if throughput:
        mem = throughput.get("chunk_memory_bytes")
        lines.append(
            f"  throughput: {throughput['steps']:,} rollout-steps in {throughput['run_s']:.2f} s"
            f" = {throughput['steps_per_s']:.3g} steps/s (compile {throughput['compile_s']:.1f}"
            f" s, wall {throughput['wall_s']:.1f} s; chunk {throughput['chunk']}"
            + (f" over {throughput['devices']} devices" if throughput.get("devices", 1) > 1
               else "")
            + (f", {mem / 1e9:.2f} GB per chunk" + (" per device" if throughput.get(
                "devices", 1) > 1 else "") if mem else "") + ")")
    return "\n".join(lines)


def runs_csv(results: Mapping[str, Any]) -> str:
    """``controller,run,<metrics...>`` with one row per run; numbers in the shortest
    repr that round-trips in their dtype; ``diverged`` as 0/1."""
    keys: list[str] = []
    for res in results.values():
        for k in res.metrics:
            if k not in keys:
                keys.append(k)
    rows = ["controller,run," + ",".join(keys)]
    for name, res in results.items():
        cols = []
        for k in keys:
            v = np.asarray(res.metrics[k])
            if v.dtype == bool:
                cols.append([str(int(x)) for x in v])
            else:
                cols.append([str(x) for x in v])  # numpy scalars: shortest round-trip repr
        for i in range(res.n_runs):
            rows.append(f"{name},{i}," + ",".join(col[i] for col in cols))
    return "\n".join(rows) + "\n"


def machine_info() -> dict[str, Any]:
    """Python and JAX versions, backend, CPU count, platform and default float dtype."""
    import jax
    import jax.numpy as jnp

    return {"python": platform.python_version(), "jax": jax.__version__,
            "backend": jax.default_backend(), "cpu_count": os.cpu_count(),
            "platform": platform.platform(), "dtype": str(jnp.result_type(float))}

"""Monte-Carlo: ensembles of noisy rollouts (one scenario realisation per key, ``vmap``),
their chunked evaluation split over devices, and reports of the results.

* :func:`evaluate` (:mod:`~wmrjax.montecarlo.evaluation`) -- one controller over ``n``
  realisations of a scenario, every argument checked: an :class:`EnsembleResult`
  (:mod:`~wmrjax.montecarlo.result`);
* :func:`ensemble_metrics`, :func:`make_chunk_fn`, :func:`simulate_subset`,
  :func:`make_keys` (:mod:`~wmrjax.montecarlo.chunks`) -- the engine underneath, on
  explicit keys;
* :func:`run_one`, :func:`ensemble_rollout`, :func:`ensemble_terms`
  (:mod:`~wmrjax.montecarlo.ensemble`) -- the runs themselves;
* :func:`build_summary`, :func:`runs_csv`, :func:`format_table`
  (:mod:`~wmrjax.montecarlo.report`) -- the summary record, the per-run CSV, the table.
"""

from wmrjax.montecarlo.chunks import (
    DEFAULT_CHUNK,
    ChunkFunction,
    chunk_for,
    ensemble_metrics,
    make_chunk_fn,
    make_keys,
    progress_bar,
    simulate_subset,
)
from wmrjax.montecarlo.ensemble import (
    ensemble_rollout,
    ensemble_terms,
    initial_state,
    run_one,
    run_one_terms,
)
from wmrjax.montecarlo.evaluation import evaluate
from wmrjax.montecarlo.report import (
    TABLE_METRICS,
    build_summary,
    controller_options,
    format_table,
    machine_info,
    runs_csv,
)
from wmrjax.montecarlo.result import EnsembleResult

__all__ = [
    "DEFAULT_CHUNK",
    "TABLE_METRICS",
    "ChunkFunction",
    "EnsembleResult",
    "build_summary",
    "chunk_for",
    "controller_options",
    "ensemble_metrics",
    "ensemble_rollout",
    "ensemble_terms",
    "evaluate",
    "format_table",
    "initial_state",
    "machine_info",
    "make_chunk_fn",
    "make_keys",
    "progress_bar",
    "run_one",
    "run_one_terms",
    "runs_csv",
    "simulate_subset",
]

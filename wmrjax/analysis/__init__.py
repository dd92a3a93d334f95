"""Analysis of runs: per-run metrics (:mod:`~wmrjax.analysis.metrics`), statistics over an
ensemble (:mod:`~wmrjax.analysis.statistics`), the paper's claims checked
(:mod:`~wmrjax.analysis.claims`) and its simulations reproduced
(:mod:`~wmrjax.analysis.reproduction`)."""

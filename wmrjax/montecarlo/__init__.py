"""Monte-Carlo: ensembles of noisy rollouts (one scenario realisation per key, ``vmap``) and
their chunked evaluation split over devices."""

from wmrjax.montecarlo.ensemble import (
    ensemble_rollout,
    ensemble_terms,
    initial_state,
    run_one,
    run_one_terms,
)

__all__ = ["ensemble_rollout", "ensemble_terms", "initial_state", "run_one", "run_one_terms"]

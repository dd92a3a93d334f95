"""Gain tuning: the cost (:mod:`~wmrjax.tune.cost`), the unconstrained gain space
(:mod:`~wmrjax.tune.gain_space`) and checkpoints (:mod:`~wmrjax.tune.checkpoint`)."""

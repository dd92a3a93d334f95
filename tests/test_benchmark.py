"""The closed loops that ``python -m tuning.benchmark`` times (tuning/benchmark.py): its
recorded rows and its "terms in the loop" rows simulate the same runs, on one device and
split over the devices."""

import jax
import numpy as np
import pytest

from tuning.benchmark import _rollout_fn

CASES = [("smc", {"switch": "sign"}), ("fsmc", {"engine": "exact"})]


@pytest.mark.parametrize("ctrl, opts", CASES)
def test_recorded_and_in_loop_rows_time_the_same_runs(ctrl, opts):
    controller, recorded = _rollout_fn(ctrl, 4, 0.5, **opts)
    _, in_loop = _rollout_fn(ctrl, 4, 0.5, record=False, **opts)
    g = controller.default_gains()
    mean_sq_error, _ = recorded(g)
    track, effort = in_loop(g)
    assert np.asarray(track).shape == (4,) and np.all(np.isfinite(np.asarray(effort)))
    # track = sqrt(mean |e|^2) over the same samples as the recorded mean
    np.testing.assert_allclose(np.asarray(track) ** 2, np.asarray(mean_sq_error), rtol=1e-9)
    # the four runs start at different offsets, so a mix-up of runs would show
    assert len(set(np.round(np.asarray(track), 12))) == 4


@pytest.mark.parametrize("record", [True, False])
def test_rows_over_every_device_equal_the_one_device_rows(record):
    n = 2 * jax.device_count()
    controller, one = _rollout_fn("fsmc", n, 0.3, record=record, engine="exact")
    _, split = _rollout_fn("fsmc", n, 0.3, sharded=True, record=record, engine="exact")
    g = controller.default_gains()
    for a, b in zip(one(g), split(g)):
        np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-12)

"""``wmrjax.montecarlo.evaluate``: the library call of a Monte-Carlo evaluation. It writes
nothing, its per-run metrics and kept trajectories are those of a plain loop of
``run_one`` + ``summarise`` over the same keys, bad arguments are refused (naming the
argument) before anything is compiled, and diverged runs are counted, listed and left out
of the statistics."""

from __future__ import annotations

import io
import json
import math
import os
import sys

import jax
import numpy as np
import pytest

import wmrjax as W
from wmrjax import montecarlo as M
from wmrjax.analysis.metrics import METRIC_DOCS, summarise
from wmrjax.analysis.statistics import STAT_NAMES, describe
from wmrjax.controllers import FLGains
from wmrjax.montecarlo import evaluation
from wmrjax.montecarlo.ensemble import run_one
from wmrjax.uncertainty.scenarios import get_scenario

N, HORIZON, SETTLE, SEED, KEEP = 8, 2.0, 1.0, 5, 3
PARAMS = W.RobotParams()
REF = W.get_reference("paper", PARAMS)
PAPER = get_scenario("paper")


@pytest.fixture(scope="module")
def fsmc():
    controller = W.get_controller("fsmc")
    return controller, controller.default_gains()


@pytest.fixture(scope="module")
def result(tmp_path_factory):
    cwd = os.getcwd()
    where = tmp_path_factory.mktemp("cwd")
    os.chdir(where)
    try:
        res = M.evaluate("fsmc", n=N, seed=SEED, horizon=HORIZON, settle_time=SETTLE,
                         keep=KEEP)
    finally:
        os.chdir(cwd)
    return res, where


def test_evaluate_writes_nothing(result):
    res, where = result
    assert list(where.iterdir()) == []
    assert isinstance(res, M.EnsembleResult)


def test_metrics_equal_a_loop_of_run_one_over_the_same_keys(result, fsmc):
    res, _ = result
    controller, gains = fsmc
    assert jax.config.jax_enable_x64  # float64: tight tolerances below
    assert (res.n_runs, res.n_samples, res.steps) == (N, 2000, N * 2000)
    assert list(res.metrics) == list(METRIC_DOCS)
    assert all(isinstance(v, np.ndarray) and v.shape == (N,) for v in res.metrics.values())
    keys = jax.random.split(jax.random.PRNGKey(SEED), N)
    for i, key in enumerate(keys):
        traj = run_one(controller, gains, PAPER, key, PARAMS, REF, t_final=HORIZON, dt=1e-3)
        for k, v in summarise(traj, SETTLE).items():
            np.testing.assert_allclose(res.metrics[k][i], np.asarray(v), rtol=1e-10,
                                       atol=1e-14, err_msg=f"run {i}, {k}")
    assert np.unique(res.metrics["rms_pos"]).size == N  # one realisation per key
    assert res.diverged.dtype == bool and not res.diverged.any()


def test_kept_trajectories_equal_run_one(result, fsmc):
    res, _ = result
    controller, gains = fsmc
    tr = res.trajectories
    assert tr is not None and tr.state.shape[0] == KEEP
    assert isinstance(tr.state, np.ndarray) and isinstance(tr.torque, np.ndarray)
    keys = jax.random.split(jax.random.PRNGKey(SEED), N)
    for i in range(KEEP):
        one = run_one(controller, gains, PAPER, keys[i], PARAMS, REF, t_final=HORIZON,
                      dt=1e-3)
        for name in ("t", "state", "torque"):
            np.testing.assert_allclose(getattr(tr, name)[i], np.asarray(getattr(one, name)),
                                       rtol=1e-10, atol=1e-12, err_msg=f"run {i}, {name}")
        np.testing.assert_allclose(tr.reference.q[i], np.asarray(one.reference.q),
                                   rtol=1e-12, atol=1e-14)


def test_arguments_as_objects_or_names_give_the_same_runs(result, fsmc):
    res, _ = result
    controller, gains = fsmc
    again = M.evaluate(controller, gains, PAPER, n=N, seed=SEED, robot=PARAMS,
                       reference=REF, horizon=HORIZON, settle_time=SETTLE, chunk=N)
    assert again.trajectories is None
    for k, v in res.metrics.items():
        np.testing.assert_array_equal(again.metrics[k], v, err_msg=k)


class _FakeTTY(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_progress_shows_a_bar_on_a_terminal(fsmc, monkeypatch):
    monkeypatch.delenv("WMRJAX_NO_PROGRESS", raising=False)
    tty = _FakeTTY()
    monkeypatch.setattr(sys, "stderr", tty)
    controller, gains = fsmc
    M.evaluate(controller, gains, n=N, seed=SEED, horizon=HORIZON, settle_time=SETTLE,
               progress=True)
    assert "fsmc" in tty.getvalue() and f"{N}/{N}" in tty.getvalue()


def _bad_arguments() -> list[tuple[dict, str]]:
    return [
        ({"controller": "pid"}, "controller='pid'"),
        ({"controller": 3}, "controller=3"),
        ({"gains": FLGains()}, "gains="),
        ({"scenario": "windy"}, "scenario"),
        ({"n": 0}, "n=0"),
        ({"n": 2.5}, "n=2.5"),
        ({"n": True}, "n=True"),
        ({"seed": -1}, "seed=-1"),
        ({"robot": "big"}, "robot='big'"),
        ({"reference": "square"}, "reference='square'"),
        ({"horizon": 0.0}, "horizon=0.0"),
        ({"horizon": float("nan")}, "horizon=nan"),
        ({"dt": -1e-3}, "dt=-0.001"),
        ({"horizon": 1.0005}, "horizon/dt/control_period"),
        ({"control_period": 1.5e-3}, "control_period"),
        ({"settle_time": 2.0}, "settle_time=2.0"),
        ({"settle_time": -0.5}, "settle_time=-0.5"),
        ({"control_period": 0.25, "horizon": 1.0, "settle_time": 0.5}, "Nyquist"),
        ({"chunk": 0}, "chunk=0"),
        ({"devices": 0}, "devices=0"),
        ({"devices": 1, "mesh": object()}, "devices and mesh"),
        ({"keep": N + 1}, f"keep={N + 1}"),
        ({"keep": -1}, "keep=-1"),
        ({"bound": 1.0}, "bound=1.0"),
        ({"progress": 3}, "progress=3"),
    ]


@pytest.mark.parametrize("kwargs, fragment", _bad_arguments(),
                         ids=[f for _, f in _bad_arguments()])
def test_bad_arguments_raise_naming_the_argument_before_compiling(kwargs, fragment,
                                                                  monkeypatch):
    def no_run(*a, **k):
        raise AssertionError("evaluate passed a bad argument and started the ensemble")

    monkeypatch.setattr(evaluation, "ensemble_metrics", no_run)
    monkeypatch.setattr(evaluation, "simulate_subset", no_run)
    args = {"controller": "fsmc", "n": N, "horizon": HORIZON, "settle_time": SETTLE, **kwargs}
    controller = args.pop("controller")
    with pytest.raises(ValueError) as info:
        M.evaluate(controller, **args)
    assert fragment in str(info.value), str(info.value)


def test_summary_counts_diverged_runs_and_leaves_them_out():
    # FL with a derivative gain at the edge of the 1 kHz loop's stability: whether a run
    # diverges depends on its plant (±20 %) and noise (as in test_montecarlo.py).
    res = M.evaluate("fl", FLGains(kp=25.0, kd=1800.0), "paper", n=8, seed=0, horizon=1.0,
                     settle_time=0.5)
    div = res.diverged
    assert 0 < div.sum() < div.size
    s = res.summary()
    assert (s["n_runs"], s["n_diverged"], s["n_used"]) == (8, int(div.sum()),
                                                          int((~div).sum()))
    assert s["diverged_runs"] == [int(i) for i in np.flatnonzero(div)]
    assert s["first_divergence_s"] == pytest.approx(float(np.min(
        res.metrics["diverged_at"][div])))
    assert "diverged" not in s["stats"] and "diverged_at" not in s["stats"]
    for key, st in s["stats"].items():
        assert list(st) == list(STAT_NAMES)
        assert st == describe(res.metrics[key][~div]), key
        assert all(v is not None and math.isfinite(v) for v in st.values()), key
    # the statistics differ from those over all runs: the diverged runs are not in them
    assert any(describe(res.metrics[k]) != st for k, st in s["stats"].items())
    json.dumps(s, allow_nan=False)
    tp = res.throughput()
    assert tp["runs"] == 8 and tp["steps"] == 8 * 1000 and tp["steps_per_s"] > 0

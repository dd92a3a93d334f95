"""Monte-Carlo evaluation: vmap == loop, chunk-size independence, determinism, divergence
accounting, the progress bar, and the command line (bad options exit 2 with one line)."""

from __future__ import annotations

import io
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import wmrjax as W
from tuning import montecarlo as mc
from wmrjax import montecarlo as M
from wmrjax.analysis.metrics import METRIC_DOCS, summarise
from wmrjax.analysis.statistics import STAT_NAMES, stats_over_runs
from wmrjax.controllers import FLGains, SMCGains
from wmrjax.montecarlo.ensemble import run_one
from wmrjax.uncertainty.scenarios import get_scenario

ROOT = Path(__file__).resolve().parents[1]
PARAMS = W.RobotParams()
REF = W.get_reference("paper", PARAMS)
PAPER = get_scenario("paper")
T_SHORT, SETTLE_SHORT = 2.0, 1.0


def _same(a: dict, b: dict) -> None:
    """Bit-identical metric dicts (nan == nan)."""
    assert list(a) == list(b)
    for k in a:
        x, y = np.asarray(a[k]), np.asarray(b[k])
        assert x.dtype == y.dtype and x.shape == y.shape, k
        assert np.array_equal(x, y, equal_nan=x.dtype.kind == "f"), k


# ------------------------------------------------------------------------ progress
class _FakeTTY(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_progress_bar_is_quiet_off_a_tty(monkeypatch):
    monkeypatch.delenv("WMRJAX_NO_PROGRESS", raising=False)
    buf = io.StringIO()  # not a TTY
    monkeypatch.setattr(sys, "stderr", buf)
    with M.progress_bar(10, "fl") as bar:
        for _ in range(10):
            bar.set_postfix(diverged=0, refresh=False)
            bar.update(1)
    assert buf.getvalue() == ""


def test_progress_bar_draws_on_a_tty_unless_disabled(monkeypatch):
    monkeypatch.delenv("WMRJAX_NO_PROGRESS", raising=False)
    tty = _FakeTTY()
    monkeypatch.setattr(sys, "stderr", tty)
    with M.progress_bar(4, "smc") as bar:
        bar.update(2)
        bar.set_postfix(diverged=1)
        bar.update(2)
    text = tty.getvalue()
    assert "\r" in text and "smc" in text and "4/4" in text and "diverged=1" in text
    monkeypatch.setenv("WMRJAX_NO_PROGRESS", "1")
    tty = _FakeTTY()
    monkeypatch.setattr(sys, "stderr", tty)
    with M.progress_bar(4, "smc") as bar:
        bar.update(4)
    assert tty.getvalue() == ""


# ---------------------------------------------------------------------- statistics
def test_statistics_leave_out_diverged_runs():
    good = np.array([1.0, 2.0, 3.0, 4.0])
    metrics = {k: np.concatenate([good, [1e30, np.nan]]) for k in METRIC_DOCS}
    metrics["diverged"] = np.array([False] * 4 + [True, True])
    metrics["diverged_at"] = np.array([np.inf] * 4 + [0.25, 0.5])
    s = stats_over_runs(metrics)
    assert (s["n_runs"], s["n_diverged"], s["n_used"]) == (6, 2, 4)
    assert s["diverged_runs"] == [4, 5] and s["first_divergence_s"] == 0.25
    st = s["stats"]["rms_pos"]
    assert st == pytest.approx({"mean": 2.5, "std": np.std(good, ddof=1), "median": 2.5,
                                "p95": np.percentile(good, 95), "worst": 4.0})
    assert "diverged" not in s["stats"] and "diverged_at" not in s["stats"]
    # every run diverged: no statistics (None, valid JSON), the count still there
    metrics["diverged"][:] = True
    s = stats_over_runs(metrics)
    assert s["n_diverged"] == 6 and s["stats"]["rms_pos"] == dict.fromkeys(STAT_NAMES)
    json.dumps(s, allow_nan=False)


# ------------------------------------------------------------------------ ensemble
def test_ensemble_equals_a_python_loop_over_the_same_keys():
    controller = W.get_controller("fl")
    gains = controller.default_gains()
    keys = M.make_keys(3, 4)
    res = M.ensemble_metrics(controller, gains, PAPER, keys, PARAMS, REF, t_final=T_SHORT,
                             dt=1e-3, settle_time=SETTLE_SHORT, chunk=4)
    assert res.n_runs == 4 and res.n_samples == 2000 and res.steps == 8000
    for i, key in enumerate(keys):
        traj = run_one(controller, gains, PAPER, key, PARAMS, REF, t_final=T_SHORT, dt=1e-3)
        one = summarise(traj, SETTLE_SHORT)
        for k, v in one.items():
            np.testing.assert_allclose(res.metrics[k][i], np.asarray(v), rtol=1e-10,
                                       atol=1e-14, err_msg=f"run {i}, {k}")
    # the runs really differ (one realisation per key)
    assert np.unique(res.metrics["rms_pos"]).size == 4


@pytest.fixture(scope="module")
def smc_chunks():
    controller = W.get_controller("smc", switch="sign")
    gains = controller.default_gains()
    keys = M.make_keys(0, 7)
    run = lambda chunk: M.ensemble_metrics(  # noqa: E731
        controller, gains, PAPER, keys, PARAMS, REF, t_final=T_SHORT, dt=1e-3,
        settle_time=SETTLE_SHORT, chunk=chunk)
    return controller, gains, {3: run(3), 8: run(8), "again": run(3)}


def test_chunked_equals_unchunked_bit_for_bit(smc_chunks):
    _, _, r = smc_chunks
    assert r[3].chunk == 3 and r[8].chunk == 7  # 3 + 3 + (1 padded to 3); one chunk of 7
    assert all(v.shape == (7,) for v in r[3].metrics.values())
    _same(r[3].metrics, r[8].metrics)
    assert list(r[3].metrics) == list(METRIC_DOCS)


def test_same_seed_gives_a_bit_identical_summary(smc_chunks):
    controller, gains, r = smc_chunks
    entries = {"smc": (controller, gains, "default")}
    config = {"seed": 0, "n": 7}
    a = json.dumps(M.build_summary(config, {"smc": r[3]}, entries), allow_nan=False)
    b = json.dumps(M.build_summary(config, {"smc": r["again"]}, entries), allow_nan=False)
    c = json.dumps(M.build_summary(config, {"smc": r[8]}, entries), allow_nan=False)
    assert a == b == c
    assert M.runs_csv({"smc": r[3]}) == M.runs_csv({"smc": r["again"]})
    other = M.ensemble_metrics(controller, gains, PAPER, M.make_keys(1, 7), PARAMS, REF,
                               t_final=T_SHORT, dt=1e-3, settle_time=SETTLE_SHORT, chunk=3)
    assert json.dumps(M.build_summary(config, {"smc": other}, entries)) != a


def test_diverging_runs_are_counted_and_statistics_stay_finite():
    # FL with a derivative gain at the edge of the 1 kHz loop's stability: whether a run
    # diverges depends on its plant (±20 %) and noise.
    keys = M.make_keys(0, 8)
    fl = W.get_controller("fl")
    res = M.ensemble_metrics(fl, FLGains(kp=25.0, kd=1800.0), PAPER, keys, PARAMS, REF,
                             t_final=1.0, dt=1e-3, settle_time=0.5, chunk=8)
    div = res.metrics["diverged"]
    assert 0 < div.sum() < div.size
    assert np.all(np.isfinite(res.metrics["diverged_at"][div]))
    assert np.all(np.isinf(res.metrics["diverged_at"][~div]))
    summ = stats_over_runs(res.metrics)
    assert summ["n_diverged"] == int(div.sum())
    assert summ["diverged_runs"] == [int(i) for i in np.flatnonzero(div)]
    for key, st in summ["stats"].items():
        assert all(v is not None and math.isfinite(v) for v in st.values()), key
        assert st["worst"] == pytest.approx(float(np.max(res.metrics[key][~div])))
    # a gigantic reaching gain: every run leaves the torque bound at once
    smc = W.get_controller("smc")
    res = M.ensemble_metrics(smc, SMCGains(rho=1e6), PAPER, keys, PARAMS, REF, t_final=1.0,
                             dt=1e-3, settle_time=0.5, chunk=8)
    summ = stats_over_runs(res.metrics)
    assert summ["n_diverged"] == 8 and summ["first_divergence_s"] == 0.0
    assert summ["stats"]["rms_pos"]["median"] is None
    json.dumps(summ, allow_nan=False)
    table = M.format_table("smc", summ)
    assert "8 diverged" in table and "statistics over the 0 non-diverged runs" in table


def test_gains_file_overrides_the_defaults(tmp_path):
    from wmrjax.io.gains import load_gains, save_gains

    fl = W.get_controller("fl")
    path = save_gains(tmp_path / "g.json", {"fl": (fl, FLGains(kp=9.0, kd=6.0))})
    entries = mc.resolve_controllers(["fl", "smc"], load_gains(path))
    assert entries["fl"][2] == "gains file" and entries["smc"][2] == "default"
    np.testing.assert_array_equal(np.asarray(entries["fl"][1].kp), [9.0, 9.0])
    assert entries["smc"][0].switch == "sign"


# ----------------------------------------------------------------------------- CLI
def _bad_cases(tmp: Path) -> list[tuple[list[str], list[str]]]:
    full = tmp / "full"
    full.mkdir()
    (full / "x.txt").write_text("x")
    corrupt = tmp / "corrupt.json"
    corrupt.write_text('{"format": "wmrjax-gains/1", "controllers": {"fl": ')
    out = ["--out", str(tmp / "out")]
    return [
        (["--ctrl", "pid", *out], ["--ctrl", "'pid'", "fl, smc, fsmc"]),
        (["--ctrl", "fl,,smc", *out], ["--ctrl", "allowed"]),
        (["--ctrl", "fl,fl", *out], ["--ctrl", "twice"]),
        (["--scenario", "windy", *out], ["--scenario", "'windy'", "nominal, paper"]),
        (["--scenario", str(tmp / "none.toml"), *out], ["--scenario", "cannot read"]),
        (["--reference", "square", *out], ["--reference", "'square'", "paper, circle"]),
        (["--n", "0", *out], ["--n=0", ">= 1"]),
        (["--n", "-5", *out], ["--n=-5", ">= 1"]),
        (["--n", "ten", *out], ["--n='ten'", "integer"]),
        (["--chunk", "0", *out], ["--chunk=0", ">= 1"]),
        (["--seed", "-1", *out], ["--seed=-1", ">= 0"]),
        (["--gains", str(tmp / "missing.json"), *out], ["--gains", "cannot read"]),
        (["--gains", str(corrupt), *out], ["--gains", "not valid JSON"]),
        (["--t-final", "1.0005", *out], ["--t-final", "whole multiple"]),
        (["--dt", "0", *out], ["dt=0", "> 0"]),
        (["--t-final", "nan", *out], ["--t-final", "finite"]),
        (["--settle-time", "40", *out], ["--settle-time=40", "< --t-final"]),
        (["--control-period", "0.25", "--t-final", "1", "--settle-time", "0.5", *out],
         ["--scenario", "disturbance_cutoff=2.0", "Nyquist"]),
        (["--switch", "bang", *out], ["--switch", "'bang'", "sign"]),
        (["--engine", "quantum", *out], ["--engine", "'quantum'", "exact"]),
        (["--out", str(full)], ["--out", "not empty", "--overwrite"]),
        (["--bogus", *out], ["unrecognized arguments", "--bogus"]),
        ([], ["--out", "required"]),
    ]


def test_cli_bad_options_exit_2_with_one_line_before_compiling(tmp_path, capsys,
                                                                monkeypatch):
    def no_run(*a, **k):
        raise AssertionError("validation passed a bad option and started the ensemble")

    monkeypatch.setattr(mc, "run_setup", no_run)
    monkeypatch.setattr(mc, "evaluate", no_run)
    for argv, fragments in _bad_cases(tmp_path):
        capsys.readouterr()
        rc = mc.cli(argv)
        err = capsys.readouterr().err
        assert rc == 2, (argv, err)
        assert err.count("\n") == 1 and err.startswith("python -m tuning.montecarlo: error:"), (
            argv, err)
        for frag in fragments:
            assert frag in err, (argv, frag, err)
    assert not (tmp_path / "out").exists()  # nothing created for a bad command


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["WMRJAX_NO_PROGRESS"] = "1"
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    return env


def test_cli_smoke_run_writes_summary_csv_and_figures(tmp_path):
    out = tmp_path / "mc"
    cmd = [sys.executable, "-m", "tuning.montecarlo", "--ctrl", "fl", "--scenario", "paper",
           "--n", "3", "--seed", "0", "--t-final", "1", "--settle-time", "0.5",
           "--chunk", "2", "--n-paths", "2", "--out", str(out)]
    p = subprocess.run(cmd, capture_output=True, text=True, env=_env(), cwd=ROOT,
                       timeout=300)
    assert p.returncode == 0, p.stderr
    assert "fl [gains: default]: 3 runs, 0 diverged" in p.stdout
    assert "steps/s" in p.stdout and "RMS position error" in p.stdout
    assert "fl: 3/3 done" in p.stderr  # the progress bar's final line, even off a TTY
    summary = json.loads((out / "summary.json").read_text())
    entry = summary["controllers"]["fl"]
    assert entry["n_runs"] == 3 and entry["n_diverged"] == 0
    assert set(entry["stats"]["rms_pos"]) == set(STAT_NAMES)
    tp = summary["throughput"]["fl"]
    # As a program on a CPU it takes one device per core
    # (wmrjax.runtime.sharding.cpu_device_per_core), and the chunk of 2 is rounded up to a
    # multiple of the device count.
    assert tp["devices"] == len(os.sched_getaffinity(0))
    assert tp["steps"] == 3 * 1000 and tp["steps_per_s"] > 0
    assert tp["chunk"] == -(-2 // tp["devices"]) * tp["devices"]
    assert summary["config"]["dtype"] == "float32" and summary["config"]["n"] == 3
    rows = (out / "runs.csv").read_text().splitlines()
    assert rows[0].split(",")[:2] == ["controller", "run"] and len(rows) == 4
    assert set(rows[0].split(",")[2:]) == set(METRIC_DOCS)
    for name in ("envelopes.png", "error_hist.png", "torque_psd.png"):
        assert (out / name).stat().st_size > 1000
    # the same command again: --out is now not empty
    p = subprocess.run(cmd, capture_output=True, text=True, env=_env(), cwd=ROOT,
                       timeout=120)
    assert p.returncode == 2 and p.stderr.count("\n") == 1 and "--overwrite" in p.stderr


def test_cli_names_the_sensing_chain_and_reports_the_estimates_errors(tmp_path):
    """``--sensors paper-realistic``: the header and the tables name the chain, the robot
    record in summary.json holds it, and runs.csv gains the estimate's errors."""
    from wmrjax.analysis.metrics import ESTIMATE_METRIC_DOCS
    from wmrjax.sensing import PAPER_REALISTIC, Sensing

    out = tmp_path / "mc"
    cmd = [sys.executable, "-m", "tuning.montecarlo", "--ctrl", "fl", "--n", "2",
           "--t-final", "0.2", "--settle-time", "0.1", "--no-figures",
           "--sensors", "paper-realistic", "--out", str(out)]
    p = subprocess.run(cmd, capture_output=True, text=True, env=_env(), cwd=ROOT,
                       timeout=300)
    assert p.returncode == 0, p.stderr
    label = PAPER_REALISTIC.describe()
    assert f"sensing {label!r}" in p.stdout and f"every controller below: {label}" in p.stdout
    summary = json.loads((out / "summary.json").read_text())
    record = summary["config"]["robot"]["sensing"]
    assert Sensing.from_dict(record) == PAPER_REALISTIC
    header = (out / "runs.csv").read_text().splitlines()[0].split(",")
    assert set(ESTIMATE_METRIC_DOCS) <= set(header)
    assert set(ESTIMATE_METRIC_DOCS) <= set(summary["metric_docs"])

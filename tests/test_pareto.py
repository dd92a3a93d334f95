"""The tracking–chattering front (``wmrjax.tune.pareto``, ``tuning.optimise --pareto``).

One tiny SMC front (2 s, batch 4, 10 Adam steps, 8 held-out runs, float32: the tuner's
default precision) over ``w_chatter`` in {0.05, 1, 20}, shared by the tests: its CSV, its
reference points against an independent re-simulation, each weight's tuned gains against
the initial ones in the cost they were tuned for (recomputed here from the terms), the
front's monotonicity, resume after a finished and after an interrupted front, the program
path and its one-line errors.
"""

import csv
import io
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tuning.optimise import build_parser, cli, config_from_args
from wmrjax.tune import Interrupted, Tuner
from wmrjax.tune import pareto as pareto_mod
from wmrjax.tune.pareto import METRICS, REFERENCE_COLUMNS, pareto_front

ROOT = Path(__file__).resolve().parents[1]
ARGS = ["--ctrl", "smc", "--horizon", "2", "--batch", "4", "--iters", "10", "--heldout", "8",
        "--eval-every", "10", "--checkpoint-every", "5"]
VALUES = (0.05, 1.0, 20.0)
SPEC = "w-chatter=0.05,1,20"
TERMS = ("track", "heading", "chatter", "effort")


def _config():
    return config_from_args(build_parser().parse_args(ARGS))


@pytest.fixture(scope="module")
def front(tmp_path_factory):
    out = tmp_path_factory.mktemp("pareto") / "front"
    return pareto_front(_config(), "chatter", VALUES, out=out, plots=False)


def _read_csv(path):
    with open(path, newline="") as fh:
        reader = csv.DictReader(fh)
        return reader.fieldnames, list(reader)


def _no_tune(*args, **kwargs):
    raise AssertionError("a finished run was redone")


def test_the_csv_has_one_row_per_weight_with_the_gains_and_the_heldout_numbers(front):
    header, rows = _read_csv(front.out / "pareto.csv")
    gains = [f"{g}_{axis}" for g in ("kp", "ki", "kd", "rho") for axis in "XY"]
    assert header == ["weight", "value", "run", *gains,
                      *(f"{m}_{when}" for m in METRICS for when in ("before", "after"))]
    assert len(rows) == len(VALUES)
    for row, value in zip(rows, VALUES):
        assert row["weight"] == "chatter" and float(row["value"]) == value
        # each row is its run folder's: a normal tuning folder, read independently here
        run = json.loads((front.out / row["run"] / "gains.json").read_text())
        assert run["config"]["weights"]["chatter"] == value
        tuned = run["controllers"]["smc"]["gains"]
        for g in gains:
            name, axis = g.rsplit("_", 1)
            assert float(row[g]) == pytest.approx(tuned[name]["XY".index(axis)], rel=1e-9)
        for m in METRICS:
            for when in ("before", "after"):
                assert float(row[f"{m}_{when}"]) == pytest.approx(
                    run["result"][f"heldout_{when}"][m], rel=1e-9, abs=0)
    assert not (front.out / "pareto.png").exists()  # plots=False
    header, ref = _read_csv(front.out / "pareto_reference.csv")
    assert header == list(REFERENCE_COLUMNS)
    assert [r["ctrl"] for r in ref] == ["fl", "smc", "fsmc"]
    assert all(r["initial_gains"] == "robot default" and r["diverged"] == "0" for r in ref)


def test_every_run_shares_the_keys_and_a_front_without_out_writes_nothing(front, tmp_path,
                                                                         monkeypatch):
    # the same held-out realisations and initial gains: the same "before" terms in every row
    for t in TERMS:
        assert len({r[f"{t}_before"] for r in front.rows}) == 1
    monkeypatch.chdir(tmp_path)
    alone = pareto_front(_config(), "chatter", [VALUES[1]])
    assert list(tmp_path.iterdir()) == [] and alone.out is None
    assert alone.rows == [front.rows[1]]  # the same keys, whatever the other values


def test_the_reference_points_are_the_heldout_runs_simulated_again(front):
    """SMC at its default gains re-simulated here, run by run with recorded trajectories,
    on the held-out keys derived from the seed (``split(fold_in(PRNGKey(seed), 1),
    heldout)``), its terms summed over the records: the SMC marker and the front's common
    "before" point. FL's and FSMC's markers: their own tuning configurations' held-out
    evaluation at their initial gains (made here, not by ``pareto_front``)."""
    import jax

    from wmrjax.montecarlo.ensemble import run_one
    from wmrjax.robots import robot_gains, robot_reference
    from wmrjax.tune import TuneConfig
    from wmrjax.tune.cost import run_terms

    c = _config()
    ref = {p["ctrl"]: p for p in front.reference}
    with jax.enable_x64(False):
        keys = jax.random.split(jax.random.fold_in(jax.random.PRNGKey(c.seed), 1), c.heldout)
        ctrl = c.controller()
        terms = [run_terms(jax.device_get(run_one(
            ctrl, robot_gains(ctrl, c.robot), c.scenario, k, c.robot.params,
            robot_reference("paper", c.robot), t_final=c.horizon, dt=c.dt,
            control_period=c.control_period))) for k in keys]
    for t in TERMS:
        mean = float(np.mean([float(r[t]) for r in terms]))
        assert ref["smc"][t] == pytest.approx(mean, rel=1e-4), t
        assert ref["smc"][t] == front.rows[0][f"{t}_before"], t
    ones = dict.fromkeys(TERMS, 1.0)
    for name in ("fl", "fsmc"):
        tuner = Tuner(TuneConfig(ctrl=name, horizon=2.0, heldout=8, seed=c.seed))
        rep = tuner.heldout_report(tuner.z0, ones)
        assert {t: ref[name][t] for t in TERMS} == {t: rep[t] for t in TERMS}, name
    assert ref["fl"]["chatter"] < ref["fsmc"]["chatter"] < ref["smc"]["chatter"]


def test_tuned_gains_are_no_worse_than_the_initial_ones_in_their_own_weighted_cost(front):
    for row in front.rows:
        run = json.loads((front.out / row["run"] / "gains.json").read_text())
        w, norms = run["config"]["weights"], run["result"]["norms"]
        for when in ("before", "after"):
            assert row[f"diverged_{when}"] == 0
            # the reported cost is the weighted cost this run was tuned for
            cost = sum(w[t] * row[f"{t}_{when}"] / norms[t] for t in TERMS)
            assert row[f"cost_{when}"] == pytest.approx(cost, rel=1e-5)
        assert row["cost_after"] < row["cost_before"], row["run"]


def test_the_front_is_monotone(front):
    """More chattering weight: less chattering and more tracking error; no row has both
    less chattering and less tracking error than another."""
    order = np.argsort(front.values)
    chatter = np.array([front.rows[i]["chatter_after"] for i in order])
    track = np.array([front.rows[i]["track_after"] for i in order])
    assert np.all(np.diff(chatter) < 0) and np.all(np.diff(track) > 0), (chatter, track)
    dominated = [(i, j) for i in range(len(chatter)) for j in range(len(chatter))
                 if chatter[j] < chatter[i] and track[j] < track[i]]
    assert dominated == [] and front.dominated() == []


def test_resume_reads_finished_runs_back_and_continues_an_interrupted_one(front, tmp_path,
                                                                          monkeypatch):
    config = _config()
    # a finished front: nothing is redone, the same rows and the same file
    text = (front.out / "pareto.csv").read_text()
    with monkeypatch.context() as m:
        m.setattr(pareto_mod, "tune", _no_tune)
        again = pareto_front(config, "chatter", VALUES, out=front.out, resume=True, plots=False)
    assert again.rows == front.rows and again.reference == front.reference
    assert (front.out / "pareto.csv").read_text() == text
    # Ctrl-C in iteration 4 of the second run ...
    out = tmp_path / "front"
    orig = Tuner.batch_keys

    def batch_keys(tuner, iteration):
        if tuner.config.weights.chatter == VALUES[1] and iteration == 4:
            raise KeyboardInterrupt
        return orig(tuner, iteration)

    with monkeypatch.context() as m:
        m.setattr(Tuner, "batch_keys", batch_keys)
        with pytest.raises(Interrupted):
            pareto_front(config, "chatter", VALUES, out=out, plots=False)
    assert len(_read_csv(out / "pareto.csv")[1]) == 1
    assert (out / "chatter=1" / "checkpoint.npz").exists()
    assert not (out / "chatter=1" / "gains.json").exists() and not (out / "chatter=20").exists()
    with pytest.raises(ValueError, match="not empty"):
        pareto_front(config, "chatter", VALUES, out=out, plots=False)
    with pytest.raises(ValueError, match="seed"):
        pareto_front(config.replace(seed=1), "chatter", VALUES, out=out, resume=True)
    with pytest.raises(ValueError, match="varies chatter"):
        pareto_front(config, "chatter", VALUES[:2], out=out, resume=True)
    # ... then resume: the first run is read back, the second continues, the third starts
    calls, real = [], pareto_mod.tune

    def counting(cfg, **kw):
        calls.append((cfg.weights.chatter, kw["resume"]))
        return real(cfg, **kw)

    with monkeypatch.context() as m:
        m.setattr(pareto_mod, "tune", counting)
        resumed = pareto_front(config, "chatter", VALUES, out=out, resume=True, plots=False)
    assert calls == [(VALUES[1], True), (VALUES[2], False)]
    assert resumed.rows == front.rows and resumed.reference == front.reference
    assert (out / "pareto.csv").read_text() == text


def test_the_program_writes_the_front_and_resumes_it(front, tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("WMRJAX_NO_PROGRESS", "1")
    out = tmp_path / "cli"
    assert cli([*ARGS, "--pareto", SPEC, "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "smc front over w_chatter" in printed and all(
        f"\n  {v:>10} " in printed for v in ("0.05", "1", "20"))
    # the program's front is the library's, to the last digit of the CSV
    assert (out / "pareto.csv").read_text() == (front.out / "pareto.csv").read_text()
    assert (out / "pareto.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert all((out / f"chatter={v}" / "before_after.png").exists() for v in ("0.05", "1", "20"))
    with monkeypatch.context() as m:
        m.setattr(pareto_mod, "tune", _no_tune)
        assert cli(["--pareto", SPEC, "--resume", "--out", str(out)]) == 0
        assert cli(["--resume", "--out", str(out)]) == 0  # --resume alone finds the front
    capsys.readouterr()
    assert cli(["--pareto", "w-chatter=1,2", "--resume", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--pareto='w-chatter=1,2' is not the front saved" in err


@pytest.mark.parametrize("spec,text", [
    ("chatter=1,2", "allowed: w-<term>="),
    ("w-chatter", "allowed: w-<term>="),
    ("w-chatter=", "allowed: w-<term>="),
    ("w-jerk=1,2", "allowed: w-<term>="),
    ("w-chatter=1,x", "allowed: w-<term>="),
    ("w-chatter=1,-2", "allowed: w-<term>="),
    ("w-chatter=1,nan", "allowed: w-<term>="),
    ("w-chatter=1,1.0", "allowed: w-<term>="),
    ("w-track=0,1", "--pareto='w-track=0,1': track=0: cost weights: at least one"),
])
def test_bad_pareto_values_exit_2_with_one_line(spec, text, tmp_path, capsys):
    zeros = ["--w-heading", "0", "--w-chatter", "0", "--w-effort", "0"]
    assert cli([*ARGS, *zeros, "--pareto", spec, "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"--pareto={spec!r}" in err and text in err, err
    assert not (tmp_path / "x").exists()


def test_pareto_resume_of_a_single_run_folder_is_refused_in_one_line(tmp_path, capsys):
    (tmp_path / "checkpoint.npz").write_bytes(b"")
    assert cli(["--pareto", SPEC, "--resume", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "holds a single tuning run" in err


def test_a_bad_pareto_value_is_refused_before_jax_starts(tmp_path):
    code = ("import sys, jax._src.xla_bridge as xb\n"
            "from tuning.optimise import cli\n"
            "rc = cli(sys.argv[1:])\n"
            "print(rc, xb.backends_are_initialized())\n")
    r = subprocess.run([sys.executable, "-c", code, "--ctrl", "smc", "--pareto", "w-jerk=1",
                        "--out", str(tmp_path / "x")], cwd=ROOT, capture_output=True,
                       text=True, timeout=120)
    assert r.stdout.split() == ["2", "False"], (r.stdout, r.stderr)
    assert r.stderr.count("\n") == 1 and "--pareto='w-jerk=1'" in r.stderr


def test_the_figure_has_the_two_panels_the_front_and_the_markers(front):
    from wmrjax.plots.pareto import pareto_figure

    fig = pareto_figure(front)
    left, right = fig.axes
    for ax, term in ((left, "chatter"), (right, "effort")):
        line = ax.lines[0]  # the front, connected in the order of the weight
        np.testing.assert_allclose(np.asarray(line.get_xdata(), float),
                                   [r[f"{term}_after"] for r in front.rows])
        np.testing.assert_allclose(np.asarray(line.get_ydata(), float),
                                   [1e3 * r["track_after"] for r in front.rows])
        assert [t.get_text() for t in ax.texts] == [f"w_chatter={v:g}" for v in VALUES]
        marks = {ln.get_label(): (np.asarray(ln.get_xdata(), float)[0],
                                  np.asarray(ln.get_ydata(), float)[0]) for ln in ax.lines[1:]}
        for p in front.reference:
            name = {"fl": "FL", "smc": "SMC", "fsmc": "FSMC"}[p["ctrl"]]
            assert marks[f"{name} at initial gains"] == pytest.approx(
                (p[term], 1e3 * p["track"]))
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    assert buf.getvalue()[:4] == b"\x89PNG"

"""The paper reproduced: the claims table on a reduced ensemble (its verdicts must agree
with the full ``python -m tuning.reproduce`` run), the representative runs, the records
written from it, the degradation of FL under the ``paper`` scenario, the claim logic
itself, the bounded case (torque limits and an initial offset: the applied torque never
exceeds the limit, its claims are recorded apart, the unbounded records do not change),
the sensed case (a sensing chain's estimate in the loop: its records, the estimate's
errors, the side-by-side verdicts, the first table unchanged by it),
and the command line's options and errors."""

from __future__ import annotations

import json
import math
import re

import numpy as np
import pytest

import wmrjax as W
from tuning import reproduce as rp
from wmrjax.analysis import claims as cl
from wmrjax.analysis import reproduction as R
from wmrjax.analysis.metrics import METRIC_DOCS, summarise
from wmrjax.analysis.statistics import stats_over_runs
from wmrjax.montecarlo import ensemble_metrics
from wmrjax.plant.actuators import Actuators
from wmrjax.plant.paths import path_demand
from wmrjax.plant.reference import get_reference
from wmrjax.sensing import (
    PAPER_REALISTIC,
    Encoders,
    PassThrough,
    PositionFix,
    Sensing,
    SensorSuite,
)
from wmrjax.uncertainty.scenarios import get_scenario

#: Runs per controller of the reduced 'paper' ensemble (the full run has 200).
N_REDUCED = 12

#: Verdicts of the full run, ``python -m tuning.reproduce --out DIR`` (n = 200, seed 0,
#: float64, default gains; FSMC defaults g_ds = 2, tau_ds = 0.05), reproduced here on the
#: reduced ensemble.
FULL_RUN_VERDICTS = {"C1": True, "C2": False, "C3": False, "C4": True, "C5": True,
                     "C6": True, "C7": False}
#: C6 holds in the full run but its part (b), FSMC's worst-case error below SMC's, is a
#: near-tie (0.923 vs 0.942 mm over 200 runs; resampling the full run's 200 runs gives
#: (b) in ~70 % of bootstrap samples and in ~55 % of random 12-50-run subsets), so C6's
#: verdict depends on the sample: only its robust parts (a) spread and (c) chattering are
#: asserted. Every other verdict is the same for any subset of the full run.
SAMPLE_SENSITIVE = {"C6"}


@pytest.fixture(scope="module")
def reduced():
    """The reduced reproduction, with the default bounded case (the sensed case is
    :func:`sensed`)."""
    return R.reproduce(N_REDUCED, seed=0, chunk=N_REDUCED, progress=False, sensed=None)


@pytest.fixture(scope="module")
def unbounded(reduced):
    """The same without the bounded case (every program is compiled by ``reduced``)."""
    return R.reproduce(N_REDUCED, seed=0, chunk=N_REDUCED, progress=False, bounded=None,
                       sensed=None)


@pytest.fixture(scope="module")
def sensed(reduced):
    """The reduced reproduction with the default sensed case and no bounded case (the
    first table's programs are compiled by ``reduced``; without the sensed case it is
    ``unbounded``). Its records, not its verdicts, are tested: the full run's are in
    docs/claims.md."""
    return R.reproduce(N_REDUCED, seed=0, chunk=N_REDUCED, progress=False, bounded=None)


def test_claims_table_on_a_reduced_ensemble_agrees_with_the_full_run(reduced):
    claims = reduced.claims
    assert [c["id"] for c in claims] == [f"C{i}" for i in range(1, 8)]
    for c in claims:
        assert c["criterion"] == cl.CRITERIA[c["id"]][2] and c["claim"] and c["where"]
        assert isinstance(c["holds"], bool) and c["measured"]
        if not c["holds"]:
            assert c["note"], f"{c['id']} fails without saying why"
    json.dumps(claims, allow_nan=False)
    md = cl.claims_markdown(claims, "# header")
    assert md.count("\n| C") == 7 and "**yes**" in md and "**no**" in md
    got = cl.verdicts(claims)
    for cid, expected in FULL_RUN_VERDICTS.items():
        if cid not in SAMPLE_SENSITIVE:
            assert got[cid] == expected, (cid, [c for c in claims if c["id"] == cid])
    c6 = next(c for c in claims if c["id"] == "C6")
    assert c6["parts"]["a_spread"] and c6["parts"]["c_chattering"], c6
    # every ensemble used the same keys and nothing diverged with the default gains
    for c in R.CONTROLLERS:
        assert reduced.paper[c].n_runs == N_REDUCED
        assert not reduced.paper[c].metrics["diverged"].any()


def test_fl_degrades_under_the_paper_scenario(reduced):
    """The 'paper' scenario widens FL's error distribution: measured on both scenarios with
    the same keys (the nominal ensemble is deterministic, so its spread is ~0)."""
    fl, gains, _ = reduced.entries["fl"]
    nominal = ensemble_metrics(fl, gains, get_scenario("nominal"), reduced.keys,
                               W.RobotParams(), reduced.reference, t_final=R.T_FINAL,
                               dt=R.DT, settle_time=R.SETTLE, chunk=N_REDUCED).metrics
    paper = reduced.paper["fl"].metrics
    key = "rms_pos_settled"
    nom, pap = np.asarray(nominal[key]), np.asarray(paper[key])
    width = lambda v: np.percentile(v, 95) - np.percentile(v, 5)  # noqa: E731
    assert width(pap) > 100 * width(nom) + 1e-6
    assert np.std(pap) > 100 * np.std(nom) + 1e-6
    assert np.min(pap) > 10 * np.max(nom)  # every noisy run is worse than the nominal one
    assert stats_over_runs(paper)["stats"][key]["p95"] > 1e-4  # > 0.1 mm, vs ~0.2 um


def test_representative_runs_are_the_ensembles_median_runs_re_simulated(reduced):
    """The representative run of each controller is its median ``paper`` run, and its
    re-simulated trajectory gives that run's metrics (the same key, one run at a time)."""
    assert reduced.representative_trajectories is not None
    for c in R.CONTROLLERS:
        i = reduced.representative[c]
        assert i == R.representative_index(reduced.paper[c].metrics)
        got = summarise(reduced.representative_trajectories[c], R.SETTLE)
        for k in ("rms_pos", "rms_pos_settled", "rms_torque_R", "chattering_index"):
            np.testing.assert_allclose(np.asarray(got[k]), reduced.paper[c].metrics[k][i],
                                       rtol=1e-9, err_msg=f"{c} run {i}, {k}")


def test_the_records_of_a_reproduction(reduced):
    summary = reduced.summary()
    assert summary["format"] == "wmrjax-reproduce/1"
    assert list(summary)[:5] == ["format", "config", "statistics", "metric_docs",
                                 "controllers"]
    assert summary["config"]["n"] == N_REDUCED and summary["config"]["dtype"] == "float64"
    assert "ablations" not in summary and reduced.ablations is None
    for c in R.CONTROLLERS:
        assert summary["controllers"][c]["n_runs"] == N_REDUCED
        assert summary["representative_runs"][c]["index"] == reduced.representative[c]
        assert isinstance(summary["nominal"][c]["diverged"], bool)
    json.dumps(summary, allow_nan=False)
    record = reduced.claims_record()
    assert record["format"] == "wmrjax-claims/1" and record["verdicts"] == reduced.verdicts()
    json.dumps(record, allow_nan=False)
    md = reduced.claims_markdown()
    assert md.startswith("# Claims of Keighobadi") and "40 s at 1 kHz, float64" in md
    with pytest.raises(ValueError, match="ablations"):
        reduced.ablation_markdown()
    rows = reduced.runs_csv().splitlines()
    assert len(rows) == 1 + 3 + 3 * N_REDUCED
    assert rows[1].startswith("nominal_fl,0,") and rows[4].startswith("paper_fl,0,")


#: The default bounded case's torque limit, N m.
LIMIT = R.DEFAULT_BOUNDED.actuators.torque_limit


def test_the_default_bounded_case_leaves_the_path_feasible_with_headroom():
    """The paper's path itself needs far less than the default limit (its inverse
    dynamics along the reference, no controller involved), so what saturates is the
    controllers' feedback, not the path."""
    P = W.RobotParams()
    demand = path_demand(P, get_reference("paper", P), R.T_FINAL)
    assert LIMIT is not None and 0 < demand.peak_torque < LIMIT / 4
    R.DEFAULT_BOUNDED.check()  # does not raise


def test_bounded_applied_torque_never_exceeds_the_limit(reduced):
    """Every bounded run: finite metrics, no divergence, |T| <= T_max on both wheels (float64,
    exactly: the applied torque is a clip), and the limit is reached in every run (the
    question is a real one); the unbounded runs never saturate."""
    b = reduced.bounded
    assert b is not None and b.case == R.DEFAULT_BOUNDED
    for c in R.CONTROLLERS:
        assert b.paper[c].n_runs == N_REDUCED
        for m in (b.nominal[c], b.paper[c].metrics):
            assert not np.asarray(m["diverged"]).any(), c
            for k, v in m.items():
                if k != "diverged_at":
                    assert np.all(np.isfinite(np.asarray(v, dtype=np.float64))), (c, k)
            for k in ("peak_torque_R", "peak_torque_L"):
                assert np.all(np.asarray(m[k]) <= LIMIT), (c, k, np.max(m[k]))
            assert np.max(m["peak_torque_R"]) == LIMIT and np.all(m["saturated"] > 0), c
        assert np.all(reduced.paper[c].metrics["saturated"] == 0)
        assert np.all(reduced.nominal[c]["saturated"] == 0)


def test_bounded_claims_are_recorded_apart_with_the_limit_and_the_offset(reduced):
    b = reduced.bounded
    rec = reduced.claims_record()["bounded"]
    json.dumps(rec, allow_nan=False)
    case = rec["case"]
    assert case["robot"]["actuators"] == {"torque_limit": LIMIT}
    paper = W.RobotParams()
    assert case["robot"]["params"] == {k: float(getattr(paper, k))
                                       for k in W.RobotParams.field_names()}
    assert case["offset0"] == [0.1, 0.1, 0.0, 0.0, 0.0]
    assert [c["id"] for c in rec["claims"]] == [f"C{i}" for i in range(1, 8)]
    assert rec["verdicts"] == cl.verdicts(rec["claims"]) == b.verdicts()
    assert set(rec["saturation"]) == set(R.CONTROLLERS)
    # the claims module's records on the bounded metrics; only the torque claims' notes differ
    direct = cl.evaluate_claims(b.nominal, {c: r.metrics for c, r in b.paper.items()})
    for got, ref in zip(rec["claims"], direct, strict=True):
        if got["id"] in R.BOUNDED_CLAIMS:
            assert {**got, "note": ""} == {**ref, "note": ""}
            assert "|T| <= 1 N m per wheel" in got["note"] and "(0.1, 0.1, 0, 0, 0)" in got["note"]
        else:
            assert got == ref
    # with every peak at the limit the peaks tie, and a tie is not "larger"
    c3, c7 = (next(c for c in rec["claims"] if c["id"] == i) for i in ("C3", "C7"))
    if all(v == LIMIT for v in c3["measured"]["median_peak_torque_R_Nm"].values()):
        assert c3["parts"]["peak"] is False and "tie" in c3["note"]
    if all(v == LIMIT for v in c7["measured"]["worst_peak_torque_R_Nm"].values()):
        assert not any(v for k, v in c7["parts"].items() if "peak" in k)
    summary = reduced.summary()["bounded"]
    json.dumps(summary, allow_nan=False)
    assert summary["case"] == case and summary["saturation"] == rec["saturation"]
    for c in R.CONTROLLERS:
        assert summary["controllers"][c]["n_runs"] == N_REDUCED
        assert summary["controllers"][c]["stats"]["peak_torque_R"]["worst"] <= LIMIT
    section = reduced.bounded_markdown()
    assert reduced.claims_markdown().endswith(section)
    assert section.startswith("## Bounded torques: |T| <= 1 N m per wheel, initial offset "
                              "(dX, dY, dtheta, dXdot, dYdot) = (0.1, 0.1, 0, 0, 0)")
    assert section.count("\n| C") == 2 and "\n| C3 |" in section and "\n| C7 |" in section
    assert all(f"\n| {label} |" in section for label in ("FL", "SMC (sign)", "FSMC (exact)"))
    assert f"n = {N_REDUCED} runs" in section


def test_the_unbounded_records_do_not_depend_on_the_bounded_case(reduced, unbounded):
    """reproduce(bounded=None) gives the same numbers, records and table, less the
    bounded section."""
    assert unbounded.bounded is None
    dump = lambda d: json.dumps(d, sort_keys=True, allow_nan=False)  # noqa: E731
    summary, record = reduced.summary(), reduced.claims_record()
    assert summary.pop("bounded") and record.pop("bounded")
    assert dump(summary) == dump(unbounded.summary())
    assert dump(record) == dump(unbounded.claims_record())
    assert reduced.runs_csv() == unbounded.runs_csv()
    md = unbounded.claims_markdown()
    assert reduced.claims_markdown() == md + "\n" + reduced.bounded_markdown()
    assert "Bounded" not in md
    with pytest.raises(ValueError, match="bounded=None"):
        unbounded.bounded_markdown()


@pytest.mark.parametrize("kwargs, fragment", [
    ({"actuators": Actuators()}, "BoundedCase.actuators="),
    ({"actuators": 1.0}, "BoundedCase.actuators=1.0"),
    ({"offset0": (0.1, 0.1)}, "BoundedCase.offset0=(0.1, 0.1)"),
    ({"offset0": (math.nan, 0, 0, 0, 0)}, "BoundedCase.offset0=(nan"),
])
def test_bounded_case_refuses_bad_fields(kwargs, fragment):
    with pytest.raises(ValueError, match=re.escape(fragment)):
        R.BoundedCase(**kwargs)


@pytest.mark.parametrize("kwargs, fragment", [
    ({"n": 0}, "n=0"), ({"seed": -1}, "seed=-1"), ({"chunk": 0}, "chunk=0"),
    ({"settle_time": 50.0}, "settle_time=50.0"), ({"dt": 0.0}, "dt=0.0"),
    ({"ablation_runs": 0}, "ablation_runs=0"), ({"bounded": "x"}, "bounded='x'"),
    ({"bounded": R.BoundedCase(Actuators(torque_limit=0.05))}, "needs a torque of 0.181"),
    ({"sensed": "x"}, "sensed='x'"), ({"sensed": PAPER_REALISTIC}, "sensed=Sensing"),
    # the 100 Hz fix is not a whole number of 4 ms samples
    ({"dt": 0.004, "bounded": None}, "at the control period 0.004 s: SensorSuite.fix.rate="),
])
def test_reproduce_refuses_bad_arguments_before_running(kwargs, fragment, monkeypatch):
    monkeypatch.setattr(R, "evaluate", lambda *a, **k: pytest.fail("ran"))
    monkeypatch.setattr(R, "single_run", lambda *a, **k: pytest.fail("ran"))
    with pytest.raises(ValueError, match=fragment.replace(".", r"\.")):
        R.reproduce(**{"n": 4, **kwargs})


def test_representative_run_is_the_median_of_the_non_diverged_runs():
    m = {"rms_pos": np.array([5.0, 1.0, 9.0, 3.0, 100.0, 2.0]),
         "diverged": np.array([False, False, False, False, True, False])}
    assert R.representative_index(m) == 3  # sorted ok values 1, 2, 3, 5, 9 -> 3
    m["diverged"][:] = True
    assert R.representative_index(m) in range(6)


def _metrics(n: int, **values: float) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(0)
    out = {k: np.full(n, 1e-3) * (1 + 0.01 * rng.standard_normal(n)) for k in METRIC_DOCS}
    for k, v in values.items():
        out[k] = np.full(n, v) * (1 + 0.01 * rng.standard_normal(n))
    out["diverged"] = np.zeros(n, bool)
    out["diverged_at"] = np.full(n, np.inf)
    return out


def _paper_like() -> tuple[dict, dict]:
    """Synthetic numbers shaped like the paper's figures: every claim holds."""
    nominal = {"fl": _metrics(1, rms_pos=1e-6, rms_pos_settled=1e-6, rms_heading_model=1e-6,
                              rms_torque_R=2.0, peak_torque_R=5.0, max_pos_settled=1e-6),
               "smc": _metrics(1, rms_pos=1e-4, rms_pos_settled=1e-4, rms_heading_model=1e-4,
                               rms_torque_R=0.5, peak_torque_R=1.0, max_pos_settled=1e-4),
               "fsmc": _metrics(1, rms_pos=5e-5, rms_pos_settled=5e-5,
                                rms_heading_model=5e-5, rms_torque_R=0.4, peak_torque_R=0.9,
                                max_pos_settled=5e-5)}
    paper = {"fl": _metrics(50, rms_pos_settled=5e-3, rms_torque_R=3.0, peak_torque_R=9.0,
                            max_pos_settled=1e-2, chattering_index=500.0),
             "smc": _metrics(50, rms_pos_settled=5e-4, rms_torque_R=0.6, peak_torque_R=1.5,
                             max_pos_settled=1e-3, chattering_index=300.0,
                             rms_heading_model=1e-3),
             "fsmc": _metrics(50, rms_pos_settled=3e-4, rms_torque_R=0.5, peak_torque_R=1.2,
                              max_pos_settled=6e-4, chattering_index=50.0,
                              rms_heading_model=1e-3)}
    return nominal, paper


def test_claim_logic_on_synthetic_numbers():
    nominal, paper = _paper_like()
    assert all(cl.verdicts(cl.evaluate_claims(nominal, paper)).values())
    # break one thing at a time; exactly that claim fails
    n2, p2 = _paper_like()
    p2["fsmc"]["chattering_index"] *= 10  # FSMC chatters more than SMC
    assert cl.verdicts(cl.evaluate_claims(n2, p2)) == {**dict.fromkeys(cl.CRITERIA, True),
                                                        "C6": False}
    n2, p2 = _paper_like()
    p2["smc"]["diverged"][3] = True  # one diverged SMC run breaks C5 only
    p2["smc"]["rms_pos_settled"][3] = 1e9  # its garbage metric must not leak into stats
    v = cl.verdicts(cl.evaluate_claims(n2, p2))
    assert v == {**dict.fromkeys(cl.CRITERIA, True), "C5": False}
    n2, p2 = _paper_like()
    p2["fl"]["rms_pos_settled"] = p2["smc"]["rms_pos_settled"].copy()  # FL not sensitive
    assert cl.verdicts(cl.evaluate_claims(n2, p2))["C4"] is False
    with pytest.raises(ValueError, match="no controller 'fsmc'"):
        cl.evaluate_claims({"fl": nominal["fl"], "smc": nominal["smc"]}, paper)


@pytest.mark.parametrize("argv, fragments", [
    (["--n", "0"], ["--n=0", ">= 1"]),
    (["--seed", "x"], ["--seed='x'", "integer"]),
    (["--chunk", "-2"], ["--chunk=-2", ">= 1"]),
    (["--wat"], ["unrecognized arguments", "--wat"]),
    ([], ["--out", "required"]),
    (["--bounded-torque", "0"], ["--bounded-torque='0'", "allowed: a finite number > 0 N m"]),
    (["--bounded-torque", "nan"], ["--bounded-torque='nan'", "> 0 N m"]),
    (["--bounded-offset", "0.1"], ["--bounded-offset='0.1'", "2 numbers"]),
    (["--no-bounded", "--bounded-torque", "2"], ["--no-bounded", "one of them"]),
    (["--bounded-torque", "0.05"], ["needs a torque of 0.181 N m", "torque_limit=0.05"]),
    (["--sensed", "ideal"], ["--sensed='ideal' is the ideal chain", "paper-realistic"]),
    (["--sensed", "paper"], ["--sensed='paper' is neither a sensing preset nor a sensing "
                             "file", "allowed: a sensing preset (paper-realistic)"]),
    (["--sensed", "missing.toml"], ["--sensed: sensing file 'missing.toml' does not exist"]),
    (["--no-sensed", "--sensed", "paper-realistic"], ["--no-sensed", "one of them"]),
])
def test_reproduce_cli_bad_options(argv, fragments, tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(rp, "reproduce", lambda *a, **k: pytest.fail("ran"))
    rc = rp.cli([*argv, "--out", str(tmp_path / "o")] if argv else argv)
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and "tuning.reproduce: error:" in err
    for frag in fragments:
        assert frag in err


def test_reproduce_cli_refuses_a_non_empty_out(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(rp, "reproduce", lambda *a, **k: pytest.fail("ran"))
    (tmp_path / "keep.txt").write_text("x")
    assert rp.cli(["--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "not empty" in err and "--overwrite" in err


def test_reproduce_cli_refuses_an_infeasible_limit_before_writing(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(rp, "reproduce", lambda *a, **k: pytest.fail("ran"))
    assert rp.cli(["--out", str(tmp_path / "o"), "--bounded-torque", "0.1"]) == 2
    assert capsys.readouterr().err.count("\n") == 1 and not (tmp_path / "o").exists()


class _Stop(Exception):
    pass


@pytest.mark.parametrize("argv, expected", [
    ([], R.DEFAULT_BOUNDED),
    (["--no-bounded"], None),
    (["--bounded-torque", "0.5", "--bounded-offset", "0.2,-0.1"],
     R.BoundedCase(Actuators(torque_limit=0.5), (0.2, -0.1, 0.0, 0.0, 0.0))),
    (["--bounded-offset", "0,0"], R.BoundedCase(Actuators(torque_limit=1.0), (0, 0, 0, 0, 0))),
    (["--bounded-torque", "2"], R.BoundedCase(Actuators(torque_limit=2.0))),
])
def test_reproduce_cli_bounded_options_reach_reproduce(argv, expected, tmp_path, monkeypatch):
    seen = {}

    def fake(*args, **kwargs):
        seen.update(kwargs)
        raise _Stop

    monkeypatch.setattr(rp, "reproduce", fake)
    with pytest.raises(_Stop):
        rp.main([*argv, "--out", str(tmp_path / "o")])
    assert seen["bounded"] == expected


def test_reproduce_cli_writes_both_tables(reduced, tmp_path, capsys, monkeypatch):
    """The program writes what the reproduction returns, the bounded section included,
    and prints the bounded table after the first one."""
    monkeypatch.setattr(rp, "reproduce", lambda *a, **k: reduced)
    out = tmp_path / "o"
    assert rp.main(["--out", str(out), "--quick"]) == 0
    printed = capsys.readouterr().out
    roundtrip = lambda d: json.loads(json.dumps(d))  # noqa: E731
    assert (out / "claims.md").read_text() == reduced.claims_markdown()
    assert json.loads((out / "claims.json").read_text()) == roundtrip(reduced.claims_record())
    summary = json.loads((out / "summary.json").read_text())
    assert summary["bounded"] == roundtrip(reduced.summary()["bounded"])
    assert (out / "runs.csv").read_text() == reduced.runs_csv()
    assert printed.index("Claims of section V") < printed.index("Bounded torques (|T| <= 1 N m")
    assert "verdicts, bounded: C1 " in printed


# ------------------------------------------------------------------------- sensed case
def _cells(md: str, first: str) -> list[str]:
    """The cells of the Markdown row that starts with ``| first |``."""
    row = next(line for line in md.splitlines() if line.startswith(f"| {first} |"))
    return [c.strip() for c in re.split(r"(?<!\\)\|", row)[1:-1]]


def test_sensed_case_records_have_every_claim_and_the_estimates_errors(sensed):
    sd = sensed.sensed
    assert sd is not None and sd.case == R.DEFAULT_SENSED
    assert sd.case.sensing == PAPER_REALISTIC
    rec = sensed.claims_record()["sensed"]
    json.dumps(rec, allow_nan=False)
    assert [c["id"] for c in rec["claims"]] == [f"C{i}" for i in range(1, 8)]
    assert rec["verdicts"] == cl.verdicts(rec["claims"]) == sd.verdicts()
    assert Sensing.from_dict(rec["case"]["sensing"]) == PAPER_REALISTIC
    assert rec["case"]["describe"] == "encoders+gyro+fix, ekf"
    assert sensed.config()["sensing"] == "ideal, passthrough"
    # the claims module's records on the sensed metrics; C6/C7 notes gain the estimate's
    direct = cl.evaluate_claims(sd.nominal, {c: r.metrics for c, r in sd.paper.items()})
    for got, ref in zip(rec["claims"], direct, strict=True):
        assert {**got, "note": ""} == {**ref, "note": ""}
        if got["id"] in R.SENSED_CLAIMS:
            assert got["note"].startswith(ref["note"]) and "estimate" in got["note"]
        else:
            assert got["note"] == ref["note"]
    # the estimate's errors: present on the sensed runs only, finite and > 0 (the sensors
    # are noisy even on 'nominal'), and the summary's medians are those of the runs
    errs = rec["estimate_errors"]
    for c in R.CONTROLLERS:
        assert sd.paper[c].n_runs == N_REDUCED
        for m in (sd.nominal[c], sd.paper[c].metrics):
            assert not np.asarray(m["diverged"]).any()
            for k, _, _ in R.ESTIMATE_METRICS:
                v = np.asarray(m[k], dtype=np.float64)
                assert np.all(np.isfinite(v)) and np.all(v > 0), (c, k)
        assert "rms_estimate_pos" not in sensed.paper[c].metrics
        assert "rms_estimate_pos" not in sensed.nominal[c]
        pos = np.asarray(sd.paper[c].metrics["rms_estimate_pos"])
        assert errs[c]["paper_median_rms_estimate_pos_m"] == pytest.approx(np.median(pos))
        assert errs[c]["nominal_rms_estimate_pos_m"] == pytest.approx(
            float(sd.nominal[c]["rms_estimate_pos"][0]))
    summary = sensed.summary()["sensed"]
    json.dumps(summary, allow_nan=False)
    assert summary["case"] == rec["case"] and summary["estimate_errors"] == errs
    for c in R.CONTROLLERS:
        assert summary["controllers"][c]["n_runs"] == N_REDUCED
        assert "rms_estimate_pos" in summary["controllers"][c]["stats"]


def test_sensed_runs_are_the_chains_runs_on_the_same_keys(sensed):
    """Run 0 of the sensed 'paper' ensemble, re-simulated alone with the chain and key 0:
    the same metrics, and the estimate's position error re-derived in NumPy from its
    recorded estimate; the sensing changed what the controller did."""
    fl, gains, _ = sensed.entries["fl"]
    traj = R.single_run(fl, gains, get_scenario("paper"), sensed.keys[0], sensed.robot,
                        sensed.reference, R.T_FINAL, R.DT, None, PAPER_REALISTIC)
    m = sensed.sensed.paper["fl"].metrics
    got = summarise(traj, R.SETTLE)
    for k in ("rms_pos", "rms_torque_R", "chattering_index", "rms_estimate_pos"):
        np.testing.assert_allclose(np.asarray(got[k]), m[k][0], rtol=1e-9, err_msg=k)
    d = np.asarray(traj.estimate)[:, 0:2] - np.asarray(traj.state)[:, 0:2]
    np.testing.assert_allclose(np.sqrt(np.mean(np.sum(d ** 2, axis=1))),
                               m["rms_estimate_pos"][0], rtol=1e-9)
    ideal = sensed.paper["fl"].metrics
    assert not np.allclose(m["chattering_index"], ideal["chattering_index"], rtol=1e-3)


def test_sensed_section_shows_both_verdicts_and_the_numbers(sensed):
    section = sensed.sensed_markdown()
    assert sensed.claims_markdown().endswith(section)
    assert section.startswith("## Sensing: ideal vs encoders+gyro+fix, ekf")
    assert f"n = {N_REDUCED} runs" in section
    ideal, real = sensed.verdicts(), sensed.sensed.verdicts()
    word = lambda v: "**yes**" if v else "**no**"  # noqa: E731
    for cid in cl.CRITERIA:
        cells = _cells(section, cid)
        assert cells[2] == word(ideal[cid])
        assert cells[3] == word(real[cid]) + (" (changed)" if real[cid] != ideal[cid] else "")
    # the numbers of C6 and C7, per chain and controller, are the claim records' measured
    recs = [{c["id"]: c for c in sensed.claims}, {c["id"]: c for c in sensed.sensed.claims}]
    for first, cid, key, scale in (("C6 (c) chattering", "C6",
                                    "median_chattering_index_Nm_per_s", 1.0),
                                   ("C6 (a) spread", "C6", "p95_rms_pos_settled_m", 1e3),
                                   ("C7 RMS torque", "C7", "median_rms_torque_R_Nm", 1.0)):
        cells = _cells(section, first)[2:]
        assert len(cells) == 2 * len(R.CONTROLLERS)
        for i, r in enumerate(recs):
            for j, c in enumerate(R.CONTROLLERS):
                v = r[cid]["measured"][key].get(c)
                cell = cells[i * len(R.CONTROLLERS) + j]
                assert cell.split(" ")[0] == ("-" if v is None else f"{scale * v:.3g}")
        if cid == "C6":
            part = {"C6 (c) chattering": "c_chattering", "C6 (a) spread": "a_spread"}[first]
            assert cells[2].endswith("(yes)" if recs[0]["C6"]["parts"][part] else "(no)")
    for c in ("FL", "SMC (sign)", "FSMC (exact)"):
        assert f"\n| {c} |" in section  # the estimate's errors, one row per controller
    assert "the position fix alone has 2.83 mm RMS" in section


def test_the_first_table_does_not_depend_on_the_sensed_case(sensed, unbounded):
    sensed_off = unbounded
    assert sensed_off.sensed is None
    dump = lambda d: json.dumps(d, sort_keys=True, allow_nan=False)  # noqa: E731
    summary, record = sensed.summary(), sensed.claims_record()
    assert summary.pop("sensed") and record.pop("sensed")
    assert dump(summary) == dump(sensed_off.summary())
    assert dump(record) == dump(sensed_off.claims_record())
    assert sensed.runs_csv() == sensed_off.runs_csv()
    md = sensed_off.claims_markdown()
    assert sensed.claims_markdown() == md + "\n" + sensed.sensed_markdown()
    assert "## Sensing" not in md
    for c in R.CONTROLLERS:  # the first table's runs themselves, bit for bit
        np.testing.assert_array_equal(sensed.representative_trajectories[c].torque,
                                      sensed_off.representative_trajectories[c].torque)
        np.testing.assert_array_equal(sensed.nominal_trajectories[c].torque,
                                      sensed_off.nominal_trajectories[c].torque)
    with pytest.raises(ValueError, match="sensed=None"):
        sensed_off.sensed_markdown()


@pytest.mark.parametrize("sensing, fragment", [
    (Sensing(), "SensedCase.sensing=Sensing(sensors=IdealSensors()"),
    ("ekf", "SensedCase.sensing='ekf'"),
    (None, "SensedCase.sensing=None"),
])
def test_sensed_case_refuses_the_ideal_chain_and_non_sensing(sensing, fragment):
    with pytest.raises(ValueError, match=re.escape(fragment)) as err:
        R.SensedCase(sensing)
    assert "allowed: a wmrjax.sensing.Sensing other than the ideal chain" in str(err.value)
    R.SensedCase(Sensing(delay=1))  # ideal sensors, but delayed: not the ideal chain


def test_reproduce_cli_sensed_options_reach_reproduce(tmp_path, monkeypatch):
    seen = {}

    def fake(*args, **kwargs):
        seen.update(kwargs)
        raise _Stop

    monkeypatch.setattr(rp, "reproduce", fake)
    file = tmp_path / "sensing.json"
    file.write_text(json.dumps({"estimator": "passthrough", "delay": 2,
                                "encoders": {"counts_per_rev": 1024, "speed": "difference"},
                                "fix": {"rate": 50.0, "latency": 0.02,
                                        "std": [0.001, 0.001, 0.005]}}))
    want = R.SensedCase(Sensing(SensorSuite(Encoders(1024, "difference"), None,
                                            PositionFix(50.0, 0.02, (0.001, 0.001, 0.005))),
                                PassThrough(), delay=2))
    for argv, expected in (([], R.DEFAULT_SENSED), (["--no-sensed"], None),
                           (["--sensed", "paper-realistic"], R.DEFAULT_SENSED),
                           (["--sensed", str(file)], want)):
        seen.clear()
        with pytest.raises(_Stop):
            rp.main([*argv, "--out", str(tmp_path / "o")])
        assert seen["sensed"] == expected, argv


def test_reproduce_cli_refuses_bad_sensing_files(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(rp, "reproduce", lambda *a, **k: pytest.fail("ran"))
    ideal, fast = tmp_path / "ideal.toml", tmp_path / "fast.toml"
    ideal.write_text('sensors = "ideal"\n')
    fast.write_text('estimator = "ekf"\n[encoders]\ncounts_per_rev = 2048\n'
                    '[fix]\nrate = 300.0\n')  # 300 Hz: not a whole number of 1 ms samples
    for path, frag in ((ideal, "is the ideal chain"),
                       (fast, "at the control period 0.001 s")):
        assert rp.cli(["--out", str(tmp_path / "o"), "--sensed", str(path)]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "--sensed" in err and frag in err, err
    assert not (tmp_path / "o").exists()


def test_reproduce_cli_writes_the_sensed_section(sensed, tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(rp, "reproduce", lambda *a, **k: sensed)
    out = tmp_path / "o"
    assert rp.main(["--out", str(out), "--quick", "--no-bounded"]) == 0
    printed = capsys.readouterr().out
    roundtrip = lambda d: json.loads(json.dumps(d))  # noqa: E731
    assert (out / "claims.md").read_text() == sensed.claims_markdown()
    assert json.loads((out / "claims.json").read_text())["sensed"] == roundtrip(
        sensed.claims_record()["sensed"])
    summary = json.loads((out / "summary.json").read_text())
    assert summary["sensed"] == roundtrip(sensed.summary()["sensed"])
    assert (out / "runs.csv").read_text() == sensed.runs_csv()
    assert printed.index("Claims of section V") < printed.index(
        "Sensed (encoders+gyro+fix, ekf):")
    v, w = sensed.verdicts(), sensed.sensed.verdicts()
    yn = lambda b: "yes" if b else "no"  # noqa: E731
    assert ("verdicts, ideal -> encoders+gyro+fix, ekf: "
            + ", ".join(f"{k} {yn(v[k])} -> {yn(w[k])}" for k in v)) in printed

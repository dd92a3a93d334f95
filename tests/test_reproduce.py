"""The paper reproduced: the claims table on a reduced ensemble (its verdicts must agree
with the full ``python -m tuning.reproduce`` run), the representative runs, the records
written from it, the degradation of FL under the ``paper`` scenario, the claim logic
itself, and the command line's errors."""

from __future__ import annotations

import json

import numpy as np
import pytest

import wmrjax as W
from tuning import reproduce as rp
from wmrjax.analysis import claims as cl
from wmrjax.analysis import reproduction as R
from wmrjax.analysis.metrics import METRIC_DOCS, summarise
from wmrjax.analysis.statistics import stats_over_runs
from wmrjax.montecarlo import ensemble_metrics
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
    return R.reproduce(N_REDUCED, seed=0, chunk=N_REDUCED, progress=False)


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


@pytest.mark.parametrize("kwargs, fragment", [
    ({"n": 0}, "n=0"), ({"seed": -1}, "seed=-1"), ({"chunk": 0}, "chunk=0"),
    ({"settle_time": 50.0}, "settle_time=50.0"), ({"dt": 0.0}, "dt=0.0"),
    ({"ablation_runs": 0}, "ablation_runs=0"),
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

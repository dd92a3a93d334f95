"""The tuner: gradients vs finite differences, determinism, kill-and-resume, divergence."""

import csv
import io
import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from tuning.optimise import build_parser, config_from_args
from wmrjax.tune import TuneConfig, Tuner

ROOT = Path(__file__).resolve().parents[1]


def _config(*argv):
    """The TuneConfig the command line gives (what the program runs)."""
    return config_from_args(build_parser().parse_args(list(argv)))


@pytest.mark.parametrize("ctrl,mode", [("smc", "reverse"), ("fsmc", "forward"),
                                       ("fl", "reverse")])
def test_training_gradient_matches_finite_differences(ctrl, mode):
    c = TuneConfig(ctrl=ctrl, horizon=0.5, batch=2, heldout=2, grad_mode=mode,
                   control_period=0.002, dtype="float64")
    tuner = Tuner(c)
    norms = {"track": 1e-3, "heading": 1e-2, "chatter": 10.0, "effort": 0.5}
    keys = tuner.batch_keys(3)
    temp = tuner.temperature(0)
    (loss, _), grad = tuner.value_and_grad(tuner.z0, keys, temp, norms)

    def f(z):
        return float(tuner.value_and_grad(z, keys, temp, norms)[0][0])

    assert np.isfinite(float(loss))
    for name, g in grad.items():
        for j in range(2):
            h = 1e-5
            zp = {k: np.array(v, dtype=float) for k, v in tuner.z0.items()}
            zm = {k: np.array(v, dtype=float) for k, v in tuner.z0.items()}
            zp[name][j] += h
            zm[name][j] -= h
            fd = (f(zp) - f(zm)) / (2 * h)
            assert float(g[j]) == pytest.approx(fd, rel=1e-4, abs=1e-9), (name, j)


def _run(out, *extra, timeout=600):
    cmd = [sys.executable, "-m", "tuning.optimise", "--ctrl", "fl", "--horizon", "0.5",
           "--batch", "2", "--iters", "8", "--heldout", "2", "--eval-every", "4",
           "--checkpoint-every", "2", "--no-plots", "--out", str(out), *extra]
    env = {**os.environ, "WMRJAX_NO_PROGRESS": "1"}
    return subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True,
                          timeout=timeout)


def _gains(out):
    return json.loads((Path(out) / "gains.json").read_text())["controllers"]["fl"]["gains"]


KILL_ARGS = ["--ctrl", "fl", "--horizon", "4", "--batch", "8", "--iters", "40",
             "--heldout", "2", "--eval-every", "10", "--checkpoint-every", "3", "--no-plots"]


@pytest.mark.slow
def test_kill_and_resume_reaches_the_same_gains(tmp_path):
    """SIGKILL at random moments, several times, then --resume: the final gains and history
    equal those of an uninterrupted run with the same seed."""
    from wmrjax.tune.checkpoint import load_checkpoint

    env = {**os.environ, "WMRJAX_NO_PROGRESS": "1"}
    ref = tmp_path / "uninterrupted"
    r = subprocess.run([sys.executable, "-m", "tuning.optimise", *KILL_ARGS, "--out", str(ref)],
                       cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    out = tmp_path / "killed"
    rng = random.Random(0)
    kills, resumed_from = 0, []
    for attempt in range(40):
        ck = out / "checkpoint.npz"
        if ck.exists():
            resumed_from.append(load_checkpoint(ck)[0]["iteration"])
        flag = ["--resume"] if ck.exists() else []
        p = subprocess.Popen([sys.executable, "-m", "tuning.optimise", *KILL_ARGS, "--out",
                              str(out), *flag], cwd=ROOT, env=env, stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True)
        if kills < 3 and attempt < 30:
            # Kill at a random moment after the run has made progress past its last
            # checkpoint (so kills land mid-run, not only during start-up).
            start_iter = resumed_from[-1] if resumed_from else -1
            deadline = time.time() + 300
            while p.poll() is None and time.time() < deadline:
                time.sleep(0.1)
                try:
                    if load_checkpoint(ck)[0]["iteration"] > start_iter:
                        break
                except ValueError:
                    pass  # not written yet
            time.sleep(rng.uniform(0.0, 0.8))
            if p.poll() is None:
                p.kill()
                kills += 1
                p.wait()
                continue
        _, err = p.communicate(timeout=600)
        assert p.returncode == 0, err
        if (out / "gains.json").exists():
            break
    assert kills >= 1
    assert any(i > 0 for i in resumed_from), resumed_from  # some kill hit mid-run
    assert _gains(out) == _gains(ref)
    ref_hist = [ln.split(",")[:3] for ln in (ref / "history.csv").read_text().splitlines()]
    out_hist = [ln.split(",")[:3] for ln in (out / "history.csv").read_text().splitlines()]
    assert out_hist == ref_hist  # iteration, loss, grad norm: the same trajectory


def test_same_seed_same_gains_and_existing_out_refused(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    assert _run(a).returncode == 0
    assert _run(b).returncode == 0
    assert _gains(a) == _gains(b)
    r = _run(a)
    assert r.returncode == 2 and "--overwrite" in r.stderr and r.stderr.count("\n") == 1


def test_corrupted_checkpoint_is_reported(tmp_path):
    out = tmp_path / "run"
    assert _run(out).returncode == 0
    good = (out / "gains.json").read_bytes()
    ck = out / "checkpoint.npz"
    ck.write_bytes(ck.read_bytes()[:-100])
    r = _run(out, "--resume")
    assert r.returncode == 2 and "truncated or corrupted" in r.stderr
    assert (out / "gains.json").read_bytes() == good


def test_diverging_runs_are_penalised_and_gains_stay_finite(tmp_path):
    """k_d T = 2 at the nominal mass: a sampled PD loop on the edge of stability, so the
    runs whose true mass is below nominal (half of the 'paper' scenario's draws) diverge.
    The tuner counts them, penalises them, and writes finite gains."""
    init = tmp_path / "init.json"
    init.write_text(json.dumps({"format": "wmrjax-gains/1", "controllers": {"fl": {
        "gains": {"kp": [25.0, 25.0], "kd": [100.0, 100.0]}}}}))
    out = tmp_path / "div"
    cmd = [sys.executable, "-m", "tuning.optimise", "--ctrl", "fl", "--horizon", "2",
           "--batch", "8", "--iters", "4", "--heldout", "8", "--eval-every", "2",
           "--control-period", "0.02", "--no-plots", "--init", str(init), "--out", str(out)]
    r = subprocess.run(cmd, cwd=ROOT, env={**os.environ, "WMRJAX_NO_PROGRESS": "1"},
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    g = _gains(out)
    assert all(np.isfinite(v).all() for v in g.values())
    rows = list(csv.DictReader(io.StringIO((out / "history.csv").read_text())))
    assert sum(int(row["diverged"]) for row in rows) > 0  # the case is not vacuous
    assert all(np.isfinite(float(row["loss"])) for row in rows)


@pytest.mark.parametrize("argv,match", [
    (["--ctrl", "pid"], "--ctrl='pid'"),
    (["--ctrl", "fl", "--iters", "0"], "--iters=0"),
    (["--ctrl", "fl", "--batch", "-2"], "--batch=-2"),
    (["--ctrl", "fl", "--method", "bfgs"], "--method='bfgs'"),
    (["--ctrl", "fl", "--grad-mode", "sideways"], "--grad-mode='sideways'"),
    (["--ctrl", "fl", "--objective", "max"], "--objective='max'"),
    (["--ctrl", "fl", "--alpha", "1.5"], "--alpha=1.5"),
    (["--ctrl", "fl", "--lr", "-1"], "--lr=-1"),
    (["--ctrl", "fl", "--horizon", "0"], "--horizon=0"),
    (["--ctrl", "fl", "--dt", "0.003", "--control-period", "0.004"], "whole multiple"),
    (["--ctrl", "fl", "--w-track", "-1"], "cost weight track"),
    (["--ctrl", "fl", "--scenario", "mars"], "mars"),
    (["--ctrl", "fl", "--reference", "square"], "--reference='square'"),
    (["--ctrl", "smc", "--switch", "bang"], "--switch='bang'"),
])
def test_bad_options(argv, match):
    from wmrjax.cli.parsing import CliError

    with pytest.raises((CliError, ValueError), match=match.replace("(", r"\(")):
        _config(*argv)


def test_ctrl_is_required_unless_resuming(tmp_path):
    r = subprocess.run([sys.executable, "-m", "tuning.optimise", "--out", str(tmp_path / "x")],
                       cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "--ctrl is required" in r.stderr
    assert not (tmp_path / "x").exists()


def test_bad_option_via_cli_is_one_line_exit_2(tmp_path):
    r = subprocess.run([sys.executable, "-m", "tuning.optimise", "--ctrl", "fl", "--iters", "0",
                        "--out", str(tmp_path / "x")], cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 2
    assert r.stderr.count("\n") == 1 and "--iters=0" in r.stderr
    assert not (tmp_path / "x").exists()


@pytest.mark.slow
def test_sigint_stops_cleanly_after_saving(tmp_path):
    from wmrjax.tune.checkpoint import load_checkpoint

    env = {**os.environ, "WMRJAX_NO_PROGRESS": "1"}
    out = tmp_path / "int"
    p = subprocess.Popen([sys.executable, "-m", "tuning.optimise", *KILL_ARGS, "--out", str(out)],
                         cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True)
    deadline = time.time() + 300
    while time.time() < deadline and p.poll() is None:
        time.sleep(0.1)
        try:
            if load_checkpoint(out / "checkpoint.npz")[0]["iteration"] > 0:
                break
        except ValueError:
            pass
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=300)
    if p.returncode == 0:  # finished before the signal landed: nothing to check
        pytest.skip("run finished before SIGINT")
    assert p.returncode == 130, err
    assert "--resume" in err
    state, _ = load_checkpoint(out / "checkpoint.npz")
    assert state["iteration"] >= 1
    assert not (out / "gains.json").exists()
    # the command it prints continues the run as it is, with no other option
    again = err.rsplit("continue with: ", 1)[1].splitlines()[0].split()
    assert again[:3] == [sys.executable.rsplit("/", 1)[-1], "-m", "tuning.optimise"] or \
        again[:3] == ["python", "-m", "tuning.optimise"]
    r = subprocess.run([sys.executable, *again[1:]], cwd=ROOT, env=env, capture_output=True,
                       text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    assert (out / "gains.json").exists()


def test_random_search_keeps_its_incumbent_on_common_keys(tmp_path):
    """Random search: each generation's winner is chosen among the incumbent and the new
    candidates on the *same* keys, and ``best_cost`` is the winner's cost on that batch
    (recomputed here independently)."""
    from tqdm import tqdm

    from wmrjax.tune.run import _blackbox, _State

    c = TuneConfig(ctrl="fl", method="random", horizon=0.2, batch=2, popsize=3, budget=16,
                   heldout=2, eval_every=99, dtype="float64")
    tu = Tuner(c)
    norms = tu.norms()
    state = _State(record={"iteration": 0, "rollouts": 0, "history": [], "heldout_curve": [],
                           "norms": norms, "wall_s": 0.0},
                   z={k: np.asarray(v) for k, v in tu.z0.items()})
    for it in range(2):
        before = {k: np.asarray(v) for k, v in state.z.items()}
        tu.config = c.replace(budget=8 * (it + 1))  # one more generation of (3 + 1) x 2
        _blackbox(tu, state, lambda s: None, tqdm(disable=True))
        z = {k: np.asarray(v)[None] for k, v in state.z.items()}
        again = float(np.asarray(tu.population_cost(z, tu.batch_keys(it), norms))[0])
        assert state.record["best_cost"] == pytest.approx(again, rel=1e-9)
        z_prev = {k: v[None] for k, v in before.items()}
        prev = float(np.asarray(tu.population_cost(z_prev, tu.batch_keys(it), norms))[0])
        assert state.record["best_cost"] <= prev + 1e-12  # the incumbent can only be beaten
    assert state.record["rollouts"] == 2 * 4 * 2  # (popsize + incumbent) x batch, 2 gens

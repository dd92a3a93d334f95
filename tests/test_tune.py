"""``wmrjax.tune`` as a library: the config's validation, a run that writes nothing,
interrupt-and-resume in-process for every method, and checkpoints that are data only."""

import dataclasses
import io
import json
import os
import pickle
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from wmrjax.controllers import FLGains
from wmrjax.tune import ConfigError, CostWeights, Interrupted, TuneConfig, Tuner, tune
from wmrjax.tune.checkpoint import FORMAT, load_checkpoint, save_checkpoint

ROOT = Path(__file__).resolve().parents[1]

# A short, cheap run of each method (float64, FL: two gains).
FAST = dict(ctrl="fl", horizon=0.5, batch=2, heldout=2, eval_every=2, checkpoint_every=1,
            popsize=3, dtype="float64")


def _gains(result):
    return {f.name: np.asarray(getattr(result.gains, f.name))
            for f in dataclasses.fields(result.gains)}


def test_the_issue_example_runs_in_a_plain_session_and_writes_nothing(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    result = tune(TuneConfig(ctrl="fsmc", iters=2, batch=2, horizon=2.0, heldout=4),
                  progress=False)
    assert list(tmp_path.iterdir()) == []
    assert type(result.gains).__name__ == "FSMCGains"
    assert [h["iteration"] for h in result.history] == [0, 1]
    assert result.rollouts == 4 and result.grad_mode == "reverse"
    assert result.heldout_curve[0]["rollouts"] == 0
    assert result.heldout_curve[0]["cost"] == result.heldout_before["cost"]
    assert set(result.heldout_after) == {"cost", "diverged", "track", "heading", "chatter",
                                         "effort"}
    assert np.isfinite(result.heldout_after["cost"])


def test_the_run_precision_is_the_configs_not_the_process_default():
    """This suite runs with x64 on; a float32 config still computes in float32."""
    import jax.numpy as jnp

    assert jnp.zeros(1).dtype == jnp.float64
    for dtype in ("float32", "float64"):
        tu = Tuner(TuneConfig(**{**FAST, "dtype": dtype}))
        assert tu.z0["kp"].dtype == dtype
        norms = {"track": 1.0, "heading": 1.0, "chatter": 1.0, "effort": 1.0}
        (loss, _), grad = tu.value_and_grad(tu.z0, tu.batch_keys(0), 1.0, norms)
        assert loss.dtype == dtype and grad["kp"].dtype == dtype


@pytest.mark.parametrize("change,field", [
    (dict(ctrl="pid"), "ctrl"),
    (dict(iters=0), "iters"),
    (dict(batch=-1), "batch"),
    (dict(batch=2.5), "batch"),
    (dict(method="bfgs"), "method"),
    (dict(lr=float("nan")), "lr"),
    (dict(horizon=0.0), "horizon"),
    (dict(dt=-1e-3), "dt"),
    (dict(control_period=0.0015), "control_period"),
    (dict(objective="max"), "objective"),
    (dict(alpha=1.0), "alpha"),
    (dict(grad_mode="sideways"), "grad_mode"),
    (dict(inputs="files"), "inputs"),
    (dict(heldout=0), "heldout"),
    (dict(seed=-1), "seed"),
    (dict(dtype="float16"), "dtype"),
    (dict(devices=0), "devices"),
    (dict(temperature=(1.0, -1.0)), "temperature"),
    (dict(tuned=("kp", "nope")), "tuned"),
    (dict(reference="square"), "reference"),
    (dict(scenario="mars"), "scenario"),
    (dict(options={"switch": "bang"}), "options"),
    (dict(init=FLGains()), "init"),  # FL gains for an FSMC run
    (dict(method="cmaes", popsize=1), "popsize"),
])
def test_bad_fields_are_one_error_naming_the_field(change, field):
    base = dict(ctrl="fsmc")
    if change.get("options"):
        base["ctrl"] = "smc"
    with pytest.raises(ConfigError) as err:
        TuneConfig(**{**base, **change})
    assert err.value.field == field
    assert str(err.value).startswith(f"TuneConfig.{field}")
    assert "\n" not in str(err.value)
    assert err.value.for_flag().startswith("--" + field.replace("_", "-"))


def test_a_single_adam_iteration_runs():
    """One iteration: the warm-up takes it, and the schedule still has a cosine part."""
    result = tune(TuneConfig(**{**FAST, "iters": 1}), progress=False)
    assert len(result.history) == 1 and result.rollouts == FAST["batch"]


def test_bad_weights_name_the_weight():
    with pytest.raises(ValueError, match="cost weight chatter"):
        TuneConfig(ctrl="fl", weights={"chatter": -1.0})


def test_defaults_resolve_per_controller_and_round_trip_through_json():
    c = TuneConfig(ctrl="smc", options={"switch": "tanh"},
                   init=dataclasses.replace(TuneConfig(ctrl="smc").controller().default_gains(),
                                            kp=np.array([12.0, 11.0])))
    assert (c.iters, c.batch, c.horizon, c.temperature) == (40, 16, 40.0, (0.05, 0.002))
    assert c.tuned == ("kp", "ki", "kd", "rho", "phi")  # phi: a smooth law
    assert c.budget == c.iters * c.batch and c.control_period == c.dt
    d = json.loads(json.dumps(c.to_dict()))
    back = TuneConfig.from_dict(d)
    assert back.to_dict() == c.to_dict()
    np.testing.assert_array_equal(back.init.kp, [12.0, 11.0])
    with pytest.raises(ValueError, match="unknown key"):
        TuneConfig.from_dict({**d, "colour": "red"})


def test_tuners_that_differ_only_in_values_share_their_compiled_programs():
    """Weights, initial gains, plant, seed (training and held-out keys) are traced
    arguments, not closure constants: a second tuner of the same structure compiles
    nothing, and the values still reach the programs."""
    norms = {"track": 1.0, "heading": 1.0, "chatter": 1.0, "effort": 1.0}
    a = Tuner(TuneConfig(**FAST))
    la = float(a.value_and_grad(a.z0, a.batch_keys(0), 1.0, norms)[0][0])
    ha = a.heldout_report(a.z0, norms)
    programs = (a.value_and_grad._cache_size(), a.heldout_cost._cache_size())
    init = dataclasses.replace(a.template, kp=np.array([20.0, 30.0]))
    b = Tuner(TuneConfig(**{**FAST, "seed": 7}, weights=CostWeights(chatter=4.0), init=init,
                         robot=a.nominal.replace(M=9.5)))
    lb = float(b.value_and_grad(b.z0, b.batch_keys(0), 1.0, norms)[0][0])
    hb = b.heldout_report(b.z0, norms)
    assert (b.value_and_grad._cache_size(), b.heldout_cost._cache_size()) == programs
    assert lb != la and hb["cost"] != ha["cost"]
    # ... and the same HLO text, whatever the values
    args = (a.z0, a.batch_keys(0), 1.0, norms)
    assert a.value_and_grad.lower(*args).as_text() == b.value_and_grad.lower(*args).as_text()
    # the weights bound into b reach its cost: b's loss with a's inputs is another number
    assert float(b.value_and_grad(*args)[0][0]) != la


def _stop_at(at):
    """A ``Tuner.batch_keys`` that raises KeyboardInterrupt at iteration ``at``."""
    orig = Tuner.batch_keys

    def batch_keys(tuner, iteration):
        if iteration == at:
            raise KeyboardInterrupt
        return orig(tuner, iteration)

    return batch_keys


@pytest.mark.parametrize("method,budget", [("adam", None), ("cmaes", 3 * 3 * 2),
                                           ("random", 3 * (3 + 1) * 2)])
def test_interrupted_then_resumed_reaches_the_uninterrupted_result(method, budget, tmp_path,
                                                                   monkeypatch):
    """Ctrl-C in the third iteration / generation, then ``resume=True``: the same gains,
    history and held-out figures, bit for bit (CMA-ES replayed from its recorded
    generations, random search from its saved bit-generator state)."""
    config = TuneConfig(**FAST, method=method, iters=4, budget=budget)
    assert config.steps == (4 if method == "adam" else 3)
    whole = tune(config, progress=False)
    out = tmp_path / "run"
    with monkeypatch.context() as m:
        m.setattr(Tuner, "batch_keys", _stop_at(2))
        with pytest.raises(Interrupted) as stop:
            tune(config, out=out, progress=False, plots=False)
    assert stop.value.iteration == 2 and stop.value.out == out
    state, _ = load_checkpoint(out / "checkpoint.npz")
    assert state["iteration"] == 2 and not (out / "gains.json").exists()
    with pytest.raises(ValueError, match="not empty"):
        tune(config, out=out, progress=False)  # neither resume nor overwrite
    with pytest.raises(ValueError, match="seed"):
        tune(config.replace(seed=1), out=out, resume=True, progress=False)
    resumed = tune(config, out=out, resume=True, progress=False, plots=False)
    for k, v in _gains(whole).items():
        np.testing.assert_array_equal(_gains(resumed)[k], v, err_msg=k)
    strip = [{k: v for k, v in h.items() if k != "wall_s"} for h in whole.history]
    assert [{k: v for k, v in h.items() if k != "wall_s"} for h in resumed.history] == strip
    assert resumed.heldout_after == whole.heldout_after
    assert resumed.rollouts == whole.rollouts
    saved = json.loads((out / "gains.json").read_text())
    assert saved["config"] == config.to_dict()
    assert {"history.csv", "heldout.csv", "checkpoint.npz", "gains.json"} <= {
        p.name for p in out.iterdir()}


# --------------------------------------------------------------------------- checkpoints
class _Evil:
    """Unpickling this writes a marker file: loading a pickle would run code."""

    marker = None

    def __reduce__(self):
        return (Path.write_text, (Path(self.marker), "pwned"))


def _evil_pickle(tmp_path):
    _Evil.marker = str(tmp_path / "marker")
    return pickle.dumps(_Evil())


def test_a_pickle_is_refused_without_running_it(tmp_path):
    ck = tmp_path / "checkpoint.npz"
    ck.write_bytes(_evil_pickle(tmp_path))
    with pytest.raises(ValueError, match="pickle") as err:
        load_checkpoint(ck)
    assert "\n" not in str(err.value)
    assert not (tmp_path / "marker").exists()


def test_an_npz_holding_a_pickled_object_array_is_refused_without_running_it(tmp_path):
    ck = tmp_path / "checkpoint.npz"
    evil = np.empty(1, dtype=object)
    _Evil.marker = str(tmp_path / "marker")
    evil[0] = _Evil()
    buf = io.BytesIO()
    meta = json.dumps({"format": FORMAT, "state": {}}).encode()
    np.savez(buf, __meta__=np.frombuffer(meta, np.uint8), payload=evil)
    ck.write_bytes(buf.getvalue())
    with pytest.raises(ValueError, match="refused"):
        load_checkpoint(ck)
    assert not (tmp_path / "marker").exists()


@pytest.mark.parametrize("corrupt,match", [
    (lambda b: b[:-40], "truncated or corrupted"),
    (lambda b: b"not a checkpoint at all", "not a .npz"),
])
def test_damaged_checkpoints_are_refused(tmp_path, corrupt, match):
    ck = tmp_path / "checkpoint.npz"
    save_checkpoint(ck, {"iteration": 3}, {"z/kp": np.ones(2)})
    assert load_checkpoint(ck)[0] == {"iteration": 3}
    ck.write_bytes(corrupt(ck.read_bytes()))
    with pytest.raises(ValueError, match=match):
        load_checkpoint(ck)


def test_other_formats_are_refused(tmp_path):
    ck = tmp_path / "checkpoint.npz"
    buf = io.BytesIO()
    np.savez(buf, __meta__=np.frombuffer(b'{"format": "other/1", "state": {}}', np.uint8))
    ck.write_bytes(buf.getvalue())
    with pytest.raises(ValueError, match="format 'other/1'"):
        load_checkpoint(ck)
    buf = io.BytesIO()
    np.savez(buf, z=np.ones(2))
    ck.write_bytes(buf.getvalue())
    with pytest.raises(ValueError, match="no __meta__"):
        load_checkpoint(ck)


def test_program_refuses_a_legacy_pickled_checkpoint_in_one_line(tmp_path):
    out = tmp_path / "old"
    out.mkdir()
    (out / "checkpoint.pkl").write_bytes(_evil_pickle(tmp_path))
    r = subprocess.run([sys.executable, "-m", "tuning.optimise", "--ctrl", "fl", "--out",
                        str(out), "--resume"], cwd=ROOT, capture_output=True, text=True,
                       env={**os.environ, "WMRJAX_NO_PROGRESS": "1"}, timeout=300)
    assert r.returncode == 2, r.stderr
    assert r.stderr.count("\n") == 1 and "pickle" in r.stderr
    assert not (tmp_path / "marker").exists()

"""Ensembles sharded over devices and processes: the same per-run metrics, summaries and
gains as on one device, the work really split, padding masked out, two ``jax.distributed``
processes giving the summary of one, and bad ``--devices`` / process options refused.

Several devices on a CPU need ``XLA_FLAGS=--xla_force_host_platform_device_count=N``
before JAX starts, so those checks run in subprocesses (float64, CPU).
"""

from __future__ import annotations

import json
import os
import re
import socket
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from wmrjax.runtime import distributed
from wmrjax.runtime import sharding as S

ROOT = Path(__file__).resolve().parents[1]
N_RUNS = 10  # not a multiple of 4: the last chunk is padded


def _env(devices: int) -> dict[str, str]:
    env = dict(os.environ)
    env.update({"XLA_FLAGS": f"--xla_force_host_platform_device_count={devices}",
                "JAX_PLATFORMS": "cpu", "JAX_ENABLE_X64": "1", "WMRJAX_NO_PROGRESS": "1",
                "PYTHONPATH": str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")})
    for name in distributed.ENV.values():
        env.pop(name, None)
    return env


def _script(code: str, out: Path, devices: int = 4, timeout: int = 600) -> object:
    """Run ``code`` (which writes JSON to the path ``sys.argv[1]``) with ``devices`` CPU
    devices; returns the JSON."""
    p = subprocess.run([sys.executable, "-c", textwrap.dedent(code), str(out)], cwd=ROOT,
                       env=_env(devices), capture_output=True, text=True, timeout=timeout)
    assert p.returncode == 0, p.stderr[-4000:]
    return json.loads(out.read_text())


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("localhost", 0))
        return int(s.getsockname()[1])


def test_cpu_device_per_core_sets_the_count_unless_the_user_chose(tmp_path):
    code = """
    import json, os, sys
    import jax
    from wmrjax.runtime.sharding import cpu_device_per_core
    got = cpu_device_per_core(3)
    n = jax.device_count()
    again = cpu_device_per_core(2)  # JAX has started: the devices stay
    json.dump([got, n, again, jax.device_count()], open(sys.argv[1], "w"))
    """
    env = _env(1)
    env.pop("XLA_FLAGS")
    env.pop("JAX_NUM_CPU_DEVICES", None)

    def run(env: dict[str, str], name: str) -> object:
        path = tmp_path / name
        p = subprocess.run([sys.executable, "-c", textwrap.dedent(code), str(path)], cwd=ROOT,
                           env=env, capture_output=True, text=True, timeout=300)
        assert p.returncode == 0, p.stderr[-4000:]
        return json.loads(path.read_text())

    assert run(env, "a.json") == [3, 3, None, 3]
    assert run({**env, "JAX_NUM_CPU_DEVICES": "2"}, "b.json") == [None, 2, None, 2]
    assert run(_env(4), "c.json") == [None, 4, None, 4]  # XLA_FLAGS chose


# -------------------------------------------------------------------- helpers, 1 device
def test_padding_and_mesh_helpers():
    import jax

    assert [S.pad_to_multiple(n, 4) for n in (1, 4, 5, 10, 12)] == [4, 4, 8, 12, 12]
    with pytest.raises(ValueError):
        S.pad_to_multiple(0, 4)
    x = np.arange(6).reshape(3, 2)
    padded = S.pad_rows(x, 5)
    assert padded.shape == (5, 2) and (padded[3:] == x[-1]).all() and S.pad_rows(x, 3) is x
    mesh = S.ensemble_mesh()
    assert mesh.size == jax.device_count() and mesh.axis_names == (S.AXIS,)
    assert S.ensemble_mesh(1).size == 1
    for bad in (0, jax.device_count() + 1, 2.5, True):
        with pytest.raises(ValueError, match="devices"):
            S.ensemble_mesh(bad)
    keys = S.shard_runs(np.arange(8, dtype=np.uint32).reshape(4, 2), mesh)
    assert np.array_equal(S.to_host(keys), np.arange(8).reshape(4, 2))
    info = S.device_summary(mesh)
    assert info["devices"] == mesh.size and info["processes"] == 1


def test_distributed_options_are_checked_without_starting_jax():
    assert not distributed.resolve(environ={}).enabled
    ok = distributed.resolve("host0:1234", 2, 1, environ={})
    assert (ok.coordinator, ok.num_processes, ok.process_id) == ("host0:1234", 2, 1)
    env = {"WMRJAX_COORDINATOR": "h:99", "WMRJAX_NUM_PROCESSES": "3",
           "WMRJAX_PROCESS_ID": "2"}
    assert distributed.resolve(environ=env) == distributed.DistributedOptions("h:99", 3, 2)
    assert distributed.resolve(process_id=0, environ=env).process_id == 0  # option wins
    assert distributed.resolve("auto", environ={}).coordinator == "auto"
    bad = [
        (("host0", 2, 0), "HOST:PORT"),
        (("host0:0", 2, 0), "HOST:PORT"),
        (("host0:1234", None, 0), "--num-processes"),
        (("host0:1234", 2, None), "--process-id"),
        (("host0:1234", 2, 2), "--process-id=2"),
        (("host0:1234", 0, 0), "--num-processes=0"),
        ((None, 2, None), "--coordinator"),
    ]
    for argv, text in bad:
        with pytest.raises(ValueError, match=text.replace("+", r"\+")):
            distributed.resolve(*argv, environ={})
    with pytest.raises(ValueError, match="WMRJAX_PROCESS_ID"):
        distributed.resolve(environ={**env, "WMRJAX_PROCESS_ID": "one"})


BAD_CLI = [
    (["--devices", "0"], "--devices=0"),
    (["--devices", "99"], "--devices=99"),
    (["--devices", "two"], "--devices='two'"),
    (["--coordinator", "localhost"], "--coordinator='localhost'"),
    (["--coordinator", "localhost:1234"], "--num-processes"),
    (["--coordinator", "localhost:1234", "--num-processes", "2", "--process-id", "5"],
     "--process-id=5"),
    (["--num-processes", "2"], "--coordinator"),
]


@pytest.mark.parametrize("module", ["tuning.montecarlo", "tuning.optimise"])
@pytest.mark.parametrize("argv,text", BAD_CLI, ids=[" ".join(a) for a, _ in BAD_CLI])
def test_bad_devices_and_process_options_exit_2_with_one_line(module, argv, text, tmp_path,
                                                              capsys, monkeypatch):
    import importlib

    from wmrjax.cli.parsing import run_cli

    for name in distributed.ENV.values():
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setenv("WMRJAX_CACHE_DIR", "off")
    mod = importlib.import_module(module)
    out = tmp_path / "out"
    head = ["--ctrl", "fl"] if module == "tuning.optimise" else []
    try:
        rc = run_cli(mod.main, [*head, *argv, "--out", str(out)], module)
    except SystemExit as exc:  # argparse
        rc = exc.code
    err = capsys.readouterr().err
    assert rc == 2, err
    assert err.count("\n") == 1 and text in err, err
    assert not out.exists()  # refused before anything was created (or compiled)


# ----------------------------------------------------------- Monte-Carlo, 4 CPU devices
MC_API = """
import json, sys
import numpy as np
import jax
import wmrjax as W
from wmrjax import montecarlo as mc
from wmrjax.uncertainty.scenarios import get_scenario

ctrl = W.get_controller("fl")
gains = ctrl.default_gains()
nominal = W.RobotParams()
ref = W.get_reference("paper", nominal)
scenario = get_scenario("paper")
keys = mc.make_keys(0, %(n)d)
out = {"devices_seen": len(jax.devices())}
for devices, chunk in ((1, 3), (4, 12), (4, 6)):
    r = mc.ensemble_metrics(ctrl, gains, scenario, keys, nominal, ref, chunk=chunk,
                            devices=devices, t_final=0.5, dt=1e-3, settle_time=0.25)
    out[f"{devices}x{chunk}"] = {
        "chunk": r.chunk, "devices": r.devices, "layout": r.shard_layout,
        "metrics": {k: np.asarray(v, dtype=float).tolist() for k, v in r.metrics.items()},
        "summary": mc.build_summary({"n": %(n)d}, {"fl": r},
                                    {"fl": (ctrl, gains, "default")})}
json.dump(out, open(sys.argv[1], "w"))
"""


def test_sharded_montecarlo_splits_the_work_and_gives_the_one_device_metrics(tmp_path):
    r = _script(MC_API % {"n": N_RUNS}, tmp_path / "mc.json")
    assert r["devices_seen"] == 4
    one, four, four6 = r["1x3"], r["4x12"], r["4x6"]
    # the chunk is rounded up to a multiple of the devices: 10 runs are one chunk of 12
    # (2 padded), or with --chunk 6, chunks of 8: 8 runs, then 2 runs and 6 padded
    assert (one["chunk"], four["chunk"], four6["chunk"]) == (3, 12, 8)
    assert (one["devices"], four["devices"]) == (1, 4)
    # the work is split: each device holds its quarter of every chunk's metrics
    assert one["layout"] == [[0, 3]]
    assert four["layout"] == [[0, 3], [1, 3], [2, 3], [3, 3]]
    assert four6["layout"] == [[0, 2], [1, 2], [2, 2], [3, 2]]
    for k, v in one["metrics"].items():
        assert len(v) == N_RUNS and len(four6["metrics"][k]) == N_RUNS, k
    # 3 runs per device in both: the same program on each device, the same bits, and the
    # padded runs are in no statistic
    assert four["metrics"] == one["metrics"]
    assert four["summary"] == one["summary"]
    # another vmap width (2 per device): equal to rounding (XLA's CPU code may differ
    # with the batch width in the last bits)
    for k, v in one["metrics"].items():
        np.testing.assert_allclose(four6["metrics"][k], v, rtol=1e-11, atol=0, err_msg=k)
    a, b = one["summary"]["controllers"]["fl"], four6["summary"]["controllers"]["fl"]
    assert (a["n_runs"], a["n_used"]) == (b["n_runs"], b["n_used"]) == (N_RUNS, N_RUNS)
    for key, stats in a["stats"].items():
        for s, x in stats.items():
            assert b["stats"][key][s] == pytest.approx(x, rel=1e-11), (key, s)


# ------------------------------------------------------------ command line, 1 and 2 hosts
MC_ARGS = ["--ctrl", "fl", "--n", str(N_RUNS), "--seed", "3", "--t-final", "0.5",
           "--settle-time", "0.25", "--no-figures", "--x64"]


def _deterministic(summary: dict) -> dict:
    """A copy of ``summary`` without the timings and the machine description."""
    return json.loads(json.dumps({k: v for k, v in summary.items()
                                  if k not in ("throughput", "machine", "total_wall_s")}))


# The pieces of gloo's "[Gloo] Rank 2 is connected to 3 peer ranks. Expected number of
# connected peer ranks is : 3" line. Each local device's thread prints its own, and the
# threads' writes interleave mid-line ("[Gloo] Rank [Gloo] Rank 2 is ..."), so the lines are
# removed piece by piece rather than matched whole.
_GLOO_PIECES = re.compile(r"\[Gloo\]|Rank|\d+|is connected to|peer ranks\.|"
                          r"Expected number of connected|peer ranks is :|\s")


def _without_gloo(stdout: str) -> str:
    """``stdout`` with gloo's connection messages (even interleaved ones) removed."""
    return _GLOO_PIECES.sub("", stdout)


def _two_processes(module: str, argv: list[str], outs: list[Path], devices_each: int = 2
                   ) -> list[tuple[int, str, str]]:
    """``python -m module *argv`` as two ``jax.distributed`` processes on localhost."""
    port = _free_port()
    procs = [subprocess.Popen(
        [sys.executable, "-m", module, *argv, "--coordinator", f"localhost:{port}",
         "--num-processes", "2", "--process-id", str(i), "--out", str(outs[i])], cwd=ROOT,
        env=_env(devices_each), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        for i in range(2)]
    results = []
    try:
        for p in procs:
            stdout, stderr = p.communicate(timeout=600)
            results.append((p.returncode, stdout, stderr))
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
    for i, (rc, _, stderr) in enumerate(results):
        assert rc == 0, (i, stderr[-4000:])
    # process 1 prints no results (only gloo's own connection lines) and writes nothing
    assert _without_gloo(results[1][1]) == "", results[1][1]
    assert not outs[1].exists()
    return results


@pytest.mark.slow
def test_cli_devices_and_two_processes_give_the_same_files(tmp_path):
    """``--devices 4`` vs ``--devices 1`` in one process, and two ``jax.distributed`` CPU
    processes on localhost with 2 devices each (the runs split over both processes and
    gathered; process 0 alone writes and prints): the same summary and runs.csv."""
    def run(out: Path, *extra: str) -> subprocess.CompletedProcess:
        p = subprocess.run([sys.executable, "-m", "tuning.montecarlo", *MC_ARGS, *extra,
                            "--out", str(out)], cwd=ROOT, env=_env(4), capture_output=True,
                           text=True, timeout=600)
        assert p.returncode == 0, p.stderr[-4000:]
        return p

    four, one = tmp_path / "four", tmp_path / "one"
    assert "4 devices" in run(four, "--chunk", "12").stdout  # 3 runs per device, 2 padded
    run(one, "--chunk", "3", "--devices", "1")  # 3 runs per call too: the same bits
    a = json.loads((four / "summary.json").read_text())
    b = json.loads((one / "summary.json").read_text())
    assert a["throughput"]["fl"]["devices"] == 4 and b["throughput"]["fl"]["devices"] == 1
    assert a["throughput"]["fl"]["chunk"] == 12 and a["throughput"]["fl"]["runs_per_device"] == 3
    assert a["machine"]["sharding"]["devices"] == 4
    da, db = _deterministic(a), _deterministic(b)
    assert da["config"].pop("chunk") == N_RUNS and db["config"].pop("chunk") == 3
    assert da == db
    assert (four / "runs.csv").read_text() == (one / "runs.csv").read_text()

    outs = [tmp_path / "p0", tmp_path / "p1"]  # process 1 must not write its (own) --out
    res = _two_processes("tuning.montecarlo", [*MC_ARGS, "--chunk", "12"], outs)
    assert "4 devices in 2 processes" in res[0][1] and "RMS position error" in res[0][1]
    two = json.loads((outs[0] / "summary.json").read_text())
    assert two["throughput"]["fl"]["processes"] == 2 and two["throughput"]["fl"]["devices"] == 4
    assert _deterministic(two) == _deterministic(a)
    assert (outs[0] / "runs.csv").read_text() == (four / "runs.csv").read_text()


# ------------------------------------------------------------------- tuner, 4 CPU devices
TUNER_ARGS = ["--ctrl", "fl", "--horizon", "0.5", "--batch", "6", "--heldout", "5",
              "--iters", "3", "--objective", "cvar", "--alpha", "0.5", "--eval-every", "3",
              "--x64"]

TUNER = """
import json, sys
import numpy as np
from tqdm import tqdm
from tuning.optimise import build_parser, config_from_args
from wmrjax.tune import Tuner
from wmrjax.tune.run import _adam, _State

def run(devices):
    c = config_from_args(build_parser().parse_args(%(args)r)).replace(devices=devices)
    tu = Tuner(c)
    norms = tu.norms()
    state = _State(record={"iteration": 0, "rollouts": 0, "history": [], "heldout_curve": [],
                           "norms": norms, "wall_s": 0.0,
                           "heldout_before": tu.heldout_report(tu.z0, norms)},
                   z={k: np.asarray(v) for k, v in tu.z0.items()})
    _adam(tu, state, lambda s: None, tqdm(disable=True))
    # the population cost of CMA-ES / random search: 3 candidates on the batch of step 0
    zs = {k: np.stack([np.asarray(v) + s for s in (-0.2, 0.0, 0.3)])
          for k, v in tu.z0.items()}
    pop = np.asarray(tu.population_cost(zs, tu.batch_keys(0), norms)).tolist()
    rec = state.record
    return {"devices": int(tu.mesh.size), "norms": norms, "population": pop,
            "z0": {k: np.asarray(v).tolist() for k, v in tu.z0.items()},
            "z": {k: np.asarray(v).tolist() for k, v in state.z.items()},
            "history": [{k: v for k, v in h.items() if k != "wall_s"}
                        for h in rec["history"]],
            "heldout": [rec["heldout_before"], *rec["heldout_curve"]]}

json.dump({str(d): run(d) for d in (1, 4)}, open(sys.argv[1], "w"))
"""


def _close(a, b, rtol=1e-9, path=""):
    """Nested JSON values equal, floats to ``rtol``."""
    if isinstance(a, dict):
        assert set(a) == set(b), path
        for k in a:
            _close(a[k], b[k], rtol, f"{path}.{k}")
    elif isinstance(a, list):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b)):
            _close(x, y, rtol, f"{path}[{i}]")
    elif isinstance(a, float) and isinstance(b, float):
        assert b == pytest.approx(a, rel=rtol, abs=1e-300, nan_ok=True), path
    else:
        assert a == b, path


@pytest.mark.slow
def test_tuner_on_four_devices_and_two_processes_reaches_the_one_device_gains(tmp_path):
    """A few Adam steps (CVaR of the worst 3 of 6 runs, 5 held-out runs: neither count a
    multiple of 4, so both are padded, and a padded duplicate among the worst 3 would
    change the cost) on 4 devices, and then over two ``jax.distributed`` processes with 2
    devices each (the command line), give the one-device gains."""
    r = _script(TUNER % {"args": TUNER_ARGS}, tmp_path / "tuner.json")
    one, four = r["1"], r["4"]
    assert (one["devices"], four["devices"]) == (1, 4)
    assert len(one["history"]) == 3 and len(one["heldout"]) == 2
    _close(one, {**four, "devices": 1})
    # the gains moved (not a comparison of two untouched starting points)
    z, z0 = one["z"], one["z0"]
    assert max(abs(a - b) for k in z for a, b in zip(z[k], z0[k])) > 1e-3
    assert len(set(one["population"])) == 3

    outs = [tmp_path / "p0", tmp_path / "p1"]
    res = _two_processes("tuning.optimise", [*TUNER_ARGS, "--no-plots"], outs)
    assert "over 4 devices in 2 processes" in res[0][1] and "held-out" in res[0][1]
    gains = json.loads((outs[0] / "gains.json").read_text())["controllers"]["fl"]["gains"]
    last = one["history"][-1]
    for name in ("kp", "kd"):
        _close([last[f"{name}_X"], last[f"{name}_Y"]], list(gains[name]), path=name)
    assert (outs[0] / "checkpoint.npz").exists() and (outs[0] / "history.csv").exists()


def test_without_gloo_removes_interleaved_connection_lines_but_not_results():
    """The two-process tests' check that process 1 printed nothing of its own: gloo's lines
    from two threads, interleaved mid-line as CI once printed them, are removed; a line of
    ours is not."""
    line = ("[Gloo] Rank {} is connected to 3 peer ranks. Expected number of connected peer"
            " ranks is : 3\n")
    # what CI printed: the second thread's write landed after the first's "[Gloo] Rank "
    interleaved = ("[Gloo] Rank " + line.format(2) + " 3" + line.format("")[len("[Gloo] Rank "):])
    assert _without_gloo(line.format(2) + line.format(3)) == ""
    assert _without_gloo(interleaved) == ""
    assert _without_gloo(line.format(2) + "fl  cost 1.25\n") != ""
    assert _without_gloo('{"best": 0.5}') != ""

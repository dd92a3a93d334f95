"""XLA-CPU code generation flags (wmrjax.runtime.cpu_codegen): what is added, when, that the
flags change how the loop is compiled, not what it computes, and that the programs run with
them (wmrjax.cli.program_start) and give what the library gives without them.

The rest of the suite runs under JAX's default XLA flags, as a library user gets them
(``WMRJAX_TEST_CPU_FLAGS=1`` runs it under the programs' flags instead, see conftest.py);
this module is the one place the flags are tested.
"""

import csv
import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from wmrjax.runtime import cpu_codegen

ROOT = Path(__file__).resolve().parents[1]

#: jaxlib versions on which the flags were measured (docs/performance.md).
MEASURED_ON = ("0.10.2",)


@pytest.fixture
def fresh(monkeypatch, tmp_path):
    """A process state where the backends have not started, with a private cache."""
    monkeypatch.setattr(cpu_codegen, "_backends_started", lambda: False)
    monkeypatch.setenv("HOME", str(tmp_path))
    monkeypatch.delenv("WMRJAX_CPU_FLAGS", raising=False)
    monkeypatch.delenv("WMRJAX_CACHE_DIR", raising=False)
    monkeypatch.setenv("XLA_FLAGS", "")
    return tmp_path


def test_recommended_flags_follow_the_cpu(monkeypatch):
    monkeypatch.setattr(cpu_codegen, "_cpu_has_avx512", lambda: True)
    assert cpu_codegen.recommended_flags() == [
        "--xla_cpu_use_fusion_emitters=false", "--xla_cpu_prefer_vector_width=512"]
    monkeypatch.setattr(cpu_codegen, "_cpu_has_avx512", lambda: False)
    assert cpu_codegen.recommended_flags() == ["--xla_cpu_use_fusion_emitters=false"]


def test_flags_are_added_once_and_the_answer_is_cached(fresh, monkeypatch):
    calls = []
    real = subprocess.run

    def counting(*a, **k):
        calls.append(k["env"]["XLA_FLAGS"])
        return real(*a, **k)

    monkeypatch.setattr(cpu_codegen.subprocess, "run", counting)
    # Flags every XLA knows, so the mechanics do not depend on this jaxlib's version.
    want = ["--xla_cpu_enable_fast_math=false", "--xla_cpu_fast_math_honor_nans=true"]
    assert cpu_codegen.use_cpu_codegen_flags(want) == want
    assert os.environ["XLA_FLAGS"].split() == want
    assert calls == [" ".join(want)]  # this jaxlib was asked once
    # Already set: nothing more to add, nothing asked.
    assert cpu_codegen.use_cpu_codegen_flags(want) == []
    assert os.environ["XLA_FLAGS"].split() == want
    # A new process state with the answer on disk: added again without asking.
    monkeypatch.setenv("XLA_FLAGS", "")
    assert cpu_codegen.use_cpu_codegen_flags(want) == want
    assert len(calls) == 1
    cached = json.loads((fresh / ".cache" / "wmrjax" / "xla_cpu_flags.json").read_text())
    assert list(cached.values()) == [True]


def test_the_users_flags_win(fresh, monkeypatch):
    monkeypatch.setenv("XLA_FLAGS", "--xla_cpu_use_fusion_emitters=true --xla_dump_to=/x")
    got = cpu_codegen.use_cpu_codegen_flags(["--xla_cpu_use_fusion_emitters=false"])
    assert got == []
    assert os.environ["XLA_FLAGS"] == "--xla_cpu_use_fusion_emitters=true --xla_dump_to=/x"


@pytest.mark.parametrize("value", ["off", "0", "OFF"])
def test_switched_off(fresh, monkeypatch, value):
    monkeypatch.setenv("WMRJAX_CPU_FLAGS", value)
    assert cpu_codegen.use_cpu_codegen_flags() == []
    assert os.environ["XLA_FLAGS"] == ""


def test_a_running_process_is_left_alone(monkeypatch):
    # This test process has run JAX already: its backends read XLA_FLAGS long ago.
    import jax.numpy as jnp

    jnp.zeros(1).block_until_ready()
    assert cpu_codegen._backends_started()
    before = os.environ.get("XLA_FLAGS")
    assert cpu_codegen.use_cpu_codegen_flags(["--xla_cpu_enable_fast_math=false"]) == []
    assert os.environ.get("XLA_FLAGS") == before


def test_an_unknown_flag_is_never_set(fresh):
    # XLA aborts a process on an unknown flag; the child process takes that instead.
    assert cpu_codegen.use_cpu_codegen_flags(["--xla_cpu_no_such_flag_wmrjax=1"]) == []
    assert os.environ["XLA_FLAGS"] == ""
    cached = json.loads((fresh / ".cache" / "wmrjax" / "xla_cpu_flags.json").read_text())
    assert list(cached.values()) == [False]


_ROLLOUT = """
import sys, json
from wmrjax.runtime.cpu_codegen import use_cpu_codegen_flags
added = use_cpu_codegen_flags() if sys.argv[1] == "on" else []
import jax
jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp
import wmrjax as W
from wmrjax.controllers import get_controller
c = get_controller("fsmc", engine="exact")
p = W.RobotParams()
ref = W.paper_reference(p)
def one(dx):
    s0 = jnp.array([0.1, 0.0, 0.0, 0.0, 0.0]).at[0].add(dx)
    return W.rollout(c, c.default_gains(), p, ref, t_final=2.0, dt=1e-3, state0=s0).state
x = jax.jit(jax.vmap(one))(jnp.linspace(-0.05, 0.05, 8))
print(json.dumps({"added": added, "state": x[:, ::50].tolist()}))
"""


def test_the_flags_change_the_code_not_the_numbers(tmp_path):
    env = dict(os.environ, HOME=str(tmp_path), XLA_FLAGS="", JAX_PLATFORMS="cpu")
    env.pop("WMRJAX_CPU_FLAGS", None)
    out = {}
    for mode in ("on", "off"):
        res = subprocess.run([sys.executable, "-c", _ROLLOUT, mode], env=env,
                             capture_output=True, text=True, timeout=300)
        assert res.returncode == 0, res.stderr[-2000:]
        out[mode] = json.loads(res.stdout.strip().splitlines()[-1])
    # The child asked a grandchild whether this jaxlib knows the flags and kept the answer:
    # set exactly when known (a future jaxlib may drop them; then nothing is set).
    cached = json.loads((tmp_path / ".cache" / "wmrjax" / "xla_cpu_flags.json").read_text())
    want = cpu_codegen.recommended_flags()
    known = cached[f"{cpu_codegen._jaxlib_version()} {' '.join(want)}"]
    assert out["on"]["added"] == (want if known else [])
    if cpu_codegen._jaxlib_version() in MEASURED_ON:
        assert known, "the jaxlib the flags were measured on must accept them"
    assert out["off"]["added"] == []
    on, off = np.asarray(out["on"]["state"]), np.asarray(out["off"]["state"])
    assert on.shape == (8, 40, 5)
    # Two compilations of the same float64 program: rounding apart, nothing more.
    np.testing.assert_allclose(on, off, rtol=0, atol=1e-10)


def test_no_answer_is_kept_with_caching_off(fresh, monkeypatch):
    monkeypatch.setenv("WMRJAX_CACHE_DIR", "off")
    want = ["--xla_cpu_enable_fast_math=false"]
    assert cpu_codegen.use_cpu_codegen_flags(want) == want
    assert not (fresh / ".cache").exists()


# --- the programs, run as a user runs them -------------------------------------------------

#: Runs a program module as ``python -m`` does, then reports the XLA_FLAGS it ran with.
_AS_MAIN = """
import atexit, os, runpy, sys
atexit.register(lambda: print("XLA_FLAGS=" + os.environ.get("XLA_FLAGS", ""), file=sys.stderr))
sys.argv = [sys.argv[1], *sys.argv[2:]]
runpy.run_module(sys.argv[0], run_name="__main__", alter_sys=True)
"""


@pytest.fixture(scope="module")
def program_env(tmp_path_factory):
    """A user's environment: no XLA_FLAGS, no switch; a private home (the flags' answer and
    the compilation cache live there), no progress bars."""
    home = tmp_path_factory.mktemp("home")
    env = dict(os.environ, HOME=str(home), XLA_FLAGS="", JAX_PLATFORMS="cpu",
               WMRJAX_NO_PROGRESS="1",
               PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    env.pop("WMRJAX_CPU_FLAGS", None)
    env.pop("WMRJAX_CACHE_DIR", None)
    return env


def _expected_flags(env) -> list[str]:
    """The flags a program must run with here: the recommended ones when this jaxlib knows
    them (the answer the programs' start-up kept), none otherwise."""
    cached = json.loads((Path(env["HOME"]) / ".cache" / "wmrjax" / "xla_cpu_flags.json")
                        .read_text())
    want = cpu_codegen.recommended_flags()
    known = cached[f"{cpu_codegen._jaxlib_version()} {' '.join(want)}"]
    if cpu_codegen._jaxlib_version() in MEASURED_ON:
        assert known, "the jaxlib the flags were measured on must accept them"
    return want if known else []


def _run_program(env, module, *argv):
    res = subprocess.run([sys.executable, "-c", _AS_MAIN, module, *argv], env=env, cwd=ROOT,
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    flags = [ln for ln in res.stderr.splitlines() if ln.startswith("XLA_FLAGS=")][-1]
    return res.stdout, flags.removeprefix("XLA_FLAGS=").split()


def test_program_start_sets_the_flags(program_env):
    code = ("import os; from wmrjax.cli.parsing import program_start; program_start(); "
            "print(os.environ['XLA_FLAGS'])")
    res = subprocess.run([sys.executable, "-c", code], env=program_env, cwd=ROOT,
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    assert res.stdout.split() == _expected_flags(program_env)
    # The user's own XLA_FLAGS win, and the switch turns it all off.
    mine = "--xla_cpu_use_fusion_emitters=true"
    res = subprocess.run([sys.executable, "-c", code], env={**program_env, "XLA_FLAGS": mine},
                         cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    got = res.stdout.split()
    assert got[0] == mine and "--xla_cpu_use_fusion_emitters=false" not in got
    res = subprocess.run([sys.executable, "-c", code], env={**program_env,
                         "WMRJAX_CPU_FLAGS": "off"}, cwd=ROOT, capture_output=True, text=True,
                         timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    assert res.stdout.split() == []


def test_the_simulate_program_gives_the_librarys_numbers(program_env, tmp_path):
    import jax.numpy as jnp

    import wmrjax as W
    from wmrjax.controllers import get_controller
    from wmrjax.io.tables import trajectory_table
    from wmrjax.simulate import summary_line

    path = tmp_path / "run.csv"
    stdout, flags = _run_program(program_env, "wmrjax.simulate", "--ctrl", "smc", "--kp", "3",
                                 "--offset", "0.1,-0.05", "--t-final", "1", "--x64",
                                 "--csv", str(path))
    assert flags == _expected_flags(program_env)
    # The same run in this process, under XLA's default flags, through the library.
    c = get_controller("smc")
    p = W.RobotParams()
    ref = W.paper_reference(p)
    s = ref.sample(jnp.zeros(1))
    state0 = jnp.concatenate([s.q[0] + jnp.array([0.1, -0.05]), s.heading, s.qd[0]])
    gains = dataclasses.replace(c.default_gains(), kp=3.0)
    traj = W.rollout(c, gains, p, ref, t_final=1.0, dt=1e-3, state0=state0)
    header, data = trajectory_table(traj)
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    assert rows[0] == header
    got = np.array(rows[1:], dtype=float)
    assert got.shape == data.shape == (1000, len(header))
    np.testing.assert_allclose(got, data, rtol=0, atol=1e-10)
    assert stdout.strip().splitlines()[-1] == summary_line("smc", traj)


def _runs(path):
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    return rows[0], [r[:2] for r in rows[1:]], np.array([r[2:] for r in rows[1:]], dtype=float)


def test_the_montecarlo_program_gives_the_in_process_numbers(program_env, tmp_path):
    import tuning.montecarlo as mc

    argv = ["--n", "2", "--t-final", "0.5", "--settle-time", "0.1", "--no-figures",
            "--ctrl", "fl", "--x64"]
    _, flags = _run_program(program_env, "tuning.montecarlo", *argv,
                            "--out", str(tmp_path / "child"))
    assert flags == _expected_flags(program_env)
    # The same command in this process: XLA's default flags, this process's devices.
    assert mc.main([*argv, "--out", str(tmp_path / "here")]) == 0
    head_c, ids_c, child = _runs(tmp_path / "child" / "runs.csv")
    head_h, ids_h, here = _runs(tmp_path / "here" / "runs.csv")
    assert head_c == head_h and ids_c == ids_h and len(ids_c) == 2
    assert np.isfinite(here).any()
    np.testing.assert_allclose(child, here, rtol=0, atol=1e-10)

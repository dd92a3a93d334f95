"""Benchmarks: ``python -m tuning.benchmark [--quick] [--json FILE] [--only a,b,...]``.

Float32 (JAX's default). Every figure is measured in this one process and printed next
to its peer measured in the same run, as a ratio: on a shared, noisy machine ratios mean
something, absolute numbers less. Sections:

(a) ``fuzzy``: Mamdani engine evaluations/s on a batch of 10^6 points, exact and smooth,
    against pyfuzzylite's batch mode and scikit-fuzzy's control API (if installed).
(b) ``rollout``: rollout-steps/s (runs x control samples / wall time) of FL, SMC and FSMC,
    40 s at 1 kHz, single and batched; peers: a NumPy closed loop vectorised over the
    batch and a numba scalar SMC loop (if installed), both in :mod:`tuning.bench_peers`.
    FSMC batch 1024 also over every device, recorded and with the cost terms accumulated
    in the loop (``rollout_terms``: nothing kept per sample, as in the peers).
(c) ``gradient``: time of one tuning gradient step over a batch divided by one forward
    evaluation of the same batch, reverse (checkpointed) and forward mode.
(d) ``memory``: compiled peak temporary memory of the gradient against the horizon
    (10, 20, 40, 80 s), from XLA's memory analysis of the compiled program.
(e) ``compile``: compile time of the first rollout and the first gradient, and a check
    that new gains or seeds do not recompile.
(f) ``cache``: the persistent compilation cache: a second process's first FSMC rollout.

As a program it sets XLA-CPU's code generation flags first (:mod:`wmrjax.runtime.cpu_codegen`),
as the other programs do; ``WMRJAX_CPU_FLAGS=off`` measures XLA's defaults instead.
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import tempfile
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

import wmrjax as W
from wmrjax.controllers import get_controller

T_FINAL = 40.0


def _best(fn: Any, repeat: int) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        best = min(best, time.perf_counter() - t0)
    return best


def _row(name: str, value: float, unit: str, peer: str = "", peer_value: float | None = None,
         note: str = "") -> dict[str, Any]:
    ratio = value / peer_value if peer_value else None
    r = {"name": name, "value": value, "unit": unit, "peer": peer, "peer_value": peer_value,
         "ratio": ratio, "note": note}
    text = f"  {name:<58} {value:>11.4g} {unit:<12}"
    if peer_value:
        text += f" vs {peer} {peer_value:.4g} -> x{ratio:.3g}"
    if note:
        text += f"  ({note})"
    print(text, flush=True)
    return r


# (a) -----------------------------------------------------------------------------------
def bench_fuzzy(quick: bool) -> list[dict[str, Any]]:
    from tuning.bench_peers import pyfuzzylite_paper_engine, skfuzzy_paper_engine
    from wmrjax.fuzzy import paper_engine

    eng = paper_engine()
    n = 100_000 if quick else 1_000_000
    xs = jax.random.uniform(jax.random.PRNGKey(0), (2, n), minval=-1.2, maxval=1.2)
    rows = []
    peer_name, peer_rate = "", None
    pyfl = pyfuzzylite_paper_engine()
    if pyfl is not None:
        pts = np.asarray(xs[:, :2000], dtype=float)
        pyfl(pts[0, :10], pts[1, :10])
        t = _best(lambda: pyfl(pts[0], pts[1]), 1)
        peer_name, peer_rate = "pyfuzzylite batch", pts.shape[1] / t
        rows.append(_row("fuzzy pyfuzzylite (batch of 2000)", peer_rate, "evals/s"))
    sk = skfuzzy_paper_engine()
    if sk is not None:
        pts = np.asarray(xs[:, :50], dtype=float)
        t = _best(lambda: [sk(a, b) for a, b in pts.T], 1)
        rows.append(_row("fuzzy scikit-fuzzy control API (50 points)", 50 / t, "evals/s"))
        if peer_rate is None:
            peer_name, peer_rate = "scikit-fuzzy", 50 / t
    for label, fn in (("exact", jax.jit(lambda a, b: eng(a, b))),
                      ("smooth", jax.jit(lambda a, b: eng.smooth(a, b, temperature=0.05)))):
        jax.block_until_ready(fn(xs[0], xs[1]))
        t = _best(lambda fn=fn: fn(xs[0], xs[1]), 5)
        rows.append(_row(f"fuzzy {label} (batch {n})", n / t, "evals/s", peer_name, peer_rate))
    return rows


# (b) -----------------------------------------------------------------------------------
def _rollout_fn(ctrl: str, batch: int | None, t_final: float, *, sharded: bool = False,
                record: bool = True, robot: Any = None, limits: bool = True,
                **options: Any) -> Any:
    """``(controller, fn)`` with ``fn(gains)`` running ``batch`` rollouts (``None``: one)
    under ``jit``; ``sharded``: the batch split over every device (``shard_map``).

    ``record``: :func:`wmrjax.sim.rollout` (the per-sample trajectory, reduced afterwards);
    else :func:`wmrjax.rollout_terms` (the same closed loop, its cost terms accumulated in
    the loop and nothing per sample kept, as the peers keep nothing either).

    ``robot`` (a :class:`wmrjax.robots.Robot`; default the paper's): its parameters, its
    paper path (:func:`wmrjax.robots.robot_reference`) and, with ``limits``, its actuator
    limits; the control period stays 1 ms (= dt) so the rates compare."""
    from wmrjax.robots import builtin_robot, robot_reference

    robot = builtin_robot("paper") if robot is None else robot
    controller = get_controller(ctrl, **options)
    params = robot.params
    ref = robot_reference("paper", robot)
    act = robot.actuators if limits else None
    offsets = jnp.linspace(-0.05, 0.05, batch or 1)
    q0 = np.asarray(ref.sample(jnp.zeros(1)).q[0])

    def one(dx: Any, g: Any) -> Any:
        s0 = jnp.array([q0[0] + 0.1, q0[1], 0.0, 0.0, 0.0]).at[0].add(dx)
        if not record:
            rt = W.rollout_terms(controller, g, params, ref, t_final=t_final, dt=1e-3,
                                 state0=s0, actuators=act)
            return rt.terms["track"], rt.terms["effort"]
        tr = W.rollout(controller, g, params, ref, t_final=t_final, dt=1e-3, state0=s0,
                       actuators=act)
        # Reduce inside the jitted function, as Monte-Carlo does: we time the simulation.
        return jnp.mean(jnp.sum(tr.position_error**2, -1)), jnp.mean(tr.torque**2)

    if batch is None:
        return controller, jax.jit(lambda g: one(offsets[0], g))
    if not sharded:
        return controller, jax.jit(lambda g: jax.vmap(one, in_axes=(0, None))(offsets, g))
    from jax.sharding import PartitionSpec as P

    from wmrjax.runtime.sharding import AXIS, ensemble_mesh, runs_sharded, shard_runs

    mesh = ensemble_mesh()
    placed = shard_runs(np.asarray(offsets), mesh)
    body = runs_sharded(lambda o, g: jax.vmap(one, in_axes=(0, None))(o, g), mesh,
                        (P(AXIS), P()), P(AXIS))
    jitted = jax.jit(body)
    return controller, lambda g: jitted(placed, g)


def _robot_label(robot: Any) -> str:
    return "" if robot is None or robot.name == "paper" else f", robot {robot.name}"


def bench_rollout(quick: bool, robot: Any = None) -> list[dict[str, Any]]:
    from tuning.bench_peers import numba_smc_loop, numpy_closed_loop
    from wmrjax.robots import robot_gains

    t_final = 4.0 if quick else T_FINAL
    n = round(t_final / 1e-3)
    rows = []
    # Peers first, so their numbers stand beside ours.
    t = _best(lambda: numpy_closed_loop(1024, 400, "smc"), 1)
    np_rate = 1024 * 400 / t
    rows.append(_row("peer NumPy closed loop SMC (batch 1024)", np_rate, "steps/s"))
    run = numba_smc_loop()
    nb_rate = None
    if run is not None:
        run(10, 1e-3)
        t = _best(lambda: run(n, 1e-3), 3)
        nb_rate = n / t
        rows.append(_row("peer numba scalar SMC loop (one core)", nb_rate, "steps/s"))
    batches = [None, 64, 1024] if quick else [None, 64, 1024, 8192]
    runs: tuple[tuple[str, dict[str, Any]], ...] = (
        ("fl", {}), ("smc", {"switch": "sign"}), ("fsmc", {"engine": "exact"}))
    for ctrl, opts in runs:
        for b in batches:
            if quick and b == 1024 and ctrl != "fsmc":
                continue
            controller, fn = _rollout_fn(ctrl, b, t_final, robot=robot, **opts)
            g = robot_gains(controller, robot) if robot is not None else \
                controller.default_gains()
            jax.block_until_ready(fn(g))
            t = _best(lambda fn=fn, g=g: fn(g), 1 if (b or 1) >= 8192 else 3)
            rate = (b or 1) * n / t
            peer, pv = ("numba scalar loop", nb_rate) if b is None else ("NumPy batch", np_rate)
            rows.append(_row(f"rollout {ctrl} batch {b or 1}{_robot_label(robot)}", rate,
                             "steps/s", peer, pv))
    if robot is not None and not robot.actuators.ideal:
        # What the robot's actuator limits cost: the same batch with and without them,
        # interleaved (the torque-speed line is evaluated in every RK4 stage).
        fns = {lim: _rollout_fn("fsmc", 64, t_final, robot=robot, limits=lim,
                                engine="exact") for lim in (False, True)}
        g = robot_gains(fns[True][0], robot)
        best = {lim: float("inf") for lim in fns}
        for _, fn in fns.values():
            jax.block_until_ready(fn(g))
        for _ in range(3):
            for lim, (_, fn) in fns.items():
                best[lim] = min(best[lim], _best(lambda fn=fn: fn(g), 1))
        rows.append(_row(f"actuator limits on / off, fsmc batch 64{_robot_label(robot)}",
                         best[True] / best[False], "ratio",
                         note=f"{robot.actuators.as_dict()}"))
    n_dev = jax.device_count()
    if n_dev > 1:
        # The same batch split over every device: on a CPU one device per core
        # (cpu_device_per_core), against two numba loops, i.e. one per core.
        # Recorded (the trajectory kept, as in the rows above), then with the cost terms
        # accumulated in the loop (rollout_terms: what Monte-Carlo and the tuner run, and
        # like the peers, which keep nothing per sample).
        for record, label in ((True, ""), (False, ", terms in the loop")):
            controller, fn = _rollout_fn("fsmc", 1024, t_final, sharded=True, record=record,
                                         engine="exact")
            g = controller.default_gains()
            jax.block_until_ready(fn(g))
            t = _best(lambda fn=fn, g=g: fn(g), 3)
            rows.append(_row(f"rollout fsmc batch 1024 over {n_dev} devices{label}",
                             1024 * n / t, "steps/s", f"{n_dev} x numba scalar loop",
                             n_dev * nb_rate if nb_rate else None))
    return rows


def bench_sensing(quick: bool) -> list[dict[str, Any]]:
    """What a sensing chain costs: FSMC (exact) batch 64, the cost terms in the loop, the
    paper's robot at 1 kHz with :data:`wmrjax.sensing.PAPER_REALISTIC`'s sensors, the
    estimator switched between pass-through, alpha-beta and the EKF; the ideal loop (no
    chain) beside them. Interleaved, best of 3 each; the ratios are to pass-through with
    the same sensors (target for the EKF: <= 2)."""
    from wmrjax.sensing import PAPER_REALISTIC

    t_final = 4.0 if quick else 10.0
    n, batch = round(t_final / 1e-3), 64
    controller = get_controller("fsmc", engine="exact")
    params, ref = W.RobotParams(), W.paper_reference()
    g = controller.default_gains()
    keys = jax.random.split(jax.random.PRNGKey(0), batch)
    q0 = np.asarray(ref.sample(jnp.zeros(1)).q[0])
    chains: dict[str, Any] = {"ideal (no chain)": None}
    for est in ("passthrough", "alpha-beta", "ekf"):
        chains[est] = PAPER_REALISTIC.replace(estimator=est)

    def make(sensing: Any) -> Any:
        def one(key: Any) -> Any:
            # each run starts elsewhere: a batch of identical runs would not be batched
            s0 = jnp.array([q0[0] + 0.05, q0[1], 0.0, 0.0, 0.0]).at[0].add(
                0.01 * jax.random.normal(key, ()))
            rt = W.rollout_terms(controller, g, params, ref, t_final=t_final, dt=1e-3,
                                 state0=s0, sensing=sensing, sensor_key=key)
            return rt.terms["track"]
        return jax.jit(jax.vmap(one))

    fns = {name: make(s) for name, s in chains.items()}
    for fn in fns.values():
        jax.block_until_ready(fn(keys))
    best = {name: float("inf") for name in fns}
    for _ in range(3):
        for name, fn in fns.items():
            best[name] = min(best[name], _best(lambda fn=fn: fn(keys), 1))
    rows = []
    for name, t in best.items():
        rows.append(_row(f"sensing fsmc batch {batch}: {name}", batch * n / t, "steps/s"))
    for name in ("alpha-beta", "ekf"):
        rows.append(_row(f"sensing {name} / pass-through time, same sensors",
                         best[name] / best["passthrough"], "ratio",
                         note="target <= 2 for the EKF"))
    rows.append(_row("sensing pass-through (encoders+gyro+fix) / ideal time",
                     best["passthrough"] / best["ideal (no chain)"], "ratio"))
    return rows


# (c), (d), (e) ---------------------------------------------------------------------------
def _tuner(ctrl: str, batch: int, horizon: float, mode: str) -> Any:
    """The tuner of ``python -m tuning.optimise`` with these settings (float32, FSMC with
    the exact engine evaluated, as the program builds it)."""
    from wmrjax.tune import TuneConfig, Tuner

    options = {"fsmc": {"engine": "exact"}, "smc": {"switch": "sign"}}.get(ctrl, {})
    return Tuner(TuneConfig(ctrl=ctrl, options=options, batch=batch, horizon=horizon,
                            grad_mode=mode, heldout=1))


NORMS = {"track": 1e-3, "heading": 1e-2, "chatter": 100.0, "effort": 0.5}


def bench_gradient(quick: bool) -> list[dict[str, Any]]:
    batch, horizon = (4, 4.0) if quick else (16, T_FINAL)
    rows = []
    for ctrl in ("smc", "fsmc"):
        for mode in ("reverse", "forward"):
            tu = _tuner(ctrl, batch, horizon, mode)
            keys = tu.batch_keys(0)
            temp = tu.temperature(0)
            fwd = jax.jit(lambda z, k, tu=tu, temp=temp: tu.train_loss_value(z, k, temp, NORMS))
            jax.block_until_ready(fwd(tu.z0, keys))
            t_f = _best(lambda fwd=fwd, keys=keys, tu=tu: fwd(tu.z0, keys), 3)
            t0 = time.perf_counter()
            jax.block_until_ready(tu.value_and_grad(tu.z0, keys, temp, NORMS))
            compile_s = time.perf_counter() - t0
            t_g = _best(lambda tu=tu, keys=keys, temp=temp: tu.value_and_grad(
                tu.z0, keys, temp, NORMS), 2)
            rows.append(_row(f"gradient {ctrl} {mode} step / forward (batch {batch})", t_g / t_f,
                             "ratio", note=f"step {t_g:.3f} s, forward {t_f:.3f} s, first call "
                             f"{compile_s:.1f} s"))
    return rows


def bench_memory(quick: bool) -> list[dict[str, Any]]:
    batch = 4 if quick else 64
    horizons = (2.0, 4.0) if quick else (10.0, 20.0, 40.0, 80.0)
    rows = []
    for mode in ("reverse", "forward"):
        for h in horizons:
            tu = _tuner("fsmc", batch, h, mode)
            lowered = tu.value_and_grad.lower(tu.z0, tu.batch_keys(0), 0.05, NORMS)
            mem = lowered.compile().memory_analysis()
            peak = sum(getattr(mem, f, 0) for f in (
                "temp_size_in_bytes", "argument_size_in_bytes", "output_size_in_bytes"))
            rows.append(_row(f"gradient memory fsmc {mode} batch {batch} horizon {h:g} s",
                             peak / 2**20, "MiB", note="XLA memory analysis"))
    return rows


def bench_compile(quick: bool) -> list[dict[str, Any]]:
    from wmrjax.sim.rollout import compiled_loops

    rows = []
    controller = get_controller("fsmc")
    params, ref = W.RobotParams(), W.paper_reference()
    g = controller.default_gains()
    t0 = time.perf_counter()
    jax.block_until_ready(W.rollout(controller, g, params, ref, t_final=T_FINAL, dt=1e-3).state)
    rows.append(_row("compile+run first FSMC rollout (40 s)", time.perf_counter() - t0, "s"))
    before = compiled_loops()
    for k in (0.5, 0.7):
        g2 = g.__class__(kf=k)
        W.rollout(controller, g2, params.replace(M=9.0 + k), ref, t_final=T_FINAL, dt=1e-3)
    rows.append(_row("recompilations after new gains/params", compiled_loops() - before,
                     "programs", note="must be 0"))
    tu = _tuner("fsmc", 4, 4.0 if quick else T_FINAL, "reverse")
    t0 = time.perf_counter()
    jax.block_until_ready(tu.value_and_grad(tu.z0, tu.batch_keys(0), 0.05, NORMS))
    rows.append(_row("compile+run first FSMC gradient (batch 4)", time.perf_counter() - t0, "s"))
    n0 = tu.value_and_grad._cache_size()
    jax.block_until_ready(tu.value_and_grad(tu.z0, tu.batch_keys(7), 0.02, NORMS))
    rows.append(_row("recompilations after new seeds/temperature",
                     tu.value_and_grad._cache_size() - n0, "programs", note="must be 0"))
    return rows


CACHE_PROBE = """
import time, jax
t0 = time.perf_counter()
from wmrjax.runtime.cache import enable_compilation_cache
enable_compilation_cache()
import wmrjax as W
from wmrjax.controllers import get_controller
c = get_controller("fsmc")
tr = W.rollout(c, c.default_gains(), W.RobotParams(), W.paper_reference(), t_final=40.0, dt=1e-3)
jax.block_until_ready(tr.state)
print(time.perf_counter() - t0)
"""


def bench_cache(quick: bool) -> list[dict[str, Any]]:
    rows = []
    with tempfile.TemporaryDirectory() as d:
        env = {**os.environ, "WMRJAX_CACHE_DIR": d}
        times = []
        for _ in range(2):
            t0 = time.perf_counter()
            out = subprocess.run([sys.executable, "-c", CACHE_PROBE], env=env, check=True,
                                 capture_output=True, text=True)
            times.append((time.perf_counter() - t0, float(out.stdout.split()[-1])))
        rows.append(_row("first process: start to first FSMC rollout", times[0][1], "s",
                         note=f"whole process {times[0][0]:.1f} s, cold cache"))
        rows.append(_row("second process: start to first FSMC rollout", times[1][1], "s",
                         "cold", times[0][1], note=f"whole process {times[1][0]:.1f} s"))
    return rows


SECTIONS = {"fuzzy": bench_fuzzy, "rollout": bench_rollout, "sensing": bench_sensing,
            "gradient": bench_gradient,
            "memory": bench_memory, "compile": bench_compile, "cache": bench_cache}


def machine() -> dict[str, Any]:
    return {"python": platform.python_version(), "jax": jax.__version__,
            "backend": jax.default_backend(), "devices": [str(d) for d in jax.devices()],
            "cpu_count": os.cpu_count(), "platform": platform.platform(),
            "processor": platform.processor(), "dtype": str(jnp.result_type(float)),
            "xla_flags": os.environ.get("XLA_FLAGS", "")}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tuning.benchmark", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="short horizons, small batches")
    p.add_argument("--json", help="also write the results to this JSON file")
    p.add_argument("--only", default=",".join(SECTIONS),
                   help=f"comma-separated sections [{','.join(SECTIONS)}]")
    p.add_argument("--robot", default=None,
                   help="rollout section: a built-in robot or robot file instead of the "
                   "paper's (its parameters, scaled paper path, actuator limits; the peers "
                   "stay the paper's)")
    args = p.parse_args(argv)
    robot = None
    if args.robot is not None:
        from wmrjax.robots.select import resolve_robot

        try:
            robot = resolve_robot(args.robot)
        except ValueError as err:
            p.error(f"--robot: {err}")
    only = [s for s in args.only.split(",") if s]
    bad = [s for s in only if s not in SECTIONS]
    if bad:
        p.error(f"--only: unknown sections {bad}; allowed: {', '.join(SECTIONS)}")
    info = machine()
    print(f"machine: {info['platform']}, {info['cpu_count']} cores, jax {info['jax']} "
          f"({info['backend']}), {info['dtype']}, XLA_FLAGS={info['xla_flags'] or '(none)'}",
          flush=True)
    results: dict[str, Any] = {"machine": info, "quick": args.quick}
    for name in only:
        print(f"[{name}]", flush=True)
        extra = {"robot": robot} if name == "rollout" and robot is not None else {}
        results[name] = SECTIONS[name](args.quick, **extra)
    if args.json:
        from wmrjax.io.atomic import atomic_write_json

        atomic_write_json(args.json, results)
    return 0


def script() -> int:
    """``python -m tuning.benchmark`` and the ``wmrjax-benchmark`` console script: the
    programs' start-up (devices, XLA flags; before JAX starts), then :func:`main`."""
    from wmrjax.cli import run_script

    return run_script(main, "python -m tuning.benchmark")


if __name__ == "__main__":
    sys.exit(script())

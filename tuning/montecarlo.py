"""Vectorised Monte-Carlo robustness evaluation: ``python -m tuning.montecarlo``.

Example::

    python -m tuning.montecarlo --ctrl fl,smc,fsmc --scenario paper --n 1000 --seed 0 \\
        --out /tmp/mc1000 [--gains FILE] [--reference paper] [--t-final 40] [--dt 0.001] \\
        [--chunk 128] [--settle-time 5] [--overwrite] [--devices N] \\
        [--coordinator HOST:PORT --num-processes N --process-id I]

What it does
------------
Run ``i`` (``i = 0 .. n-1``) of every controller uses the PRNG key
``keys[i]`` with ``keys = jax.random.split(jax.random.PRNGKey(seed), n)``: one realisation
of the scenario per key (true plant, torque disturbance, measurement noise, initial
offset, see :mod:`wmrjax.uncertainty.scenarios`), and **all controllers get the same keys** (common
random numbers: controller A's run 17 and controller B's run 17 face the same robot,
disturbance and noise).

The ensemble is evaluated ``chunk`` runs at a time by one jitted function of
``(gains, keys of one chunk)`` that ``vmap``s the closed loop over the keys and returns only
the per-run metrics of :func:`wmrjax.analysis.metrics.summarise` (the trajectories never leave the
compiled function), so memory is bounded by one chunk (about 6 MB per run for 40 s at
1 kHz in float32; the compiled chunk's temporary memory is measured and reported). The
last chunk is padded to the chunk size with copies of its last key (no recompilation) and
the padded runs are dropped. The metrics are reduced run by run (``lax.map``) after the
``vmap``-ed simulation, so they do not depend on the chunk's other runs. The simulation
itself is compiled for the chunk's width, and XLA may vectorise different widths
differently: a run's metrics then agree across chunk sizes to rounding (seen: up to
7e-14 relative in float64 at width 6 against widths 1, 2, 3 and 10, which agree bit for
bit), not always to the bit.

Devices and hosts (see ``docs/scaling.md``): the runs of each chunk are split over every
device JAX sees (all GPUs / TPU cores, and every process's devices when started with
``--coordinator HOST:PORT --num-processes N --process-id I``, see
:mod:`wmrjax.runtime.distributed`), or over the first ``--devices N``; run as a program on a CPU,
it asks JAX for one device per core first (:func:`wmrjax.runtime.sharding.cpu_device_per_core`),
since one CPU device keeps only one core busy. The chunk (default :data:`DEFAULT_CHUNK`
runs per device) is rounded up to
a multiple of the device count; device ``d`` simulates its ``chunk / devices`` keys with
the single-device program (``shard_map``), so every run's metrics are those of one device
running ``chunk / devices`` runs per call (the same bits; other widths agree to rounding),
and the padded runs are dropped before any statistic. The per-run
metrics are gathered to every process; statistics are computed from all of them, and
only process 0 writes files and prints.

Outputs (in ``--out``, which must be empty unless ``--overwrite``)
------------------------------------------------------------------
* ``summary.json`` (atomic): configuration, per controller the number of runs and of
  diverged runs and, over the **non-diverged** runs only (a diverged run is frozen, its
  metrics are finite but meaningless), mean, std (ddof = 1), median, 95th percentile and
  worst (maximum) of every metric; under ``"throughput"`` the compile and run times,
  rollout-steps (runs x control samples) and rollout-steps/s. Everything except
  ``"throughput"`` is a deterministic function of the options (same seed, same bytes).
* ``runs.csv``: one row per (controller, run): ``controller,run,<every metric>``.
* Figures (unless ``--no-figures``), from re-simulating the first ``--n-paths`` runs
  (the same keys, full trajectories recorded):
  ``envelopes.png`` (paths overlaid on the reference, and the position-error norm along
  time: median, 5-95 % band and range over those runs), ``error_hist.png`` (distributions
  over the whole ensemble of the RMS position error after the settling time and of the
  maximum position error), ``torque_psd.png`` (mean one-sided power spectral density of
  the right-wheel torque, Hann window, log-log).

A table per controller is printed to stdout; a progress bar goes to stderr (quiet when
stderr is not a terminal or ``WMRJAX_NO_PROGRESS=1``). Bad options exit with status 2
and one line naming the option, before anything is compiled.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import platform
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from wmrjax.cli.parsing import OneLineParser, integer, number, run_cli

__all__ = [
    "DEFAULT_CHUNK",
    "DEFAULT_OPTIONS",
    "STAT_NAMES",
    "TABLE_METRICS",
    "EnsembleResult",
    "build_summary",
    "describe",
    "ensemble_metrics",
    "main",
    "make_chunk_fn",
    "make_keys",
    "resolve_controllers",
    "runs_csv",
    "stats_over_runs",
]

PROG = "python -m tuning.montecarlo"

#: Default runs per device in a compiled chunk (the chunk is this times the device count):
#: ~0.7 GB of temporaries per device for 40 s at 1 kHz in float32 (FSMC), well under 2 GB.
#: Fewer runs per device pay the per-chunk overhead more often (FSMC, 2 CPU devices: 2.8 M
#: steps/s at 64 per device, 3.1 M at 128).
DEFAULT_CHUNK = 128


def chunk_for(chunk: int | None, devices: int) -> int:
    """The runs per compiled call asked for: ``chunk``, or ``None`` for
    :data:`DEFAULT_CHUNK` per device."""
    return DEFAULT_CHUNK * devices if chunk is None else chunk

#: Static options each controller gets unless a gains file says otherwise: SMC with the
#: paper's sign law (eq. 16), FSMC with the exact Mamdani engine.
DEFAULT_OPTIONS: dict[str, dict[str, Any]] = {
    "fl": {},
    "smc": {"switch": "sign"},
    "fsmc": {"engine": "exact"},
}

#: Rows of the printed table: (metric key of ``summarise``, label, unit).
TABLE_METRICS: tuple[tuple[str, str, str], ...] = (
    ("rms_pos", "RMS position error", "m"),
    ("max_pos", "max position error", "m"),
    ("rms_pos_settled", "RMS pos. error t>=settle", "m"),
    ("max_pos_settled", "max pos. error t>=settle", "m"),
    ("rms_heading_model", "RMS heading err (model)", "rad"),
    ("rms_heading_paper", "RMS heading err (paper)", "rad"),
    ("rms_torque_R", "RMS torque right", "N m"),
    ("rms_torque_L", "RMS torque left", "N m"),
    ("peak_torque_R", "peak |torque| right", "N m"),
    ("peak_torque_L", "peak |torque| left", "N m"),
    ("chattering_index", "chattering index", "N m/s"),
)

#: Order of the statistics of :func:`describe`.
STAT_NAMES = ("mean", "std", "median", "p95", "worst")

# Metrics that are flags / event times, not quantities to take statistics of.
_NOT_STATS = ("diverged", "diverged_at")


# --------------------------------------------------------------------------- helpers
def make_keys(seed: int, n: int) -> np.ndarray:
    """The ensemble's keys, ``jax.random.split(jax.random.PRNGKey(seed), n)``, as (n, 2)
    uint32 (raw keys), on the host."""
    import jax

    return np.asarray(jax.random.split(jax.random.PRNGKey(seed), n))


def _finite_or_none(x: Any) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None


def describe(values: np.ndarray) -> dict[str, float | None]:
    """mean, std (ddof = 1; 0 for one value), median, 95th percentile (linear
    interpolation) and worst (maximum) of ``values``; ``None`` for each when empty, and
    non-finite results become ``None`` (JSON has no NaN)."""
    v = np.asarray(values, dtype=np.float64).ravel()
    if v.size == 0:
        return dict.fromkeys(STAT_NAMES)
    return {
        "mean": _finite_or_none(np.mean(v)),
        "std": _finite_or_none(np.std(v, ddof=1) if v.size > 1 else 0.0),
        "median": _finite_or_none(np.median(v)),
        "p95": _finite_or_none(np.percentile(v, 95)),
        "worst": _finite_or_none(np.max(v)),
    }


def stats_over_runs(metrics: Mapping[str, np.ndarray]) -> dict[str, Any]:
    """Statistics of every metric over the non-diverged runs, and the divergence count.

    ``metrics`` maps each :func:`wmrjax.analysis.metrics.summarise` key to a (n,) array. Diverged
    runs are counted (``n_diverged``, their indices in ``diverged_runs``, the earliest
    ``diverged_at``) and left out of every statistic: their metrics describe a frozen
    robot, not the controller.
    """
    diverged = np.asarray(metrics["diverged"], dtype=bool).ravel()
    n = int(diverged.size)
    ok = ~diverged
    out: dict[str, Any] = {
        "n_runs": n,
        "n_diverged": int(diverged.sum()),
        "n_used": int(ok.sum()),
        "diverged_runs": [int(i) for i in np.flatnonzero(diverged)],
        "first_divergence_s": (_finite_or_none(np.min(np.asarray(metrics["diverged_at"])))
                               if diverged.any() else None),
        "stats": {},
    }
    for key, values in metrics.items():
        if key in _NOT_STATS:
            continue
        out["stats"][key] = describe(np.asarray(values).ravel()[ok])
    return out


def resolve_controllers(names: Sequence[str], gains_file: Mapping[str, tuple[Any, Any]] | None
                        = None, *, switch: str | None = None, engine: str | None = None
                        ) -> dict[str, tuple[Any, Any, str]]:
    """``{name: (controller, gains, source)}``: a gains-file entry wins (``source`` is
    ``"gains file"``), else the registry controller with :data:`DEFAULT_OPTIONS` (``switch``
    / ``engine`` override SMC's / FSMC's) and its documented default gains."""
    from wmrjax.controllers import get_controller

    out = {}
    for name in names:
        if gains_file and name in gains_file:
            controller, gains = gains_file[name]
            out[name] = (controller, gains, "gains file")
            continue
        options = dict(DEFAULT_OPTIONS.get(name, {}))
        if name == "smc" and switch is not None:
            options["switch"] = switch
        if name == "fsmc" and engine is not None:
            options["engine"] = engine
        controller = get_controller(name, **options)
        out[name] = (controller, controller.default_gains(), "default")
    return out


def controller_options(controller: Any) -> dict[str, Any]:
    """The static options of a controller that are plain values (for reports)."""
    out = {}
    for f in dataclasses.fields(controller):
        v = getattr(controller, f.name)
        if isinstance(v, (str, bool, int, float)) or v is None:
            out[f.name] = v
    return out


def gains_dict(gains: Any) -> dict[str, Any]:
    from wmrjax.io.gains import gains_to_dict

    return gains_to_dict(gains)


# ------------------------------------------------------------------------- ensemble
def _chunk_metrics_impl(gains: Any, keys: Any, nominal: Any, reference: Any, *,
                        controller: Any, scenario: Any, t_final: float, dt: float,
                        control_period: float | None, settle_time: float, bound: Any
                        ) -> dict[str, Any]:
    import jax

    from wmrjax.analysis.metrics import summarise
    from wmrjax.montecarlo.ensemble import ensemble_rollout

    traj = ensemble_rollout(controller, gains, scenario, keys, nominal, reference,
                            t_final=t_final, dt=dt, control_period=control_period, bound=bound)
    # Reduce run by run: the metrics then do not depend on the vmap width (chunk size).
    return jax.lax.map(lambda tr: summarise(tr, settle_time), traj)


_STATIC = ("controller", "scenario", "t_final", "dt", "control_period", "settle_time", "bound")
_chunk_jit: Any = None
_sharded_chunk_jit: Any = None


def _sharded_chunk_impl(gains: Any, keys: Any, nominal: Any, reference: Any, *, mesh: Any,
                        **static: Any) -> dict[str, Any]:
    """:func:`_chunk_metrics_impl` under ``shard_map``: each device of ``mesh`` runs the
    single-device program on its ``chunk / devices`` keys; the metrics stay sharded."""
    import functools

    from jax.sharding import PartitionSpec as P

    from wmrjax.runtime.sharding import AXIS, runs_sharded

    body = functools.partial(_chunk_metrics_impl, **static)
    return runs_sharded(body, mesh, (P(), P(AXIS), P(), P()), P(AXIS))(
        gains, keys, nominal, reference)


def make_chunk_fn(controller: Any, scenario: Any, nominal: Any, reference: Any, *,
                  t_final: float, dt: float, control_period: float | None = None,
                  settle_time: float = 5.0, bound: Any = None, mesh: Any = None) -> Any:
    """The jitted ``(gains, keys) -> {metric: (chunk,)}`` of one chunk of runs.

    The closed loop is ``vmap``-ed over the keys (:func:`wmrjax.montecarlo.ensemble.ensemble_rollout`),
    then the metrics are computed run by run with ``lax.map`` so that they do not depend on
    the other runs (equal across chunk sizes to rounding). One module-level ``jax.jit`` with
    the structure as static arguments, so equal settings reuse the compiled code. The
    returned callable has ``.lower(gains, keys)`` and ``.compile(gains, keys)`` for
    ahead-of-time compilation.

    With a ``mesh`` (:func:`wmrjax.runtime.sharding.ensemble_mesh`), the chunk (a multiple of
    ``mesh.size``) is split over its devices with ``shard_map``: device ``d`` simulates
    keys ``d c/D .. (d+1) c/D - 1`` and keeps their metrics (output sharded the same way;
    :func:`wmrjax.runtime.sharding.to_host` gathers them). Each run's metrics are the same bits as
    on one device with ``c / D`` runs per call: each device runs the single-device program
    on its slice.
    """
    global _chunk_jit, _sharded_chunk_jit
    import jax

    from wmrjax.sim.rollout import DivergenceBound

    if mesh is not None:
        # The inputs arrive placed (keys split over the mesh, the rest replicated:
        # wmrjax.runtime.sharding.shard_runs / replicate), and jit follows their sharding.
        if _sharded_chunk_jit is None:
            _sharded_chunk_jit = jax.jit(_sharded_chunk_impl,
                                         static_argnames=(*_STATIC, "mesh"))
        jitted = _sharded_chunk_jit
    else:
        if _chunk_jit is None:
            _chunk_jit = jax.jit(_chunk_metrics_impl, static_argnames=_STATIC)
        jitted = _chunk_jit
    static = dict(controller=controller, scenario=scenario, t_final=float(t_final),
                  dt=float(dt), control_period=None if control_period is None else
                  float(control_period), settle_time=float(settle_time),
                  bound=DivergenceBound() if bound is None else bound)
    if mesh is not None:
        static["mesh"] = mesh

    class _Chunk:
        def __call__(self, gains: Any, keys: Any) -> dict[str, Any]:
            return jitted(gains, keys, nominal, reference, **static)

        def lower(self, gains: Any, keys: Any) -> Any:
            return jitted.lower(gains, keys, nominal, reference, **static)

        def compile(self, gains: Any, keys: Any) -> tuple[Any, Any]:
            """``(compiled, call)``: the AOT executable (for ``memory_analysis``) and
            ``call(gains, keys)`` running it."""
            compiled = self.lower(gains, keys).compile()
            return compiled, lambda g, k: compiled(g, k, nominal, reference)

    return _Chunk()


@dataclasses.dataclass
class EnsembleResult:
    """Per-run metrics of one controller over the ensemble, and how long it took."""

    metrics: dict[str, np.ndarray]
    n_runs: int
    n_samples: int
    chunk: int
    compile_s: float
    run_s: float
    chunk_memory_bytes: int | None
    devices: int = 1
    processes: int = 1
    #: ``(device id, runs)`` of each shard of a chunk's metrics held by this process
    #: (the first chunk): how the work was split.
    shard_layout: list[tuple[int, int]] = dataclasses.field(default_factory=list)

    @property
    def steps(self) -> int:
        """Rollout-steps: runs x control samples."""
        return self.n_runs * self.n_samples

    @property
    def steps_per_s(self) -> float:
        return self.steps / self.run_s if self.run_s > 0 else float("nan")

    def throughput(self) -> dict[str, Any]:
        return {
            "compile_s": self.compile_s,
            "run_s": self.run_s,
            "wall_s": self.compile_s + self.run_s,
            "runs": self.n_runs,
            "control_samples_per_run": self.n_samples,
            "steps": self.steps,
            "steps_per_s": self.steps_per_s,
            "chunk": self.chunk,
            "chunk_memory_bytes": self.chunk_memory_bytes,
            "devices": self.devices,
            "processes": self.processes,
            "runs_per_device": self.chunk // max(1, self.devices),
        }


def _memory_bytes(compiled: Any) -> int | None:
    try:
        ma = compiled.memory_analysis()
    except Exception:  # pragma: no cover - backend without memory analysis
        return None
    if ma is None:  # pragma: no cover
        return None
    total = 0
    for name in ("temp_size_in_bytes", "argument_size_in_bytes", "output_size_in_bytes",
                 "generated_code_size_in_bytes"):
        total += int(getattr(ma, name, 0) or 0)
    return total


def ensemble_metrics(controller: Any, gains: Any, scenario: Any, keys: Any, nominal: Any,
                     reference: Any, *, t_final: float, dt: float,
                     control_period: float | None = None, settle_time: float = 5.0,
                     chunk: int | None = None, bound: Any = None,
                     desc: str | None = None, devices: int | None = None,
                     mesh: Any = None) -> EnsembleResult:
    """Per-run metrics for ``keys`` ((n, 2) raw keys), ``chunk`` runs per compiled call
    (default :data:`DEFAULT_CHUNK` runs per device of the mesh).

    The runs of each chunk are split over ``mesh`` (default
    :func:`wmrjax.runtime.sharding.ensemble_mesh` of ``devices``: every device of every process,
    or the first ``devices``). The effective chunk is ``min(chunk, n)`` rounded up to a
    multiple of the device count; the last chunk is padded with its last key and the
    padding dropped before anything else sees the metrics. ``desc`` shows a
    :class:`tuning.progress.Progress` bar. Every process gets the metrics of all ``n`` runs
    (NumPy), whatever the number of devices and processes.
    """
    from tuning.progress import Progress
    from wmrjax.runtime.sharding import (
        device_summary,
        ensemble_mesh,
        pad_rows,
        pad_to_multiple,
        replicate,
        shard_runs,
        shard_shapes,
        to_host,
    )
    from wmrjax.sim.rollout import make_time_grid

    grid = make_time_grid(t_final, dt, control_period)
    keys = np.asarray(keys)
    n = int(keys.shape[0])
    if n < 1:
        raise ValueError("ensemble_metrics needs at least one key")
    if chunk is not None and (isinstance(chunk, bool) or not isinstance(chunk, (int, np.integer))
                              or chunk < 1):
        raise ValueError(f"chunk={chunk!r} is not allowed; allowed: an integer >= 1")
    if mesh is None:
        mesh = ensemble_mesh(devices)
    n_dev = int(mesh.size)
    c = pad_to_multiple(int(min(chunk_for(chunk, n_dev), n)), n_dev)
    # Shared inputs go to every device once (the AOT executable wants them placed).
    gains, nominal, reference = replicate((gains, nominal, reference), mesh)
    fn = make_chunk_fn(controller, scenario, nominal, reference, t_final=t_final, dt=dt,
                       control_period=control_period, settle_time=settle_time, bound=bound,
                       mesh=mesh)
    t0 = time.perf_counter()
    compiled, call = fn.compile(gains, shard_runs(pad_rows(keys[:c], c), mesh))
    compile_s = time.perf_counter() - t0
    mem = _memory_bytes(compiled)

    parts: list[dict[str, np.ndarray]] = []
    n_chunks = -(-n // c)
    bar = Progress(n, desc) if desc is not None else None
    n_div = 0
    layout: list[tuple[int, int]] = []
    t0 = time.perf_counter()
    for j in range(n_chunks):
        lo, hi = j * c, min((j + 1) * c, n)
        # pad with copies of the last key: same shape, no recompilation
        block = shard_runs(pad_rows(keys[lo:hi], c), mesh)
        sharded = call(gains, block)
        if j == 0:
            layout = [(d, shape[0]) for d, shape in shard_shapes(sharded["diverged"])]
        out = to_host(sharded)
        part = {k: np.asarray(v)[: hi - lo] for k, v in out.items()}
        parts.append(part)
        n_div += int(np.sum(part["diverged"]))
        if bar is not None:
            bar.update(hi - lo, diverged=n_div)
    run_s = time.perf_counter() - t0
    if bar is not None:
        bar.close()
    from wmrjax.analysis.metrics import METRIC_DOCS

    # lax.map returns the dict with sorted keys; use the documented order (METRIC_DOCS).
    order = [k for k in METRIC_DOCS if k in parts[0]] + sorted(set(parts[0]) - set(METRIC_DOCS))
    metrics = {k: np.concatenate([p[k] for p in parts]) for k in order}
    info = device_summary(mesh)
    return EnsembleResult(metrics=metrics, n_runs=n, n_samples=grid.n_samples, chunk=c,
                          compile_s=compile_s, run_s=run_s, chunk_memory_bytes=mem,
                          devices=info["devices"], processes=info["processes"],
                          shard_layout=layout)


def _subset_impl(gains: Any, keys: Any, nominal: Any, reference: Any, *, controller: Any,
                 scenario: Any, t_final: float, dt: float, control_period: float | None,
                 bound: Any) -> Any:
    from wmrjax.montecarlo.ensemble import ensemble_rollout

    return ensemble_rollout(controller, gains, scenario, keys, nominal, reference,
                            t_final=t_final, dt=dt, control_period=control_period, bound=bound)


_subset_jit: Any = None


def simulate_subset(controller: Any, gains: Any, scenario: Any, keys: Any, nominal: Any,
                    reference: Any, *, t_final: float, dt: float,
                    control_period: float | None = None, bound: Any = None) -> Any:
    """Full trajectories (a batched :class:`~wmrjax.sim.trajectory.Trajectory`, on the host)
    of the runs with these keys: the same runs as in the ensemble, for figures."""
    global _subset_jit
    import jax

    from wmrjax.sim.rollout import DivergenceBound

    if _subset_jit is None:
        _subset_jit = jax.jit(_subset_impl, static_argnames=(*_STATIC[:-2], "bound"))
    traj = _subset_jit(gains, np.asarray(keys), nominal, reference, controller=controller,
                       scenario=scenario, t_final=float(t_final), dt=float(dt),
                       control_period=None if control_period is None else
                       float(control_period),
                       bound=DivergenceBound() if bound is None else bound)
    return jax.tree_util.tree_map(np.asarray, traj)


# -------------------------------------------------------------------------- reports
def build_summary(config: Mapping[str, Any], results: Mapping[str, EnsembleResult],
                  entries: Mapping[str, tuple[Any, Any, str]]) -> dict[str, Any]:
    """The deterministic part of ``summary.json`` (no timings): a pure function of the
    configuration and the per-run metrics."""
    from wmrjax.analysis.metrics import METRIC_DOCS

    ctrls = {}
    for name, res in results.items():
        controller, gains, source = entries[name]
        ctrls[name] = {
            "options": controller_options(controller),
            "gains": gains_dict(gains),
            "gains_source": source,
            **stats_over_runs(res.metrics),
        }
    return {
        "format": "wmrjax-montecarlo/1",
        "config": dict(config),
        "statistics": "over the non-diverged runs only; std with ddof=1; p95 = 95th "
                      "percentile (linear interpolation); worst = maximum",
        "metric_docs": dict(METRIC_DOCS),
        "controllers": ctrls,
    }


def _fmt(x: float | None) -> str:
    return "-" if x is None else f"{x:.4g}"


def format_table(name: str, summary_entry: Mapping[str, Any], throughput: Mapping[str, Any]
                 | None = None, label: str | None = None) -> str:
    """The printed table of one controller."""
    n, nd = summary_entry["n_runs"], summary_entry["n_diverged"]
    head = label or name
    lines = [f"{head}: {n} runs, {nd} diverged"
             + (f" (first at t = {summary_entry['first_divergence_s']:.3f} s)" if nd else "")
             + f"; statistics over the {n - nd} non-diverged runs"]
    lines.append(f"  {'metric':<26}{'unit':>6}" + "".join(f"{s:>11}" for s in STAT_NAMES))
    for key, text, unit in TABLE_METRICS:
        st = summary_entry["stats"].get(key)
        if st is None:
            continue
        lines.append(f"  {text:<26}{unit:>6}" + "".join(f"{_fmt(st[s]):>11}"
                                                         for s in STAT_NAMES))
    if throughput:
        mem = throughput.get("chunk_memory_bytes")
        lines.append(
            f"  throughput: {throughput['steps']:,} rollout-steps in {throughput['run_s']:.2f} s"
            f" = {throughput['steps_per_s']:.3g} steps/s (compile {throughput['compile_s']:.1f}"
            f" s, wall {throughput['wall_s']:.1f} s; chunk {throughput['chunk']}"
            + (f" over {throughput['devices']} devices" if throughput.get("devices", 1) > 1
               else "")
            + (f", {mem / 1e9:.2f} GB per chunk" + (" per device" if throughput.get(
                "devices", 1) > 1 else "") if mem else "") + ")")
    return "\n".join(lines)


def runs_csv(results: Mapping[str, EnsembleResult]) -> str:
    """``controller,run,<metrics...>`` with one row per run; numbers in the shortest
    repr that round-trips in their dtype; ``diverged`` as 0/1."""
    keys: list[str] = []
    for res in results.values():
        for k in res.metrics:
            if k not in keys:
                keys.append(k)
    rows = ["controller,run," + ",".join(keys)]
    for name, res in results.items():
        cols = []
        for k in keys:
            v = np.asarray(res.metrics[k])
            if v.dtype == bool:
                cols.append([str(int(x)) for x in v])
            else:
                cols.append([str(x) for x in v])  # numpy scalars: shortest round-trip repr
        for i in range(res.n_runs):
            rows.append(f"{name},{i}," + ",".join(col[i] for col in cols))
    return "\n".join(rows) + "\n"


def machine_info() -> dict[str, Any]:
    import jax
    import jax.numpy as jnp

    return {"python": platform.python_version(), "jax": jax.__version__,
            "backend": jax.default_backend(), "cpu_count": os.cpu_count(),
            "platform": platform.platform(), "dtype": str(jnp.result_type(float))}


# -------------------------------------------------------------------------- figures
def log_histogram(results: Mapping[str, Any], key: str,
                  bins: int) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Per controller, the positive finite values of metric ``key`` over non-diverged runs,
    and ``bins`` log-spaced edges covering them all (for error histograms)."""
    vals = {}
    for name, res in results.items():
        ok = ~np.asarray(res.metrics["diverged"], dtype=bool)
        v = np.asarray(res.metrics[key], dtype=float)[ok]
        vals[name] = v[np.isfinite(v) & (v > 0)]
    allv = np.concatenate([v for v in vals.values() if v.size] or [np.array([1e-6, 1.0])])
    edges = np.logspace(np.log10(allv.min()) - 0.05, np.log10(allv.max()) + 0.05, bins)
    return vals, edges


def _psd(x: np.ndarray, fs: float) -> tuple[np.ndarray, np.ndarray]:
    """One-sided Hann-windowed periodogram of each row of ``x`` (mean removed), units²/Hz."""
    x = np.asarray(x, dtype=np.float64)
    n = x.shape[-1]
    w = np.sin(np.pi * np.arange(n) / n) ** 2
    spec = np.fft.rfft((x - x.mean(axis=-1, keepdims=True)) * w, axis=-1)
    p = np.abs(spec) ** 2 / (fs * np.sum(w**2))
    p[..., 1:] *= 2.0
    if n % 2 == 0:
        p[..., -1] /= 2.0
    return np.fft.rfftfreq(n, 1.0 / fs), p


def _log_smooth(f: np.ndarray, p: np.ndarray, per_decade: int = 40) -> tuple[np.ndarray,
                                                                              np.ndarray]:
    """Average a spectrum over log-spaced frequency bins (for a readable log-log plot)."""
    f, p = f[1:], p[1:]
    if f.size == 0:
        return f, p
    edges = np.logspace(np.log10(f[0]), np.log10(f[-1]) + 1e-9,
                        max(2, int(per_decade * np.log10(f[-1] / f[0])) + 1))
    idx = np.digitize(f, edges)
    fc, pc = [], []
    for b in np.unique(idx):
        m = idx == b
        fc.append(np.exp(np.mean(np.log(f[m]))))
        pc.append(np.mean(p[m]))
    return np.asarray(fc), np.asarray(pc)


def _colors() -> dict[str, str]:
    return {"fl": "tab:blue", "smc": "tab:orange", "fsmc": "tab:green"}


def make_figures(out: Path, trajs: Mapping[str, Any], results: Mapping[str, EnsembleResult],
                 title: str) -> list[str]:
    """Write ``envelopes.png``, ``error_hist.png`` and ``torque_psd.png``; returns names."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colors = _colors()
    names = list(trajs)
    written = []

    # --- paths and error envelopes
    fig, ax = plt.subplots(2, len(names), figsize=(4.6 * len(names), 8.4), squeeze=False)
    for j, name in enumerate(names):
        tr = trajs[name]
        col = colors.get(name, f"C{j}")
        div = np.asarray(tr.diverged, dtype=bool)
        a = ax[0, j]
        a.plot(tr.reference.q[0, :, 0], tr.reference.q[0, :, 1], "k--", lw=1.0,
               label="reference")
        for i in range(tr.state.shape[0]):
            a.plot(tr.state[i, :, 0], tr.state[i, :, 1], color="tab:red" if div[i] else col,
                   lw=0.6, alpha=0.5)
        a.set(xlabel="X [m]", ylabel="Y [m]", aspect="equal",
              title=f"{name}: {tr.state.shape[0]} paths ({int(div.sum())} diverged, red)")
        a.legend(loc="best", fontsize=8)
        t = tr.t[0]
        err = np.hypot(*np.moveaxis(tr.reference.q - tr.state[..., 0:2], -1, 0))
        err = err[~div] if (~div).any() else err
        floor = 1e-9
        lo5, med, hi95 = np.percentile(err, [5, 50, 95], axis=0)
        b = ax[1, j]
        b.fill_between(t, np.maximum(err.min(0), floor), np.maximum(err.max(0), floor),
                       color=col, alpha=0.15, lw=0, label="min-max")
        b.fill_between(t, np.maximum(lo5, floor), np.maximum(hi95, floor), color=col,
                       alpha=0.35, lw=0, label="5-95 %")
        b.plot(t, np.maximum(med, floor), color=col, lw=1.2, label="median")
        b.set(xlabel="t [s]", ylabel="|q_d - q| [m]", yscale="log",
              title=f"{name}: position error envelope")
        b.legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(out / "envelopes.png", dpi=100)
    plt.close(fig)
    written.append("envelopes.png")

    # --- error distributions over the whole ensemble
    fig, ax = plt.subplots(1, 2, figsize=(11, 4.2))
    for k, (key, label) in enumerate((("rms_pos_settled", "RMS |q_d - q| after settling [m]"),
                                      ("max_pos", "max |q_d - q| over the run [m]"))):
        vals, edges = log_histogram(results, key, 50)
        for j, (name, v) in enumerate(vals.items()):
            nd = int(np.sum(results[name].metrics["diverged"]))
            ax[k].hist(v, bins=edges, histtype="step", lw=1.5, color=colors.get(name, f"C{j}"),
                       label=f"{name} (n={v.size}, {nd} diverged)")
        ax[k].set(xscale="log", xlabel=label, ylabel="runs")
        ax[k].legend(fontsize=8)
    fig.suptitle(title + ": error distributions (non-diverged runs)")
    fig.tight_layout()
    fig.savefig(out / "error_hist.png", dpi=100)
    plt.close(fig)
    written.append("error_hist.png")

    # --- torque spectrum
    fig, a = plt.subplots(figsize=(7, 4.6))
    for j, name in enumerate(names):
        tr = trajs[name]
        div = np.asarray(tr.diverged, dtype=bool)
        x = tr.torque[~div, :, 0] if (~div).any() else tr.torque[:, :, 0]
        fs = 1.0 / float(tr.t[0, 1] - tr.t[0, 0])
        f, p = _psd(x, fs)
        fc, pc = _log_smooth(f, p.mean(axis=0))
        a.loglog(fc, np.maximum(pc, 1e-30), color=colors.get(name, f"C{j}"),
                 label=f"{name} ({x.shape[0]} runs)")
    a.set(xlabel="frequency [Hz]", ylabel="PSD of T_R [N² m² / Hz]",
          title=title + ": mean right-wheel torque spectrum")
    a.grid(True, which="both", alpha=0.3)
    a.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "torque_psd.png", dpi=100)
    plt.close(fig)
    written.append("torque_psd.png")
    return written


# ------------------------------------------------------------------------------ CLI
def tracking_controllers() -> list[str]:
    """Registry names of the controllers that track a reference (``torque`` does not)."""
    from wmrjax.controllers import CONTROLLERS

    return [k for k, v in CONTROLLERS.items() if getattr(v, "tracks_reference", True)]


def parse_controller_list(text: str) -> list[str]:
    allowed = tracking_controllers()
    names = [s.strip() for s in text.split(",")]
    if not text.strip() or any(not s for s in names):
        raise ValueError(f"--ctrl={text!r} is not a comma-separated list of controllers; "
                         f"allowed: {', '.join(allowed)}")
    for s in names:
        if s not in allowed:
            raise ValueError(f"--ctrl: unknown controller {s!r}; allowed: {', '.join(allowed)}")
    if len(set(names)) != len(names):
        raise ValueError(f"--ctrl={text!r} names a controller twice")
    return names


def build_parser() -> OneLineParser:
    p = OneLineParser(prog=PROG, description="Monte-Carlo robustness evaluation of the "
                      "controllers over a scenario (see the module docstring).")
    p.add_argument("--ctrl", default="fl,smc,fsmc",
                   help="comma-separated controllers (fl, smc, fsmc) [fl,smc,fsmc]")
    p.add_argument("--scenario", default="paper",
                   help="built-in scenario name or a .toml/.json scenario file [paper]")
    p.add_argument("--n", type=integer("--n", 1), default=1000,
                   help="number of runs (>= 1) [1000]")
    p.add_argument("--seed", type=integer("--seed", 0), default=0,
                   help="seed of jax.random.PRNGKey; keys = split(PRNGKey(seed), n) [0]")
    p.add_argument("--gains", help="gains file of tuning.optimise (wmrjax-gains/1): its "
                   "controllers override the defaults of those names")
    p.add_argument("--reference", default="paper",
                   help="reference path: paper (eq. 34), circle, figure8 [paper]")
    p.add_argument("--t-final", type=number("--t-final"), default=40.0,
                   help="horizon, s [40]")
    p.add_argument("--dt", type=number("--dt"), default=1e-3,
                   help="RK4 step, s [0.001]")
    p.add_argument("--control-period", type=number("--control-period"), default=None,
                   help="controller sample period, s, a whole multiple of --dt [= dt]")
    p.add_argument("--chunk", type=integer("--chunk", 1), default=None,
                   help=f"runs per compiled vmap call, split over the devices (memory ~6 MB "
                   f"per run for 40 s at 1 kHz, float32) [{DEFAULT_CHUNK} per device]")
    p.add_argument("--settle-time", type=number("--settle-time"), default=5.0,
                   help="start of the window of the *_settled metrics, s, 0 <= it < "
                   "--t-final [5]")
    p.add_argument("--switch", default=None,
                   help="SMC switching law when not from --gains: sign, saturation, tanh "
                   "[sign, the paper's eq. 16]")
    p.add_argument("--engine", default=None,
                   help="FSMC fuzzy engine when not from --gains: exact or smooth [exact]")
    p.add_argument("--n-paths", type=integer("--n-paths", 0), default=32,
                   help="runs re-simulated with full trajectories for the figures [32]")
    p.add_argument("--no-figures", action="store_true", help="write no figures")
    p.add_argument("--x64", action="store_true", help="compute in float64 (default float32)")
    p.add_argument("--out", required=True, help="output directory (must be empty unless "
                   "--overwrite)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace the files of a non-empty --out")
    from wmrjax.cli.flags import add_distributed_arguments

    add_distributed_arguments(p)  # --devices, --coordinator, --num-processes, --process-id
    return p


@dataclasses.dataclass
class Setup:
    """Everything a run needs, validated (built before any compilation)."""

    names: list[str]
    entries: dict[str, tuple[Any, Any, str]]
    scenario: Any
    reference_name: str
    nominal: Any
    reference: Any
    n: int
    seed: int
    t_final: float
    dt: float
    control_period: float | None
    settle_time: float
    chunk: int | None  # None: DEFAULT_CHUNK per device
    n_samples: int
    gains_path: str | None
    devices: int | None = None  # --devices (None: all)
    mesh: Any = None  # set by main once JAX (and jax.distributed) has started


def validate(args: argparse.Namespace) -> Setup:
    """Check every option (ValueError naming it); compiles nothing."""
    import wmrjax as W
    from wmrjax.io.gains import load_gains
    from wmrjax.plant.reference import REFERENCES
    from wmrjax.sim.rollout import make_time_grid
    from wmrjax.uncertainty.scenarios import resolve_scenario

    names = parse_controller_list(args.ctrl)
    try:
        scenario = resolve_scenario(args.scenario)
    except ValueError as err:
        raise ValueError(f"--scenario: {err}") from None
    if args.reference not in REFERENCES:
        raise ValueError(f"--reference: unknown reference {args.reference!r}; allowed: "
                         f"{', '.join(REFERENCES)}")
    try:
        grid = make_time_grid(args.t_final, args.dt, args.control_period)
    except ValueError as err:
        raise ValueError(f"--t-final/--dt/--control-period: {err}") from None
    if not (0.0 <= args.settle_time < grid.t_final):
        raise ValueError(f"--settle-time={args.settle_time!r} is not allowed; allowed: "
                         f"0 <= settle time < --t-final = {grid.t_final:g} s")
    if scenario.disturbance_std and max(scenario.disturbance_std) > 0 and (
            scenario.disturbance_cutoff >= 0.5 / grid.control_period):
        raise ValueError(f"--scenario {scenario.name!r}: disturbance_cutoff="
                         f"{scenario.disturbance_cutoff} Hz is not below the Nyquist "
                         f"frequency {0.5 / grid.control_period:g} Hz of the control period")
    gains_file = None
    if args.gains is not None:
        try:
            gains_file = load_gains(args.gains)
        except ValueError as err:
            raise ValueError(f"--gains: {err}") from None
    try:
        entries = resolve_controllers(names, gains_file, switch=args.switch,
                                      engine=args.engine)
    except ValueError as err:
        raise ValueError(f"--switch/--engine: {err}") from None
    nominal = W.RobotParams()
    return Setup(names=names, entries=entries, scenario=scenario,
                 reference_name=args.reference, nominal=nominal,
                 reference=W.get_reference(args.reference, nominal), n=args.n, seed=args.seed,
                 t_final=grid.t_final, dt=grid.dt,
                 control_period=args.control_period, settle_time=args.settle_time,
                 chunk=args.chunk, n_samples=grid.n_samples, gains_path=args.gains,
                 devices=getattr(args, "devices", None))


def config_dict(s: Setup) -> dict[str, Any]:
    import jax.numpy as jnp

    from wmrjax.sim.rollout import DivergenceBound

    return {
        "scenario": s.scenario.to_dict(),
        "reference": s.reference_name,
        "n": s.n,
        "seed": s.seed,
        "keys": "jax.random.split(jax.random.PRNGKey(seed), n); the same keys for every "
                "controller (common random numbers)",
        "t_final_s": s.t_final,
        "dt_s": s.dt,
        "control_period_s": s.control_period if s.control_period is not None else s.dt,
        "control_samples": s.n_samples,
        "settle_time_s": s.settle_time,
        # As asked (None: DEFAULT_CHUNK per device); "throughput" has the chunk used.
        "chunk": None if s.chunk is None else min(s.chunk, s.n),
        "dtype": str(jnp.result_type(float)),
        "nominal": {k: float(v) for k, v in s.nominal.as_dict().items()},
        "divergence_bound": dataclasses.asdict(DivergenceBound()),
        "gains_file": s.gains_path,
    }


def run_setup(s: Setup, *, progress: bool = True) -> dict[str, EnsembleResult]:
    """The ensemble of every controller of ``s`` (same keys for all), split over
    ``s.mesh``."""
    keys = make_keys(s.seed, s.n)
    results = {}
    for name in s.names:
        controller, gains, _ = s.entries[name]
        results[name] = ensemble_metrics(
            controller, gains, s.scenario, keys, s.nominal, s.reference, t_final=s.t_final,
            dt=s.dt, control_period=s.control_period, settle_time=s.settle_time,
            chunk=s.chunk, desc=name if progress else None, devices=s.devices, mesh=s.mesh)
    return results


def main(argv: list[str] | None = None) -> int:
    from wmrjax.runtime import distributed

    args = build_parser().parse_args(argv)
    # Every option is checked before JAX starts (and before jax.distributed connects).
    from wmrjax.cli.flags import distributed_options

    dist = distributed_options(args)
    if args.x64:
        import jax

        jax.config.update("jax_enable_x64", True)
    s = validate(args)
    check_out(args.out, args.overwrite)
    distributed.initialize(dist)  # before any JAX computation
    from wmrjax.runtime.sharding import ensemble_mesh

    s.mesh = ensemble_mesh(args.devices, option="--devices")
    writer = distributed.is_writer()  # only process 0 writes and prints
    out = prepare_out(args.out, args.overwrite) if writer else Path(args.out)
    t_start = time.perf_counter()
    from wmrjax.runtime.sharding import device_summary

    dev = device_summary(s.mesh)
    split = (f", {dev['devices']} devices" if dev["devices"] > 1 else "") + (
        f" in {dev['processes']} processes" if dev["processes"] > 1 else "")
    if writer:
        print(f"{PROG}: scenario {s.scenario.name!r}, reference {s.reference_name!r}, "
              f"n = {s.n}, seed = {s.seed}, t_final = {s.t_final:g} s, dt = {s.dt:g} s, "
              f"chunk = {min(chunk_for(s.chunk, dev['devices']), s.n)}{split}",
              flush=True)
    results = run_setup(s, progress=writer)
    if not writer:
        return 0
    summary = build_summary(config_dict(s), results, s.entries)
    summary["throughput"] = {name: res.throughput() for name, res in results.items()}
    summary["machine"] = {**machine_info(), "sharding": dev}
    for name in s.names:
        controller = s.entries[name][0]
        opts = ", ".join(f"{k}={v}" for k, v in controller_options(controller).items())
        label = f"{name}" + (f" ({opts})" if opts else "") + f" [gains: {s.entries[name][2]}]"
        print()
        print(format_table(name, summary["controllers"][name], summary["throughput"][name],
                           label=label))
    from wmrjax.io.atomic import atomic_write_json, atomic_write_text

    atomic_write_text(out / "runs.csv", runs_csv(results))
    written = ["summary.json", "runs.csv"]
    if not args.no_figures and args.n_paths > 0:
        k = min(args.n_paths, s.n)
        keys = make_keys(s.seed, s.n)[:k]
        trajs = {}
        for name in s.names:
            controller, gains, _ = s.entries[name]
            trajs[name] = simulate_subset(controller, gains, s.scenario, keys, s.nominal,
                                          s.reference, t_final=s.t_final, dt=s.dt,
                                          control_period=s.control_period)
        written += make_figures(out, trajs, results,
                                title=f"scenario {s.scenario.name}, n = {s.n}")
    summary["total_wall_s"] = time.perf_counter() - t_start
    atomic_write_json(out / "summary.json", summary)
    print(f"\nwrote {', '.join(str(out / w) for w in written)} "
          f"({summary['total_wall_s']:.1f} s in all)")
    return 0


def check_out(path: str, overwrite: bool) -> None:
    """ValueError if ``--out`` is a file, or a non-empty directory without ``--overwrite``."""
    out = Path(path)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {str(out)!r} exists and is not a directory")
    if out.is_dir() and any(out.iterdir()) and not overwrite:
        raise ValueError(f"--out {str(out)!r} is not empty; allowed: an empty or new "
                         "directory, or pass --overwrite to replace its files")


def prepare_out(path: str, overwrite: bool) -> Path:
    """Check ``--out`` (see :func:`check_out`) and create it."""
    from wmrjax.io.atomic import prepare_out_dir

    check_out(path, overwrite)
    return prepare_out_dir(path, overwrite=overwrite)


def cli(argv: list[str] | None = None, prog: str = PROG, entry: Any = None) -> int:
    """``main`` with one-line errors: returns the exit status (2 for a bad option)."""
    try:
        return run_cli(entry or main, argv, prog)
    except SystemExit as exc:  # argparse (OneLineParser) already printed its one line
        return int(exc.code) if isinstance(exc.code, int) else 2


if __name__ == "__main__":
    from wmrjax.cli.parsing import program_start

    program_start()  # devices and XLA flags, before JAX starts
    sys.exit(cli())

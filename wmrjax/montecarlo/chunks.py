"""The chunked, sharded Monte-Carlo engine: per-run metrics of an ensemble, a chunk of runs
per compiled call, split over devices.

Keys: run ``i`` uses ``keys[i]`` with ``keys = jax.random.split(jax.random.PRNGKey(seed), n)``
(:func:`make_keys`), one realisation of the scenario per key (true plant, torque
disturbance, measurement noise, initial offset; :mod:`wmrjax.uncertainty.scenarios`). The
same keys for every controller give common random numbers: run 17 of controller A and run
17 of controller B face the same robot, disturbance and noise.

Chunks: the ensemble is evaluated ``chunk`` runs at a time by one jitted function of
``(gains, keys of one chunk)`` (:func:`make_chunk_fn`) that ``vmap``s the closed loop over
the keys (:func:`wmrjax.montecarlo.ensemble.ensemble_rollout`) and returns only the per-run
metrics of :func:`wmrjax.analysis.metrics.summarise`: the trajectories never leave the
compiled function, so memory is bounded by one chunk (its compiled size is measured and
reported). The last chunk is padded to the chunk size with copies of its last key (no
recompilation) and the padded runs are dropped. The metrics are reduced run by run
(``lax.map``) after the ``vmap``-ed simulation, so they do not depend on the chunk's other
runs. The simulation itself is compiled for the chunk's width, and XLA may vectorise
different widths differently: a run's metrics then agree across chunk sizes to rounding,
not always to the bit.

Devices and processes (``docs/scaling.md``): the runs of each chunk are split over every
device JAX sees (all GPUs or TPU cores, and every process's devices once
:mod:`jax.distributed` is initialised, see :mod:`wmrjax.runtime.distributed`), or over the
first ``devices``. The chunk (default :data:`DEFAULT_CHUNK` runs per device) is rounded up
to a multiple of the device count; device ``d`` simulates its ``chunk / devices`` keys with
the single-device program (``shard_map``), so every run's metrics are those of one device
running ``chunk / devices`` runs per call (the same bits; other widths agree to rounding).
The per-run metrics are gathered to every process (NumPy), padding removed.

The compiled functions are module-level ``jax.jit`` objects with the structure
(controller, scenario, time grid, settling time, divergence bound, mesh) as static
arguments, so equal settings reuse the compiled code.
"""

from __future__ import annotations

import dataclasses
import functools
import os
import sys
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import PartitionSpec as P

from wmrjax.analysis.metrics import ESTIMATE_METRIC_DOCS, METRIC_DOCS, summarise
from wmrjax.montecarlo.ensemble import ensemble_rollout
from wmrjax.montecarlo.result import EnsembleResult
from wmrjax.runtime.sharding import (
    AXIS,
    device_summary,
    ensemble_mesh,
    pad_rows,
    pad_to_multiple,
    replicate,
    runs_sharded,
    shard_runs,
    shard_shapes,
    to_host,
)
from wmrjax.sim.rollout import DivergenceBound, make_time_grid

__all__ = [
    "DEFAULT_CHUNK",
    "ChunkFunction",
    "chunk_for",
    "ensemble_metrics",
    "make_chunk_fn",
    "make_keys",
    "progress_bar",
    "simulate_subset",
    "static_offset",
]

#: Default runs per device in a compiled chunk (the chunk is this times the device count).
#: Large enough that the fixed cost of a call (dispatch, gathering the metrics) is paid
#: rarely; small enough that a chunk's temporaries (every run's full record lives only
#: inside the compiled call) fit comfortably in one device's memory at the paper's horizon.
DEFAULT_CHUNK = 128

_STATIC = ("controller", "scenario", "t_final", "dt", "control_period", "settle_time", "bound",
           "actuators", "heading_model", "offset0", "sensing")
_SUBSET_STATIC = ("controller", "scenario", "t_final", "dt", "control_period", "bound",
                  "actuators", "heading_model", "offset0", "sensing")


def make_keys(seed: int, n: int) -> np.ndarray:
    """The ensemble's keys, ``jax.random.split(jax.random.PRNGKey(seed), n)``, as (n, 2)
    uint32 (raw keys), on the host."""
    return np.asarray(jax.random.split(jax.random.PRNGKey(seed), n))


def chunk_for(chunk: int | None, devices: int) -> int:
    """The runs per compiled call asked for: ``chunk``, or ``None`` for
    :data:`DEFAULT_CHUNK` per device."""
    return DEFAULT_CHUNK * devices if chunk is None else chunk


def progress_bar(total: int, label: str | None) -> Any:
    """A :mod:`tqdm` bar of ``total`` runs on stderr: off when stderr is not a terminal
    (``disable=None``) or the environment sets ``WMRJAX_NO_PROGRESS=1``."""
    from tqdm import tqdm

    off = os.environ.get("WMRJAX_NO_PROGRESS", "").strip() not in ("", "0")
    return tqdm(total=total, desc=label, unit="run", file=sys.stderr,
                disable=True if off else None, dynamic_ncols=True)


# ------------------------------------------------------------------ compiled functions
def _chunk_metrics_impl(gains: Any, keys: Any, nominal: Any, reference: Any, *,
                        controller: Any, scenario: Any, t_final: float, dt: float,
                        control_period: float | None, settle_time: float, bound: Any,
                        actuators: Any = None, heading_model: str = "plant",
                        offset0: tuple[float, ...] | None = None,
                        sensing: Any = None) -> dict[str, Any]:
    traj = ensemble_rollout(controller, gains, scenario, keys, nominal, reference,
                            t_final=t_final, dt=dt, control_period=control_period, bound=bound,
                            actuators=actuators, heading_model=heading_model,
                            offset0=_offset(offset0), sensing=sensing)
    # Reduce run by run: the metrics then do not depend on the vmap width (chunk size).
    return jax.lax.map(lambda tr: summarise(tr, settle_time), traj)


def _sharded_chunk_impl(gains: Any, keys: Any, nominal: Any, reference: Any, *, mesh: Any,
                        **static: Any) -> dict[str, Any]:
    """:func:`_chunk_metrics_impl` under ``shard_map``: each device of ``mesh`` runs the
    single-device program on its ``chunk / devices`` keys; the metrics stay sharded."""
    body = functools.partial(_chunk_metrics_impl, **static)
    return runs_sharded(body, mesh, (P(), P(AXIS), P(), P()), P(AXIS))(
        gains, keys, nominal, reference)


def _subset_impl(gains: Any, keys: Any, nominal: Any, reference: Any, *, controller: Any,
                 scenario: Any, t_final: float, dt: float, control_period: float | None,
                 bound: Any, actuators: Any = None, heading_model: str = "plant",
                 offset0: tuple[float, ...] | None = None, sensing: Any = None) -> Any:
    return ensemble_rollout(controller, gains, scenario, keys, nominal, reference,
                            t_final=t_final, dt=dt, control_period=control_period, bound=bound,
                            actuators=actuators, heading_model=heading_model,
                            offset0=_offset(offset0), sensing=sensing)


def _offset(offset0: tuple[float, ...] | None) -> Any:
    """The static initial-state offset (a tuple, hashable) as the array the runs add."""
    return None if offset0 is None else jnp.asarray(offset0, dtype=jnp.result_type(float))


def static_offset(offset0: Any) -> tuple[float, ...] | None:
    """A deterministic initial-state offset (5,) shared by every run, as static floats."""
    if offset0 is None:
        return None
    arr = np.asarray(offset0, dtype=float)
    if arr.shape != (5,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"offset0={offset0!r} is not allowed; allowed: 5 finite numbers "
                         "(dX, dY, dtheta, dXdot, dYdot) in m, rad, m/s, or None")
    return tuple(float(v) for v in arr)


_chunk_jit = jax.jit(_chunk_metrics_impl, static_argnames=_STATIC)
# The inputs arrive placed (keys split over the mesh, the rest replicated:
# wmrjax.runtime.sharding.shard_runs / replicate), and jit follows their sharding.
_sharded_chunk_jit = jax.jit(_sharded_chunk_impl, static_argnames=(*_STATIC, "mesh"))
_subset_jit = jax.jit(_subset_impl, static_argnames=_SUBSET_STATIC)


def _sensing(sensing: Any) -> Any:
    """``None`` for the ideal chain (one compiled program for 'ideal', as the rollout)."""
    return None if sensing is None or sensing.ideal else sensing


def _period(control_period: float | None) -> float | None:
    return None if control_period is None else float(control_period)


@dataclasses.dataclass(frozen=True)
class ChunkFunction:
    """``(gains, keys) -> {metric: (chunk,)}`` of one chunk of runs (see
    :func:`make_chunk_fn`), with ``lower`` and ``compile`` for ahead-of-time compilation."""

    jitted: Any
    nominal: Any
    reference: Any
    static: dict[str, Any]

    def __call__(self, gains: Any, keys: Any) -> dict[str, Any]:
        return self.jitted(gains, keys, self.nominal, self.reference, **self.static)

    def lower(self, gains: Any, keys: Any) -> Any:
        """The lowered computation for these argument shapes (``jax.stages.Lowered``)."""
        return self.jitted.lower(gains, keys, self.nominal, self.reference, **self.static)

    def compile(self, gains: Any, keys: Any) -> tuple[Any, Any]:
        """``(compiled, call)``: the AOT executable (for ``memory_analysis``) and
        ``call(gains, keys)`` running it."""
        compiled = self.lower(gains, keys).compile()
        nominal, reference = self.nominal, self.reference
        return compiled, lambda g, k: compiled(g, k, nominal, reference)


def make_chunk_fn(controller: Any, scenario: Any, nominal: Any, reference: Any, *,
                  t_final: float, dt: float, control_period: float | None = None,
                  settle_time: float = 5.0, bound: Any = None, mesh: Any = None,
                  actuators: Any = None, heading_model: str = "plant",
                  offset0: Any = None, sensing: Any = None) -> ChunkFunction:
    """The jitted ``(gains, keys) -> {metric: (chunk,)}`` of one chunk of runs.

    The closed loop is ``vmap``-ed over the keys
    (:func:`wmrjax.montecarlo.ensemble.ensemble_rollout`), then the metrics are computed
    run by run with ``lax.map`` so that they do not depend on the other runs (equal across
    chunk sizes to rounding). The returned :class:`ChunkFunction` has
    ``.lower(gains, keys)`` and ``.compile(gains, keys)`` for ahead-of-time compilation.

    With a ``mesh`` (:func:`wmrjax.runtime.sharding.ensemble_mesh`), the chunk (a multiple
    of ``mesh.size``) is split over its devices with ``shard_map``: device ``d`` simulates
    keys ``d c/D .. (d+1) c/D - 1`` and keeps their metrics (output sharded the same way;
    :func:`wmrjax.runtime.sharding.to_host` gathers them). Each run's metrics are the same
    bits as on one device with ``c / D`` runs per call: each device runs the single-device
    program on its slice.
    """
    static: dict[str, Any] = dict(
        controller=controller, scenario=scenario, t_final=float(t_final), dt=float(dt),
        control_period=_period(control_period), settle_time=float(settle_time),
        bound=DivergenceBound() if bound is None else bound, actuators=actuators,
        heading_model=heading_model, offset0=static_offset(offset0),
        sensing=_sensing(sensing))
    if mesh is not None:
        static["mesh"] = mesh
        return ChunkFunction(_sharded_chunk_jit, nominal, reference, static)
    return ChunkFunction(_chunk_jit, nominal, reference, static)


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


def _check_chunk(chunk: Any) -> None:
    if chunk is not None and (isinstance(chunk, bool)
                              or not isinstance(chunk, (int, np.integer)) or chunk < 1):
        raise ValueError(f"chunk={chunk!r} is not allowed; allowed: an integer >= 1, or None "
                         f"for {DEFAULT_CHUNK} per device")


# ---------------------------------------------------------------------------- ensembles
def ensemble_metrics(controller: Any, gains: Any, scenario: Any, keys: Any, nominal: Any,
                     reference: Any, *, t_final: float, dt: float,
                     control_period: float | None = None, settle_time: float = 5.0,
                     chunk: int | None = None, bound: Any = None,
                     progress: bool | str = False, devices: int | None = None,
                     mesh: Any = None, actuators: Any = None,
                     heading_model: str = "plant", offset0: Any = None,
                     sensing: Any = None) -> EnsembleResult:
    """Per-run metrics for ``keys`` ((n, 2) raw keys), ``chunk`` runs per compiled call
    (default :data:`DEFAULT_CHUNK` runs per device of the mesh).

    The runs of each chunk are split over ``mesh`` (default
    :func:`wmrjax.runtime.sharding.ensemble_mesh` of ``devices``: every device of every
    process, or the first ``devices``). The effective chunk is ``min(chunk, n)`` rounded up
    to a multiple of the device count; the last chunk is padded with its last key and the
    padding dropped before anything else sees the metrics. ``progress`` shows a
    :func:`progress_bar` (a string is its label). Every process gets the metrics of all
    ``n`` runs (NumPy), whatever the number of devices and processes. The scenario must
    already be a :class:`~wmrjax.uncertainty.scenarios.Scenario`; see
    :func:`wmrjax.montecarlo.evaluate` for the checked, keyword-only entry point.
    """
    grid = make_time_grid(t_final, dt, control_period)
    keys = np.asarray(keys)
    n = int(keys.shape[0])
    if n < 1:
        raise ValueError("ensemble_metrics needs at least one key")
    _check_chunk(chunk)
    if mesh is None:
        mesh = ensemble_mesh(devices)
    n_dev = int(mesh.size)
    c = pad_to_multiple(int(min(chunk_for(chunk, n_dev), n)), n_dev)
    # Shared inputs go to every device once (the AOT executable wants them placed).
    gains, nominal, reference = replicate((gains, nominal, reference), mesh)
    fn = make_chunk_fn(controller, scenario, nominal, reference, t_final=t_final, dt=dt,
                       control_period=control_period, settle_time=settle_time, bound=bound,
                       mesh=mesh, actuators=actuators, heading_model=heading_model,
                       offset0=offset0, sensing=sensing)
    t0 = time.perf_counter()
    compiled, call = fn.compile(gains, shard_runs(pad_rows(keys[:c], c), mesh))
    compile_s = time.perf_counter() - t0
    mem = _memory_bytes(compiled)

    parts: list[dict[str, np.ndarray]] = []
    n_chunks = -(-n // c)
    bar = progress_bar(n, progress if isinstance(progress, str) else None) \
        if progress else None
    n_div = 0
    layout: list[tuple[int, int]] = []
    t0 = time.perf_counter()
    try:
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
                bar.set_postfix(diverged=n_div, refresh=False)
                bar.update(hi - lo)
    finally:
        if bar is not None:
            bar.close()
    run_s = time.perf_counter() - t0
    # lax.map returns the dict with sorted keys; use the documented order (METRIC_DOCS).
    docs = {**METRIC_DOCS, **ESTIMATE_METRIC_DOCS}
    order = [k for k in docs if k in parts[0]] + sorted(set(parts[0]) - set(docs))
    metrics = {k: np.concatenate([p[k] for p in parts]) for k in order}
    info = device_summary(mesh)
    return EnsembleResult(metrics=metrics, n_runs=n, n_samples=grid.n_samples, chunk=c,
                          compile_s=compile_s, run_s=run_s, chunk_memory_bytes=mem,
                          devices=info["devices"], processes=info["processes"],
                          shard_layout=layout)


def simulate_subset(controller: Any, gains: Any, scenario: Any, keys: Any, nominal: Any,
                    reference: Any, *, t_final: float, dt: float,
                    control_period: float | None = None, bound: Any = None,
                    actuators: Any = None, heading_model: str = "plant",
                    offset0: Any = None, sensing: Any = None) -> Any:
    """Full trajectories (a batched :class:`~wmrjax.sim.trajectory.Trajectory` of host
    NumPy arrays) of the runs with these keys: the same runs as in the ensemble, one
    compiled ``vmap`` over all of them (for figures)."""
    traj = _subset_jit(gains, np.asarray(keys), nominal, reference, controller=controller,
                       scenario=scenario, t_final=float(t_final), dt=float(dt),
                       control_period=_period(control_period),
                       bound=DivergenceBound() if bound is None else bound,
                       actuators=actuators, heading_model=heading_model,
                       offset0=static_offset(offset0), sensing=_sensing(sensing))
    return jax.tree_util.tree_map(np.asarray, traj)

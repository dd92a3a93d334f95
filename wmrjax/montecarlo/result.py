"""The result of a Monte-Carlo evaluation: per-run metrics on the host, how the work was
split, and (optionally) the full trajectories of the first runs.

Units: times in seconds, memory in bytes; ``steps`` are rollout-steps, i.e. runs times
control samples per run. Metric keys and units are those of
:data:`wmrjax.analysis.metrics.METRIC_DOCS`, in that order.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from wmrjax.analysis.statistics import stats_over_runs

__all__ = ["EnsembleResult"]


@dataclasses.dataclass(frozen=True)
class EnsembleResult:
    """Per-run metrics of one controller over an ensemble, and how long it took.

    Attributes:
        metrics: ``{metric: (n_runs,) NumPy array}`` in the order of
            :data:`~wmrjax.analysis.metrics.METRIC_DOCS`; run ``i`` used key ``i``.
        n_runs: runs in the ensemble.
        n_samples: control samples per run.
        chunk: runs per compiled call (a multiple of ``devices``; the last chunk is padded
            with copies of its last key, and the padding dropped).
        compile_s: seconds to compile the chunk's program.
        run_s: seconds to run every chunk (after compilation), results on the host.
        chunk_memory_bytes: memory of the compiled chunk (temporaries, arguments, outputs
            and code, as XLA reports them; per device when split), or ``None``.
        devices: devices the runs of a chunk were split over.
        processes: processes those devices belong to.
        shard_layout: ``(device id, runs)`` of each shard of the first chunk's metrics
            held by this process: how the work was split.
        trajectories: the first ``keep`` runs re-simulated with their full record, a
            batched :class:`~wmrjax.sim.trajectory.Trajectory` of host NumPy arrays
            (leading axis ``keep``), or ``None``.
    """

    metrics: dict[str, np.ndarray]
    n_runs: int
    n_samples: int
    chunk: int
    compile_s: float
    run_s: float
    chunk_memory_bytes: int | None
    devices: int = 1
    processes: int = 1
    shard_layout: list[tuple[int, int]] = dataclasses.field(default_factory=list)
    trajectories: Any = None

    @property
    def diverged(self) -> np.ndarray:
        """(n_runs,) bool: which runs left the divergence bound."""
        return np.asarray(self.metrics["diverged"], dtype=bool)

    @property
    def steps(self) -> int:
        """Rollout-steps: runs x control samples."""
        return self.n_runs * self.n_samples

    @property
    def steps_per_s(self) -> float:
        """Rollout-steps per second of :attr:`run_s` (``nan`` when nothing was timed)."""
        return self.steps / self.run_s if self.run_s > 0 else float("nan")

    def summary(self) -> dict[str, Any]:
        """:func:`wmrjax.analysis.statistics.stats_over_runs` of :attr:`metrics`: the
        divergence count and indices, and every metric's statistics over the
        non-diverged runs."""
        return stats_over_runs(self.metrics)

    def throughput(self) -> dict[str, Any]:
        """Timings and the work split, as plain values (the ``"throughput"`` of reports)."""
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

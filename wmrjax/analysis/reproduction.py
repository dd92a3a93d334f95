"""The paper's simulations reproduced and its claims checked, as one library call:
:func:`reproduce`.

Controllers (documented default gains, nothing tuned): FL (eqs. 11-13), SMC with the
paper's sign law (eq. 16), FSMC with the exact Mamdani engine (Table I), the registry's
defaults. Reference: the paper's eq. 34; by default 40 s at 1 kHz (RK4 step = control
period = 1 ms). Run it in float64 (``jax_enable_x64``): on the nominal scenario FL and
FSMC track to 1e-7 m or better, below float32's resolution at the circle's 2.5 m scale
(2.4e-7 m), so comparing them there (claims C2, C3) in float32 would compare rounding
noise.

What :func:`reproduce` runs, with the keys ``jax.random.split(jax.random.PRNGKey(seed), n)``
(the same for every controller):

* the ``nominal`` scenario (no uncertainty, disturbance or noise; deterministic): one run
  per controller (Figs. 5-9), :func:`single_run` with the first key;
* the ``paper`` scenario (±20 % model errors, bounded torque disturbance, Gaussian
  measurement noise; :mod:`wmrjax.uncertainty.scenarios`): an ensemble of ``n`` runs per
  controller (:func:`wmrjax.montecarlo.evaluate`);
* one representative run per controller of the ``paper`` ensemble, for Figs. 10-14: its
  median run by whole-run RMS position error among its non-diverged runs
  (:func:`representative_index`), re-simulated with its full trajectory;
* the claims of section V (:func:`wmrjax.analysis.claims.evaluate_claims`) on the
  nominal runs and the ensemble;
* optionally the one-component ablations of ``paper`` (``params_only``,
  ``disturbance_only``, ``noise_only``) on the first ``min(n, ablation_runs)`` keys: the
  medians of a few metrics per controller, where the error and the torque activity come
  from.

The :class:`Reproduction` it returns holds every number, and builds the records a program
writes (:meth:`Reproduction.summary`, :meth:`Reproduction.claims_record`,
:meth:`Reproduction.claims_markdown`, :meth:`Reproduction.runs_csv`); the figures are
in :mod:`wmrjax.plots.paper`. Statistics are over the non-diverged runs; divergences are
counted apart. Nothing is written to disk.
"""

from __future__ import annotations

import dataclasses
import numbers
from collections.abc import Mapping
from typing import Any

import jax
import numpy as np

from wmrjax.analysis.claims import CONTROLLERS, claims_markdown, evaluate_claims, verdicts
from wmrjax.analysis.metrics import summarise
from wmrjax.controllers import get_controller
from wmrjax.montecarlo.chunks import ensemble_metrics, make_keys
from wmrjax.montecarlo.ensemble import run_one
from wmrjax.montecarlo.evaluation import evaluate
from wmrjax.montecarlo.report import build_summary, runs_csv
from wmrjax.montecarlo.result import EnsembleResult
from wmrjax.plant.params import RobotParams
from wmrjax.plant.reference import get_reference
from wmrjax.sim.rollout import make_time_grid
from wmrjax.uncertainty.scenarios import get_scenario

__all__ = [
    "ABLATIONS",
    "ABLATION_METRICS",
    "ABLATION_RUNS",
    "CONTROLLERS",
    "DT",
    "SETTLE",
    "T_FINAL",
    "Reproduction",
    "ablation_markdown",
    "representative_index",
    "reproduce",
    "run_ablations",
    "single_run",
    "trajectory_metrics",
]

#: The paper's horizon, RK4 step (= control period) and our settling time, s.
T_FINAL, DT, SETTLE = 40.0, 1e-3, 5.0

#: The one-component ablations of the ``paper`` scenario.
ABLATIONS = ("params_only", "disturbance_only", "noise_only")

#: Metrics of the ablation table: (metric key, column label, scale to the label's unit).
ABLATION_METRICS = (("rms_pos_settled", "median RMS error t>=5 s [mm]", 1e3),
                    ("rms_torque_R", "median RMS T_R [N m]", 1.0),
                    ("chattering_index", "median chattering [N m/s]", 1.0))

#: Default number of keys (the first ones) of each ablation ensemble.
ABLATION_RUNS = 32

_LABELS = {"fl": "FL", "smc": "SMC (sign)", "fsmc": "FSMC (exact)"}


def representative_index(metrics: Mapping[str, Any], key: str = "rms_pos") -> int:
    """Index of the median run by ``key`` among the non-diverged runs (the lower median
    for an even count); the median of all runs if every run diverged."""
    v = np.asarray(metrics[key], dtype=np.float64)
    ok = ~np.asarray(metrics["diverged"], dtype=bool)
    idx = np.flatnonzero(ok) if ok.any() else np.arange(v.size)
    order = idx[np.argsort(v[idx], kind="stable")]
    return int(order[(order.size - 1) // 2])


def single_run(controller: Any, gains: Any, scenario: Any, key: Any, nominal: Any,
               reference: Any, t_final: float, dt: float) -> Any:
    """One run's full trajectory (host arrays): :func:`wmrjax.montecarlo.ensemble.run_one`,
    eager, so nominal and ``paper`` runs of a controller share one compiled rollout."""
    traj = run_one(controller, gains, scenario, key, nominal, reference, t_final=t_final,
                   dt=dt)
    return jax.tree_util.tree_map(np.asarray, traj)


def trajectory_metrics(traj: Any, settle_time: float) -> dict[str, np.ndarray]:
    """``summarise`` of one run as (1,) arrays (the layout of an ensemble's metrics)."""
    return {k: np.asarray(v)[None] for k, v in summarise(traj, settle_time).items()}


def _ok_median(metrics: Mapping[str, Any], key: str) -> float | None:
    ok = ~np.asarray(metrics["diverged"], dtype=bool)
    return float(np.median(np.asarray(metrics[key])[ok])) if ok.any() else None


def run_ablations(controllers: Mapping[str, tuple[Any, Any]], keys: Any, *,
                  chunk: int | None = None, t_final: float = T_FINAL, dt: float = DT,
                  settle_time: float = SETTLE, progress: bool = False,
                  devices: int | None = None, mesh: Any = None
                  ) -> dict[str, dict[str, dict[str, Any]]]:
    """Medians (over the non-diverged runs) of :data:`ABLATION_METRICS` per controller on
    each one-component ablation of ``paper`` (:data:`ABLATIONS`), with the same ``keys``:
    ``{scenario: {controller: {metric: median or None, "n_diverged": int}}}``.
    ``controllers`` maps names to ``(controller, gains)``."""
    nominal = RobotParams()
    reference = get_reference("paper", nominal)
    out: dict[str, dict[str, dict[str, Any]]] = {}
    for scn in ABLATIONS:
        out[scn] = {}
        for c, (controller, gains) in controllers.items():
            res = ensemble_metrics(controller, gains, get_scenario(scn), keys, nominal,
                                   reference, t_final=t_final, dt=dt, settle_time=settle_time,
                                   chunk=chunk, progress=f"{scn} {c}" if progress else False,
                                   devices=devices, mesh=mesh)
            out[scn][c] = {k: _ok_median(res.metrics, k) for k, _, _ in ABLATION_METRICS}
            out[scn][c]["n_diverged"] = int(np.sum(res.diverged))
    return out


def ablation_markdown(abl: Mapping[str, Any], paper: Mapping[str, Any], n: int) -> str:
    """The ablation table (Markdown): one row per ablation and one for the full ``paper``
    scenario (medians of ``paper``'s results over their non-diverged runs)."""
    rows = dict(abl)
    rows["paper (all)"] = {c: {k: float(np.median(np.asarray(r.metrics[k])[
        ~np.asarray(r.metrics["diverged"], dtype=bool)])) for k, _, _ in ABLATION_METRICS}
        for c, r in paper.items()}
    lines = [f"## Where the error comes from: one component of 'paper' at a time "
             f"({n} runs, same keys)", "",
             "| scenario | " + " | ".join(f"{_LABELS[c]}: {label}" for c in CONTROLLERS
                                        for _, label, _ in ABLATION_METRICS) + " |",
             "|---|" + "---|" * (len(CONTROLLERS) * len(ABLATION_METRICS))]
    for scn, per in rows.items():
        cells = []
        for c in CONTROLLERS:
            for k, _, scale in ABLATION_METRICS:
                v = per[c].get(k)
                cells.append("-" if v is None else f"{scale * v:.3g}")
        lines.append(f"| {scn} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _rate_text(horizon: float, dt: float) -> str:
    rate = 1.0 / dt
    return f"{horizon:g} s at " + (f"{rate / 1e3:g} kHz" if rate >= 1e3 else f"{rate:g} Hz")


def _plain(v: np.ndarray) -> float | bool | None:
    if v.dtype == bool:
        return bool(v[0])
    x = float(v[0])
    return x if np.isfinite(x) else None


@dataclasses.dataclass(frozen=True)
class Reproduction:
    """Every number of a reproduction (see the module docstring).

    Attributes:
        n, seed, horizon, dt, settle_time: the settings (s for times).
        dtype: the float dtype the runs used (``"float64"`` or ``"float32"``).
        controllers: ``{name: (controller, gains)}`` (registry defaults).
        robot, reference: the nominal model and the paper's reference (eq. 34).
        nominal_scenario, paper_scenario: the two scenarios.
        keys: (n, 2) raw keys, ``split(PRNGKey(seed), n)``.
        nominal: per controller, the metrics of its nominal run as (1,) arrays.
        nominal_trajectories: per controller, its nominal run (host arrays).
        paper: per controller, the ``paper`` ensemble's
            :class:`~wmrjax.montecarlo.result.EnsembleResult`.
        claims: the records of :func:`wmrjax.analysis.claims.evaluate_claims`.
        representative: per controller, the index of its representative ``paper`` run.
        representative_trajectories: per controller, that run (host arrays), or ``None``
            when not asked for.
        ablations: the medians of :func:`run_ablations`, or ``None``.
        ablation_runs: keys used by the ablations (``min(n, ABLATION_RUNS)``), or ``None``.
    """

    n: int
    seed: int
    horizon: float
    dt: float
    settle_time: float
    dtype: str
    controllers: dict[str, tuple[Any, Any]]
    robot: Any
    reference: Any
    nominal_scenario: Any
    paper_scenario: Any
    keys: np.ndarray
    nominal: dict[str, dict[str, np.ndarray]]
    nominal_trajectories: dict[str, Any]
    paper: dict[str, EnsembleResult]
    claims: list[dict[str, Any]]
    representative: dict[str, int]
    representative_trajectories: dict[str, Any] | None = None
    ablations: dict[str, Any] | None = None
    ablation_runs: int | None = None

    @property
    def entries(self) -> dict[str, tuple[Any, Any, str]]:
        """``{name: (controller, gains, "default")}`` (the layout of
        :func:`wmrjax.montecarlo.report.build_summary`)."""
        return {c: (ctrl, gains, "default") for c, (ctrl, gains) in self.controllers.items()}

    def verdicts(self) -> dict[str, bool]:
        """``{claim id: holds}``."""
        return verdicts(self.claims)

    def config(self) -> dict[str, Any]:
        """The settings, as recorded in ``summary.json`` and ``claims.json``."""
        return {"n": self.n, "seed": self.seed, "t_final_s": self.horizon, "dt_s": self.dt,
                "settle_time_s": self.settle_time, "reference": "paper", "dtype": self.dtype,
                "keys": "jax.random.split(jax.random.PRNGKey(seed), n), the same for every "
                        "controller; the nominal scenario is deterministic (one run)",
                "scenario": self.paper_scenario.to_dict()}

    def summary(self) -> dict[str, Any]:
        """The deterministic part of ``summary.json`` (format ``wmrjax-reproduce/1``): the
        statistics of the ``paper`` ensemble per controller
        (:func:`~wmrjax.montecarlo.report.build_summary`), the nominal runs' metrics, the
        representative runs and the ablations; no timings."""
        summary = build_summary(self.config(), self.paper, self.entries)
        summary["format"] = "wmrjax-reproduce/1"
        summary["nominal"] = {c: {k: _plain(v) for k, v in self.nominal[c].items()}
                              for c in self.controllers}
        summary["representative_runs"] = {
            c: {"index": self.representative[c],
                "rule": "median run by whole-run RMS position error among the "
                        "non-diverged runs",
                "rms_pos_m": float(np.asarray(self.paper[c].metrics["rms_pos"])[
                    self.representative[c]])}
            for c in self.controllers}
        if self.ablations is not None:
            summary["ablations"] = {"n": self.ablation_runs,
                                    "medians_over_non_diverged_runs": self.ablations}
        return summary

    def claims_record(self) -> dict[str, Any]:
        """``claims.json``: format ``wmrjax-claims/1``, the settings, the verdicts and the
        claim records."""
        return {"format": "wmrjax-claims/1", "config": self.config(),
                "verdicts": self.verdicts(), "claims": self.claims}

    def claims_markdown(self) -> str:
        """``claims.md``: a header with the settings, the claims table and, with
        ablations, the ablation table."""
        header = (f"# Claims of Keighobadi & Mohamadi (2011), section V, checked\n\n"
                  f"'paper' scenario ensemble: n = {self.n} runs per controller, seed "
                  f"{self.seed}, {_rate_text(self.horizon, self.dt)}, {self.dtype}; nominal "
                  "scenario: one deterministic run. "
                  "Default gains of every controller (nothing tuned); SMC with the sign law "
                  "(eq. 16), FSMC with the exact Mamdani engine. Statistics over the "
                  "non-diverged runs. Criteria were fixed before looking at the results "
                  "(see wmrjax/analysis/claims.py).")
        md = claims_markdown(self.claims, header)
        if self.ablations is not None:
            md += "\n" + self.ablation_markdown()
        return md

    def ablation_markdown(self) -> str:
        """The ablation table (:func:`ablation_markdown`); ``ValueError`` without
        ablations."""
        if self.ablations is None:
            raise ValueError("this reproduction ran no ablations (ablations=False)")
        return ablation_markdown(self.ablations, self.paper, int(self.ablation_runs or 0))

    def runs_csv(self) -> str:
        """``runs.csv``: one row per run, the nominal runs (``nominal_<name>``) then the
        ``paper`` ensembles (``paper_<name>``)."""
        results = {**{f"nominal_{c}": EnsembleResult(self.nominal[c], 1, 0, 1, 0.0, 0.0,
                                                     None) for c in self.controllers},
                   **{f"paper_{c}": res for c, res in self.paper.items()}}
        return runs_csv(results)


def _check_int(name: str, value: Any, minimum: int) -> None:
    if not isinstance(value, numbers.Integral) or isinstance(value, bool) or value < minimum:
        raise ValueError(f"{name}={value!r} is not allowed; allowed: an integer >= {minimum}")


def reproduce(n: int = 200, seed: int = 0, *, chunk: int | None = None,
              horizon: float = T_FINAL, dt: float = DT, settle_time: float = SETTLE,
              representatives: bool = True, ablations: bool = False,
              ablation_runs: int = ABLATION_RUNS, progress: bool = False,
              devices: int | None = None, mesh: Any = None) -> Reproduction:
    """Nominal runs, the ``paper`` ensemble of ``n`` runs, the representative runs and the
    claims of FL, SMC (sign) and FSMC (exact) with default gains (see the module
    docstring).

    Args:
        n: runs of the ``paper`` ensemble per controller (>= 1).
        seed: keys ``split(PRNGKey(seed), n)`` (>= 0).
        chunk: runs per compiled call (``None``: the engine's default per device).
        horizon, dt, settle_time: time grid and settling time, s.
        representatives: also re-simulate the representative runs (for Figs. 10-14).
        ablations: also run the one-component ablations on ``min(n, ablation_runs)`` keys.
        progress: progress bars on stderr (off when it is not a terminal).
        devices, mesh: where the ensembles run (:func:`wmrjax.montecarlo.evaluate`).

    Raises:
        ValueError: naming a bad argument, before anything is compiled.
    """
    _check_int("n", n, 1)
    _check_int("seed", seed, 0)
    _check_int("ablation_runs", ablation_runs, 1)
    if chunk is not None:
        _check_int("chunk", chunk, 1)
    try:
        grid = make_time_grid(horizon, dt)
    except ValueError as err:
        raise ValueError(f"horizon/dt: {err} (t_final is the horizon)") from None
    if not (0.0 <= settle_time < grid.t_final):
        raise ValueError(f"settle_time={settle_time!r} is not allowed; allowed: "
                         f"0 <= settle_time < horizon = {grid.t_final:g} s")
    import jax.numpy as jnp

    controllers = {}
    for c in CONTROLLERS:
        controller = get_controller(c)
        controllers[c] = (controller, controller.default_gains())
    nominal = RobotParams()
    reference = get_reference("paper", nominal)
    keys = make_keys(seed, n)
    nom_scn, pap_scn = get_scenario("nominal"), get_scenario("paper")
    nom_metrics, nom_traj, paper = {}, {}, {}
    for c, (controller, gains) in controllers.items():
        tr = single_run(controller, gains, nom_scn, keys[0], nominal, reference,
                        grid.t_final, grid.dt)
        nom_traj[c] = tr
        nom_metrics[c] = trajectory_metrics(tr, settle_time)
        paper[c] = evaluate(controller, gains, pap_scn, n=n, seed=seed, robot=nominal,
                            reference=reference, horizon=grid.t_final, dt=grid.dt,
                            settle_time=settle_time, chunk=chunk, devices=devices, mesh=mesh,
                            progress=f"paper {c}" if progress else False)
    claims = evaluate_claims(nom_metrics, {c: r.metrics for c, r in paper.items()})
    idx = {c: representative_index(paper[c].metrics) for c in controllers}
    rep = None
    if representatives:
        rep = {c: single_run(controller, gains, pap_scn, keys[idx[c]], nominal, reference,
                             grid.t_final, grid.dt)
               for c, (controller, gains) in controllers.items()}
    abl, m = None, None
    if ablations:
        m = min(n, ablation_runs)
        abl = run_ablations(controllers, keys[:m], chunk=chunk, t_final=grid.t_final,
                            dt=grid.dt, settle_time=settle_time, progress=progress,
                            devices=devices, mesh=mesh)
    return Reproduction(n=n, seed=seed, horizon=grid.t_final, dt=grid.dt,
                        settle_time=settle_time, dtype=str(jnp.result_type(float)),
                        controllers=controllers, robot=nominal, reference=reference,
                        nominal_scenario=nom_scn, paper_scenario=pap_scn, keys=keys,
                        nominal=nom_metrics, nominal_trajectories=nom_traj, paper=paper,
                        claims=claims, representative=idx,
                        representative_trajectories=rep, ablations=abl, ablation_runs=m)

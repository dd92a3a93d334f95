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
  from;
* unless ``bounded=None``, the *bounded case* (:class:`BoundedCase`): the same controllers,
  gains and keys once more on the ``nominal`` scenario (one run) and the ``paper``
  ensemble (``n`` runs), now with per-wheel actuator limits on the plant and every run
  started off the path by a fixed offset, and the claims evaluated again on those runs
  (:class:`BoundedReproduction`): which of the torque claims C3 and C7 hold once the
  torques are bounded. Its records are kept apart (key ``"bounded"``, a second table);
  the unbounded records are the same with or without it;
* unless ``sensed=None``, the *sensed case* (:class:`SensedCase`): the same controllers,
  gains and keys once more on ``nominal`` (one run, the first key) and the ``paper``
  ensemble (``n`` runs) with a sensing chain between the plant and the controller
  (default :data:`wmrjax.sensing.PAPER_REALISTIC`: wheel encoders, a rate gyro, a 100 Hz
  motion-capture fix, an EKF), and the claims evaluated again on those runs
  (:class:`SensedReproduction`): do C6 and C7 (:data:`SENSED_CLAIMS`) hold when the
  controller sees an estimate instead of the full state with white noise? Its records are
  kept apart (key ``"sensed"``; a table with one verdict column per sensing chain,
  :meth:`Reproduction.sensed_markdown`); the other records are the same with or without
  it.

The first table's runs use the robot's own sensing chain (ideal for the paper's robot:
the full state plus the scenario's white noise), in the ensembles and in the single runs
alike.

The :class:`Reproduction` it returns holds every number, and builds the records a program
writes (:meth:`Reproduction.summary`, :meth:`Reproduction.claims_record`,
:meth:`Reproduction.claims_markdown`, :meth:`Reproduction.runs_csv`); the figures are
in :mod:`wmrjax.plots.paper`. Statistics are over the non-diverged runs; divergences are
counted apart. Nothing is written to disk.
"""

from __future__ import annotations

import dataclasses
import numbers
from collections.abc import Mapping, Sequence
from typing import Any

import jax
import numpy as np

from wmrjax.analysis.claims import (
    CONTROLLERS,
    claims_markdown,
    claims_text,
    evaluate_claims,
    verdicts,
)
from wmrjax.analysis.metrics import summarise
from wmrjax.analysis.statistics import stats_over_runs
from wmrjax.controllers import get_controller
from wmrjax.montecarlo.chunks import ensemble_metrics, make_keys, static_offset
from wmrjax.montecarlo.ensemble import run_one
from wmrjax.montecarlo.evaluation import evaluate
from wmrjax.montecarlo.report import build_summary, runs_csv
from wmrjax.montecarlo.result import EnsembleResult
from wmrjax.plant.actuators import ACTUATOR_FIELDS, Actuators
from wmrjax.plant.params import RobotParams
from wmrjax.plant.paths import check_path
from wmrjax.plant.reference import get_reference
from wmrjax.robots.files import Robot
from wmrjax.robots.scaling import robot_gains, robot_reference
from wmrjax.robots.select import resolve_robot
from wmrjax.sensing.loop import PAPER_REALISTIC, Sensing
from wmrjax.sim.rollout import make_time_grid
from wmrjax.uncertainty.scenarios import get_scenario

__all__ = [
    "ABLATIONS",
    "ABLATION_METRICS",
    "ABLATION_RUNS",
    "BOUNDED_CLAIMS",
    "CONTROLLERS",
    "DEFAULT_BOUNDED",
    "DEFAULT_SENSED",
    "DT",
    "ESTIMATE_METRICS",
    "SENSED_CLAIMS",
    "SETTLE",
    "T_FINAL",
    "BoundedCase",
    "BoundedReproduction",
    "Reproduction",
    "SensedCase",
    "SensedReproduction",
    "ablation_markdown",
    "bounded_claims",
    "representative_index",
    "reproduce",
    "run_ablations",
    "sensed_claims",
    "sensing_markdown",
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

_ACTUATOR_UNITS = {k: unit for k, (unit, _) in ACTUATOR_FIELDS.items()}


def representative_index(metrics: Mapping[str, Any], key: str = "rms_pos") -> int:
    """Index of the median run by ``key`` among the non-diverged runs (the lower median
    for an even count); the median of all runs if every run diverged."""
    v = np.asarray(metrics[key], dtype=np.float64)
    ok = ~np.asarray(metrics["diverged"], dtype=bool)
    idx = np.flatnonzero(ok) if ok.any() else np.arange(v.size)
    order = idx[np.argsort(v[idx], kind="stable")]
    return int(order[(order.size - 1) // 2])


def single_run(controller: Any, gains: Any, scenario: Any, key: Any, nominal: Any,
               reference: Any, t_final: float, dt: float, actuators: Any = None,
               sensing: Sensing | None = None) -> Any:
    """One run's full trajectory (host arrays): :func:`wmrjax.montecarlo.ensemble.run_one`,
    eager, so nominal and ``paper`` runs of a controller share one compiled rollout.
    ``sensing``: what the controller sees (``None`` or the ideal chain: the full state
    plus the scenario's noise); with a sensing chain the trajectory keeps its estimate."""
    traj = run_one(controller, gains, scenario, key, nominal, reference, t_final=t_final,
                   dt=dt, actuators=actuators, sensing=sensing)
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
                  devices: int | None = None, mesh: Any = None, robot: Any = None
                  ) -> dict[str, dict[str, dict[str, Any]]]:
    """Medians (over the non-diverged runs) of :data:`ABLATION_METRICS` per controller on
    each one-component ablation of ``paper`` (:data:`ABLATIONS`), with the same ``keys``:
    ``{scenario: {controller: {metric: median or None, "n_diverged": int}}}``.
    ``controllers`` maps names to ``(controller, gains)``; ``robot`` (default the paper's):
    its parameters, actuators and paper path (:func:`wmrjax.robots.robot_reference`)."""
    robot = resolve_robot(robot)
    nominal = robot.params
    reference = robot_reference("paper", robot)
    actuators = None if robot.actuators.ideal else robot.actuators
    out: dict[str, dict[str, dict[str, Any]]] = {}
    for scn in ABLATIONS:
        out[scn] = {}
        for c, (controller, gains) in controllers.items():
            res = ensemble_metrics(controller, gains, get_scenario(scn), keys, nominal,
                                   reference, t_final=t_final, dt=dt, settle_time=settle_time,
                                   chunk=chunk, progress=f"{scn} {c}" if progress else False,
                                   devices=devices, mesh=mesh, actuators=actuators)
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


#: The claims the bounded case asks about (torques), shown in its table.
BOUNDED_CLAIMS = ("C3", "C7")

_DEFAULT_LIMITS = Actuators(torque_limit=1.0)

_OFFSET_FIELDS = "(dX, dY, dtheta, dXdot, dYdot) in (m, m, rad, m/s, m/s)"


@dataclasses.dataclass(frozen=True)
class BoundedCase:
    """The bounded case of a reproduction: the paper's robot with actuator limits on its
    wheels, every run started off the path by a fixed offset.

    Attributes:
        actuators: the wheels' limits (:class:`~wmrjax.plant.actuators.Actuators`, at least
            one effect on); the plant gets the applied torque, the controller keeps asking.
        offset0: ``(dX, dY, dtheta, dXdot, dYdot)`` (m, m, rad, m/s, m/s) added to every
            run's initial state (the paper's runs start at rest on ``q_d(0)``).

    The default, :data:`DEFAULT_BOUNDED` (``|T| <= 1 N m`` per wheel, offset
    ``(0.1, 0.1, 0, 0, 0)``), makes the question a real one:

    * 1 N m is below the unlimited peaks of every controller (on ``paper`` from the path,
      worst peak ``|T_R|`` FL ~1.5, SMC ~2.7, FSMC ~2.6 N m; with the offset ~3-4 N m for
      all three), so each of them meets the limit;
    * it is ~5.5 x the 0.18 N m the paper's path itself needs
      (:func:`wmrjax.plant.paths.path_demand`), so the path stays feasible with headroom
      for the feedback (:func:`wmrjax.plant.paths.check_path` is run first);
    * the 0.14 m offset (5.7 % of the circle's 2.5 m radius) is the initial error that
      makes a transient torque large, which is what C3 ("FL needs significantly larger
      driving torques") is about: the paper's torque figures need an initial error or
      torque limits it does not state.

    Raises:
        ValueError: naming the field, its value and what is allowed.
    """

    actuators: Actuators = _DEFAULT_LIMITS
    offset0: tuple[float, ...] = (0.1, 0.1, 0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        if not isinstance(self.actuators, Actuators) or self.actuators.ideal:
            raise ValueError(f"BoundedCase.actuators={self.actuators!r} is not allowed; "
                             "allowed: an Actuators with at least one limit on (ideal "
                             "actuators are the unbounded table)")
        try:
            offset = static_offset(self.offset0)
        except ValueError:
            raise ValueError(f"BoundedCase.offset0={self.offset0!r} is not allowed; allowed: "
                             f"5 finite numbers {_OFFSET_FIELDS}") from None
        object.__setattr__(self, "offset0", offset)

    @property
    def robot(self) -> Robot:
        """The paper's robot (:class:`~wmrjax.plant.params.RobotParams` defaults) with
        these limits, named ``"paper-limited"``."""
        return Robot(name="paper-limited",
                     source="the paper's robot (RobotParams defaults) with the actuator "
                            "limits of wmrjax.analysis.reproduction.BoundedCase",
                     params=RobotParams(), actuators=self.actuators)

    def limits_text(self) -> str:
        """The limits in words, e.g. ``|T| <= 1 N m per wheel``."""
        parts = []
        for name, value in self.actuators.as_dict().items():
            if value is None:
                continue
            if name == "torque_limit":
                parts.append(f"|T| <= {value:g} N m per wheel")
            else:
                parts.append(f"{name} = {value:g} " + _ACTUATOR_UNITS[name])
        return ", ".join(parts)

    def offset_text(self) -> str:
        """The offset in words."""
        return ("initial offset (dX, dY, dtheta, dXdot, dYdot) = ("
                + ", ".join(f"{v:g}" for v in self.offset0) + ") (m, m, rad, m/s, m/s)")

    def check(self, horizon: float = T_FINAL) -> None:
        """Refuse limits under which the paper's path (eq. 34, ``horizon`` s) cannot be
        followed: :func:`wmrjax.plant.paths.check_path`'s one-line ``ValueError``."""
        params = RobotParams()
        check_path(params, self.actuators, get_reference("paper", params), horizon,
                   where=f"the paper's reference under the bounded case's limits "
                         f"({self.limits_text()})")

    def as_dict(self) -> dict[str, Any]:
        """The JSON-able record: the robot (with its limits) and the offset."""
        return {"robot": self.robot.as_dict(),
                "offset0": list(self.offset0),
                "offset0_fields": _OFFSET_FIELDS,
                "runs": "the unbounded table's controllers, default gains and options, and "
                        "keys, on the 'nominal' scenario (one run) and the 'paper' ensemble "
                        "(n runs), every run's initial state offset by offset0; the plant "
                        "gets the applied (limited) torque, the metrics measure it"}


#: The bounded case :func:`reproduce` runs unless told otherwise.
DEFAULT_BOUNDED = BoundedCase()


def _sat_median(metrics: Mapping[str, Any]) -> float | None:
    return _ok_median(metrics, "saturated")


def _torque_note(record: Mapping[str, Any], case: BoundedCase, sat: Mapping[str, Any]
                 ) -> str:
    """The note of C3 / C7 on bounded runs, from their measured numbers: the peaks against
    the limit (equal peaks at the limit are a tie, not "larger"), the RMS torques and how
    often each controller saturates."""
    labels = {"fl": "FL", "smc": "SMC", "fsmc": "FSMC"}
    m = record["measured"]
    peak_key = next(k for k in m if "peak" in k)
    rms, peak = m["median_rms_torque_R_Nm"], m[peak_key]
    fmt = lambda d: ", ".join(f"{labels[c]} {'n/a' if d[c] is None else f'{d[c]:.3g}'}"  # noqa: E731
                              for c in CONTROLLERS)
    words = peak_key.split("_")[0]  # "median" or "worst"
    note = f"{case.limits_text()}, {case.offset_text()}: {words} peak |T_R| {fmt(peak)} N m"
    limit = case.actuators.torque_limit
    if limit is not None:
        at = [labels[c] for c in CONTROLLERS if peak[c] is not None
              and peak[c] >= limit * (1 - 1e-12)]
        if len(at) == len(CONTROLLERS):
            note += (" - all at the limit, so the peaks tie (a limited torque cannot be "
                     "larger than another at the limit)")
        elif at:
            note += f" - {', '.join(at)} at the limit"
    fl_largest = all(rms["fl"] is not None and rms[c] is not None and rms[c] < rms["fl"]
                     for c in ("smc", "fsmc"))
    note += (f"; median RMS T_R {fmt(rms)} N m (FL's is {'' if fl_largest else 'not '}"
             "the largest); median fraction of samples at a limit "
             + ", ".join(f"{labels[c]} {'n/a' if sat[c] is None else f'{100 * sat[c]:.3g} %'}"
                         for c in CONTROLLERS) + ".")
    return note


def bounded_claims(case: BoundedCase, nominal: Mapping[str, Mapping[str, Any]],
                   paper: Mapping[str, Mapping[str, Any]]) -> list[dict[str, Any]]:
    """:func:`~wmrjax.analysis.claims.evaluate_claims` on bounded runs (metrics as there),
    with the notes of :data:`BOUNDED_CLAIMS` replaced by notes on the limited torques
    (the claims module's notes explain runs that start on the path with unlimited
    torques); every criterion and verdict is the claims module's."""
    claims = evaluate_claims(nominal, paper)
    sat = {"C3": {c: _sat_median(nominal[c]) for c in CONTROLLERS},
           "C7": {c: _sat_median(paper[c]) for c in CONTROLLERS}}
    return [{**rec, "note": _torque_note(rec, case, sat[rec["id"]])}
            if rec["id"] in BOUNDED_CLAIMS else rec for rec in claims]


@dataclasses.dataclass(frozen=True)
class BoundedReproduction:
    """The bounded case's runs and claims (see :class:`BoundedCase`).

    Attributes:
        case: the limits and the offset.
        nominal: per controller, the metrics of its bounded ``nominal`` run, (1,) arrays.
        paper: per controller, the bounded ``paper`` ensemble's
            :class:`~wmrjax.montecarlo.result.EnsembleResult` (the same keys as the
            unbounded one).
        claims: :func:`bounded_claims` of those metrics (all seven; the question is
            :data:`BOUNDED_CLAIMS`).
    """

    case: BoundedCase
    nominal: dict[str, dict[str, np.ndarray]]
    paper: dict[str, EnsembleResult]
    claims: list[dict[str, Any]]

    def verdicts(self) -> dict[str, bool]:
        """``{claim id: holds}`` on the bounded runs."""
        return verdicts(self.claims)

    def saturation(self) -> dict[str, dict[str, Any]]:
        """Per controller: the fraction of control samples at a limit (metric
        ``saturated``) and the peak right-wheel torque, on both scenarios (statistics
        over the non-diverged ``paper`` runs)."""
        out = {}
        for c in CONTROLLERS:
            nom, pap = self.nominal[c], self.paper[c].metrics
            ok = ~np.asarray(pap["diverged"], dtype=bool)
            sat = np.asarray(pap["saturated"], dtype=np.float64)[ok]
            peak = np.asarray(pap["peak_torque_R"], dtype=np.float64)[ok]
            out[c] = {"nominal_saturated": _plain(np.asarray(nom["saturated"])),
                      "nominal_peak_torque_R_Nm": _plain(np.asarray(nom["peak_torque_R"])),
                      "nominal_diverged": _plain(np.asarray(nom["diverged"])),
                      "paper_median_saturated": float(np.median(sat)) if sat.size else None,
                      "paper_max_saturated": float(np.max(sat)) if sat.size else None,
                      "paper_worst_peak_torque_R_Nm": (float(np.max(peak)) if peak.size
                                                       else None),
                      "paper_n_diverged": int(np.sum(~ok))}
        return out

    def record(self) -> dict[str, Any]:
        """The ``"bounded"`` section of ``claims.json``."""
        return {"question": "which of the torque claims " + " and ".join(BOUNDED_CLAIMS)
                            + " hold once the torques are bounded",
                "case": self.case.as_dict(), "verdicts": self.verdicts(),
                "saturation": self.saturation(), "claims": self.claims,
                "notes": "criteria and verdicts as in the unbounded table; the notes of "
                         + " and ".join(BOUNDED_CLAIMS) + " are about the bounded runs, "
                         "the others are the claims module's (written for runs that start "
                         "on the path with unlimited torques)"}

    def summary(self) -> dict[str, Any]:
        """The ``"bounded"`` section of ``summary.json``: the case, the nominal runs'
        metrics, the ``paper`` ensembles' statistics (over the non-diverged runs) and the
        saturation."""
        return {"case": self.case.as_dict(),
                "nominal": {c: {k: _plain(np.asarray(v)) for k, v in self.nominal[c].items()}
                            for c in CONTROLLERS},
                "controllers": {c: stats_over_runs(self.paper[c].metrics)
                                for c in CONTROLLERS},
                "saturation": self.saturation()}

    def saturation_markdown(self) -> str:
        """The saturation table (Markdown), one row per controller."""
        pct = lambda x: "-" if x is None else f"{100 * x:.3g} %"  # noqa: E731
        nm = lambda x: "-" if x is None else f"{x:.3g}"  # noqa: E731
        lines = [r"| controller | nominal: samples at a limit | nominal: peak \|T_R\| [N m] "
                 r"| paper: median samples at a limit | paper: most samples at a limit "
                 r"| paper: worst peak \|T_R\| [N m] | paper: diverged |",
                 "|---|---|---|---|---|---|---|"]
        for c, s in self.saturation().items():
            lines.append(f"| {_LABELS[c]} | {pct(s['nominal_saturated'])} | "
                         f"{nm(s['nominal_peak_torque_R_Nm'])} | "
                         f"{pct(s['paper_median_saturated'])} | "
                         f"{pct(s['paper_max_saturated'])} | "
                         f"{nm(s['paper_worst_peak_torque_R_Nm'])} | {s['paper_n_diverged']} |")
        return "\n".join(lines) + "\n"

    def text(self) -> str:
        """A plain-text version for the terminal: the torque claims, the saturation table
        and every verdict."""
        torque = [c for c in self.claims if c["id"] in BOUNDED_CLAIMS]
        return (f"Bounded torques ({self.case.limits_text()}; {self.case.offset_text()}):\n"
                + claims_text(torque) + "\n\n" + self.saturation_markdown()
                + "\nverdicts, bounded: " + ", ".join(
                    f"{k} {'holds' if v else 'does not hold'}"
                    for k, v in self.verdicts().items()))


#: The claims the sensed case asks about (FSMC vs SMC, and the torques), detailed in its
#: section; every claim gets a verdict per sensing chain.
SENSED_CLAIMS = ("C6", "C7")

#: The estimate's errors reported by the sensed case: (metric, label, scale to the unit).
ESTIMATE_METRICS = (("rms_estimate_pos", "position [mm]", 1e3),
                    ("rms_estimate_heading", "heading [mrad]", 1e3),
                    ("rms_estimate_speed", "speed [mm/s]", 1e3))

#: Rows of the sensed section's numbers table: (claim, parts, label, measured key of the
#: claim record, statistic's label, scale to its unit).
_SENSED_ROWS = (
    ("C6", ("a_spread",), "(a) spread", "p95_rms_pos_settled_m",
     "p95 of RMS error t>=settle [mm]", 1e3),
    ("C6", ("b_worst_case",), "(b) worst case", "worst_max_pos_settled_m",
     "worst max error t>=settle [mm]", 1e3),
    ("C6", ("c_chattering",), "(c) chattering", "median_chattering_index_Nm_per_s",
     "median chattering index [N m/s]", 1.0),
    ("C7", ("smc_rms_below_fl", "fsmc_rms_below_fl"), "RMS torque", "median_rms_torque_R_Nm",
     "median RMS T_R [N m]", 1.0),
    ("C7", ("smc_peak_below_fl", "fsmc_peak_below_fl"), "peak torque",
     "worst_peak_torque_R_Nm", r"worst peak \|T_R\| [N m]", 1.0),
)


@dataclasses.dataclass(frozen=True)
class SensedCase:
    """The sensed case of a reproduction: the controller sees a sensing chain's estimate
    of the state instead of the full state plus white noise.

    Attributes:
        sensing: the chain (:class:`wmrjax.sensing.Sensing`: sensors, estimator, delay,
            hold), not the ideal one (that is the first table's). A
            :class:`~wmrjax.sensing.SensorSuite` draws its own noise from each run's key
            (:func:`wmrjax.sensing.sensor_key`) and does not use the scenario's
            ``measurement_noise_std`` (the ideal sensor's), so the ``nominal`` runs are no
            longer noise-free; the model errors and the disturbance of ``paper`` are the
            same draws as in the first table.

    The default, :data:`DEFAULT_SENSED`, is :data:`wmrjax.sensing.PAPER_REALISTIC`: a
    realistic chain for the paper's robot at its 1 kHz control rate (2048-count wheel
    encoders read by the 1/T method, a MEMS rate gyro, a 100 Hz motion-capture fix with
    10 ms latency and the scenario's own 2 mm / 0.01 rad noise, an EKF). It asks whether
    the chattering and torque claims, which the first table measures with white noise on
    the velocities handed straight to the controller, survive a filtered estimate.

    Raises:
        ValueError: naming the field, its value and what is allowed.
    """

    sensing: Sensing = PAPER_REALISTIC

    def __post_init__(self) -> None:
        if not isinstance(self.sensing, Sensing) or self.sensing.ideal:
            raise ValueError(f"SensedCase.sensing={self.sensing!r} is not allowed; allowed: a "
                             "wmrjax.sensing.Sensing other than the ideal chain (ideal "
                             "sensing is the first table)")

    def describe(self) -> str:
        """The chain in one line (:meth:`wmrjax.sensing.Sensing.describe`)."""
        return self.sensing.describe()

    def check(self, control_period: float) -> None:
        """``ValueError`` unless the chain's rates and latencies fit ``control_period``
        (s; the reproduction's ``dt``)."""
        try:
            self.sensing.check(control_period)
        except ValueError as err:
            raise ValueError(f"SensedCase.sensing ({self.describe()}) at the control period "
                             f"{control_period:g} s: {err}") from None

    def fix_noise_rms(self) -> float | None:
        """RMS of the position fix's own noise, ``sqrt(std_X^2 + std_Y^2)`` (m), for
        scale; ``None`` without a fix."""
        fix = getattr(self.sensing.sensors, "fix", None)
        return None if fix is None else float(np.hypot(fix.std[0], fix.std[1]))

    def as_dict(self) -> dict[str, Any]:
        """The JSON-able record: the chain and what was run with it."""
        return {"sensing": self.sensing.as_dict(), "describe": self.describe(),
                "runs": "the first table's controllers, default gains, options, robot and "
                        "keys, on the 'nominal' scenario (one run, the first key) and the "
                        "'paper' ensemble (n runs), the controller seeing this chain's "
                        "estimate; the sensors draw their own noise from each run's key (the "
                        "scenario's measurement noise is the ideal sensor's and is not "
                        "used); the metrics use the true state"}


#: The sensed case :func:`reproduce` runs unless told otherwise.
DEFAULT_SENSED = SensedCase()


def _median_ok(metrics: Mapping[str, Any], key: str, q: float = 50.0) -> float | None:
    if key not in metrics:
        return None
    ok = ~np.asarray(metrics["diverged"], dtype=bool).ravel()
    v = np.asarray(metrics[key], dtype=np.float64).ravel()[ok]
    return float(np.percentile(v, q)) if v.size else None


def _estimate_note(case: SensedCase, paper: Mapping[str, Mapping[str, Any]]) -> str:
    parts = []
    for c in CONTROLLERS:
        med = _median_ok(paper[c], "rms_estimate_pos")
        parts.append(f"{_LABELS[c].split()[0]} " + ("n/a" if med is None else f"{1e3 * med:.3g}"))
    text = ", ".join(parts)
    fix = case.fix_noise_rms()
    return (f"Sensed runs ({case.describe()}): the controller sees the estimate, not the "
            f"state; median RMS position error of the estimate {text} mm"
            + ("" if fix is None else f" (the fix alone: {1e3 * fix:.3g} mm RMS)")
            + "; 'measurement noise' in the note above is here the estimate's error.")


def sensed_claims(case: SensedCase, nominal: Mapping[str, Mapping[str, Any]],
                  paper: Mapping[str, Mapping[str, Any]]) -> list[dict[str, Any]]:
    """:func:`~wmrjax.analysis.claims.evaluate_claims` on sensed runs (metrics as there),
    the notes of :data:`SENSED_CLAIMS` followed by the estimate's errors; every criterion
    and verdict is the claims module's."""
    claims = evaluate_claims(nominal, paper)
    extra = _estimate_note(case, paper)
    return [{**rec, "note": (rec["note"] + " " + extra).strip()}
            if rec["id"] in SENSED_CLAIMS else rec for rec in claims]


def _yes(v: bool) -> str:
    return "yes" if v else "no"


def sensing_markdown(columns: Mapping[str, Sequence[Mapping[str, Any]]]) -> str:
    """The claims under several sensing chains (Markdown), from their claim records
    (``{column label: claims}``, the first column the reference): a verdict table, one
    row per claim and one verdict column per chain (a verdict that differs from the
    first column's is marked *changed*), then the measured numbers of
    :data:`SENSED_CLAIMS` per chain and controller with each part's verdict."""
    labels = list(columns)
    recs = {lab: {c["id"]: c for c in cl} for lab, cl in columns.items()}
    first = recs[labels[0]]
    esc = lambda t: str(t).replace("|", "\\|")  # noqa: E731
    lines = ["| id | claim | " + " | ".join(f"holds? {esc(lab)}" for lab in labels) + " |",
             "|---|---|" + "---|" * len(labels)]
    for cid, rec in first.items():
        cells = []
        for i, lab in enumerate(labels):
            r = recs[lab].get(cid)
            if r is None:
                cells.append("-")
                continue
            cell = f"**{_yes(r['holds'])}**"
            if i and r["holds"] != rec["holds"]:
                cell += " (changed)"
            cells.append(cell)
        lines.append(f"| {cid} | {esc(rec['claim'])} | " + " | ".join(cells) + " |")
    lines += ["", f"The numbers of {' and '.join(SENSED_CLAIMS)} ('paper' scenario, "
              "statistics over the non-diverged runs; the parts' verdicts in brackets):", "",
              "| claim, part | statistic | "
              + " | ".join(f"{esc(lab)}: {_LABELS[c].split()[0]}" for lab in labels
                           for c in CONTROLLERS) + " |",
              "|---|---|" + "---|" * (len(labels) * len(CONTROLLERS))]
    for cid, parts, part_label, key, stat, scale in _SENSED_ROWS:
        cells = []
        for lab in labels:
            r = recs[lab].get(cid)
            m = {} if r is None else r["measured"].get(key, {})
            for c in CONTROLLERS:
                v = m.get(c)
                cell = "-" if v is None else f"{scale * v:.3g}"
                if r is not None:
                    own = [p for p in parts if p.startswith(c + "_")]
                    if len(parts) == 1 and c == "fsmc":  # C6: FSMC against SMC
                        own = list(parts)
                    if own:
                        cell += f" ({_yes(all(r['parts'][p] for p in own))})"
                cells.append(cell)
        lines.append(f"| {cid} {part_label} | {stat} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


@dataclasses.dataclass(frozen=True)
class SensedReproduction:
    """The sensed case's runs and claims (see :class:`SensedCase`).

    Attributes:
        case: the sensing chain.
        nominal: per controller, the metrics of its sensed ``nominal`` run (the first
            key), (1,) arrays, with the estimate's errors (``rms_estimate_pos``...).
        paper: per controller, the sensed ``paper`` ensemble's
            :class:`~wmrjax.montecarlo.result.EnsembleResult` (the same keys as the first
            table's).
        claims: :func:`sensed_claims` of those metrics (all seven; the question is
            :data:`SENSED_CLAIMS`).
    """

    case: SensedCase
    nominal: dict[str, dict[str, np.ndarray]]
    paper: dict[str, EnsembleResult]
    claims: list[dict[str, Any]]

    def verdicts(self) -> dict[str, bool]:
        """``{claim id: holds}`` on the sensed runs."""
        return verdicts(self.claims)

    def estimate_errors(self) -> dict[str, dict[str, Any]]:
        """Per controller, the estimate's RMS errors against the true state
        (:data:`ESTIMATE_METRICS`, SI units): its nominal run's, and the median and 95th
        percentile over the non-diverged ``paper`` runs."""
        out: dict[str, dict[str, Any]] = {}
        units = {"rms_estimate_pos": "m", "rms_estimate_heading": "rad",
                 "rms_estimate_speed": "m_per_s"}
        for c in CONTROLLERS:
            nom, pap = self.nominal[c], self.paper[c].metrics
            row: dict[str, Any] = {}
            for k, _, _ in ESTIMATE_METRICS:
                u = units[k]
                row[f"nominal_{k}_{u}"] = (_plain(np.asarray(nom[k])) if k in nom else None)
                row[f"paper_median_{k}_{u}"] = _median_ok(pap, k)
                row[f"paper_p95_{k}_{u}"] = _median_ok(pap, k, 95.0)
            out[c] = row
        return out

    def record(self) -> dict[str, Any]:
        """The ``"sensed"`` section of ``claims.json``."""
        return {"question": "do " + " and ".join(SENSED_CLAIMS) + " hold when the "
                            "controller sees this sensing chain's estimate",
                "case": self.case.as_dict(), "verdicts": self.verdicts(),
                "estimate_errors": self.estimate_errors(), "claims": self.claims,
                "notes": "criteria and verdicts as in the first table; the notes are the "
                         "claims module's (written for ideal sensing), those of "
                         + " and ".join(SENSED_CLAIMS) + " followed by the estimate's "
                         "errors"}

    def summary(self) -> dict[str, Any]:
        """The ``"sensed"`` section of ``summary.json``: the case, the nominal runs'
        metrics, the ``paper`` ensembles' statistics (over the non-diverged runs) and the
        estimate's errors."""
        return {"case": self.case.as_dict(),
                "nominal": {c: {k: _plain(np.asarray(v)) for k, v in self.nominal[c].items()}
                            for c in CONTROLLERS},
                "controllers": {c: stats_over_runs(self.paper[c].metrics)
                                for c in CONTROLLERS},
                "estimate_errors": self.estimate_errors()}

    def estimate_markdown(self) -> str:
        """The estimate's errors (Markdown), one row per controller."""
        errs = self.estimate_errors()
        units = {"rms_estimate_pos": "m", "rms_estimate_heading": "rad",
                 "rms_estimate_speed": "m_per_s"}
        head = ["nominal: RMS position [mm]"] + [f"paper: median RMS {lab}"
                                                 for _, lab, _ in ESTIMATE_METRICS]
        head.append("paper: p95 RMS position [mm]")
        lines = ["| controller | " + " | ".join(head) + " |", "|---|" + "---|" * len(head)]
        fmt = lambda v, s: "-" if v is None else f"{s * v:.3g}"  # noqa: E731
        for c in CONTROLLERS:
            e = errs[c]
            cells = [fmt(e["nominal_rms_estimate_pos_m"], 1e3)]
            cells += [fmt(e[f"paper_median_{k}_{units[k]}"], s) for k, _, s in ESTIMATE_METRICS]
            cells.append(fmt(e["paper_p95_rms_estimate_pos_m"], 1e3))
            lines.append(f"| {_LABELS[c]} | " + " | ".join(cells) + " |")
        return "\n".join(lines) + "\n"

    def text(self) -> str:
        """A plain-text version for the terminal: the claims of :data:`SENSED_CLAIMS`, the
        estimate's errors and every verdict."""
        asked = [c for c in self.claims if c["id"] in SENSED_CLAIMS]
        return (f"Sensed ({self.case.describe()}):\n" + claims_text(asked) + "\n\n"
                + "Errors of the estimate (RMS over a run, against the true state):\n\n"
                + self.estimate_markdown()
                + f"\nverdicts, sensed ({self.case.describe()}): " + ", ".join(
                    f"{k} {'holds' if v else 'does not hold'}"
                    for k, v in self.verdicts().items()))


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
        bounded: the bounded case (:class:`BoundedReproduction`), or ``None``.
        sensed: the sensed case (:class:`SensedReproduction`), or ``None``.
        sensing: the first table's sensing chain (the robot's; ideal for the paper's).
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
    bounded: BoundedReproduction | None = None
    robot_record: dict[str, Any] | None = None  # the robot (Robot.as_dict()); None: paper
    sensed: SensedReproduction | None = None
    sensing: Sensing = dataclasses.field(default_factory=Sensing)

    @property
    def sensing_label(self) -> str:
        """The first table's sensing chain in a few words: ``"ideal"`` (the full state
        plus the scenario's white noise) or :meth:`wmrjax.sensing.Sensing.describe`."""
        return "ideal" if self.sensing.ideal else self.sensing.describe()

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
                "scenario": self.paper_scenario.to_dict(),
                "robot": self.robot_record,
                "sensing": self.sensing.describe()}

    def summary(self) -> dict[str, Any]:
        """The deterministic part of ``summary.json`` (format ``wmrjax-reproduce/1``): the
        statistics of the ``paper`` ensemble per controller
        (:func:`~wmrjax.montecarlo.report.build_summary`), the nominal runs' metrics, the
        representative runs, the ablations and, under ``"bounded"``, the bounded case
        (:meth:`BoundedReproduction.summary`) and under ``"sensed"`` the sensed case
        (:meth:`SensedReproduction.summary`); no timings. The rest does not depend on
        whether the bounded and sensed cases were run."""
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
        if self.bounded is not None:
            summary["bounded"] = self.bounded.summary()
        if self.sensed is not None:
            summary["sensed"] = self.sensed.summary()
        return summary

    def claims_record(self) -> dict[str, Any]:
        """``claims.json``: format ``wmrjax-claims/1``, the settings, the verdicts and the
        claim records; with the bounded case, its record under ``"bounded"``
        (:meth:`BoundedReproduction.record`), with the sensed case its record under
        ``"sensed"`` (:meth:`SensedReproduction.record`)."""
        record = {"format": "wmrjax-claims/1", "config": self.config(),
                  "verdicts": self.verdicts(), "claims": self.claims}
        if self.bounded is not None:
            record["bounded"] = self.bounded.record()
        if self.sensed is not None:
            record["sensed"] = self.sensed.record()
        return record

    def claims_markdown(self) -> str:
        """``claims.md``: a header with the settings, the claims table, with ablations
        the ablation table, with the bounded case its section (:meth:`bounded_markdown`)
        and, with the sensed case, its section (:meth:`sensed_markdown`) last."""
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
        if self.bounded is not None:
            md += "\n" + self.bounded_markdown()
        if self.sensed is not None:
            md += "\n" + self.sensed_markdown()
        return md

    def sensed_markdown(self) -> str:
        """The sensed case's section (Markdown): a heading with the chain, every claim's
        verdict with the first table's sensing and with the chain side by side
        (:func:`sensing_markdown`), the numbers of :data:`SENSED_CLAIMS` under both, the
        estimate's errors and the notes of :data:`SENSED_CLAIMS` on the sensed runs;
        ``ValueError`` without the sensed case."""
        if self.sensed is None:
            raise ValueError("this reproduction ran no sensed case (sensed=None)")
        sd = self.sensed
        label = sd.case.describe()
        asked = " and ".join(SENSED_CLAIMS)
        first = ("the full state plus white noise" if self.sensing.ideal
                 else f"the first table's ({self.sensing_label})")
        header = (f"## Sensing: {self.sensing_label} vs {label}\n\n"
                  f"Do {asked} hold when the controller sees a sensing chain's estimate "
                  f"instead of {first}? "
                  f"The same controllers, default gains and keys as above, run again with "
                  f"the sensing chain '{label}' between the plant and the controller: "
                  f"'nominal' scenario, one run (the first key); 'paper' scenario, "
                  f"n = {self.n} runs per controller, seed {self.seed}, "
                  f"{_rate_text(self.horizon, self.dt)}, {self.dtype}. The sensors draw "
                  "their own noise (the scenario's measurement noise is the ideal sensor's "
                  "and is not used), so the 'nominal' runs are no longer noise-free; the "
                  "model errors and disturbances of 'paper' are the same draws. The "
                  "metrics use the true state. Criteria unchanged.")
        fix = sd.case.fix_noise_rms()
        scale = ("" if fix is None
                 else f"; for scale, the position fix alone has {1e3 * fix:.3g} mm RMS")
        notes = [f"- {c['id']}, {label}: {c['note']}" for c in sd.claims
                 if c["id"] in SENSED_CLAIMS and c.get("note")]
        return (header + "\n\n"
                + sensing_markdown({self.sensing_label: self.claims,
                                    label if label != self.sensing_label
                                    else f"{label} (sensed case)": sd.claims})
                + "\nErrors of the estimate (RMS over a run of the estimate against the "
                  "true state; statistics over the non-diverged runs"
                + scale + "):\n\n"
                + sd.estimate_markdown()
                + ("\nNotes on the sensed runs:\n\n" + "\n".join(notes) + "\n" if notes
                   else "")
                + "\nRecords in claims.json and summary.json, key \"sensed\".\n")

    def bounded_markdown(self) -> str:
        """The bounded case's section (Markdown): a heading with the limits and the
        offset, the table of the torque claims (:data:`BOUNDED_CLAIMS`), the saturation
        per controller and the other claims' verdicts on the same runs; ``ValueError``
        without the bounded case."""
        if self.bounded is None:
            raise ValueError("this reproduction ran no bounded case (bounded=None)")
        b = self.bounded
        header = (f"## Bounded torques: {b.case.limits_text()}, {b.case.offset_text()}\n\n"
                  f"Which of the torque claims {' and '.join(BOUNDED_CLAIMS)} hold once the "
                  f"torques are bounded? The same controllers, default gains and keys as "
                  f"above, run again on the paper's robot with these actuator limits (the "
                  f"plant gets the applied torque, the controller keeps asking; the metrics "
                  f"measure the applied torque), every run started off the path by the "
                  f"offset: 'nominal' scenario, one run; 'paper' scenario, n = {self.n} "
                  f"runs per controller, seed {self.seed}, "
                  f"{_rate_text(self.horizon, self.dt)}, {self.dtype}. Criteria unchanged.")
        torque = [c for c in b.claims if c["id"] in BOUNDED_CLAIMS]
        others = ", ".join(f"{k} {'yes' if v else 'no'}" for k, v in b.verdicts().items()
                           if k not in BOUNDED_CLAIMS)
        return (claims_markdown(torque, header) + "\n"
                + "Saturation (fraction of control samples at which a limit binds):\n\n"
                + b.saturation_markdown() + "\n"
                + f"The other claims on the same bounded runs (criteria unchanged; "
                  f"records in claims.json, key \"bounded\"): {others}.\n")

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
              devices: int | None = None, mesh: Any = None,
              bounded: BoundedCase | None = DEFAULT_BOUNDED, robot: Any = None,
              sensed: SensedCase | None = DEFAULT_SENSED) -> Reproduction:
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
        bounded: the bounded case (:class:`BoundedCase`; default :data:`DEFAULT_BOUNDED`,
            ``|T| <= 1 N m`` per wheel and a (0.1, 0.1) m initial offset): the same
            controllers, gains and keys again on ``nominal`` (one run) and ``paper``
            (``n`` runs) with those limits and that offset, and the claims on them
            (:attr:`Reproduction.bounded`); ``None``: not run. The unbounded results do
            not depend on it.
        robot: the robot (a built-in name, a robot file, a :class:`wmrjax.robots.Robot`;
            default the paper's): its parameters and actuators, the paper's path scaled
            to it and the default gains scaled to it (:mod:`wmrjax.robots.scaling`). The
            time grid stays the reproduction's (``dt`` is also the control period), not
            the robot's control period. The bounded case keeps the paper's robot. The
            robot's own sensing chain (ideal for the paper's) is the first table's.
        sensed: the sensed case (:class:`SensedCase`; default :data:`DEFAULT_SENSED`,
            :data:`wmrjax.sensing.PAPER_REALISTIC`): the same controllers, gains, robot
            and keys again on ``nominal`` (one run, the first key) and ``paper`` (``n``
            runs) with that sensing chain in the loop, and the claims on them
            (:attr:`Reproduction.sensed`); ``None``: not run. The other results do not
            depend on it.

    Raises:
        ValueError: naming a bad argument, a bounded case whose limits the paper's path
            cannot be followed under (:func:`wmrjax.plant.paths.check_path`), or a
            sensed case whose rates do not fit the control period ``dt``, before
            anything is compiled.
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
    if bounded is not None and not isinstance(bounded, BoundedCase):
        raise ValueError(f"bounded={bounded!r} is not allowed; allowed: a BoundedCase or "
                         "None")
    if sensed is not None and not isinstance(sensed, SensedCase):
        raise ValueError(f"sensed={sensed!r} is not allowed; allowed: a SensedCase or None")
    import jax.numpy as jnp

    robot_ = resolve_robot(robot)
    controllers = {}
    for c in CONTROLLERS:
        controller = get_controller(c)
        controllers[c] = (controller, robot_gains(controller, robot_))
    nominal = robot_.params
    reference = robot_reference("paper", robot_)
    actuators = None if robot_.actuators.ideal else robot_.actuators
    sensing = robot_.sensing
    try:
        sensing.check(grid.control_period)
    except ValueError as err:
        raise ValueError(f"robot {robot_.name!r}: its sensing at the control period "
                         f"dt = {grid.control_period:g} s: {err}") from None
    if bounded is not None:
        bounded.check(grid.t_final)
    if sensed is not None:
        sensed.check(grid.control_period)
    keys = make_keys(seed, n)
    nom_scn, pap_scn = get_scenario("nominal"), get_scenario("paper")
    nom_metrics, nom_traj, paper = {}, {}, {}
    for c, (controller, gains) in controllers.items():
        tr = single_run(controller, gains, nom_scn, keys[0], nominal, reference,
                        grid.t_final, grid.dt, actuators, sensing)
        nom_traj[c] = tr
        nom_metrics[c] = trajectory_metrics(tr, settle_time)
        paper[c] = evaluate(controller, gains, pap_scn, n=n, seed=seed, robot=robot_,
                            reference=reference, horizon=grid.t_final, dt=grid.dt,
                            control_period=grid.control_period,
                            settle_time=settle_time, chunk=chunk, devices=devices, mesh=mesh,
                            progress=f"paper {c}" if progress else False)
    claims = evaluate_claims(nom_metrics, {c: r.metrics for c, r in paper.items()})
    idx = {c: representative_index(paper[c].metrics) for c in controllers}
    rep = None
    if representatives:
        rep = {c: single_run(controller, gains, pap_scn, keys[idx[c]], nominal, reference,
                             grid.t_final, grid.dt, actuators, sensing)
               for c, (controller, gains) in controllers.items()}
    abl, m = None, None
    if ablations:
        m = min(n, ablation_runs)
        abl = run_ablations(controllers, keys[:m], chunk=chunk, t_final=grid.t_final,
                            dt=grid.dt, settle_time=settle_time, progress=progress,
                            devices=devices, mesh=mesh, robot=robot_)
    bnd = None
    if bounded is not None:
        bnd = _run_bounded(bounded, controllers, n=n, seed=seed, reference=reference,
                           t_final=grid.t_final, dt=grid.dt, settle_time=settle_time,
                           chunk=chunk, progress=progress, devices=devices, mesh=mesh)
    sns = None
    if sensed is not None:
        sns = _run_sensed(sensed, controllers, robot_, keys, n=n, seed=seed,
                          reference=reference, t_final=grid.t_final, dt=grid.dt,
                          settle_time=settle_time, chunk=chunk, progress=progress,
                          devices=devices, mesh=mesh)
    return Reproduction(n=n, seed=seed, horizon=grid.t_final, dt=grid.dt,
                        settle_time=settle_time, dtype=str(jnp.result_type(float)),
                        controllers=controllers, robot=nominal, reference=reference,
                        robot_record=robot_.as_dict(),
                        nominal_scenario=nom_scn, paper_scenario=pap_scn, keys=keys,
                        nominal=nom_metrics, nominal_trajectories=nom_traj, paper=paper,
                        claims=claims, representative=idx,
                        representative_trajectories=rep, ablations=abl, ablation_runs=m,
                        bounded=bnd, sensed=sns, sensing=sensing)


def _run_bounded(case: BoundedCase, controllers: Mapping[str, tuple[Any, Any]], *, n: int,
                 seed: int, reference: Any, t_final: float, dt: float, settle_time: float,
                 chunk: int | None, progress: bool, devices: int | None, mesh: Any
                 ) -> BoundedReproduction:
    """The bounded case's runs (:func:`wmrjax.montecarlo.evaluate` on the limited robot,
    with the offset) and claims."""
    robot = case.robot
    nom_metrics, paper = {}, {}
    for c, (controller, gains) in controllers.items():
        common = dict(robot=robot, reference=reference, horizon=t_final, dt=dt,
                      settle_time=settle_time, devices=devices, mesh=mesh,
                      offset0=case.offset0)
        nom_metrics[c] = evaluate(controller, gains, "nominal", n=1, seed=seed,
                                  progress=f"bounded nominal {c}" if progress else False,
                                  **common).metrics
        paper[c] = evaluate(controller, gains, "paper", n=n, seed=seed, chunk=chunk,
                            progress=f"bounded paper {c}" if progress else False, **common)
    claims = bounded_claims(case, nom_metrics, {c: r.metrics for c, r in paper.items()})
    return BoundedReproduction(case=case, nominal=nom_metrics, paper=paper, claims=claims)


def _run_sensed(case: SensedCase, controllers: Mapping[str, tuple[Any, Any]], robot: Robot,
                keys: np.ndarray, *, n: int, seed: int, reference: Any, t_final: float,
                dt: float, settle_time: float, chunk: int | None, progress: bool,
                devices: int | None, mesh: Any) -> SensedReproduction:
    """The sensed case's runs (the first key's ``nominal`` run by :func:`single_run`, the
    ``paper`` ensemble by :func:`wmrjax.montecarlo.evaluate`, both with the case's
    sensing chain on the first table's robot) and claims."""
    actuators = None if robot.actuators.ideal else robot.actuators
    nom_scn = get_scenario("nominal")
    nom_metrics, paper = {}, {}
    for c, (controller, gains) in controllers.items():
        tr = single_run(controller, gains, nom_scn, keys[0], robot.params, reference, t_final,
                        dt, actuators, case.sensing)
        nom_metrics[c] = trajectory_metrics(tr, settle_time)
        paper[c] = evaluate(controller, gains, "paper", n=n, seed=seed, robot=robot,
                            reference=reference, horizon=t_final, dt=dt, control_period=dt,
                            settle_time=settle_time, chunk=chunk, devices=devices, mesh=mesh,
                            sensing=case.sensing,
                            progress=f"sensed paper {c}" if progress else False)
    claims = sensed_claims(case, nom_metrics, {c: r.metrics for c, r in paper.items()})
    return SensedReproduction(case=case, nominal=nom_metrics, paper=paper, claims=claims)

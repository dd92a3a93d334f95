"""The tracking–chattering front: one tuning run per value of one cost weight.

``pareto_front(config, "chatter", (0.05, 0.2, 1, 5))`` runs :func:`wmrjax.tune.run.tune`
once per value, each with ``config.weights.<weight>`` replaced by the value and every other
field as in ``config``: the same seed, hence the same training batches and the same
held-out realisations in every run (the keys come from the seed alone, never from the
weights). Each run starts from ``config``'s initial gains and is judged, before and after,
on the held-out set in the weighted cost it was tuned for (its own weights, its own
normalisers: the initial gains' batch-0 term means, the same in every run).

Terms (per run, held-out means over the non-diverged runs, exact controller; defined in
:mod:`wmrjax.tune.cost`)::

    track    RMS position error            m
    heading  RMS heading error             rad
    chatter  torque total variation / s    N m / s   (the chattering index)
    effort   RMS torque                    N m
    diverged diverged held-out runs        count
    cost     the run's weighted, normalised cost (dimensionless; comparable within a row
             only: each row has its own weights)

Reference points: FL, SMC and FSMC at their initial gains, evaluated on the *same*
held-out keys with the tuner's own held-out evaluation (:meth:`wmrjax.tune.Tuner.
heldout_report`, exact controllers), not with :func:`wmrjax.montecarlo.evaluate`:
``evaluate`` draws its realisations from ``split(PRNGKey(seed), n)`` and reports the
metrics of :func:`wmrjax.analysis.metrics.summarise`, while the tuner's held-out keys are
``split(fold_in(PRNGKey(seed), 1), heldout)`` and its terms are the cost's. Only the
tuner's evaluation puts the markers and the front on the same realisations, with the same
definitions; the tuned controller's marker is then the front's common "before" point, bit
for bit. The tuned controller is evaluated at ``config.initial_gains()`` (``config.init``
if given), the other two at their defaults scaled to the robot
(:func:`wmrjax.robots.robot_gains`), with the options of ``config`` they share (e.g.
``anti_windup``).

Folder (``out``)::

    out/pareto.json            the front's record: weight, values, base configuration,
                               reference points (written first; the resume marker)
    out/<weight>=<value>/      a normal tuning folder per value (tune(): gains.json, ...)
    out/pareto.csv             one row per value (:data:`ROW_COLUMNS` around the gains),
                               rewritten (atomically) after each finished run
    out/pareto_reference.csv   FL, SMC, FSMC at initial gains (:data:`REFERENCE_COLUMNS`)
    out/pareto.png             the figure (:func:`wmrjax.plots.pareto.pareto_figure`),
                               rewritten with pareto.csv (``plots=True``)

``resume=True`` continues an interrupted front: a run whose folder holds a finished run of
its configuration (``gains.json``, and its figures when ``plots``) is read back, not redone
(its row is the same, bit for bit); an interrupted run resumes from its checkpoint; a
missing one starts. Without ``out`` nothing is written.
"""

from __future__ import annotations

import dataclasses
import io
import json
import math
import numbers
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from wmrjax.io.atomic import atomic_write_bytes, atomic_write_text, check_out_dir
from wmrjax.io.gains import gains_to_dict
from wmrjax.tune.checkpoint import CHECKPOINT
from wmrjax.tune.config import TuneConfig
from wmrjax.tune.cost import TERMS
from wmrjax.tune.run import rows_csv, tune

__all__ = ["FRONT_FORMAT", "MARKER", "METRICS", "REFERENCE_COLUMNS", "REFERENCE_CONTROLLERS",
           "ROW_COLUMNS", "ParetoResult", "check_front", "check_front_folder",
           "front_configs", "load_front_record", "pareto_front", "run_name", "value_label"]

FRONT_FORMAT = "wmrjax-pareto/1"
#: The front's record in its folder (written first: what ``resume`` looks for).
MARKER = "pareto.json"
#: The held-out numbers of each row, each as ``<name>_before`` and ``<name>_after``.
METRICS = ("track", "heading", "chatter", "effort", "diverged", "cost")
#: Columns of ``pareto.csv`` before the gains; the gains (``<gain>_X``, ``<gain>_Y`` of
#: each tuned gain) come next, then ``<metric>_before``, ``<metric>_after`` per metric.
ROW_COLUMNS = ("weight", "value", "run")
#: The controllers marked at their initial gains.
REFERENCE_CONTROLLERS = ("fl", "smc", "fsmc")
#: Columns of ``pareto_reference.csv`` (``initial_gains``: ``config.init`` or
#: ``robot default``).
REFERENCE_COLUMNS = ("ctrl", "initial_gains", "track", "heading", "chatter", "effort",
                     "diverged")
_FIGURES = ("cost_history.png", "before_after.png")


@dataclasses.dataclass(frozen=True)
class ParetoResult:
    """A tracking–chattering front (see the module docstring).

    Attributes:
        config: the base configuration (its own value of ``weights.<weight>`` unused).
        weight: the weight varied: ``"track"``, ``"heading"``, ``"chatter"`` or
            ``"effort"``.
        values: its values, one run each, in the order given.
        rows: one dict per value, in that order: ``weight``, ``value``, ``run`` (the
            folder name), the tuned gains, ``<metric>_before`` / ``<metric>_after``.
        reference: one dict per controller of :data:`REFERENCE_CONTROLLERS`
            (:data:`REFERENCE_COLUMNS`).
        out: the front's folder, or ``None``.
    """

    config: TuneConfig
    weight: str
    values: tuple[float, ...]
    rows: list[dict[str, Any]]
    reference: list[dict[str, Any]]
    out: Path | None = None

    def column(self, name: str) -> np.ndarray:
        """One column of :attr:`rows` as a float array (in the order of :attr:`values`)."""
        return np.array([float(r[name]) for r in self.rows])

    def dominated(self, x: str = "chatter", y: str = "track") -> list[tuple[int, int]]:
        """Pairs ``(i, j)`` of rows where tuned row ``j`` has strictly less held-out ``x``
        *and* strictly less held-out ``y`` than row ``i`` (empty: the front is monotone,
        less ``x`` never comes with less ``y`` too)."""
        xs, ys = self.column(f"{x}_after"), self.column(f"{y}_after")
        return [(i, j) for i in range(len(xs)) for j in range(len(xs))
                if xs[j] < xs[i] and ys[j] < ys[i]]


# ------------------------------------------------------------------------------ checks
def value_label(value: float) -> str:
    """The shortest text that reads back as ``value`` (``1.0`` -> ``"1"``, ``0.05``)."""
    text = repr(float(value))
    return text[:-2] if text.endswith(".0") else text


def run_name(weight: str, value: float) -> str:
    """The folder of one run of the front: ``<weight>=<value>``, e.g. ``chatter=0.05``."""
    return f"{weight}={value_label(value)}"


def check_front(weight: Any, values: Any) -> tuple[str, tuple[float, ...]]:
    """``(weight, values)`` checked (pure Python): ``weight`` one of
    :data:`~wmrjax.tune.cost.TERMS`, ``values`` one or more distinct finite numbers >= 0.
    ``ValueError`` naming the argument, the value and what is allowed."""
    if weight not in TERMS:
        raise ValueError(f"weight={weight!r} is not allowed; allowed: {', '.join(TERMS)}")
    allowed = "a sequence of one or more distinct finite numbers >= 0"
    if isinstance(values, (str, bytes)) or not isinstance(values, Sequence) or not values:
        raise ValueError(f"values={values!r} is not allowed; allowed: {allowed}")
    for v in values:
        if (isinstance(v, bool) or not isinstance(v, numbers.Real) or not math.isfinite(v)
                or v < 0):
            raise ValueError(f"values: {v!r} is not allowed; allowed: {allowed}")
    out = tuple(float(v) for v in values)
    names = [run_name(weight, v) for v in out]
    if len(set(names)) != len(names):
        raise ValueError(f"values={list(values)!r} is not allowed; allowed: {allowed} "
                         "(a value repeats)")
    return str(weight), out


def front_configs(config: TuneConfig, weight: str, values: Sequence[float]) -> list[TuneConfig]:
    """The configuration of each run: ``config`` with ``weights.<weight>`` replaced (each
    checked; a ``ValueError`` names the weight and value, e.g. all weights zero)."""
    if not isinstance(config, TuneConfig):
        raise TypeError(f"pareto_front needs a TuneConfig, got {type(config).__name__}")
    weight, values = check_front(weight, values)
    out = []
    for v in values:
        try:
            w = dataclasses.replace(config.weights, **{weight: v})
        except ValueError as err:
            raise ValueError(f"{weight}={value_label(v)}: {err}") from None
        out.append(config.replace(weights=w))
    return out


def check_front_folder(out: str | os.PathLike[str], *, resume: bool = False,
                       overwrite: bool = False) -> Path:
    """Check a front's folder without creating it (pure Python: before JAX starts):
    ``ValueError`` for a file, a non-empty folder without ``overwrite`` or ``resume``, or
    nothing to resume (no ``pareto.json``)."""
    path = Path(out)
    if resume and not (path / MARKER).exists() and (path / CHECKPOINT).exists():
        raise ValueError(f"--out {str(path)!r} holds a single tuning run ({CHECKPOINT}), not "
                         f"a front ({MARKER}); resume it without --pareto")
    return check_out_dir(path, overwrite=overwrite, resume=resume, marker=MARKER)


def load_front_record(out: str | os.PathLike[str]) -> dict[str, Any]:
    """The record ``pareto.json`` of a front's folder (pure Python): ``format``,
    ``weight``, ``values``, ``config`` (:meth:`TuneConfig.to_dict`), ``reference`` (or
    ``None`` before it was computed). ``ValueError`` (one line) if it is not one."""
    path = Path(out) / MARKER
    try:
        doc = json.loads(path.read_text())
    except OSError as err:
        raise ValueError(f"front record {str(path)!r}: cannot read it ({err.strerror})") from None
    except json.JSONDecodeError as err:
        raise ValueError(f"front record {str(path)!r} is not JSON: {err.msg}") from None
    if not isinstance(doc, dict) or doc.get("format") != FRONT_FORMAT or not all(
            k in doc for k in ("weight", "values", "config")):
        got = doc.get("format") if isinstance(doc, dict) else None
        raise ValueError(f"front record {str(path)!r} has format {got!r}; allowed: "
                         f"{FRONT_FORMAT}")
    return doc


def _plain(config: TuneConfig) -> dict[str, Any]:
    """The configuration as compared on resume (devices aside: a run may move)."""
    d = TuneConfig.from_dict(config.to_dict()).to_dict()
    d.pop("devices", None)
    return d


def _differ(saved: dict[str, Any], config: TuneConfig) -> list[str]:
    mine = _plain(config)
    theirs = _plain(TuneConfig.from_dict(saved))
    return sorted(k for k in set(mine) | set(theirs) if mine.get(k) != theirs.get(k))


# ------------------------------------------------------------------------------- rows
def _row(weight: str, value: float, config: TuneConfig, gains: dict[str, Any],
         before: dict[str, Any], after: dict[str, Any]) -> dict[str, Any]:
    row: dict[str, Any] = {"weight": weight, "value": value, "run": run_name(weight, value)}
    for n in config.tuned:
        v = np.atleast_1d(np.asarray(gains[n], dtype=float))
        if v.size == 2:
            row[f"{n}_X"], row[f"{n}_Y"] = float(v[0]), float(v[1])
        else:
            row[n] = float(v[0])
    for m in METRICS:
        row[f"{m}_before"], row[f"{m}_after"] = before[m], after[m]
    return row


def _finished_row(folder: Path, config: TuneConfig, weight: str, value: float,
                  plots: bool) -> dict[str, Any] | None:
    """The row of a finished run in ``folder`` (read back from its ``gains.json``), or
    ``None`` when it is not finished (or its figures are missing and wanted)."""
    path = folder / "gains.json"
    if not path.is_file() or (plots and not all((folder / f).is_file() for f in _FIGURES)):
        return None
    try:
        doc = json.loads(path.read_text())
        saved, result = doc["config"], doc["result"]
        gains = doc["controllers"][config.ctrl]["gains"]
    except (OSError, json.JSONDecodeError, KeyError, TypeError) as err:
        raise ValueError(f"resume: {str(path)!r} is not a finished run's gains file ({err}); "
                         "remove that folder to redo the run") from None
    differ = _differ(saved, config)
    if differ:
        raise ValueError(f"resume: the run in {str(folder)!r} was made with other "
                         f"{', '.join(differ)}; resume the front with its own configuration")
    return _row(weight, value, config, gains, result["heldout_before"],
                result["heldout_after"])


def _reference_options(config: TuneConfig, name: str) -> dict[str, Any]:
    if name == config.ctrl:
        return dict(config.options)
    from wmrjax.controllers import CONTROLLERS

    fields = {f.name for f in dataclasses.fields(CONTROLLERS[name])}
    options = {k: v for k, v in config.options.items() if k in fields}
    if name == "fsmc":
        options.setdefault("engine", "exact")
    return options


def reference_points(config: TuneConfig, *, mesh: Any = None) -> list[dict[str, Any]]:
    """FL, SMC and FSMC at their initial gains on ``config``'s held-out keys (see the
    module docstring): one dict per controller (:data:`REFERENCE_COLUMNS`)."""
    from wmrjax.tune.tuner import Tuner

    ones = {t: 1.0 for t in TERMS}  # the terms do not depend on the normalisers
    out = []
    for name in REFERENCE_CONTROLLERS:
        if name == config.ctrl:
            cfg = config
        else:
            cfg = config.replace(ctrl=name, options=_reference_options(config, name),
                                 init=None, tuned=None, temperature=None)
        tuner = Tuner(cfg, mesh=mesh)
        rep = tuner.heldout_report(tuner.z0, ones)
        out.append({"ctrl": name, "initial_gains": "config.init" if cfg.init is not None
                    else "robot default", **{t: rep[t] for t in TERMS},
                    "diverged": rep["diverged"]})
    return out


# ------------------------------------------------------------------------------ writing
def _write_record(path: Path, weight: str, values: tuple[float, ...], config: TuneConfig,
                  reference: list[dict[str, Any]] | None) -> None:
    doc = {"format": FRONT_FORMAT, "weight": weight, "values": list(values),
           "config": config.to_dict(), "reference": reference}
    atomic_write_text(path / MARKER, json.dumps(doc, indent=2, allow_nan=True) + "\n")


def _write_tables(path: Path, result: ParetoResult, plots: bool) -> None:
    atomic_write_text(path / "pareto.csv", rows_csv(result.rows))
    atomic_write_text(path / "pareto_reference.csv", rows_csv(result.reference))
    if plots:
        from wmrjax.plots.pareto import pareto_figure

        buf = io.BytesIO()
        pareto_figure(result).savefig(buf, format="png", dpi=100)
        atomic_write_bytes(path / "pareto.png", buf.getvalue())


# ---------------------------------------------------------------------------- the front
def pareto_front(config: TuneConfig, weight: str, values: Sequence[float], *,
                 out: str | os.PathLike[str] | None = None, resume: bool = False,
                 overwrite: bool = False, progress: bool = False, plots: bool = True,
                 mesh: Any = None) -> ParetoResult:
    """One tuning run per value of ``weights.<weight>`` (see the module docstring).

    Args:
        config: the base run (:class:`TuneConfig`); every run is ``config`` with
            ``weights.<weight>`` replaced.
        weight: ``"track"``, ``"heading"``, ``"chatter"`` or ``"effort"``.
        values: its values (distinct, finite, >= 0), one run each.
        out: the front's folder; ``None`` writes nothing.
        resume: continue the front saved in ``out`` (same weight, values and
            configuration, devices aside); finished runs are read back, not redone.
        overwrite: with ``out``, replace the files of a non-empty folder.
        progress: each run's progress bar on stderr.
        plots: with ``out``, write ``pareto.png`` and each run's figures.
        mesh: the device mesh (default: ``config.devices``).

    Raises:
        ValueError: a bad weight or value, a bad ``out`` (non-empty without ``overwrite``
            or ``resume``, nothing to resume, another front saved there), before
            anything is compiled; or what :func:`~wmrjax.tune.run.tune` raises.
        Interrupted: on Ctrl-C inside a run (its state saved; ``pareto.csv`` holds the
            runs finished before it).
    """
    configs = front_configs(config, weight, values)
    weight, vals = check_front(weight, values)
    path = None if out is None else Path(out)
    if resume and path is None:
        raise ValueError("resume=True needs out= (the folder of the front to continue)")
    reference: list[dict[str, Any]] | None = None
    if path is not None:
        check_front_folder(path, resume=resume, overwrite=overwrite)
        if resume:
            record = load_front_record(path)
            if record["weight"] != weight or [float(v) for v in record["values"]] != list(vals):
                raise ValueError(
                    f"resume: the front in {str(path)!r} varies {record['weight']} over "
                    f"{record['values']}, not {weight} over {list(vals)}; resume it with its own")
            differ = _differ(record["config"], config)
            if differ:
                raise ValueError(f"resume: the front in {str(path)!r} was made with other "
                                 f"{', '.join(differ)}; resume it with its own configuration")
            reference = record.get("reference")
    from wmrjax.runtime.distributed import is_writer

    writer = is_writer()
    if path is not None and writer:
        path.mkdir(parents=True, exist_ok=True)
        if not resume:
            _write_record(path, weight, vals, config, None)
    if reference is None:
        reference = reference_points(config, mesh=mesh)
        if path is not None and writer:
            _write_record(path, weight, vals, config, reference)
    rows: list[dict[str, Any]] = []
    for value, cfg in zip(vals, configs):
        folder = None if path is None else path / run_name(weight, value)
        row = None
        if resume and folder is not None:
            row = _finished_row(folder, cfg, weight, value, plots)
        if row is None:
            cont = resume and folder is not None and (folder / CHECKPOINT).exists()
            res = tune(cfg, out=folder, resume=cont, overwrite=overwrite and not cont,
                       progress=progress, plots=plots, mesh=mesh)
            # The row of a finished run read back later is built from the same numbers
            # (gains.json's JSON floats round-trip exactly): the same row, bit for bit.
            row = _row(weight, value, cfg, gains_to_dict(res.gains), res.heldout_before,
                       res.heldout_after)
        rows.append(row)
        if path is not None and writer:
            _write_tables(path, ParetoResult(config, weight, vals, list(rows), reference,
                                             path), plots)
    return ParetoResult(config=config, weight=weight, values=vals, rows=rows,
                        reference=reference, out=path)

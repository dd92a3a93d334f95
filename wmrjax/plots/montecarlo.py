"""Figures of Monte-Carlo results (:class:`~wmrjax.montecarlo.result.EnsembleResult`, one per
controller, keyed by name): each function returns a :class:`matplotlib.figure.Figure` made
without pyplot (no global state); a program saves it with ``fig.savefig(path, dpi=100)``.

* :func:`envelopes` -- per controller, the kept runs' paths overlaid on the reference
  (diverged runs in red) and the position-error norm ``|q_d - q|`` (m) along time: median,
  5-95 % band and range over the kept non-diverged runs (log scale);
* :func:`error_histograms` -- distributions over the whole ensemble (non-diverged runs) of
  the RMS position error after the settling time and of the whole-run maximum position
  error (log-spaced bins, :func:`log_histogram`);
* :func:`torque_spectra` -- the mean one-sided power spectral density of the right-wheel
  torque over the kept non-diverged runs (mean removed, Hann window), averaged over
  log-spaced frequency bins, log-log, N² m² / Hz.

The trajectory figures need the runs kept by ``evaluate(..., keep=k)``
(``result.trajectories``).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from matplotlib.figure import Figure

__all__ = ["COLORS", "envelopes", "error_histograms", "log_histogram", "torque_spectra"]

#: Line colour of each registry controller (others get the colour cycle).
COLORS: dict[str, str] = {"fl": "tab:blue", "smc": "tab:orange", "fsmc": "tab:green"}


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


def _trajectories(results: Mapping[str, Any]) -> dict[str, Any]:
    trajs = {name: res.trajectories for name, res in results.items()}
    missing = [name for name, tr in trajs.items() if tr is None]
    if missing:
        raise ValueError(f"results of {', '.join(missing)} have no trajectories; allowed: "
                         "results of evaluate(..., keep=k) with k >= 1")
    return trajs


def envelopes(results: Mapping[str, Any], title: str = "") -> Figure:
    """Paths and position-error envelopes of the kept runs (see the module docstring)."""
    trajs = _trajectories(results)
    names = list(trajs)
    fig = Figure(figsize=(4.6 * len(names), 8.4))
    ax = fig.subplots(2, len(names), squeeze=False)
    for j, name in enumerate(names):
        tr = trajs[name]
        col = COLORS.get(name, f"C{j}")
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
    return fig


def error_histograms(results: Mapping[str, Any], title: str = "") -> Figure:
    """Distributions of the settled RMS and the maximum position error over the whole
    ensemble, non-diverged runs (see the module docstring)."""
    fig = Figure(figsize=(11, 4.2))
    ax = fig.subplots(1, 2)
    for k, (key, label) in enumerate((("rms_pos_settled", "RMS |q_d - q| after settling [m]"),
                                      ("max_pos", "max |q_d - q| over the run [m]"))):
        vals, edges = log_histogram(results, key, 50)
        for j, (name, v) in enumerate(vals.items()):
            nd = int(np.sum(results[name].metrics["diverged"]))
            ax[k].hist(v, bins=edges, histtype="step", lw=1.5, color=COLORS.get(name, f"C{j}"),
                       label=f"{name} (n={v.size}, {nd} diverged)")
        ax[k].set(xscale="log", xlabel=label, ylabel="runs")
        ax[k].legend(fontsize=8)
    fig.suptitle(title + ": error distributions (non-diverged runs)")
    fig.tight_layout()
    return fig


def torque_spectra(results: Mapping[str, Any], title: str = "") -> Figure:
    """Mean right-wheel torque spectrum of the kept runs (see the module docstring)."""
    trajs = _trajectories(results)
    fig = Figure(figsize=(7, 4.6))
    a = fig.subplots()
    for j, name in enumerate(trajs):
        tr = trajs[name]
        div = np.asarray(tr.diverged, dtype=bool)
        x = tr.torque[~div, :, 0] if (~div).any() else tr.torque[:, :, 0]
        fs = 1.0 / float(tr.t[0, 1] - tr.t[0, 0])
        f, p = _psd(x, fs)
        fc, pc = _log_smooth(f, p.mean(axis=0))
        a.loglog(fc, np.maximum(pc, 1e-30), color=COLORS.get(name, f"C{j}"),
                 label=f"{name} ({x.shape[0]} runs)")
    a.set(xlabel="frequency [Hz]", ylabel="PSD of T_R [N² m² / Hz]",
          title=title + ": mean right-wheel torque spectrum")
    a.grid(True, which="both", alpha=0.3)
    a.legend(fontsize=8)
    fig.tight_layout()
    return fig

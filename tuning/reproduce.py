"""The paper's simulations reproduced, with its claims checked: ``python -m tuning.reproduce``.

Example::

    python -m tuning.reproduce --out /tmp/repro [--n 200] [--seed 0] [--quick] [--overwrite]

Controllers (documented default gains, nothing tuned): FL (eqs. 11-13), SMC with the
paper's sign law (eq. 16), FSMC with the exact Mamdani engine (Table I). Reference: the
paper's eq. 34, 40 s at 1 kHz (RK4 step = control period = 1 ms). Float64 unless
``--float32``: on the nominal scenario FL and FSMC track to 1e-7 m or better, below
float32's resolution at the circle's 2.5 m scale (2.4e-7 m), so comparing them there
(claims C2, C3) in float32 would compare rounding noise.

Figures (the paper's numbering)
-------------------------------
* Figs. 5-9, ``nominal`` scenario (no uncertainty, disturbance or noise; deterministic,
  one run per controller): ``fig05_paths.png`` tracked paths, ``fig06_x_error.png``
  X_d - X, ``fig07_y_error.png`` Y_d - Y, ``fig08_torque_right.png`` T_R,
  ``fig09_orientation_error.png`` orientation error against both heading references:
  ψ_d - θ (the paper's ψ_d, which this model cannot reach: a perfect tracker settles at
  -0.080 rad, MODEL.md) and θ_model - θ (the heading consistent with the model).
* Figs. 10-14, ``paper`` scenario (±20 % model errors, bounded torque disturbance,
  Gaussian measurement noise; see :mod:`wmrjax.uncertainty.scenarios`): the same plots, (a) FL,
  (b) SMC dotted and FSMC solid, for one representative run per controller: its median
  run by whole-run RMS position error among its non-diverged runs of the ensemble
  (``fig10_paths.png`` ... ``fig14_torque_right.png``). ``error_hist.png``: the ensemble's
  error distributions.

Numbers: ``summary.json`` (both scenarios; statistics over the non-diverged runs),
``runs.csv`` (per run, the ``paper`` ensemble and the nominal runs) and the claims table
``claims.json`` / ``claims.md`` (criteria in :mod:`wmrjax.analysis.claims`), printed at the end.
``--quick`` runs ``--n 24`` (unless ``--n`` is given) for a fast check.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from tuning.montecarlo import (
    EnsembleResult,
    build_summary,
    check_out,
    controller_options,
    ensemble_metrics,
    format_table,
    log_histogram,
    machine_info,
    make_keys,
    resolve_controllers,
    runs_csv,
)
from wmrjax.cli.parsing import OneLineParser, integer

__all__ = ["CONTROLLERS", "main", "representative_index", "run_reproduction"]

PROG = "python -m tuning.reproduce"
CONTROLLERS = ("fl", "smc", "fsmc")
LABELS = {"fl": "FL", "smc": "SMC (sign)", "fsmc": "FSMC (exact)"}
T_FINAL, DT, SETTLE = 40.0, 1e-3, 5.0
QUICK_N = 24


def representative_index(metrics: dict[str, np.ndarray], key: str = "rms_pos") -> int:
    """Index of the median run by ``key`` among the non-diverged runs (the lower median
    for an even count); the median of all runs if every run diverged."""
    v = np.asarray(metrics[key], dtype=np.float64)
    ok = ~np.asarray(metrics["diverged"], dtype=bool)
    idx = np.flatnonzero(ok) if ok.any() else np.arange(v.size)
    order = idx[np.argsort(v[idx], kind="stable")]
    return int(order[(order.size - 1) // 2])


def single_run(controller: Any, gains: Any, scenario: Any, key: Any, nominal: Any,
               reference: Any, t_final: float, dt: float) -> Any:
    """One run's full trajectory (host arrays): :func:`wmrjax.montecarlo.ensemble.run_one`, eager, so
    nominal and ``paper`` runs of a controller share one compiled rollout."""
    import jax

    from wmrjax.montecarlo.ensemble import run_one

    traj = run_one(controller, gains, scenario, key, nominal, reference, t_final=t_final,
                   dt=dt)
    return jax.tree_util.tree_map(np.asarray, traj)


def trajectory_metrics(traj: Any, settle_time: float) -> dict[str, np.ndarray]:
    """``summarise`` of one run as (1,) arrays (the layout of an ensemble's metrics)."""
    from wmrjax.analysis.metrics import summarise

    return {k: np.asarray(v)[None] for k, v in summarise(traj, settle_time).items()}


# ---------------------------------------------------------------------------- figures
def _wrap(a: np.ndarray) -> np.ndarray:
    return np.pi - np.mod(np.pi - a, 2 * np.pi)


STYLE: dict[str, dict[str, Any]] = {
    "fl": dict(color="tab:blue", ls="-"),
    "smc": dict(color="tab:orange", ls=":"),
    "fsmc": dict(color="tab:green", ls="-"),
}


def _series(tr: Any, what: str) -> np.ndarray:
    if what == "x_error":
        return tr.reference.q[:, 0] - tr.state[:, 0]
    if what == "y_error":
        return tr.reference.q[:, 1] - tr.state[:, 1]
    if what == "torque_right":
        return tr.torque[:, 0]
    if what == "heading_paper":
        return _wrap(tr.reference.heading - tr.state[:, 2])
    if what == "heading_model":
        return _wrap(tr.heading_model - tr.state[:, 2])
    raise ValueError(what)  # pragma: no cover


_YLABEL = {"x_error": "X_d - X [m]", "y_error": "Y_d - Y [m]",
           "torque_right": "T_R [N m]", "heading_paper": "ψ_d - θ [rad]",
           "heading_model": "θ_model - θ [rad]"}


def figures_nominal(out: Path, trajs: dict[str, Any]) -> list[str]:
    """Figs. 5-9 (nominal): all three controllers in one panel each."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written = []
    ref = next(iter(trajs.values())).reference.q
    fig, ax = plt.subplots(1, 2, figsize=(12, 5.4))
    ax[0].plot(ref[:, 0], ref[:, 1], "k--", lw=1.2, label="reference (eq. 34)")
    for c, tr in trajs.items():
        ax[0].plot(tr.state[:, 0], tr.state[:, 1], lw=1.0, label=LABELS[c], **STYLE[c])
        err = np.hypot(*(tr.reference.q - tr.state[:, :2]).T)
        ax[1].semilogy(tr.t, np.maximum(err, 1e-12), lw=0.8, label=LABELS[c], **STYLE[c])
    ax[0].set(xlabel="X [m]", ylabel="Y [m]", aspect="equal", title="tracked paths")
    ax[0].legend(fontsize=8)
    ax[1].set(xlabel="t [s]", ylabel="|q_d - q| [m]",
              title="distance to the reference (the paths overlap at this scale)")
    ax[1].legend(fontsize=8)
    fig.suptitle("Fig. 5 analogue: nominal scenario")
    fig.tight_layout()
    fig.savefig(out / "fig05_paths.png", dpi=100)
    plt.close(fig)
    written.append("fig05_paths.png")

    for num, what, title in ((6, "x_error", "tracking error of X (X_d - X)"),
                             (7, "y_error", "tracking error of Y (Y_d - Y)"),
                             (8, "torque_right", "input torque to the right wheel")):
        fig, ax = plt.subplots(figsize=(9, 4.4))
        for c, tr in trajs.items():
            ax.plot(tr.t, _series(tr, what), lw=0.7, label=LABELS[c], **STYLE[c])
        ax.set(xlabel="t [s]", ylabel=_YLABEL[what],
               title=f"Fig. {num} analogue, nominal: {title}")
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
        fig.tight_layout()
        name = f"fig{num:02d}_{what}.png"
        fig.savefig(out / name, dpi=100)
        plt.close(fig)
        written.append(name)

    fig, ax = plt.subplots(2, 1, figsize=(9, 7), sharex=True)
    for c, tr in trajs.items():
        ax[0].plot(tr.t, _series(tr, "heading_paper"), lw=0.8, label=LABELS[c], **STYLE[c])
        ax[1].plot(tr.t, _series(tr, "heading_model"), lw=0.8, label=LABELS[c], **STYLE[c])
    ax[0].axhline(0.07996, color="grey", lw=0.6, ls="--",
                  label="+0.080 rad: where a perfect tracker settles")
    ax[0].set(ylabel=_YLABEL["heading_paper"],
              title="Fig. 9 analogue, nominal: orientation error against the paper's ψ_d")
    ax[1].set(xlabel="t [s]", ylabel=_YLABEL["heading_model"],
              title="... and against the heading consistent with the model")
    for a in ax:
        a.legend(fontsize=8)
        a.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / "fig09_orientation_error.png", dpi=100)
    plt.close(fig)
    written.append("fig09_orientation_error.png")
    return written


def figures_paper(out: Path, trajs: dict[str, Any], indices: dict[str, int]) -> list[str]:
    """Figs. 10-14 (``paper`` scenario): (a) FL, (b) SMC dotted and FSMC solid."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written = []
    run_txt = ", ".join(f"{LABELS[c]} run {indices[c]}" for c in trajs)
    groups = (("fl",), ("smc", "fsmc"))

    fig, ax = plt.subplots(1, 2, figsize=(12, 5.6))
    for a, grp in zip(ax, groups):
        tr0 = trajs[grp[0]]
        a.plot(tr0.reference.q[:, 0], tr0.reference.q[:, 1], "k--", lw=1.0,
               label="reference")
        for c in grp:
            tr = trajs[c]
            a.plot(tr.state[:, 0], tr.state[:, 1], lw=1.0, label=LABELS[c], **STYLE[c])
        a.set(xlabel="X [m]", ylabel="Y [m]", aspect="equal")
        a.legend(fontsize=8)
    ax[0].set_title("(a) FL")
    ax[1].set_title("(b) SMC dotted, FSMC solid")
    fig.suptitle(f"Fig. 10 analogue, 'paper' scenario (median runs: {run_txt})", fontsize=10)
    fig.tight_layout()
    fig.savefig(out / "fig10_paths.png", dpi=100)
    plt.close(fig)
    written.append("fig10_paths.png")

    panels = ((11, ("x_error",), "tracking error of X (X_d - X)"),
              (12, ("y_error",), "tracking error of Y (Y_d - Y)"),
              (13, ("heading_paper", "heading_model"), "orientation error"),
              (14, ("torque_right",), "input torque to the right wheel"))
    for num, whats, title in panels:
        fig, ax = plt.subplots(len(whats), 2, figsize=(12, 3.9 * len(whats)), squeeze=False,
                               sharex=True)
        for r, what in enumerate(whats):
            for col, grp in enumerate(groups):
                a = ax[r, col]
                for c in grp:
                    tr = trajs[c]
                    a.plot(tr.t, _series(tr, what), lw=0.7, label=LABELS[c], **STYLE[c])
                a.set(ylabel=_YLABEL[what])
                a.grid(alpha=0.3)
                a.legend(fontsize=8)
                if r == 0:
                    a.set_title("(a) FL" if col == 0 else "(b) SMC dotted, FSMC solid")
        for a in ax[-1]:
            a.set_xlabel("t [s]")
        fig.suptitle(f"Fig. {num} analogue, 'paper' scenario: {title} ({run_txt})",
                     fontsize=10)
        fig.tight_layout()
        name = f"fig{num}_{whats[0] if len(whats) == 1 else 'orientation_error'}.png"
        fig.savefig(out / name, dpi=100)
        plt.close(fig)
        written.append(name)
    return written


def figure_hist(out: Path, results: dict[str, EnsembleResult]) -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 3, figsize=(15, 4.2))
    for a, (key, label) in zip(ax, (("rms_pos_settled", "RMS |q_d - q|, t >= 5 s [m]"),
                                    ("rms_heading_model", "RMS θ_model - θ [rad]"),
                                    ("rms_torque_R", "RMS T_R [N m]"))):
        vals, edges = log_histogram(results, key, 40)
        for c, v in vals.items():
            nd = int(np.sum(results[c].metrics["diverged"]))
            a.hist(v, bins=edges, histtype="step", lw=1.5, color=STYLE[c]["color"],
                   label=f"{LABELS[c]} ({v.size} runs, {nd} diverged)")
        a.set(xscale="log", xlabel=label, ylabel="runs")
        a.legend(fontsize=8)
    n = next(iter(results.values())).n_runs
    fig.suptitle(f"'paper' scenario, {n} runs per controller (same keys for all)")
    fig.tight_layout()
    fig.savefig(out / "error_hist.png", dpi=100)
    plt.close(fig)
    return "error_hist.png"


# ------------------------------------------------------------------------------ driver
def run_reproduction(n: int, seed: int = 0, *, chunk: int | None = None,
                     t_final: float = T_FINAL, dt: float = DT, settle_time: float = SETTLE,
                     progress: bool = True, full_nominal: bool = True) -> dict[str, Any]:
    """Nominal runs and the ``paper`` ensemble of FL, SMC (sign) and FSMC (exact) with
    default gains, and the claims. Returns a dict with ``entries``, ``nominal`` (per
    controller metrics of one nominal run), ``nominal_traj``, ``paper`` (per controller
    :class:`EnsembleResult`), ``claims``."""
    import wmrjax as W
    from wmrjax.analysis.claims import evaluate_claims
    from wmrjax.uncertainty.scenarios import get_scenario

    entries = resolve_controllers(CONTROLLERS)
    nominal = W.RobotParams()
    reference = W.get_reference("paper", nominal)
    keys = make_keys(seed, n)
    nom_scn, pap_scn = get_scenario("nominal"), get_scenario("paper")
    nom_metrics, nom_traj, paper = {}, {}, {}
    for c in CONTROLLERS:
        controller, gains, _ = entries[c]
        t0 = time.perf_counter()
        tr = single_run(controller, gains, nom_scn, keys[0], nominal, reference, t_final, dt)
        nom_traj[c] = tr
        nom_metrics[c] = trajectory_metrics(tr, settle_time)
        if progress:
            print(f"nominal {c}: {time.perf_counter() - t0:.1f} s", file=sys.stderr)
        paper[c] = ensemble_metrics(controller, gains, pap_scn, keys, nominal, reference,
                                    t_final=t_final, dt=dt, settle_time=settle_time,
                                    chunk=chunk, desc=f"paper {c}" if progress else None)
    claims = evaluate_claims(nom_metrics, {c: r.metrics for c, r in paper.items()})
    return {"entries": entries, "nominal": nom_metrics, "nominal_traj": nom_traj,
            "paper": paper, "claims": claims, "keys": keys, "reference": reference,
            "nominal_params": nominal, "scenarios": (nom_scn, pap_scn)}


ABLATIONS = ("params_only", "disturbance_only", "noise_only")
ABLATION_METRICS = (("rms_pos_settled", "median RMS error t>=5 s [mm]", 1e3),
                    ("rms_torque_R", "median RMS T_R [N m]", 1.0),
                    ("chattering_index", "median chattering [N m/s]", 1.0))


def run_ablations(entries: dict[str, Any], keys: Any, *, chunk: int | None = None,
                  t_final: float = T_FINAL, dt: float = DT, settle_time: float = SETTLE,
                  progress: bool = True) -> dict[str, dict[str, dict[str, Any]]]:
    """Medians of a few metrics per controller on each one-component ablation of
    ``paper`` (same keys): where the error and the torque activity come from."""
    import wmrjax as W
    from wmrjax.uncertainty.scenarios import get_scenario

    nominal = W.RobotParams()
    reference = W.get_reference("paper", nominal)
    out: dict[str, dict[str, dict[str, Any]]] = {}
    for scn in ABLATIONS:
        out[scn] = {}
        for c in CONTROLLERS:
            controller, gains, _ = entries[c]
            res = ensemble_metrics(controller, gains, get_scenario(scn), keys, nominal,
                                   reference, t_final=t_final, dt=dt, settle_time=settle_time,
                                   chunk=chunk, desc=f"{scn} {c}" if progress else None)
            ok = ~np.asarray(res.metrics["diverged"], dtype=bool)
            out[scn][c] = {k: (float(np.median(np.asarray(res.metrics[k])[ok])) if ok.any()
                               else None) for k, _, _ in ABLATION_METRICS}
            out[scn][c]["n_diverged"] = int((~ok).sum())
    return out


def ablation_markdown(abl: dict[str, Any], paper: dict[str, EnsembleResult], n: int) -> str:
    rows = dict(abl)
    rows["paper (all)"] = {c: {k: float(np.median(np.asarray(r.metrics[k])[
        ~np.asarray(r.metrics["diverged"], dtype=bool)])) for k, _, _ in ABLATION_METRICS}
        for c, r in paper.items()}
    lines = [f"## Where the error comes from: one component of 'paper' at a time "
             f"({n} runs, same keys)", "",
             "| scenario | " + " | ".join(f"{LABELS[c]}: {label}" for c in CONTROLLERS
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


def build_parser() -> OneLineParser:
    p = OneLineParser(prog=PROG, description="Reproduce the paper's Figs. 5-14 and check the "
                      "claims of its section V (see the module docstring).")
    p.add_argument("--out", required=True, help="output directory (must be empty unless "
                   "--overwrite)")
    p.add_argument("--n", type=integer("--n", 1), default=None,
                   help=f"Monte-Carlo runs of the 'paper' scenario per controller [200; "
                   f"{QUICK_N} with --quick]")
    p.add_argument("--seed", type=integer("--seed", 0), default=0,
                   help="keys = jax.random.split(jax.random.PRNGKey(seed), n) [0]")
    p.add_argument("--chunk", type=integer("--chunk", 1), default=None,
                   help="runs per compiled vmap call, split over the devices [128 per "
                   "device]")
    p.add_argument("--quick", action="store_true",
                   help=f"a fast check: --n {QUICK_N}, no ablations")
    p.add_argument("--no-ablations", action="store_true",
                   help="skip the one-component ablations of 'paper' (params_only, "
                   "disturbance_only, noise_only; min(n, 32) runs each)")
    p.add_argument("--float32", action="store_true",
                   help="compute in float32 (default float64: the nominal-scenario errors are "
                   "sub-micrometre, below float32's resolution at 2.5 m)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace the files of a non-empty --out")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    check_out(args.out, args.overwrite)
    n = args.n if args.n is not None else (QUICK_N if args.quick else 200)
    if not args.float32:
        import jax

        jax.config.update("jax_enable_x64", True)
    from wmrjax.analysis.claims import claims_markdown, claims_text, verdicts
    from wmrjax.io.atomic import atomic_write_json, atomic_write_text, prepare_out_dir

    out = prepare_out_dir(args.out, overwrite=args.overwrite)
    t_start = time.perf_counter()
    print(f"{PROG}: nominal runs and a 'paper' ensemble of n = {n} (seed {args.seed}), "
          f"40 s at 1 kHz, default gains", flush=True)
    r = run_reproduction(n, args.seed, chunk=args.chunk)
    entries, paper = r["entries"], r["paper"]

    # representative runs of the 'paper' scenario: the median run per controller
    idx = {c: representative_index(paper[c].metrics) for c in CONTROLLERS}
    rep = {}
    for c in CONTROLLERS:
        controller, gains, _ = entries[c]
        rep[c] = single_run(controller, gains, r["scenarios"][1], r["keys"][idx[c]],
                            r["nominal_params"], r["reference"], T_FINAL, DT)
    written = figures_nominal(out, r["nominal_traj"])
    written += figures_paper(out, rep, idx)
    written.append(figure_hist(out, paper))
    abl = None
    if not (args.quick or args.no_ablations):
        abl = run_ablations(entries, r["keys"][: min(n, 32)], chunk=args.chunk)

    import jax.numpy as jnp

    config = {"n": n, "seed": args.seed, "t_final_s": T_FINAL, "dt_s": DT,
              "settle_time_s": SETTLE, "reference": "paper", "dtype": str(jnp.result_type(
                  float)),
              "keys": "jax.random.split(jax.random.PRNGKey(seed), n), the same for every "
                      "controller; the nominal scenario is deterministic (one run)",
              "scenario": r["scenarios"][1].to_dict()}
    summary = build_summary(config, paper, entries)
    summary["format"] = "wmrjax-reproduce/1"
    summary["nominal"] = {}
    for c in CONTROLLERS:
        summary["nominal"][c] = {k: (None if not np.isfinite(float(v[0])) else float(v[0]))
                                 if v.dtype != bool else bool(v[0])
                                 for k, v in r["nominal"][c].items()}
    summary["representative_runs"] = {
        c: {"index": idx[c], "rule": "median run by whole-run RMS position error among the "
            "non-diverged runs",
            "rms_pos_m": float(np.asarray(paper[c].metrics["rms_pos"])[idx[c]])}
        for c in CONTROLLERS}
    if abl is not None:
        summary["ablations"] = {"n": min(n, 32), "medians_over_non_diverged_runs": abl}
    summary["throughput"] = {c: res.throughput() for c, res in paper.items()}
    summary["machine"] = machine_info()

    for c in CONTROLLERS:
        controller = entries[c][0]
        opts = ", ".join(f"{k}={v}" for k, v in controller_options(controller).items())
        print()
        print(format_table(c, summary["controllers"][c], summary["throughput"][c],
                           label=f"'paper' scenario, {c}" + (f" ({opts})" if opts else "")))
    nom_line = ", ".join(
        f"{c}: RMS |e| {summary['nominal'][c]['rms_pos']:.3g} m, RMS T_R "
        f"{summary['nominal'][c]['rms_torque_R']:.3g} N m" for c in CONTROLLERS)
    print(f"\nnominal scenario (one deterministic run each): {nom_line}")

    claims = r["claims"]
    header = (f"# Claims of Keighobadi & Mohamadi (2011), section V, checked\n\n"
              f"'paper' scenario ensemble: n = {n} runs per controller, seed {args.seed}, "
              f"40 s at 1 kHz, {config['dtype']}; nominal scenario: one deterministic run. "
              "Default gains of every controller (nothing tuned); SMC with the sign law "
              "(eq. 16), FSMC with the exact Mamdani engine. Statistics over the "
              "non-diverged runs. Criteria were fixed before looking at the results "
              "(see tuning/claims.py).")
    atomic_write_json(out / "claims.json", {"format": "wmrjax-claims/1", "config": config,
                                            "verdicts": verdicts(claims), "claims": claims})
    md = claims_markdown(claims, header)
    if abl is not None:
        md += "\n" + ablation_markdown(abl, paper, min(n, 32))
    atomic_write_text(out / "claims.md", md)
    csv_results = {**{f"nominal_{c}": EnsembleResult(r["nominal"][c], 1, 0, 1, 0.0, 0.0,
                                                     None) for c in CONTROLLERS},
                   **{f"paper_{c}": res for c, res in paper.items()}}
    atomic_write_text(out / "runs.csv", runs_csv(csv_results))
    summary["total_wall_s"] = time.perf_counter() - t_start
    atomic_write_json(out / "summary.json", summary)
    written += ["summary.json", "runs.csv", "claims.json", "claims.md"]
    if abl is not None:
        print("\n" + ablation_markdown(abl, paper, min(n, 32)))
    print("\nClaims of section V:\n" + claims_text(claims))
    print("\nverdicts: " + ", ".join(f"{k} {'holds' if v else 'does not hold'}"
                                     for k, v in verdicts(claims).items()))
    print(f"\nwrote {len(written)} files to {out} ({summary['total_wall_s']:.1f} s in all)")
    return 0


def cli(argv: list[str] | None = None) -> int:
    from tuning.montecarlo import cli as _cli

    return _cli(argv, PROG, main)


if __name__ == "__main__":
    from wmrjax.cli.parsing import program_start

    program_start()  # devices and XLA flags, before JAX starts
    sys.exit(cli())


# Cell sources of notebooks/02_paper_reproduction.ipynb (percent format; run notebooks/_build.py).

# %% [markdown]
# # 02 · The paper's simulations, reproduced
#
# Section V of Keighobadi & Mohamadi (2011) runs three controllers on the reference of
# eq. 34 (a circle of radius 2.5 m, one loop in 40 s): feedback linearization (FL,
# eqs. 11–13), sliding-mode control with the sign law (SMC, eq. 16) and fuzzy sliding-mode
# control (FSMC, Table I). Figs. 5–9 are without uncertainty, Figs. 10–14 with
# "modelling uncertainties and Gaussian white noises". The paper gives no parameter
# values, gains, noise levels or numbers, only curves and sentences, so the comparison
# here is qualitative: its seven claims, each with a criterion fixed before any result
# was seen (`wmrjax.analysis.claims`), checked on our runs.
#
# Everything uses the controllers' documented **default gains** (nothing tuned; notebook 03
# tunes), the errata-corrected equations of notebook 01, 40 s at 1 kHz (RK4 step = control
# period = 1 ms) and float64. The uncertain case is our `paper` scenario: ±20 % on mass,
# inertias, CoM offset and friction, a bounded torque disturbance (|D| ≤ 0.04 N m) and
# measurement noise (2 mm, 0.01 rad, 0.01 m/s); its magnitudes are ours, chosen without
# looking at any controller (`wmrjax/uncertainty/scenarios.py` says why each value).
#
# Everything is computed by one library call, `wmrjax.analysis.reproduction.reproduce`
# (the nominal runs, the `paper` ensemble, the representative runs and the claims), and
# drawn by `wmrjax.plots.paper`: what `python -m tuning.reproduce --out DIR` writes as files.
#
# *Stored without outputs*; `python notebooks/strip_outputs.py` strips them again after a
# run. `WMRJAX_QUICK=1` (the test suite) runs a small ensemble; outputs go to a temporary
# directory.

# %%
# Every size of this notebook is set here. WMRJAX_QUICK=1: small sizes (the test suite).
import os
import tempfile
from pathlib import Path

QUICK = os.environ.get("WMRJAX_QUICK", "0") == "1"
OUT = Path(os.environ.get("WMRJAX_NB_OUT") or tempfile.mkdtemp(prefix="wmrjax-nb02-"))
T_FINAL, DT, SETTLE = 40.0, 1e-3, 5.0   # the paper's horizon, RK4 step = control period, s
N_MC = 8 if QUICK else 200              # runs of the 'paper' scenario per controller
CHUNK = 8 if QUICK else 50              # runs per compiled call, split over the devices
SEED = 0                                # keys = split(PRNGKey(SEED), N_MC), as the CLIs
OFFSET = 0.1                            # initial X offset of the extra nominal runs, m
print(f"QUICK={QUICK}: {N_MC} runs per controller; outputs in {OUT}")

# %%
# What the command-line programs do first, before JAX starts its backend: one CPU device
# per core and XLA-CPU's code generation flags (wmrjax.cli.program_start). Without it the
# notebook gives the same results to rounding, more slowly (docs/performance.md).
from wmrjax.cli.parsing import program_start

program_start()

import io
import json
import time

import jax
import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np
from IPython.display import Image, Markdown, display

# Float64: on the nominal plant the errors are below a micrometre, under float32's
# resolution at the circle's 2.5 m scale.
jax.config.update("jax_enable_x64", True)

import wmrjax as W
from wmrjax.analysis import metrics
from wmrjax.analysis.claims import claims_markdown
from wmrjax.analysis.reproduction import reproduce
from wmrjax.io.atomic import atomic_write_json, atomic_write_text
from wmrjax.plots import paper as paper_plots

plt.rcParams.update({"figure.dpi": 80, "axes.grid": True, "grid.alpha": 0.3})
P = W.RobotParams()
REF = W.paper_reference(P)
LABEL = {"fl": "FL", "smc": "SMC (sign)", "fsmc": "FSMC"}
STYLE = {"fl": dict(color="tab:blue"), "smc": dict(color="tab:orange", ls=":"),
         "fsmc": dict(color="tab:green")}


def show(fig):
    """Show a matplotlib Figure of wmrjax.plots (made without pyplot, so not shown by
    plt.show()) as a PNG at the notebook's figure dpi."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=plt.rcParams["figure.dpi"], bbox_inches="tight")
    display(Image(buf.getvalue()))


def show_table(rows, columns, fmt="{:.3g}"):
    """A markdown table: rows = {label: {column: value}}."""
    lines = ["| | " + " | ".join(columns) + " |", "|---|" + "---|" * len(columns)]
    for label, row in rows.items():
        lines.append(f"| {label} | " + " | ".join(fmt.format(row[c]) for c in columns) + " |")
    display(Markdown("\n".join(lines)))

# %% [markdown]
# ## The reproduction, in one call
#
# `reproduce` runs, for FL, SMC (sign law) and FSMC (exact engine) with their default
# gains: one deterministic run on the nominal plant, an ensemble of `N_MC` runs of the
# `paper` scenario (`wmrjax.montecarlo.evaluate`: run `i` of every controller meets the
# same drawn robot, disturbance and noise, key `i` of `split(PRNGKey(SEED), N_MC)`, the
# keys the CLIs use), the representative run of each ensemble (its median run by whole-run
# RMS position error, re-simulated with its trajectory) and the claims. Its result holds
# every number used below.

# %%
t0 = time.perf_counter()
# bounded=None, sensed=None: the program's other tables (bounded torques, realistic
# sensing; docs/claims.md) are not the paper's, and are left out here
rep = reproduce(N_MC, seed=SEED, chunk=CHUNK, horizon=T_FINAL, dt=DT, settle_time=SETTLE,
                bounded=None, sensed=None)
print(f"reproduce: {time.perf_counter() - t0:.0f} s (with compilation)")
CONTROLLERS = rep.controllers   # name -> (controller, default gains); the paper's choices
for name, (_, g) in CONTROLLERS.items():
    print(f"{name}: {g}")

# %% [markdown]
# ## 1. Without uncertainty (Figs. 5–9)
#
# One deterministic run per controller on the nominal plant, starting at rest on
# `q_d(0)` with the reference heading. The table has the whole-run RMS position error,
# the RMS heading error against both references (notebook 01, §4), the right-wheel torque
# and the chattering index (total variation of the torque per second).

# %%
nominal_traj = rep.nominal_trajectories
nominal_metrics = rep.nominal
cols = {"rms_pos": "RMS |e| (m)", "rms_heading_paper": "RMS heading err vs ψ_d (rad)",
        "rms_heading_model": "… vs model heading (rad)", "rms_torque_R": "RMS T_R (N m)",
        "peak_torque_R": "peak |T_R| (N m)", "chattering_index": "chattering (N m/s)"}
show_table({LABEL[n]: {v: float(m[k][0]) for k, v in cols.items()}
            for n, m in nominal_metrics.items()}, list(cols.values()))

# %%
t = nominal_traj["fl"].t
nominal_figs = paper_plots.nominal_figures(nominal_traj)   # Figs. 5-9, as the CLI writes them
show(nominal_figs["fig05_paths"])

fig, axes = plt.subplots(3, 2, figsize=(12, 7), sharex=True)
for i, (n, tr) in enumerate(nominal_traj.items()):
    e = tr.reference.q - tr.state[:, :2]
    for j in range(2):
        axes[i, j].plot(t, 1e6 * e[:, j], lw=0.8, color=STYLE[n]["color"])
        axes[i, j].set(ylabel=f"{LABEL[n]}: µm")
axes[0, 0].set_title("Fig. 6: X_d − X")
axes[0, 1].set_title("Fig. 7: Y_d − Y")
axes[2, 0].set_xlabel("t (s)")
axes[2, 1].set_xlabel("t (s)")
plt.tight_layout()
plt.show()

# %% [markdown]
# All three follow the circle to well under a millimetre (claim C1), so the paths lie on
# top of each other. The errors differ by orders of magnitude, and not in the paper's
# order. FL's PD law leaves the small error that the zero-order hold causes (the torque
# is held for 1 ms while the reference keeps accelerating), a fraction of a micrometre.
# FSMC removes most of that error with its integral term and fuzzy feedback. SMC's sign law switches the
# reaching term `±ρ` every sample; its error is a ripple well below a micrometre with
# bursts of tens of micrometres at the start and where its switching pattern changes
# (near t = 12.7 s, also visible in the torque below). The paper has FL tracking best
# (C2); here FL beats SMC but not FSMC.

# %%
fig, axes = plt.subplots(1, 2, figsize=(13, 3.8), gridspec_kw=dict(width_ratios=[2, 1]))
for n in ("smc", "fl", "fsmc"):
    tr = nominal_traj[n]
    axes[0].plot(t, tr.torque[:, 0], lw=0.6 if n == "smc" else 1.5, label=LABEL[n],
                 **{k: v for k, v in STYLE[n].items() if k != "ls"})
    window = (t >= 20.0) & (t < 20.03)
    axes[1].step(t[window], tr.torque[window, 0], where="post", label=LABEL[n],
                 **STYLE[n])
axes[0].set(xlabel="t (s)", ylabel="T_R (N m)", title="Fig. 8: right-wheel torque")
axes[1].set(xlabel="t (s)", title="30 ms of it, at t = 20 s")
axes[0].legend()
plt.tight_layout()
plt.show()

show(nominal_figs["fig09_orientation_error"])
print(f"2 atan(a / 50 R) = {2 * np.arctan(P.a / (50 * P.R)):.5f} rad")

# %% [markdown]
# **Torque (Fig. 8, claim C3).** FL and FSMC apply the same torque to several digits: at
# this distance from the sliding surface the fuzzy term is essentially zero, so FSMC is
# FL's computed torque with a PID surface. SMC adds a square wave to it, of amplitude
# about `|M̂| ρ / K_d`, switching every sample (the right panel): a larger RMS and peak
# torque than FL's, the opposite of the paper's Fig. 8. The paper's much larger FL torques
# need something it does not state: other gains, torque limits or an initial error. An
# initial error alone does not do it (next cell: starting 10 cm off the reference, FL's
# peak torque is still not the largest).
#
# **Orientation (Fig. 9).** Against the paper's ψ_d every controller settles at
# `+2 atan(a/50R) = 0.080` rad (the dashed line): that is the unreachable heading of
# notebook 01, §4, not a controller's error. The paper's Fig. 9 shows errors going to
# zero, which no robot with its CoM ahead of the axle can do on this reference. Against
# the model's heading the errors are tiny and in the same order as the position errors.

# %%
x0 = jnp.concatenate([REF.position(0.0) + jnp.array([OFFSET, 0.0]), jnp.zeros(3)])
rows = {}
for n, (c, g) in CONTROLLERS.items():
    s = metrics.summarise(W.rollout(c, g, P, REF, t_final=T_FINAL, dt=DT, state0=x0), SETTLE)
    rows[LABEL[n]] = {"peak |T_R| (N m)": float(s["peak_torque_R"]),
                      "RMS T_R (N m)": float(s["rms_torque_R"]),
                      "max |e| after 5 s (m)": float(s["max_pos_settled"])}
print(f"nominal plant, starting {OFFSET} m off the reference in X, at rest, theta = 0:")
show_table(rows, list(next(iter(rows.values()))))

# %% [markdown]
# ## 2. With uncertainty, disturbance and noise (Figs. 10–14)
#
# The ensemble of the `paper` scenario: run `i` of every controller met the same drawn
# robot, disturbance and noise. Each run was simulated inside one compiled call per chunk
# of runs and reduced to its metrics there (`wmrjax.montecarlo.evaluate`). The figures
# show one representative run per controller: its median run by whole-run RMS position
# error among its non-diverged runs (the lower median for an even count).

# %%
print(rep.paper_scenario.description)
paper_metrics = {n: r.metrics for n, r in rep.paper.items()}
rep_index, rep_traj = rep.representative, rep.representative_trajectories
for n in CONTROLLERS:
    m = paper_metrics[n]
    print(f"{LABEL[n]:10s} {m['diverged'].sum()} of {N_MC} diverged; median run #{rep_index[n]}: "
          f"RMS |e| {m['rms_pos'][rep_index[n]] * 1e3:.3f} mm")

stat_cols = {"rms_pos_settled": ("RMS |e|, t ≥ 5 s (mm)", 1e3),
             "max_pos_settled": ("max |e|, t ≥ 5 s (mm)", 1e3),
             "rms_heading_model": ("RMS heading err, model (mrad)", 1e3),
             "rms_torque_R": ("RMS T_R (N m)", 1.0),
             "chattering_index": ("chattering (N m/s)", 1.0)}
rows = {}
for n, m in paper_metrics.items():
    ok = ~m["diverged"]
    for stat, fn in (("median", np.median), ("p95", lambda v: np.percentile(v, 95)),
                     ("worst", np.max)):
        rows[f"{LABEL[n]} {stat}"] = {lab: scale * fn(m[k][ok]) for k, (lab, scale) in
                                      stat_cols.items()}
show_table(rows, [lab for lab, _ in stat_cols.values()])

# %%
paper_figs = paper_plots.paper_figures(rep_traj, rep_index)   # Figs. 10-14, as the CLI's
for fig in paper_figs.values():
    show(fig)

# %%
hist_fig = paper_plots.error_histogram(rep.paper)
show(hist_fig)

fig, axes = plt.subplots(1, 4, figsize=(15, 3.5))
for ax, (k, (lab, scale)) in zip(axes, [(k, v) for k, v in stat_cols.items()
                                        if k != "max_pos_settled"]):
    data = [scale * paper_metrics[n][k][~paper_metrics[n]["diverged"]] for n in CONTROLLERS]
    ax.boxplot(data, whis=(0, 100))
    ax.set_xticks(range(1, 4), [LABEL[n] for n in CONTROLLERS])
    ax.set_title(lab, fontsize=9)
fig.suptitle(f"'paper' scenario, {N_MC} runs per controller (whiskers: min and max)")
plt.tight_layout()
plt.show()

# %% [markdown]
# **What the uncertain case shows.** FL's error now grows to the order of a millimetre,
# several times that of SMC and FSMC (claim C4): FL has no integral action, so the
# slowly varying parts of the model error (chiefly the wheel friction, whose mismatch
# grows with the speed; notebook 04 predicts every FL run's error from them) and of the
# disturbance leave an error that the PID surface of SMC and FSMC integrates away. SMC and FSMC stay at a fraction of a millimetre in
# every run (C5). The heading errors (a few mrad for all three) are not the controllers'
# doing: a robot whose CoM offset `a` differs from the nominal one settles at a different
# heading on the same path (`δ*` depends on `a`, notebook 01), and the model heading is
# computed with the nominal `a`; notebook 04 finds the drawn `a` behind them.
#
# One claim is clearly not reproduced: the sliding-mode controllers do **not** request
# smaller torques than FL (C7). Their reaching term switches at the sample rate, SMC's as
# a square wave and FSMC's because its inputs `s` and the differenced `ṡ` carry the
# measurement noise, while FL only passes the noise through `k_p` and `k_d`. And "FSMC
# is more reliable than SMC" (C6) is a near tie: FSMC chatters about 40 % less, but its
# spread and worst-case error are within a few per cent of SMC's (near the surface its
# fuzzy term pushes less hard than the sign law's full `ρ`), so those two parts of the
# criterion can go either way with the sample of runs.
#
# ## 3. The claims, checked
#
# `wmrjax.analysis.claims.evaluate_claims` applied the fixed criteria to the per-run
# metrics above (the nominal runs and the `paper` ensemble); its notes say why a claim fails.

# %%
claims = rep.claims
display(Markdown(claims_markdown(
    claims, f"# Claims of section V ({N_MC} runs of 'paper' per controller, seed {SEED})")))
verdicts = rep.verdicts()
print("verdicts:", ", ".join(f"{k} {'holds' if v else 'does not hold'}"
                             for k, v in verdicts.items()))

# %% [markdown]
# **Agreement and disagreement with the paper, and why.**
#
# * *Agree*: all three controllers track the circle (C1); under uncertainty FL's error
#   grows much more than the sliding-mode controllers' (C4), which stay robust (C5). The
#   reason is the one the paper gives, uncertainty the FL design does not reject, but
#   the mechanism is specific: FL lacks the integral action of the PID surface.
# * *Disagree*: on the nominal plant FL is not the most accurate (C2): FSMC's PID
#   surface beats it, and both are sub-micrometre, far below anything a plot shows. FL does
#   not use larger torques (C3, C7): with the paper's own switching law the SMC torque
#   is a square wave, and mapping the reaching term through the model (the correct
#   eq. 25, notebook 01) makes its amplitude `|M̂| ρ / K_d`. The paper's torque figures
#   need gains or conditions it does not state.
# * *A near tie*: FSMC against SMC (C6). The chattering part holds by a wide margin; the
#   spread and worst-case parts are decided by a few per cent, so the verdict depends on
#   the ensemble: with the 200 runs of full mode it holds (as with `tuning.reproduce
#   --n 200`), with the 8 runs of quick mode it does not. What is robust is "as accurate
#   as SMC, with much less chattering".
# * *Not comparable*: the paper's orientation errors (Figs. 9, 13) go to zero against its
#   ψ_d, which the model it states cannot do. Against the heading the model can reach,
#   they are tiny on the nominal plant and a few mrad under uncertainty, where they come
#   from the error in the CoM offset `a`, not from the controllers.
#
# The other verdicts (C1–C5, C7) come out the same in quick and full mode; tuned gains
# (notebook 03) change the torque and chattering numbers, not the structural reasons.
#
# ## 4. The same as files
#
# `python -m tuning.reproduce --out DIR --n N` makes the same `reproduce` call and writes
# what it returns: the figures above (`fig05_paths.png` … `fig14_torque_right.png`,
# `error_hist.png`), `summary.json`, `runs.csv` and the claims (`claims.json`,
# `claims.md`); with the same keys its verdicts are the ones above for the same `--n`.
# The records come from the result's own methods, so here they are written from `rep`.

# %%
files = OUT / "reproduce"
files.mkdir(parents=True, exist_ok=True)
atomic_write_json(files / "summary.json", rep.summary())
atomic_write_json(files / "claims.json", rep.claims_record())
atomic_write_text(files / "claims.md", rep.claims_markdown())
atomic_write_text(files / "runs.csv", rep.runs_csv())
for stem, fig in {**nominal_figs, **paper_figs, "error_hist": hist_fig}.items():
    fig.savefig(files / f"{stem}.png", dpi=100)
print("wrote", ", ".join(sorted(p.name for p in files.iterdir())), "to", files)
print("claims.json verdicts equal the ones above:",
      json.loads((files / "claims.json").read_text())["verdicts"] == verdicts)

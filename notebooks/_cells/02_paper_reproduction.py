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
# was seen (`tuning/claims.py`), checked on our runs.
#
# Everything uses the controllers' documented **default gains** (nothing tuned; notebook 03
# tunes), the errata-corrected equations of notebook 01, 40 s at 1 kHz (RK4 step = control
# period = 1 ms) and float64. The uncertain case is our `paper` scenario: ±20 % on mass,
# inertias, CoM offset and friction, a bounded torque disturbance (|D| ≤ 0.04 N m) and
# measurement noise (2 mm, 0.01 rad, 0.01 m/s); its magnitudes are ours, chosen without
# looking at any controller (`wmrjax/scenarios.py` says why each value).
#
# *Stored without outputs*; `python notebooks/strip_outputs.py` strips them again after a
# run. `WMRJAX_QUICK=1` (the test suite) runs a small ensemble; outputs go to a temporary
# directory. The same reproduction, as files, is `python -m tuning.reproduce --out DIR`.

# %%
# Every size of this notebook is set here. WMRJAX_QUICK=1: small sizes (the test suite).
import os
import tempfile
from pathlib import Path

QUICK = os.environ.get("WMRJAX_QUICK", "0") == "1"
OUT = Path(os.environ.get("WMRJAX_NB_OUT") or tempfile.mkdtemp(prefix="wmrjax-nb02-"))
T_FINAL, DT, SETTLE = 40.0, 1e-3, 5.0   # the paper's horizon, RK4 step = control period, s
N_MC = 8 if QUICK else 200              # runs of the 'paper' scenario per controller
CHUNK = 8 if QUICK else 25              # runs per compiled call (N_MC must be a multiple)
SEED = 0                                # keys = split(PRNGKey(SEED), N_MC), as the CLIs
OFFSET = 0.1                            # initial X offset of the extra nominal runs, m
RUN_CLI = not QUICK                     # also run `python -m tuning.reproduce` (minutes)
assert N_MC % CHUNK == 0
print(f"QUICK={QUICK}: {N_MC} runs per controller; outputs in {OUT}")

# %%
# What the command-line programs do first, before JAX starts its backend: one CPU device
# per core and XLA-CPU's code generation flags (wmrjax.cli.program_start). Without it the
# notebook gives the same results to rounding, more slowly (docs/performance.md).
from wmrjax.cli.parsing import program_start

program_start()

import subprocess
import sys

import jax
import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np
from IPython.display import Markdown, display

# Float64: on the nominal plant the errors are below a micrometre, under float32's
# resolution at the circle's 2.5 m scale.
jax.config.update("jax_enable_x64", True)

import wmrjax as W
from wmrjax.analysis.claims import claims_markdown, evaluate_claims
from wmrjax.analysis import metrics
from wmrjax.controllers import (
    FeedbackLinearization,
    FLGains,
    FSMCGains,
    FuzzySlidingModeController,
    SlidingModeController,
    SMCGains,
)
from wmrjax.montecarlo.ensemble import ensemble_rollout
from wmrjax.uncertainty.scenarios import get_scenario

plt.rcParams.update({"figure.dpi": 80, "axes.grid": True, "grid.alpha": 0.3})
P = W.RobotParams()
REF = W.paper_reference(P)
CONTROLLERS = {   # name -> (controller, default gains); the paper's choices
    "fl": (FeedbackLinearization(), FLGains()),
    "smc": (SlidingModeController(switch="sign"), SMCGains()),
    "fsmc": (FuzzySlidingModeController(engine="exact"), FSMCGains()),
}
LABEL = {"fl": "FL", "smc": "SMC (sign)", "fsmc": "FSMC"}
STYLE = {"fl": dict(color="tab:blue"), "smc": dict(color="tab:orange", ls=":"),
         "fsmc": dict(color="tab:green")}
for name, (_, g) in CONTROLLERS.items():
    print(f"{name}: {g}")


def wrap(a):
    return np.pi - np.mod(np.pi - a, 2 * np.pi)


def host(tree):
    return jax.tree_util.tree_map(np.asarray, tree)


def show_table(rows, columns, fmt="{:.3g}"):
    """A markdown table: rows = {label: {column: value}}."""
    lines = ["| | " + " | ".join(columns) + " |", "|---|" + "---|" * len(columns)]
    for label, row in rows.items():
        lines.append(f"| {label} | " + " | ".join(fmt.format(row[c]) for c in columns) + " |")
    display(Markdown("\n".join(lines)))

# %% [markdown]
# ## 1. Without uncertainty (Figs. 5–9)
#
# One deterministic run per controller on the nominal plant, starting at rest on
# `q_d(0)` with the reference heading. The table has the whole-run RMS position error,
# the RMS heading error against both references (notebook 01, §4), the right-wheel torque
# and the chattering index (total variation of the torque per second).

# %%
nominal_traj = {n: host(W.rollout(c, g, P, REF, t_final=T_FINAL, dt=DT))
                for n, (c, g) in CONTROLLERS.items()}
nominal_metrics = {n: {k: np.asarray(v)[None] for k, v in metrics.summarise(tr, SETTLE).items()}
                   for n, tr in nominal_traj.items()}
cols = {"rms_pos": "RMS |e| (m)", "rms_heading_paper": "RMS heading err vs ψ_d (rad)",
        "rms_heading_model": "… vs model heading (rad)", "rms_torque_R": "RMS T_R (N m)",
        "peak_torque_R": "peak |T_R| (N m)", "chattering_index": "chattering (N m/s)"}
show_table({LABEL[n]: {v: float(m[k][0]) for k, v in cols.items()}
            for n, m in nominal_metrics.items()}, list(cols.values()))

# %%
t = nominal_traj["fl"].t
fig, ax = plt.subplots(figsize=(5.5, 5))
ax.plot(*nominal_traj["fl"].reference.q.T, "k--", lw=3, alpha=0.4, label="reference (eq. 34)")
for n, tr in nominal_traj.items():
    ax.plot(*tr.state[:, :2].T, label=LABEL[n], **STYLE[n])
ax.set(xlabel="X (m)", ylabel="Y (m)", aspect="equal", title="Fig. 5: the tracked paths")
ax.legend()
plt.show()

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

fig, axes = plt.subplots(1, 2, figsize=(13, 3.8))
for n, tr in nominal_traj.items():
    axes[0].plot(t, wrap(tr.reference.heading - tr.state[:, 2]), label=LABEL[n], **STYLE[n])
    axes[1].semilogy(t, np.abs(wrap(tr.heading_model - tr.state[:, 2])) + 1e-14, lw=0.8,
                     label=LABEL[n], color=STYLE[n]["color"])
axes[0].axhline(2 * np.arctan(P.a / (50 * P.R)), color="k", lw=0.8)
axes[0].set(xlabel="t (s)", ylabel="rad", title="Fig. 9: ψ_d − θ (the paper's heading)")
axes[1].set(xlabel="t (s)", ylabel="rad", title="|θ_model − θ| (the model's heading)")
axes[0].legend()
plt.tight_layout()
plt.show()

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
# `+2 atan(a/50R) = 0.080` rad (the black line): that is the unreachable heading of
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
# An ensemble of the `paper` scenario: run `i` of every controller meets the same drawn
# robot, disturbance and noise (key `i` of `split(PRNGKey(SEED), N_MC)`, the keys the
# CLIs use). Each run is simulated inside one compiled call per chunk of runs;
# `summarise` reduces it to its metrics. As in `tuning.reproduce`, the figures show one
# representative run per controller: its median run by whole-run RMS position error.

# %%
PAPER = get_scenario("paper")
print(PAPER.description)
keys = jax.random.split(jax.random.PRNGKey(SEED), N_MC)


def run_ensemble(name):
    """Per-run metrics (numpy, (N_MC,) each) and the median run's trajectory."""
    ctrl, gains = CONTROLLERS[name]

    @jax.jit
    def sim(g, k):       # one compiled call: CHUNK closed loops and their metrics
        tr = ensemble_rollout(ctrl, g, PAPER, k, P, REF, t_final=T_FINAL, dt=DT)
        return tr, metrics.summarise(tr, SETTLE)

    parts, last = [], None
    for i in range(0, N_MC, CHUNK):
        last, m = sim(gains, keys[i:i + CHUNK])
        parts.append(host(m))
    m = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    ok = np.flatnonzero(~m["diverged"])
    order = ok[np.argsort(m["rms_pos"][ok], kind="stable")]
    idx = int(order[(order.size - 1) // 2])          # the lower median, as tuning.reproduce
    chunk0 = (idx // CHUNK) * CHUNK
    tr = last if chunk0 == N_MC - CHUNK else sim(gains, keys[chunk0:chunk0 + CHUNK])[0]
    return m, idx, host(jax.tree_util.tree_map(lambda x: x[idx - chunk0], tr))


paper_metrics, rep_index, rep_traj = {}, {}, {}
for n in CONTROLLERS:
    paper_metrics[n], rep_index[n], rep_traj[n] = run_ensemble(n)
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
def two_panels(title, ylabel, series, scale=1.0, log=False):
    fig, axes = plt.subplots(1, 2, figsize=(13, 3.6), sharey=True)
    for ax, names, sub in ((axes[0], ("fl",), "(a) FL"),
                           (axes[1], ("smc", "fsmc"), "(b) SMC dotted, FSMC solid")):
        for n in names:
            tr = rep_traj[n]
            y = scale * series(tr)
            (ax.semilogy if log else ax.plot)(tr.t, np.abs(y) if log else y, lw=0.8,
                                              label=LABEL[n], **STYLE[n])
        ax.set(xlabel="t (s)", title=f"{title} {sub}")
        ax.legend(loc="upper left")
    axes[0].set_ylabel(ylabel)
    plt.tight_layout()
    plt.show()


fig, axes = plt.subplots(1, 2, figsize=(10, 4.8))
for ax, names, sub in ((axes[0], ("fl",), "(a) FL"), (axes[1], ("smc", "fsmc"), "(b) SMC, FSMC")):
    ax.plot(*rep_traj["fl"].reference.q.T, "k--", lw=3, alpha=0.4, label="reference")
    for n in names:
        ax.plot(*rep_traj[n].state[:, :2].T, label=LABEL[n], **STYLE[n])
    ax.set(xlabel="X (m)", ylabel="Y (m)", aspect="equal", title=f"Fig. 10: paths {sub}")
    ax.legend()
plt.tight_layout()
plt.show()
two_panels("Fig. 11: X_d − X", "mm", lambda tr: tr.reference.q[:, 0] - tr.state[:, 0], 1e3)
two_panels("Fig. 12: Y_d − Y", "mm", lambda tr: tr.reference.q[:, 1] - tr.state[:, 1], 1e3)
two_panels("Fig. 13: ψ_d − θ", "rad", lambda tr: wrap(tr.reference.heading - tr.state[:, 2]))
two_panels("Fig. 13': θ_model − θ", "rad", lambda tr: wrap(tr.heading_model - tr.state[:, 2]))
two_panels("Fig. 14: T_R", "N m", lambda tr: tr.torque[:, 0])

# %%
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
# `wmrjax.analysis.claims.evaluate_claims` applies the fixed criteria to the per-run metrics
# above (the nominal runs and the `paper` ensemble); its notes say why a claim fails.

# %%
claims = evaluate_claims(nominal_metrics, paper_metrics)
display(Markdown(claims_markdown(
    claims, f"# Claims of section V ({N_MC} runs of 'paper' per controller, seed {SEED})")))
verdicts = {c["id"]: c["holds"] for c in claims}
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
# ## 4. The same as files: `python -m tuning.reproduce`
#
# The command-line tool does all of the above and writes the figures (`fig05_paths.png`
# … `fig14_torque_right.png`), `summary.json`, `runs.csv` and the claims table
# (`claims.md`). It uses the same keys, so its verdicts match the ones above for the same
# `--n`. It takes about a minute at `--n 200` (float64), so it runs here only in full
# mode.

# %%
cmd = [sys.executable, "-m", "tuning.reproduce", "--out", str(OUT / "reproduce"), "--n",
       str(N_MC), "--seed", str(SEED), "--no-ablations", "--overwrite"]
print(" ".join(cmd[1:]))
if RUN_CLI:
    env = dict(os.environ, WMRJAX_NO_PROGRESS="1")
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, check=True)
    print(proc.stdout[-1500:])
    import json

    cli = json.loads((OUT / "reproduce" / "claims.json").read_text())["verdicts"]
    print("CLI verdicts equal this notebook's:", cli == verdicts)
else:
    print("skipped in quick mode (WMRJAX_QUICK=1)")

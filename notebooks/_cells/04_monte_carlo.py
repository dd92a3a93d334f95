# Cell sources of notebooks/04_monte_carlo.ipynb (percent format; run notebooks/_build.py).

# %% [markdown]
# # 04 · Monte-Carlo robustness, and what makes the worst runs bad
#
# Notebook 02 reproduced the paper with one representative run per controller. Here the
# `paper` scenario (±20 % model errors, bounded torque disturbance, measurement noise) is
# drawn many times, and the question is the spread: how bad are the worst runs, and
# which drawn departure from the nominal robot made them bad?
#
# 1. ensembles of FL, SMC and FSMC with their default gains (`wmrjax.montecarlo.evaluate`,
#    common random numbers: run `i` of every controller meets the same robot, disturbance
#    and noise);
# 2. the distributions of error, heading error, torque and chattering;
# 3. the causes: rank correlations of each run's metrics with its drawn parameters and
#    disturbance, and a prediction of every FL run's error from the model errors that
#    drive it;
# 4. tuned gains against the defaults, run by run, with the same `evaluate` (what
#    `python -m tuning.montecarlo --gains` runs).
#
# *Stored without outputs*; `python notebooks/strip_outputs.py` strips them again.
# `WMRJAX_QUICK=1` (the test suite) runs a small ensemble; outputs go to a temporary
# directory. Set `WMRJAX_GAINS` to a `gains.json` of `python -m tuning.optimise` to
# evaluate those gains in §4 instead of the quick search done there.

# %%
# Every size of this notebook is set here. WMRJAX_QUICK=1: small sizes (the test suite).
import os
import tempfile
from pathlib import Path

QUICK = os.environ.get("WMRJAX_QUICK", "0") == "1"
OUT = Path(os.environ.get("WMRJAX_NB_OUT") or tempfile.mkdtemp(prefix="wmrjax-nb04-"))
N_RUNS = 32 if QUICK else 1000      # realisations of the 'paper' scenario per controller
CHUNK = 32 if QUICK else 125        # runs per compiled call, split over the devices
N_PATHS = 8 if QUICK else 16        # runs kept with their trajectories (envelopes, spectra)
T_FINAL = 20.0 if QUICK else 40.0   # horizon, s (the paper's: 40)
DT, SETTLE = 1e-3, 5.0              # RK4 step = control period; start of the settled window, s
SEED = 0                            # keys = split(PRNGKey(SEED), N_RUNS), as the CLI's
N_CANDIDATES = 6 if QUICK else 24   # gains tried by the quick search of section 4
N_WORST = 5                         # worst runs listed
GAINS_FILE = os.environ.get("WMRJAX_GAINS")   # optional tuned gains (section 4)
print(f"QUICK={QUICK}: {N_RUNS} runs of {T_FINAL:g} s per controller; outputs in {OUT}")

# %%
# What the command-line programs do first, before JAX starts its backend: one CPU device
# per core and XLA-CPU's code generation flags (wmrjax.cli.program_start). Without it the
# notebook gives the same results to rounding, more slowly (docs/performance.md).
from wmrjax.cli.parsing import program_start

program_start()

import io
import time

import jax
import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np
from IPython.display import Image, Markdown, display

import wmrjax as W
from wmrjax import montecarlo as mc
from wmrjax.controllers import (
    FeedbackLinearization,
    FLGains,
    FSMCGains,
    FuzzySlidingModeController,
    SlidingModeController,
    SMCGains,
)
from wmrjax.io.gains import load_gains, save_gains
from wmrjax.plant import dynamics as D
from wmrjax.plots import montecarlo as mc_plots
from wmrjax.tune import cost as objective
from wmrjax.uncertainty.scenarios import get_scenario

plt.rcParams.update({"figure.dpi": 80, "axes.grid": True, "grid.alpha": 0.3})
P = W.RobotParams()
REF = W.paper_reference(P)
PAPER = get_scenario("paper")
N_CTRL = int(round(T_FINAL / DT))
CONTROLLERS = {
    "fl": (FeedbackLinearization(), FLGains()),
    "smc": (SlidingModeController(switch="sign"), SMCGains()),
    "fsmc": (FuzzySlidingModeController(engine="exact"), FSMCGains()),
}
LABEL = {"fl": "FL", "smc": "SMC (sign)", "fsmc": "FSMC"}
COLOR = {"fl": "tab:blue", "smc": "tab:orange", "fsmc": "tab:green"}
keys = jax.random.split(jax.random.PRNGKey(SEED), N_RUNS)


def show(fig):
    """Show a matplotlib Figure of wmrjax.plots (made without pyplot, so not shown by
    plt.show()) as a PNG at the notebook's figure dpi."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=plt.rcParams["figure.dpi"], bbox_inches="tight")
    display(Image(buf.getvalue()))


def table(rows, fmt="{:.3g}"):
    cols = list(next(iter(rows.values())))
    lines = ["| | " + " | ".join(cols) + " |", "|---|" + "---|" * len(cols)]
    for label, row in rows.items():
        lines.append(f"| {label} | " + " | ".join(
            v if isinstance(v, str) else fmt.format(v) for v in row.values()) + " |")
    display(Markdown("\n".join(lines)))

# %% [markdown]
# ## 1. Ensembles of the default gains
#
# `wmrjax.montecarlo.evaluate` runs one compiled function per controller that maps a
# chunk of keys to the per-run metrics of `wmrjax.analysis.metrics.summarise` (the
# trajectories never leave it), split over the devices. The gains are an argument of the
# compiled code, so §4 evaluates other gains without compiling again. `keep` re-simulates
# the first runs with their full trajectories, for the figures of `wmrjax.plots.montecarlo`.

# %%
ENSEMBLES, results = {}, {}
for n, (c, g) in CONTROLLERS.items():
    t0 = time.perf_counter()
    ENSEMBLES[n] = mc.evaluate(c, g, PAPER, n=N_RUNS, seed=SEED, robot=P, reference=REF,
                               horizon=T_FINAL, dt=DT, settle_time=SETTLE, chunk=CHUNK,
                               keep=N_PATHS)
    results[n] = ENSEMBLES[n].metrics          # {metric: (N_RUNS,) array}, run i = key i
    s = ENSEMBLES[n].summary()
    print(f"{LABEL[n]:10s} {N_RUNS} runs in {time.perf_counter() - t0:.1f} s (with compilation), "
          f"{s['n_diverged']} diverged")

# %%
title = f"'paper' scenario, {N_RUNS} runs of {T_FINAL:g} s"
show(mc_plots.envelopes(ENSEMBLES, title + f" ({N_PATHS} paths each)"))
show(mc_plots.torque_spectra(ENSEMBLES, title))

# %% [markdown]
# ## 2. Distributions

# %%
# log axes: label the minor ticks at 2 and 5 (times a power of ten) only
LABEL_2_5 = plt.FuncFormatter(
    lambda x, _: f"{x:g}" if round(x / 10 ** np.floor(np.log10(x))) in (2, 5) else "")
show = {"rms_pos_settled": ("RMS |e|, t ≥ 5 s", "mm", 1e3),
        "max_pos_settled": ("max |e|, t ≥ 5 s", "mm", 1e3),
        "rms_heading_model": ("RMS heading error (model)", "mrad", 1e3),
        "peak_torque_R": ("peak |T_R|", "N m", 1.0),
        "chattering_index": ("chattering index", "N m/s", 1.0)}
fig, axes = plt.subplots(1, len(show), figsize=(17, 3.6))
for ax, (k, (title, unit, scale)) in zip(axes, show.items()):
    allv = np.concatenate([scale * results[n][k] for n in CONTROLLERS])
    bins = np.geomspace(allv.min() * 0.9, allv.max() * 1.1, 40)
    for n in CONTROLLERS:
        v = scale * results[n][k][~results[n]["diverged"]]
        ax.hist(v, bins=bins, histtype="step", lw=1.5, color=COLOR[n], label=LABEL[n])
    ax.set(xscale="log", xlabel=unit, title=title)
    ax.xaxis.set_minor_formatter(LABEL_2_5)
axes[0].set_ylabel("runs")
axes[0].legend()
plt.tight_layout()
plt.show()

rows = {}
for n in CONTROLLERS:
    r, ok = results[n], ~results[n]["diverged"]
    for k, (title, unit, scale) in show.items():
        v = scale * r[k][ok]
        rows[f"{LABEL[n]}: {title} ({unit})"] = {
            "median": np.median(v), "p95": np.percentile(v, 95), "worst": v.max(),
            "worst / median": v.max() / np.median(v)}
table(rows)

# %% [markdown]
# The sliding-mode controllers are not only more accurate than FL under uncertainty
# (notebook 02), they are also far more *predictable*: their worst run is close to their
# median run, while FL's error spreads over a factor of several. Their price is the
# torque: higher peaks and several times FL's chattering, in every run alike.
#
# ## 3. What makes a run bad
#
# Each key determines a realisation: the true plant (each parameter drawn as
# `nominal · (1 + U(−w, w))`), the torque disturbance `D` (a constant bias per wheel plus
# a band-limited random part) and the measurement noise. `Scenario.sample` regenerates it
# from the key, so the departures of every run can be set against its metrics. What
# matters for the error is the *size* of a departure (a mass 20 % too high or too low
# both hurt), so the table below gives Spearman rank correlations of each metric with the
# absolute relative error of each parameter and the absolute mean disturbance.

# %%
FEATURES = [*(f"|Δ{n}|/{n}" for n in P.field_names()), "|mean D_R + D_L| (N m)",
            "|mean D_R − D_L| (N m)", "RMS noise X,Y (m)"]


@jax.jit
def features(k):
    def one(key):
        r = PAPER.sample(key, P, N_CTRL, DT)
        rel = [jnp.abs(getattr(r.plant, n) / getattr(P, n) - 1.0) for n in P.field_names()]
        d = jnp.mean(r.disturbance, axis=0)
        noise = jnp.sqrt(jnp.mean(r.measurement_noise[:, :2] ** 2))
        return jnp.stack([*rel, jnp.abs(d[0] + d[1]), jnp.abs(d[0] - d[1]), noise])
    return jax.vmap(one)(k)


F = np.concatenate([np.asarray(features(keys[i:i + CHUNK])) for i in range(0, N_RUNS, CHUNK)])


def ranks(x):
    return np.argsort(np.argsort(x)).astype(float)


def spearman(a, b):
    return float(np.corrcoef(ranks(a), ranks(b))[0, 1])


targets = [(n, k) for n in CONTROLLERS for k in ("rms_pos_settled", "rms_heading_model",
                                                 "peak_torque_R")]
C = np.array([[spearman(results[n][k], F[:, j]) for j in range(F.shape[1])] for n, k in targets])
fig, ax = plt.subplots(figsize=(12, 4.5))
im = ax.imshow(C, cmap="RdBu_r", vmin=-1, vmax=1, aspect="auto")
ax.set_xticks(range(len(FEATURES)), FEATURES, rotation=30, ha="right")
ax.set_yticks(range(len(targets)), [f"{LABEL[n]}: {show[k][0]}" for n, k in targets])
for i in range(C.shape[0]):
    for j in range(C.shape[1]):
        ax.text(j, i, f"{C[i, j]:.2f}", ha="center", va="center", fontsize=7,
                color="w" if abs(C[i, j]) > 0.5 else "k")
plt.colorbar(im, ax=ax, label="Spearman rank correlation")
ax.grid(False)
ax.set_title(f"what goes with a bad run ({N_RUNS} runs)")
plt.tight_layout()
plt.show()
for i, (n, k) in enumerate(targets):
    j = int(np.argmax(np.abs(C[i])))
    print(f"{LABEL[n]:10s} {show[k][0]:26s} strongest: {FEATURES[j]:24s} rho = {C[i, j]:+.2f}")

# %%
i_cw, i_a = P.field_names().index("c_w"), P.field_names().index("a")
fig, ax = plt.subplots(figsize=(6, 4))
for n in CONTROLLERS:
    ax.scatter(100 * F[:, i_a], 1e3 * results[n]["rms_heading_model"], s=12,
               color=COLOR[n], label=LABEL[n], alpha=0.7)
ax.set(xlabel="|Δa| / a (%)", ylabel="RMS heading error (mrad)",
       title="heading error follows the drawn CoM offset")
ax.legend()
plt.show()

worst = np.argsort(results["fl"]["rms_pos_settled"])[::-1][:N_WORST]
rows = {}
for i in worst:
    rows[f"run {i}"] = {"FL RMS |e| (mm)": 1e3 * results["fl"]["rms_pos_settled"][i],
                        "SMC RMS |e| (mm)": 1e3 * results["smc"]["rms_pos_settled"][i],
                        **{FEATURES[j]: F[i, j] for j in (i_cw, 0, i_a, len(FEATURES) - 3)}}
print("FL's worst runs (and the same realisations under SMC):")
table(rows)

# %% [markdown]
# **Reading the table.** The heading error of all three controllers follows the drawn
# **CoM offset** `a` almost perfectly: on the same path, a robot with a different `a`
# settles at a different heading (`δ* = −2 atan(a/50R)`, notebook 01), while the "model
# heading" it is compared with is computed from the nominal `a`. That is a limit of what
# the heading reference can know, not of the controllers. FL's position error goes with
# the size of the **friction** error. SMC's and FSMC's position errors vary little from
# run to run (their worst/median ratios above) and none of their correlations is large:
# compare them with the chance level `1/√(N−1)` of a rank correlation over `N` runs,
# printed below. Their PID surface integrates any slowly varying torque error away; what
# remains is set by the measurement noise, which has the same statistics in every run.
# (A large ensemble shows FSMC keeping a weak dependence on the friction error, a rank
# correlation near 0.3 over 1000 runs: near the surface its fuzzy term pushes less hard
# than the sign law's full `ρ`.)
#
# **FL's error, run by run, from first principles.** FL cancels the nominal model and
# keeps no memory of past errors, and its error dynamics are linear:
# `ë + k_d ė + k_p e = M̂⁻¹ ΔT`, where
# `ΔT = (M − M̂) q̈ + (V − V̂) + (F − F̂) + D` is the torque the nominal model gets wrong
# (true plant minus model, plus the disturbance). Since the robot stays within a few
# millimetres of the reference, `ΔT` can be evaluated along the reference, for each run's
# drawn plant and disturbance, without simulating the robot at all; filtering it through
# the error dynamics predicts the run's error. Done part by part, it also says which
# model error does the damage.

# %%
KP, KD = float(FLGains().kp[0]), float(FLGains().kd[0])
t_grid = jnp.arange(N_CTRL) * DT
ref_s = REF.sample(t_grid)
theta_ref = W.reference.model_heading(REF, t_grid, P.a)   # the robot's heading on q_d
M_nom = D.mass_matrix(P, theta_ref)
det = M_nom[:, 0, 0] * M_nom[:, 1, 1] - M_nom[:, 0, 1] * M_nom[:, 1, 0]
M_nom_inv = jnp.stack([jnp.stack([M_nom[:, 1, 1], -M_nom[:, 0, 1]], -1),
                       jnp.stack([-M_nom[:, 1, 0], M_nom[:, 0, 0]], -1)], -2) / det[:, None, None]
PARTS = ("friction F − F̂", "inertia (M − M̂) q̈_d", "velocity terms V − V̂", "disturbance D")
settled = (t_grid >= SETTLE).astype(t_grid.dtype)


@jax.jit
def fl_error_model(k):
    """Predicted RMS error (t >= SETTLE) of FL per run: each part of dT alone, and all."""
    def one(key):
        r = PAPER.sample(key, P, N_CTRL, DT)
        th, qd, qdd = theta_ref, ref_s.qd, ref_s.qdd
        dT = jnp.stack([
            D.friction_torque(r.plant, th, qd) - D.friction_torque(P, th, qd),
            jnp.einsum("nij,nj->ni", D.mass_matrix(r.plant, th) - M_nom, qdd),
            D.velocity_terms(r.plant, th, qd) - D.velocity_terms(P, th, qd),
            r.disturbance])                                       # (4, N, 2), N m
        u = jnp.einsum("nij,pnj->npi", M_nom_inv, dT)              # (N, 4, 2), m/s^2

        def step(carry, u_k):          # e'' + k_d e' + k_p e = u, semi-implicit Euler
            e, ed = carry
            ed = ed + DT * (u_k - KD * ed - KP * e)
            e = e + DT * ed
            return (e, ed), e

        _, e = jax.lax.scan(step, (jnp.zeros((4, 2)), jnp.zeros((4, 2))), u)

        def rms(x):
            return jnp.sqrt(jnp.sum(settled * jnp.sum(x**2, -1)) / jnp.sum(settled))
        return jax.vmap(rms, in_axes=1)(e), rms(jnp.sum(e, 1))
    return jax.vmap(one)(k)


pred_parts, pred = (np.concatenate(x) for x in zip(*[
    jax.tree_util.tree_map(np.asarray, fl_error_model(keys[i:i + CHUNK]))
    for i in range(0, N_RUNS, CHUNK)]))
actual = results["fl"]["rms_pos_settled"]
print(f"chance level of a rank correlation over {N_RUNS} runs: {1 / np.sqrt(N_RUNS - 1):.2f}")
print(f"FL, predicted vs simulated RMS error over t >= {SETTLE:g} s: correlation "
      f"{np.corrcoef(pred, actual)[0, 1]:.3f}; medians {1e3 * np.median(pred):.3f} mm "
      f"predicted, {1e3 * np.median(actual):.3f} mm simulated")

fig, axes = plt.subplots(1, 3, figsize=(16, 4.2))
lim = 1e3 * max(pred.max(), actual.max()) * 1.05
axes[0].plot([0, lim], [0, lim], "k:", lw=1)
axes[0].scatter(1e3 * pred, 1e3 * actual, s=14)
axes[0].set(xlabel="predicted from ΔT (mm)", ylabel="simulated (mm)", xlim=(0, lim),
            ylim=(0, lim), aspect="equal", title="FL: RMS error per run, t ≥ 5 s")
axes[1].boxplot([1e3 * pred_parts[:, j] for j in range(len(PARTS))], whis=(0, 100))
axes[1].set_xticks(range(1, len(PARTS) + 1), [p.split(" ")[0] for p in PARTS])
axes[1].set(ylabel="mm", title="error each part of ΔT would cause alone")
sc = axes[2].scatter(100 * F[:, i_cw], 1e3 * actual, c=F[:, -3], cmap="viridis", s=16)
plt.colorbar(sc, ax=axes[2], label="|mean D_R + D_L| (N m)")
axes[2].set(xlabel="|Δc_w| / c_w (%)", ylabel="simulated RMS error (mm)",
            title="FL: friction error and disturbance bias")
plt.tight_layout()
plt.show()

# %% [markdown]
# The prediction matches the simulated error run by run (the points lie on the diagonal):
# FL's sensitivity is nothing mysterious, it is the model error passed through
# `1/(s² + k_d s + k_p)`. Of the parts, the friction error is the largest in most runs
# and grows with the speed (the reference accelerates to 0.72 m/s at 40 s); the errors in
# the velocity (centrifugal and Coriolis) terms grow with the speed squared and catch up
# late in a 40 s run; the disturbance bias adds a roughly constant share; the inertia
# errors matter least, because the reference's accelerations are small. The parts add as
# vectors and partly cancel, so the total is less than their sum, and only the friction
# error, the largest single part, stands out in the rank correlations. The paper's remedy
# for this sensitivity is the sliding-mode controllers; the first-order fix, which they
# contain, is integral action.
#
# %% [markdown]
# ## 4. Tuned gains against the defaults, with `python -m tuning.montecarlo`
#
# Unless `WMRJAX_GAINS` names a gains file of `python -m tuning.optimise`, a quick stand-in
# for tuning is run here: `N_CANDIDATES` random SMC gains `(K_p, ρ)` within a factor of
# four of the defaults, scored with the tuner's cost (`wmrjax.tune.cost.run_cost`,
# default weights, normalised by the default gains) on the in-loop cost terms of one chunk
# of **training** realisations (`wmrjax.montecarlo.ensemble_terms`, what the tuner
# differentiates) drawn from another seed, never from the evaluation keys above. The
# chosen gains are written in the `wmrjax-gains/1` format, read back as
# `python -m tuning.montecarlo --gains` reads them, and evaluated on the same `N_RUNS`
# keys as §1, so each tuned run can be compared with the default run that met the same
# robot.

# %%
if GAINS_FILE:
    gains_path = Path(GAINS_FILE)
    print(f"using {GAINS_FILE}")
else:
    ctrl, g0 = CONTROLLERS["smc"]
    train = jax.random.split(jax.random.PRNGKey(SEED + 1), CHUNK)
    train_terms = jax.jit(lambda g, k: mc.ensemble_terms(ctrl, g, PAPER, k, P, REF,
                                                         t_final=T_FINAL, dt=DT))
    base = train_terms(g0, train)
    norms = {k: float(np.mean(v)) for k, v in base.terms.items()}
    rng = np.random.default_rng(SEED)
    cands = np.exp(rng.uniform(np.log(0.25), np.log(4.0), size=(N_CANDIDATES, 2)))
    weights = objective.CostWeights()
    scored = []
    for kp_f, rho_f in [(1.0, 1.0), *cands]:
        g = SMCGains(kp=10.0 * kp_f, rho=0.5 * rho_f)
        run = train_terms(g, train)
        cost = float(objective.reduce_batch(objective.run_cost(run.terms, run.diverged,
                                                               weights, norms)))
        scored.append((cost, 10.0 * kp_f, 0.5 * rho_f))
    scored.sort()
    table({f"K_p {kp:.3g}, ρ {rho:.3g}" + (" (default)" if (kp, rho) == (10.0, 0.5) else ""):
           {"training cost": c} for c, kp, rho in scored})
    _, kp_best, rho_best = scored[0]
    gains_path = save_gains(OUT / "gains.json", {"smc": (ctrl, SMCGains(kp=kp_best,
                                                                        rho=rho_best))})
    print(f"chose K_p = {kp_best:.3g}, rho = {rho_best:.3g}; wrote {gains_path}")

# %%
entry_name, (tuned_ctrl, tuned_gains) = next(iter(load_gains(gains_path).items()))
print(f"{entry_name}: {tuned_ctrl.name} {tuned_gains}")
t0 = time.perf_counter()
tuned_result = mc.evaluate(tuned_ctrl, tuned_gains, PAPER, n=N_RUNS, seed=SEED, robot=P,
                           reference=REF, horizon=T_FINAL, dt=DT, settle_time=SETTLE,
                           chunk=CHUNK)
print(mc.format_table(entry_name, tuned_result.summary(), tuned_result.throughput(),
                      label=f"{entry_name}, tuned gains"))
print(f"({time.perf_counter() - t0:.0f} s)")
tuned = tuned_result.metrics
assert len(tuned["rms_pos"]) == N_RUNS

# %%
default = results[entry_name]
fig, axes = plt.subplots(1, 3, figsize=(16, 4))
for ax, k in zip(axes, ("rms_pos_settled", "max_pos_settled", "chattering_index")):
    title, unit, scale = show[k]
    for label, r, col in (("default", default, "0.4"), ("tuned", tuned, "tab:red")):
        v = np.sort(scale * r[k])
        ax.step(v, np.arange(1, v.size + 1) / v.size, where="post", color=col, label=label)
    ax.set(xlabel=f"{title} ({unit})", ylabel="fraction of runs ≤", title=title)
    ax.legend()
plt.tight_layout()
plt.show()

rows = {}
for k in ("rms_pos_settled", "max_pos_settled", "rms_heading_model", "peak_torque_R",
          "chattering_index"):
    title, unit, scale = show[k]
    rows[f"{title} ({unit})"] = {
        "default median": scale * np.median(default[k]),
        "tuned median": scale * np.median(tuned[k]),
        "default worst": scale * default[k].max(), "tuned worst": scale * tuned[k].max(),
        "runs where tuned is lower": f"{np.mean(tuned[k] < default[k]):.0%}"}
print(f"{LABEL[entry_name]}: default vs tuned gains on the same {N_RUNS} realisations")
table(rows)

# %% [markdown]
# `evaluate` returns the metrics run by run in key order (as the CLI's `runs.csv`), so the
# comparison above is paired: the same robot, disturbance and noise under both sets of gains. The search
# settles on a larger `K_p` and a smaller `ρ` (in our quick and full runs alike): the
# chattering index drops by 40–45 % in *every* run, while the tracking error stays where
# it was (about half the runs a little better, half a little worse: the paired column
# tells a systematic change from a shift of the median). This is the sign law, so the
# switching amplitude `|M̂| ρ / K_d` is what a smaller `ρ` cuts. A real tuning run
# (`python -m tuning.optimise --ctrl smc --out runs/smc`, notebook 03) gives a file to pass
# in through `WMRJAX_GAINS`.

# Cell sources of notebooks/03_gain_tuning.ipynb (percent format; run notebooks/_build.py).

# %% [markdown]
# # 03 · Tuning the gains by gradient descent through the simulator
#
# wmrjax is differentiable: a rollout is one `lax.scan`, so `jax.grad` of any cost of a
# whole run (here a batch of noisy runs) with respect to the gains comes out exactly.
# This notebook tunes the sliding-mode controller's surface gain `K_p` and reaching gain
# `ρ` on the `paper` scenario:
#
# 1. the cost of `wmrjax.tune.cost` (tracking, heading, chattering, effort, each
#    normalised by its value at the default gains) on a vmapped grid over `(K_p, ρ)`;
# 2. gradient descent on the same cost with the library's tuner, `wmrjax.tune.tune`
#    (optax Adam through whole batches of noisy rollouts), from the default gains;
# 3. the trade-off between tracking error and chattering: a Pareto front over several
#    chattering weights, one `tune` call per weight;
# 4. a smaller FSMC example;
# 5. a full run folder, exactly what `python -m tuning.optimise` writes.
#
# **Smooth laws.** The paper's sign law has zero gradient almost everywhere, so the heavy
# parts use SMC with the `tanh` switching law (`tanh(s/φ)`, φ = 0.05 fixed), smooth
# everywhere: the grid and the gradients are then of the same function. The CLI does the
# same in its own way (it trains a smooth variant and reports the exact controller).
# Gradients through the *smooth fuzzy engine* of FSMC are the most expensive to compile:
# an earlier version of the engine took one to two minutes for a reverse-mode gradient on
# this 2-core CPU; with the engine's hand-written derivatives it is now about ten seconds
# in either mode (forward mode is timed below), still the slowest compile here, and
# independent of the horizon. So
# the FSMC part is kept small: a short horizon, two gains, a forward-only grid with the
# exact engine, and a few gradient steps through the smooth one.
#
# *Stored without outputs*; `python notebooks/strip_outputs.py` strips them again.
# `WMRJAX_QUICK=1` (the test suite) shrinks every size; outputs go to a temporary
# directory.

# %%
# Every size of this notebook is set here. WMRJAX_QUICK=1: small sizes (the test suite).
import os
import tempfile
from pathlib import Path

QUICK = os.environ.get("WMRJAX_QUICK", "0") == "1"
OUT = Path(os.environ.get("WMRJAX_NB_OUT") or tempfile.mkdtemp(prefix="wmrjax-nb03-"))
DT = 1e-3                                   # RK4 step = control period, s
T_TUNE = 5.0 if QUICK else 20.0             # horizon of every SMC run here, s
N_TRAIN = 2 if QUICK else 8                 # realisations per cost evaluation
N_TEST = 4 if QUICK else 32                 # held-out realisations (a multiple of N_TRAIN)
GRID = 7 if QUICK else 15                   # grid points per gain
KP_RANGE, RHO_RANGE = (1.0, 100.0), (0.02, 5.0)   # grid extent (inside the tuning bounds)
GD_STEPS = 12 if QUICK else 60              # Adam steps at the default weights
LR = 0.15                                   # Adam step, in units of the unconstrained gain
CHATTER_WEIGHTS = (0.1, 0.5, 2.0) if QUICK else (0.02, 0.1, 0.25, 0.5, 1.0, 2.0, 4.0)
PARETO_STEPS = 8 if QUICK else 40           # Adam steps per chattering weight
T_FSMC = 2.0 if QUICK else 5.0              # horizon of the FSMC runs, s
FSMC_GRID = 4 if QUICK else 8               # FSMC grid points per gain
FSMC_GRAD_STEPS = 2 if QUICK else 6         # forward-mode steps through the smooth engine
RUN = (dict(iters=3, batch=2, horizon=2.0, heldout=4, grad_mode="forward") if QUICK  # fast
       else dict(iters=30, batch=8, horizon=20.0, heldout=32))   # the §5 run folder
assert N_TEST % N_TRAIN == 0
print(f"QUICK={QUICK}; outputs in {OUT}")

# %%
# What the command-line programs do first, before JAX starts its backend: one CPU device
# per core and XLA-CPU's code generation flags (wmrjax.cli.program_start). Without it the
# notebook gives the same results to rounding, more slowly (docs/performance.md).
from wmrjax.cli.parsing import program_start

program_start()

import csv
import dataclasses
import json
import time

import jax
import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np
from IPython.display import Image, Markdown, display

import wmrjax as W
from wmrjax.controllers import FuzzySlidingModeController, SlidingModeController
from wmrjax.montecarlo.ensemble import ensemble_rollout
from wmrjax.tune import CostWeights, TuneConfig, tune
from wmrjax.tune import cost as objective
from wmrjax.tune.gain_space import gain_space_for
from wmrjax.uncertainty.scenarios import get_scenario

plt.rcParams.update({"figure.dpi": 80, "axes.grid": True, "grid.alpha": 0.3})
P = W.RobotParams()
REF = W.paper_reference(P)
PAPER = get_scenario("paper")
CTRL = SlidingModeController(switch="tanh")
TEMPLATE = CTRL.default_gains()
SPACE = gain_space_for("smc", CTRL, names=("kp", "rho"))   # bounds [d/20, 20 d]
WEIGHTS = objective.CostWeights()                          # the tuner's default weights
TERMS = objective.TERMS
train_keys = jax.random.split(jax.random.PRNGKey(1), N_TRAIN)
test_keys = jax.random.split(jax.random.PRNGKey(2), N_TEST)   # never used for tuning
print(SPACE)
print(WEIGHTS)

# %% [markdown]
# ## 1. The cost and its landscape over `(K_p, ρ)`
#
# Per run, `objective.run_terms` gives the RMS position error (m), the RMS heading error
# against the model's heading (rad), the chattering index (N m/s) and the RMS torque
# (N m). The cost is `Σ w_t · term_t / n_t`, with `n_t` the batch mean of each term at the
# default gains (so the cost is `Σ w_t` there: 1.7 with the default weights). The weights
# enter below as a traced array, so changing them never recompiles; at the default
# weights the formula is checked against `objective.run_cost`.
#
# `K_p` and `ρ` are set on both axes (X, Y) alike. The grid is one `vmap` over all grid
# points of the batch of `N_TRAIN` rollouts: a single compiled call.

# %%
def smc_gains(kp, rho):
    return dataclasses.replace(TEMPLATE, kp=jnp.full(2, kp), rho=jnp.full(2, rho))


def batch_terms(gains, keys, t_final=T_TUNE, controller=CTRL):
    """Mean of each raw term over the runs, and whether any run diverged."""
    tr = ensemble_rollout(controller, gains, PAPER, keys, P, REF, t_final=t_final, dt=DT)
    terms = objective.run_terms(tr)
    return {k: jnp.mean(v) for k, v in terms.items()}, jnp.any(tr.diverged), (terms, tr.diverged)


def cost_from(terms, diverged, w, norms):
    """The cost of wmrjax.tune.cost with traced weights w = (track, heading, chatter, effort)."""
    c = sum(w[i] * terms[k] / norms[k] for i, k in enumerate(TERMS))
    return jnp.where(diverged, WEIGHTS.penalty, c)


W_DEFAULT = jnp.array([getattr(WEIGHTS, k) for k in TERMS])
log_kp = np.linspace(*np.log10(KP_RANGE), GRID)
log_rho = np.linspace(*np.log10(RHO_RANGE), GRID)
LK, LR_ = np.meshgrid(log_kp, log_rho, indexing="ij")
# every grid point, and the default gains as one more point: a single compiled call
points_kp = jnp.asarray(np.append(LK.ravel(), np.log10(10.0)))
points_rho = jnp.asarray(np.append(LR_.ravel(), np.log10(0.5)))
grid_fn = jax.jit(jax.vmap(lambda lk, lr, k: batch_terms(smc_gains(10**lk, 10**lr), k)[:2],
                           in_axes=(0, 0, None)))
t0 = time.perf_counter()
all_terms, all_div = jax.tree_util.tree_map(np.asarray, grid_fn(points_kp, points_rho,
                                                                  train_keys))
print(f"{GRID}x{GRID} grid + the default, x {N_TRAIN} runs of {T_TUNE:g} s: "
      f"{time.perf_counter() - t0:.1f} s (with compilation), {all_div.sum()} points with a "
      "diverged run")
NORMS = {k: float(v[-1]) for k, v in all_terms.items()}
grid_terms = {k: v[:-1].reshape(GRID, GRID) for k, v in all_terms.items()}
grid_div = all_div[:-1].reshape(GRID, GRID)
print("terms at the default gains (the normalisers):", NORMS)
ours = cost_from({k: jnp.asarray(v) for k, v in all_terms.items()}, jnp.asarray(all_div),
                 W_DEFAULT, NORMS)
lib = objective.run_cost({k: jnp.asarray(v) for k, v in all_terms.items()},
                         jnp.asarray(all_div), WEIGHTS, NORMS)
print(f"cost at the default: {float(ours[-1]):.4f}; max |ours - objective.run_cost| over the "
      f"grid: {float(jnp.max(jnp.abs(ours - lib))):.1e}")


def grid_cost(w):
    w = np.asarray(w)
    c = sum(w[i] * grid_terms[k] / NORMS[k] for i, k in enumerate(TERMS))
    return np.where(grid_div, WEIGHTS.penalty, c)


def landscape(ax, Z, title, log=True, levels=20):
    cs = ax.contourf(LK, LR_, np.log10(Z) if log else Z, levels=levels, cmap="viridis")
    plt.colorbar(cs, ax=ax, label=("log10 " if log else "") + title)
    ax.plot(np.log10(10.0), np.log10(0.5), "w*", ms=14, mec="k", label="default")
    ax.set(xlabel="log10 K_p", ylabel="log10 ρ", title=title)


fig, axes = plt.subplots(1, 3, figsize=(16, 4.2))
landscape(axes[0], grid_cost(W_DEFAULT), "cost (default weights)")
landscape(axes[1], 1e3 * grid_terms["track"], "RMS position error (mm)")
landscape(axes[2], grid_terms["chatter"], "chattering index (N m/s)")
plt.tight_layout()
plt.show()

# %% [markdown]
# Tracking improves with both gains up to a point (a large `K_p` with a large `ρ` feeds
# the measurement noise through), while the chattering index grows steadily with both:
# the switching term `ρ tanh(s/φ)` passes the noisy `s` through at a gain of `ρ/φ`. The
# default weights value chattering at half of tracking, so the cost prefers a smaller `ρ`
# than the default 0.5.
#
# ## 2. Gradient descent with the tuner
#
# `wmrjax.tune.tune` runs the gradient method of the command-line tuner: each iteration
# draws a fresh batch of `N_TRAIN` realisations (keys folded from the seed), differentiates
# the batch cost through every rollout (`jax.value_and_grad`), and takes an optax Adam step
# with gradient clipping and a warm-up/cosine schedule. The gains are written through the
# bounded log parametrisation of `wmrjax.tune.gain_space`
# (`g = exp(log lo + (log hi − log lo) σ(z))`, bounds `[d/20, 20 d]`): every step of `z`
# is a relative change of the gain, and no step leaves the bounds. `tuned=("kp", "rho")`
# tunes only the two gains of the landscape (each axis has its own, X and Y); the others
# stay at their defaults. The config is checked when it is made; nothing is written
# (`out=None`).

# %%
SMC_RUN = TuneConfig(ctrl="smc", options={"switch": "tanh"}, tuned=("kp", "rho"),
                     iters=GD_STEPS, batch=N_TRAIN, horizon=T_TUNE, dt=DT, heldout=N_TEST,
                     lr=LR, eval_every=max(1, GD_STEPS // 4), seed=1)
t0 = time.perf_counter()
run = tune(SMC_RUN, progress=False)
print(f"{GD_STEPS} Adam steps (with compilation): {time.perf_counter() - t0:.1f} s; "
      f"training cost {run.history[0]['loss']:.4f} -> {run.history[-1]['loss']:.4f}")
path = np.array([[10.0, 0.5]] + [[h["kp_X"], h["rho_X"]] for h in run.history])
print(f"X axis: K_p {path[0, 0]:.3g} -> {path[-1, 0]:.3g}, rho {path[0, 1]:.3g} -> "
      f"{path[-1, 1]:.3g}; tuned gains: kp {run.gains.kp}, rho {run.gains.rho}")

fig, axes = plt.subplots(1, 2, figsize=(12, 4.2))
landscape(axes[0], grid_cost(W_DEFAULT), "cost (default weights)")
axes[0].plot(np.log10(path[:, 0]), np.log10(path[:, 1]), "r.-", label="Adam (X axis)")
axes[0].legend()
axes[1].plot([h["loss"] for h in run.history], "o-", label="training batch (fresh each step)")
axes[1].plot([h["rollouts"] / N_TRAIN for h in run.heldout_curve],
             [h["cost"] for h in run.heldout_curve], "s-", label="held-out")
axes[1].set(xlabel="step", ylabel="cost")
axes[1].legend()
plt.tight_layout()
plt.show()

# %% [markdown]
# **Before and after, on held-out realisations.** Each training batch is small, so the
# tuner checks the gains on `N_TEST` realisations never used for training: `run.heldout_before`
# and `run.heldout_after`. Its normalisers are the terms of the default gains on its first
# training batch, so the default's held-out cost is close to, not exactly, 1.7.

# %%
before, after = run.heldout_before, run.heldout_after
units = {"track": "m", "heading": "rad", "chatter": "N m/s", "effort": "N m", "cost": ""}
lines = ["| | default (K_p 10, ρ 0.5) | tuned | ratio |", "|---|---|---|---|"]
for k in (*TERMS, "cost"):
    lines.append(f"| {k} ({units[k]}) | {before[k]:.4g} | {after[k]:.4g} | "
                 f"{after[k] / before[k]:.2f} |")
display(Markdown("\n".join(lines)))

# %% [markdown]
# ## 3. How much chattering is worth: a Pareto front
#
# The chattering weight sets the exchange rate between tracking error and torque
# activity. For each weight the tuner runs again from the default gains (`SMC_RUN` with other
# weights and fewer iterations: the tuner's programs depend on its structure only, the
# weights are traced, so every run reuses the programs §2 compiled); the grid's
# `(tracking, chattering)` pairs, computed once in §1 on the training keys, give the front of
# non-dominated gains to compare against. The tuned points are the tuner's held-out figures.

# %%
front_pts = np.stack([grid_terms["track"].ravel(), grid_terms["chatter"].ravel()], 1)
ok = ~grid_div.ravel()
order = np.argsort(front_pts[:, 0])
front, best = [], np.inf
for i in order:
    if ok[i] and front_pts[i, 1] < best:
        front.append(i)
        best = front_pts[i, 1]
front = np.array(front)

results = {}
t0 = time.perf_counter()
for wc in CHATTER_WEIGHTS:
    run_w = tune(SMC_RUN.replace(weights=CostWeights(chatter=wc), iters=PARETO_STEPS,
                                 eval_every=PARETO_STEPS), progress=False)
    g_w = (float(run_w.gains.kp[0]), float(run_w.gains.rho[0]))
    results[wc] = (g_w, run_w.heldout_after)
print(f"{len(CHATTER_WEIGHTS)} weights x {PARETO_STEPS} steps: {time.perf_counter() - t0:.1f} s")

fig, axes = plt.subplots(1, 2, figsize=(13, 4.5))
ax = axes[0]
ax.scatter(1e3 * front_pts[ok, 0], front_pts[ok, 1], s=8, c="0.7", label="grid points")
ax.plot(1e3 * front_pts[front, 0], front_pts[front, 1], "k-", lw=1, label="grid's Pareto front")
ax.plot(1e3 * NORMS["track"], NORMS["chatter"], "*", ms=14, c="gold", mec="k", label="default")
cmap = plt.get_cmap("plasma")
for i, (wc, (g, terms_w)) in enumerate(results.items()):
    col = cmap(i / max(1, len(results) - 1))
    ax.plot(1e3 * terms_w["track"], terms_w["chatter"], "o", c=col, ms=9, mec="k")
    ax.annotate(f"w={wc:g}", (1e3 * terms_w["track"], terms_w["chatter"]),
                textcoords="offset points", xytext=(6, 4), fontsize=8)
    axes[1].plot(np.log10(g[0]), np.log10(g[1]), "o", c=col, ms=9, mec="k")
    axes[1].annotate(f"w={wc:g}", (np.log10(g[0]), np.log10(g[1])), textcoords="offset points",
                     xytext=(6, 4), fontsize=8)
ax.set(xscale="log", yscale="log", xlabel="RMS position error (mm)",
       ylabel="chattering index (N m/s)", title="grid (training keys), tuned (held-out)")
ax.legend(fontsize=8)
landscape(axes[1], grid_terms["chatter"], "chattering index (N m/s)")
axes[1].set_title("tuned gains per chattering weight")
plt.tight_layout()
plt.show()

# %% [markdown]
# The tuned points move along the grid's front, from the default: a small chattering
# weight trades torque activity for tracking, a large one gives up tracking for a quiet
# torque (with `PARETO_STEPS` steps they have not all converged, in quick mode least).
# Nothing here picks the "right" weight; that is a design decision about the actuators,
# and the front is what it is chosen from.
#
# ## 4. FSMC, small
#
# The FSMC's fuzzy output scale `K_f` and the normalisation `g_s` of `s` (both axes
# alike) on a `T_FSMC`-second horizon. First a forward-only grid with the **exact**
# engine, which compiles in seconds like any rollout. Then a few gradient steps through
# the **smooth** engine (`FSMC.smooth()`, the differentiable surrogate the tuner trains
# with), with forward-mode derivatives: `jax.jacfwd` with two parameters carries two
# tangents, cheaper here than reverse mode's stored residuals.

# %%
FSMC = FuzzySlidingModeController(engine="exact")
F_TEMPLATE = FSMC.default_gains()
F_SPACE = gain_space_for("fsmc", FSMC, names=("kf", "g_s"))


def fsmc_gains(kf, g_s):
    return dataclasses.replace(F_TEMPLATE, kf=jnp.full(2, kf), g_s=jnp.full(2, g_s))


lkf = np.linspace(np.log10(0.1), np.log10(3.0), FSMC_GRID)
lgs = np.linspace(np.log10(0.01), np.log10(0.5), FSMC_GRID)
KF, GS = np.meshgrid(lkf, lgs, indexing="ij")
t0 = time.perf_counter()
f_all, f_div = jax.tree_util.tree_map(np.asarray, jax.jit(jax.vmap(
    lambda a, b: batch_terms(fsmc_gains(10**a, 10**b), train_keys, T_FSMC, FSMC)[:2]))(
    jnp.asarray(np.append(KF.ravel(), np.log10(0.6))),
    jnp.asarray(np.append(GS.ravel(), np.log10(0.05)))))
F_NORMS = {k: float(v[-1]) for k, v in f_all.items()}       # the default is the last point
f_cost = sum(float(W_DEFAULT[i]) * f_all[k][:-1] / F_NORMS[k] for i, k in enumerate(TERMS))
f_cost = np.where(f_div[:-1], WEIGHTS.penalty, f_cost).reshape(FSMC_GRID, FSMC_GRID)
i_best = np.unravel_index(np.argmin(f_cost), f_cost.shape)
print(f"FSMC grid {FSMC_GRID}x{FSMC_GRID}, exact engine: {time.perf_counter() - t0:.1f} s; "
      f"best K_f {10 ** KF[i_best]:.3g}, g_s {10 ** GS[i_best]:.3g}, cost {f_cost[i_best]:.3f} "
      f"(default K_f 0.6, g_s 0.05: cost {float(W_DEFAULT.sum()):.3f} by construction)")

fig, ax = plt.subplots(figsize=(6, 4.2))
cs = ax.contourf(KF, GS, f_cost, levels=15, cmap="viridis")
plt.colorbar(cs, ax=ax, label="cost (default weights)")
ax.plot(np.log10(0.6), np.log10(0.05), "w*", ms=14, mec="k", label="default")
ax.plot(KF[i_best], GS[i_best], "rx", ms=12, mew=3, label="best grid point")
ax.set(xlabel="log10 K_f", ylabel="log10 g_s", title=f"FSMC (exact engine), {T_FSMC:g} s runs")
ax.legend()
plt.show()

# %%
FSMC_RUN = TuneConfig(ctrl="fsmc", tuned=("kf", "g_s"), iters=FSMC_GRAD_STEPS, batch=N_TRAIN,
                      horizon=T_FSMC, dt=DT, heldout=N_TRAIN, grad_mode="forward",
                      eval_every=FSMC_GRAD_STEPS, seed=1)
t0 = time.perf_counter()
f_run = tune(FSMC_RUN, progress=False)   # trains FSMC.smooth(), reports the exact engine
print(f"{FSMC_GRAD_STEPS} forward-mode steps through the smooth engine (with compilation): "
      f"{time.perf_counter() - t0:.1f} s")
for h in f_run.history:
    print(f"step {h['iteration']}: K_f {h['kf_X']:.3g}, g_s {h['g_s_X']:.3g} (X axis), "
          f"smooth-engine training cost {h['loss']:.4f}")
print(f"held-out cost, exact engine: {f_run.heldout_before['cost']:.4f} -> "
      f"{f_run.heldout_after['cost']:.4f}")

# %% [markdown]
# ## 5. A run folder: what `python -m tuning.optimise` writes
#
# The tuner does this at scale: a fresh batch of realisations each iteration, all four
# SMC gains per axis (`K_p, K_i, K_d, ρ`), the sign law's smooth `tanh(s/T)` surrogate
# with an annealed temperature `T` for training, reverse-mode gradients with
# `jax.checkpoint` over scan segments (memory O(√N) in the horizon), and before/after
# metrics of the **exact** controller on held-out realisations. With `out=` it writes the
# folder the command line writes: `gains.json` (which `wmrjax.montecarlo` and
# `python -m tuning.montecarlo --gains` read, notebook 04), `history.csv`, `heldout.csv`,
# `checkpoint.npz` (`resume=True` continues a killed run) and figures. The command line is
# `python -m tuning.optimise --ctrl smc --out DIR` with the same options. The run below is
# tiny in quick mode (three iterations of two 2-second runs, forward-mode gradients: the
# fastest to compile); it is the shape of a real run, not a real tuning.

# %%
t0 = time.perf_counter()
folder = OUT / "optimise"
cli_run = tune(TuneConfig(ctrl="smc", options={"switch": "sign"}, **RUN), out=folder,
               overwrite=True, progress=False)
print(f"({time.perf_counter() - t0:.0f} s) wrote {sorted(p.name for p in folder.iterdir())}")
for k in ("cost", "track", "chatter"):
    print(f"held-out {k}: {cli_run.heldout_before[k]:.5g} -> {cli_run.heldout_after[k]:.5g}")
result = json.loads((folder / "gains.json").read_text())
print("tuned gains:", json.dumps(result["controllers"]["smc"]["gains"]))
with open(folder / "history.csv", newline="") as fh:
    hist = list(csv.DictReader(fh))
it = [int(h["iteration"]) for h in hist]
fig, axes = plt.subplots(1, 2, figsize=(12, 3.6))
axes[0].plot(it, [float(h["loss"]) for h in hist], "o-")
axes[0].set(xlabel="iteration", ylabel="training cost (smooth surrogate)",
            title="history.csv")
for g in ("kp", "ki", "kd", "rho"):
    for ax_name, ls in (("X", "-"), ("Y", "--")):
        axes[1].plot(it, [float(h[f"{g}_{ax_name}"]) for h in hist], ls, label=f"{g} {ax_name}")
axes[1].set(xlabel="iteration", ylabel="gain", yscale="log", title="gains per iteration")
axes[1].legend(ncol=4, fontsize=7)
plt.tight_layout()
plt.show()
display(Image(filename=str(folder / "before_after.png"), width=900))

# %% [markdown]
# Each iteration of the tuner sees a fresh batch of realisations at a lower temperature
# of the smooth surrogate, so its training cost is noisy from one iteration to the next
# (and three iterations say nothing); the held-out "before -> after" figures, with the
# exact sign-law controller on realisations never trained on, are the measure.
# A real run is `python -m tuning.optimise --ctrl smc --out runs/smc` (40 iterations of
# 16 runs of 40 s); notebook 04 evaluates its `gains.json` over a large ensemble when
# `WMRJAX_GAINS` names it.

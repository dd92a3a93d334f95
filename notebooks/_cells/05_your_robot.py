# Cell sources of notebooks/05_your_robot.ipynb (percent format; run notebooks/_build.py).

# %% [markdown]
# # 05 · Your robot, your path, your motors
#
# Notebooks 01-04 use the paper's robot: 10 kg, no speed limit, motors that deliver any
# torque asked for. This one takes a real robot through the whole tool chain:
#
# 1. **the robot**: a built-in real robot (the Adept MobileRobots Pioneer 3-DX), its
#    parameters, actuator limits and control period, the robot file they come from, and
#    a variant of it written to a file of your own (a 5 kg payload);
# 2. **the path**: waypoints from a CSV file, time-parametrised under a speed and an
#    acceleration limit, checked against the motors *before* simulating, then followed
#    by the default FSMC;
# 3. **saturation**: the same path driven faster, so that the motors' torque-speed line
#    binds; torque asked for vs torque applied, and what an anti-windup of the integral
#    term changes;
# 4. **tuning**: `wmrjax.tune` on that robot and path;
# 5. **robustness**: Monte-Carlo of the initial and the tuned gains under the `paper`
#    scenario's model errors, spread around *this* robot.
#
# The same steps on the command line: `python -m wmrjax.simulate --ctrl fsmc --robot
# pioneer3dx --reference notebooks/data/waypoints_square.csv --path-speed 0.5 --path-accel 0.5`,
# `python -m tuning.optimise --ctrl fsmc --robot pioneer3dx --reference ...` and
# `python -m tuning.montecarlo --robot pioneer3dx ...` (each with `--help`).
#
# *Stored without outputs*; `python notebooks/strip_outputs.py` strips them again.
# `WMRJAX_QUICK=1` (the test suite) shrinks the tuning and the ensemble; files go to a
# temporary directory. To try your own robot and path, change `ROBOT` (a built-in name or
# a `.toml`/`.json` robot file) and `PATH_CSV` below, and the path's limits with them.

# %%
# Every size of this notebook is set here. WMRJAX_QUICK=1: small sizes (the test suite).
import importlib.util
import os
import tempfile
from pathlib import Path

QUICK = os.environ.get("WMRJAX_QUICK", "0") == "1"
OUT = Path(os.environ.get("WMRJAX_NB_OUT") or tempfile.mkdtemp(prefix="wmrjax-nb05-"))
ROBOT = "pioneer3dx"                  # a built-in robot, or the path of a robot file
PAYLOAD = 5.0                         # kg added by the robot file of section 1
DT = 1e-3                             # RK4 step, s (the controller runs at the robot's period)
PATH_SPEED, PATH_ACCEL = 0.5, 0.5     # limits of the waypoint path, m/s and m/s^2
FAST_SPEED, FAST_ACCEL = 1.2, 1.5     # the same path driven faster (section 3)
EXTRA_TIME = 3.0                      # simulated after the path's end, s
TUNE = (dict(iters=2, batch=2, heldout=2, horizon=2.0, grad_mode="forward", eval_every=2)
        if QUICK else dict(iters=24, batch=8, heldout=32, horizon=18.0, eval_every=6))
N_MC = 8 if QUICK else 256            # Monte-Carlo runs per set of gains
T_MC = 4.0 if QUICK else 18.0         # their horizon, s
SETTLE = 3.0                          # start of the settled window of the metrics, s


def notebook_data(name):
    """A file of notebooks/data/: next to this notebook, or in the repository wmrjax is
    imported from (found without importing it, so that JAX is not started yet)."""
    spec = importlib.util.find_spec("wmrjax")
    roots = [Path.cwd(), Path.cwd() / "notebooks"]
    if spec is not None and spec.origin is not None:
        roots.append(Path(spec.origin).resolve().parents[1] / "notebooks")
    for root in roots:
        if (root / "data" / name).is_file():
            return root / "data" / name
    raise FileNotFoundError(f"{name} not found in the data/ folder of any of {roots}")


PATH_CSV = notebook_data("waypoints_square.csv")   # or the path of your own X,Y CSV
print(f"QUICK={QUICK}; robot {ROBOT!r}; path {PATH_CSV}; outputs in {OUT}")

# %%
# What the command-line programs do first, before JAX starts its backend: one CPU device
# per core and XLA-CPU's code generation flags (wmrjax.cli.program_start). Without it the
# notebook gives the same results to rounding, more slowly (docs/performance.md).
from wmrjax.cli.parsing import program_start

program_start()

import importlib.resources
import io
import math
import textwrap
import time
import warnings

import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np
from IPython.display import Image, Markdown, display

import wmrjax as W
from wmrjax import montecarlo as mc
from wmrjax.controllers import get_controller
from wmrjax.plant.paths import (
    PathInfeasible,
    check_path,
    path_demand,
    read_path_csv,
    wheel_demand,
)
from wmrjax.plots.trajectory import plot_trajectory
from wmrjax.robots import BUILTIN_ROBOTS, load_robot, path_scale, robot_gains
from wmrjax.robots.select import controller_for_robot
from wmrjax.sensing import Sensing
from wmrjax.tune import TuneConfig, tune

plt.rcParams.update({"figure.dpi": 80, "axes.grid": True, "grid.alpha": 0.3})
warnings.filterwarnings("ignore", message="IProgress not found")   # tqdm without ipywidgets


def show(fig):
    """Show a matplotlib Figure of wmrjax.plots (made without pyplot, so not shown by
    plt.show()) as a PNG at the notebook's figure dpi."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=plt.rcParams["figure.dpi"], bbox_inches="tight")
    display(Image(buf.getvalue()))


def table(rows, fmt="{:.4g}"):
    """A markdown table: {row label: {column: value}}."""
    cols = list(next(iter(rows.values())))
    lines = ["| | " + " | ".join(cols) + " |", "|---|" + "---|" * len(cols)]
    for label, row in rows.items():
        lines.append(f"| {label} | " + " | ".join(
            v if isinstance(v, str) else fmt.format(v) for v in row.values()) + " |")
    display(Markdown("\n".join(lines)))


def error_norm(traj):
    """|q_d - q| at every sample, m."""
    return np.hypot(*np.asarray(traj.position_error).T)

# %% [markdown]
# ## 1. The robot
#
# A robot is a `wmrjax.robots.Robot`: a name, a `source` (where its numbers come from),
# its `RobotParams` (SI units; `l` is *half* the wheel track, `a` the CoM's distance ahead
# of the axle), its `Actuators` (per-wheel limits, wheel side, i.e. with the gearing
# reflected to the wheel) and the period its torque controller runs at. `load_robot`
# takes a built-in name or a robot file.
#
# A robot file also names what the robot measures (`robot.sensing`: the built-in robots'
# wheel encoders, gyro, position fix and EKF; the README's "What the robot measures").
# This notebook gives the controller the ideal sensor instead (the full state plus the
# scenario's noise, as notebooks 01-04 do), so the numbers below are the controller's and
# the motors' own; `robot.replace(sensing=...)` or `--sensors` put the real chain back.

# %%
robot = load_robot(ROBOT).replace(sensing=Sensing())
print(f"built-in robots: {', '.join(BUILTIN_ROBOTS)}\n")
print(f"{robot.name}: " + textwrap.fill(robot.source, 88, subsequent_indent="  "))
table({f: {"value": float(getattr(robot.params, f))} for f in robot.params.field_names()})
print("actuators:", robot.actuators.as_dict())
print(f"control period: {robot.control_period} s; top speed R * no_load_speed = "
      f"{float(robot.params.R) * robot.actuators.no_load_speed:.2f} m/s")
print(f"path scale of the built-in references (wmrjax.robots.path_scale): "
      f"{path_scale(robot):.3f}")

# %% [markdown]
# The limits are those of a DC motor behind a current limit: at wheel speed `φ̇` a wheel
# delivers `−T_stall (1 + φ̇/ω₀) ≤ T ≤ T_stall (1 − φ̇/ω₀)` (the voltage limit, `ω₀`
# the no-load speed), and never more than `±T_max` (the current limit); `torque_lag` is
# a first-order lag between the torque asked for and the torque applied. The available
# band shrinks as the wheel speeds up: at the no-load speed the motor can only brake.

# %%
act = robot.actuators
phidot = np.linspace(-1.2 * act.no_load_speed, 1.2 * act.no_load_speed, 241)
lo, hi = (np.asarray(b) for b in act.bounds(jnp.asarray(phidot)))
fig, ax = plt.subplots(figsize=(6.5, 3.6))
ax.fill_between(phidot, np.minimum(lo, hi), hi, alpha=0.3, label="available torque")
ax.plot(phidot, hi, "C0")
ax.plot(phidot, np.minimum(lo, hi), "C0")
for w in (-act.no_load_speed, act.no_load_speed):
    ax.axvline(w, color="k", ls=":", lw=1)
ax.set(xlabel="wheel speed φ̇ [rad/s]", ylabel="wheel torque T [N m]",
       title=f"{robot.name}: what one wheel can deliver (±ω₀ dotted)")
ax.legend(loc="upper right")
plt.show()

# %% [markdown]
# **The robot file.** Every built-in robot is a TOML file in `wmrjax/robots/data/`, with
# the source of each value, or how it was estimated where no data sheet gives it (yaw
# inertia, wheel inertia, friction, the motors' torque), written next to it:

# %%
builtin_file = importlib.resources.files("wmrjax.robots") / "data" / f"{robot.name}.toml"
print(builtin_file.read_text(encoding="utf-8"))

# %% [markdown]
# **A robot file of your own.** The same format: `name`, `source`, a `[params]` table,
# an optional `[actuators]` table and an optional `control_period`. A field missing from
# `[params]` takes the *paper's* default (not the robot's you started from), so a variant
# spells out every parameter. Here: the Pioneer carrying a 5 kg payload spread like its
# body (mass and yaw inertia scaled together; same motors, same controller period).
# Mistakes (a field in the wrong table, an unknown key, a negative mass, a string where
# a number belongs) are refused with one line naming the file, the key and what is
# allowed.

# %%
p = robot.params
loaded_params = {f: float(getattr(p, f)) for f in p.field_names()}
loaded_params["M"] = float(p.M) + PAYLOAD
loaded_params["Iz"] = float(p.Iz) * loaded_params["M"] / float(p.M)
actuator_lines = "\n".join(f"{k} = {v!r}" for k, v in act.as_dict().items() if v is not None)
period_line = "" if robot.control_period is None else f"control_period = {robot.control_period!r}"
robot_toml = f"""\
name = "{robot.name}_loaded"
source = "{robot.name} with a {PAYLOAD:g} kg payload (mass and yaw inertia scaled together)"
{period_line}

[params]
""" + "\n".join(f"{k} = {v!r}" for k, v in loaded_params.items()) + f"""

[actuators]
{actuator_lines}
"""
robot_file = OUT / f"{robot.name}_loaded.toml"
robot_file.write_text(robot_toml, encoding="utf-8")
print(robot_toml)
loaded = load_robot(robot_file)
print(loaded.params)
try:
    bad = OUT / "bad_robot.toml"
    bad.write_text(robot_toml.replace("[params]\n", "[params]\nmass = 14.0\n"), encoding="utf-8")
    load_robot(bad)
except ValueError as err:   # a RobotFileError
    print("refused:", err)

# %% [markdown]
# ## 2. A path from a file
#
# `PATH_CSV` holds waypoints, one `X,Y` row each (m; a file of `t,X,Y` rows would be timed
# samples instead, followed as given). `read_path_csv` draws a C² spline through the
# waypoints and runs along it with a trapezoidal speed profile: accelerate at `accel` to
# `speed`, cruise, brake to rest at the end (`jerk=` makes it an S-curve).

# %%
print(PATH_CSV.read_text())
ref = read_path_csv(PATH_CSV, speed=PATH_SPEED, accel=PATH_ACCEL)
T_RUN = math.ceil(float(ref.duration)) + EXTRA_TIME
print(f"length {float(ref.length):.3f} m, duration {float(ref.duration):.2f} s at "
      f"{PATH_SPEED} m/s and {PATH_ACCEL} m/s^2; simulated for {T_RUN:g} s")
print(f"{len(ref.waypoint_times())} waypoints, passed at t =",
      ", ".join(f"{t:.1f}" for t in ref.waypoint_times()), "s")

# %% [markdown]
# **Can the robot follow it?** `path_demand` computes what following the path *exactly*
# needs: the heading from the model's zero dynamics, the wheel speeds, and the torques of
# the inverse dynamics `M q̈_d + V + F`, compared with the actuators' band at those wheel
# speeds. `check_path` raises `PathInfeasible` when something is out of reach (the
# programs run it before every simulation). The demand is the floor: a controller
# correcting errors needs more.

# %%
def demand_row(r, reference, t_final):
    d = path_demand(r.params, reference, t_final, actuators=r.actuators)
    return {"peak wheel speed (rad/s)": d.peak_wheel_speed,
            "available (rad/s)": d.available_wheel_speed,
            "peak torque (N m)": d.peak_torque,
            "band at the worst sample (N m)": f"{d.bounds_at_worst[0]:.3g} to "
                                              f"{d.bounds_at_worst[1]:.3g}",
            "worst excess (N m)": d.worst_torque_excess,
            "feasible": str(d.feasible)}


table({f"{r.name}, {PATH_SPEED} m/s": demand_row(r, ref, T_RUN) for r in (robot, loaded)})
check_path(robot.params, robot.actuators, ref, T_RUN, where=f"reference {PATH_CSV.name!r}")

wd = wheel_demand(robot.params, ref, np.arange(0.0, T_RUN, 0.01))
t_d = np.asarray(wd.t)
fig, axes = plt.subplots(1, 3, figsize=(16, 4))
rows = [ln for ln in PATH_CSV.read_text().splitlines() if ln.strip() and not ln.startswith("#")]
wp = np.array([[float(x) for x in ln.split(",")] for ln in rows[1:]])   # rows[0]: the header
q_d = np.asarray(ref.sample(jnp.asarray(t_d)).q)
axes[0].plot(q_d[:, 0], q_d[:, 1], "k-", label="spline")
axes[0].plot(wp[:, 0], wp[:, 1], "o", label="waypoints")
axes[0].set(xlabel="X [m]", ylabel="Y [m]", title="the path", aspect="equal")
axes[0].legend()
for i, wheel in enumerate(("right", "left")):
    axes[1].plot(t_d, np.asarray(wd.phidot)[:, i], label=wheel)
    axes[2].plot(t_d, np.asarray(wd.torque)[:, i], label=f"needed, {wheel}")
lo_d, hi_d = (np.asarray(b) for b in act.bounds(wd.phidot))
axes[1].axhline(act.no_load_speed, color="k", ls=":", label="no-load speed")
axes[1].set(xlabel="t [s]", ylabel="[rad/s]", title="wheel speeds needed")
axes[2].plot(t_d, hi_d[:, 0], "C0:", label="upper bound, right")
axes[2].plot(t_d, hi_d[:, 1], "C1:", label="upper bound, left")
axes[2].set(xlabel="t [s]", ylabel="[N m]", title="torques needed", ylim=(-1.0, 4.5))
for ax in axes[1:]:
    ax.legend(fontsize=8)
plt.tight_layout()
plt.show()

# %% [markdown]
# The torque the path needs peaks while the robot accelerates and brakes and where it
# enters and leaves the corners, a fraction of a newton-metre, against the 2-3 N m the
# torque-speed line leaves at these wheel speeds; in the corners the outer wheel turns
# faster, still under half the no-load speed. With the payload the torques grow with the
# mass; the wheel speeds do not change. (Between waypoints a spline may bow a little,
# here by a centimetre or two on the straight sides: put waypoints closer where the shape
# matters.)
#
# **Following it.** The default FSMC gains, scaled to the robot
# (`wmrjax.robots.robot_gains`: the gains that carry a length are multiplied by the path
# scale printed above), simulated with the robot's actuators and control period. The robot
# starts at rest on the path's first point, facing along it.

# %%
fsmc = get_controller("fsmc")
gains0 = robot_gains(fsmc, robot)
print(gains0)
t0 = time.perf_counter()
traj = W.rollout(fsmc, gains0, robot.params, ref, t_final=T_RUN, dt=DT,
                 control_period=robot.control_period, actuators=robot.actuators)
print(f"{T_RUN:g} s simulated in {time.perf_counter() - t0:.1f} s (with compilation)")
show(plot_trajectory(traj, f"{robot.name}, default FSMC, {PATH_SPEED} m/s"))

# the loaded robot: once with a controller that knows the payload, once with one that does not
runs = {"stock robot": traj}
runs["loaded, model knows the payload"] = W.rollout(
    fsmc, gains0, loaded.params, ref, t_final=T_RUN, dt=DT,
    control_period=robot.control_period, actuators=robot.actuators)
runs["loaded, model without the payload"] = W.rollout(
    fsmc, gains0, loaded.params, ref, robot.params, t_final=T_RUN, dt=DT,
    control_period=robot.control_period, actuators=robot.actuators)
table({k: {"RMS |e| (mm)": 1e3 * np.sqrt(np.mean(error_norm(v) ** 2)),
           "max |e| (mm)": 1e3 * error_norm(v).max(),
           "peak |T| applied (N m)": float(np.abs(v.torque).max()),
           "saturated samples": f"{float(v.saturated_fraction):.1%}"} for k, v in runs.items()})

# %% [markdown]
# Sub-millimetre tracking, and no limit binds. A controller whose model misses the payload
# (the third row: the plant is 14 kg, the model 9 kg) still tracks: the sliding surface's
# integral takes up the missing torque, at a larger transient error.
#
# ## 3. Saturation
#
# The same waypoints at `FAST_SPEED` = 1.2 m/s (the Pioneer's rated speed) and 1.5 m/s²:
# now the check refuses the path. In a corner of 0.5 m radius the outer wheel has to turn
# at `(v + l v/r)/R` ≈ 17.5 rad/s, faster than the motor's no-load speed (16.4 rad/s):
# no torque can do that. And before it gets there, near the no-load speed, the
# torque-speed line leaves the wheel a fraction of a newton-metre, less than entering
# the corner needs.

# %%
fast = read_path_csv(PATH_CSV, speed=FAST_SPEED, accel=FAST_ACCEL)
T_FAST = math.ceil(float(fast.duration)) + EXTRA_TIME
table({f"{robot.name}, {FAST_SPEED} m/s": demand_row(robot, fast, T_FAST)})
try:
    check_path(robot.params, robot.actuators, fast, T_FAST, where=f"reference {PATH_CSV.name!r}")
except PathInfeasible as err:
    print("PathInfeasible:", textwrap.fill(str(err), 100))

# %% [markdown]
# The programs stop here (`python -m wmrjax.simulate` has `--allow-infeasible`);
# `rollout` does not check, so the run shows what happens. The plant gets the *applied*
# torque, the controller keeps asking for what it wants (`traj.torque_cmd`), and
# `traj.saturated` flags every sample at which a limit bound.
#
# **Anti-windup.** While a wheel is held at its limit the position error persists, and
# the sliding surface's integral `∫e` keeps growing ("winds up"): once the limit lets go,
# the controller must first unwind that integral, and overshoots doing so. SMC and FSMC
# have an option `anti_windup="clamp"` (conditional integration): at a sample where the
# commanded torque is outside the limits the controller knows (`limits=`, the robot's
# actuators), the integral of an axis is held wherever integrating would push that
# axis's `|s|` further up. `controller_for_robot` hands the robot's actuators to a
# controller with anti-windup on.

# %%
clamped = controller_for_robot(get_controller("fsmc", anti_windup="clamp"), robot)
print(f"anti_windup={clamped.anti_windup!r}, limits={clamped.limits}")
sat_runs = {}
for label, c in (("none", fsmc), ("clamp", clamped)):
    t0 = time.perf_counter()
    sat_runs[label] = W.rollout(c, gains0, robot.params, fast, t_final=T_FAST, dt=DT,
                                control_period=robot.control_period, actuators=robot.actuators)
    print(f"anti_windup={label!r}: {time.perf_counter() - t0:.1f} s (with compilation)")


T_END = float(fast.duration)
table({k: {"saturated samples": f"{float(v.saturated_fraction):.1%}",
           "peak |T_cmd| (N m)": float(np.abs(v.torque_cmd).max()),
           "peak |T| applied (N m)": float(np.abs(v.torque).max()),
           "RMS |e| (mm)": 1e3 * np.sqrt(np.mean(error_norm(v) ** 2)),
           "max |e| (mm)": 1e3 * error_norm(v).max(),
           "peak |s| (m/s)": float(np.abs(np.asarray(v.signals["s"])).max()),
           f"|e| {EXTRA_TIME:g} s after the path's end (mm)": 1e3 * error_norm(v)[-1]}
       for k, v in sat_runs.items()})

tr = sat_runs["none"]
t = np.asarray(tr.t)
fig, axes = plt.subplots(3, 1, figsize=(11, 9), sharex=True)
ax = axes[0]
ax.plot(t, np.asarray(tr.torque_cmd)[:, 0], "C0", lw=1, label="T_R commanded")
ax.plot(t, np.asarray(tr.torque)[:, 0], "C0", lw=2.5, alpha=0.5, label="T_R applied")
ax.plot(t, np.asarray(tr.torque_cmd)[:, 1], "C1", lw=1, label="T_L commanded")
ax.plot(t, np.asarray(tr.torque)[:, 1], "C1", lw=2.5, alpha=0.5, label="T_L applied")
sat = np.asarray(tr.saturated)
ax.fill_between(t, 0, 1, where=sat, transform=ax.get_xaxis_transform(), color="r",
                alpha=0.12, label="a limit binds")
ax.set(ylabel="[N m]", title=f"{FAST_SPEED} m/s, anti_windup='none'")
ax.legend(ncol=3, fontsize=8)
for label, v in sat_runs.items():
    axes[1].semilogy(t, np.maximum(error_norm(v), 1e-7), label=f"anti_windup={label!r}")
    axes[2].plot(t, np.asarray(v.signals["s"])[:, 0], label=f"s_X, {label!r}")
    axes[2].plot(t, np.asarray(v.signals["s"])[:, 1], "--", label=f"s_Y, {label!r}")
axes[1].axvline(T_END, color="k", ls=":", lw=1)
axes[1].set(ylabel="|q_d - q| [m]", title="position error (dotted: the path's end)")
axes[1].legend()
axes[2].set(xlabel="t [s]", ylabel="[m/s]", title="sliding variable s = K_p e + K_i ∫e + K_d ė")
axes[2].legend(ncol=2, fontsize=8)
plt.tight_layout()
plt.show()

# %% [markdown]
# In every corner the outer (right) wheel reaches the torque-speed line: the applied
# torque (thick) stays on it while the command (thin) climbs to the current limit, and
# the robot cuts the corner by several centimetres. Without anti-windup the integral
# keeps every corner's error, and the sliding variable grows from corner to corner; with
# the clamp it stays smaller, and once the path ends the error decays faster (the last
# column). What no
# anti-windup can do is make torque the motors do not have: the errors in the corners are
# the same with both. That needs a slower path or other motors (`check_path` says how
# far off it is; 0.8 m/s at 1 m/s² passes here).
#
# ## 4. Tuning FSMC for this robot
#
# `wmrjax.tune` tunes the gains by gradient descent through batches of noisy rollouts
# (notebook 03) on this robot, its motors and this path: `TuneConfig(robot=...,
# reference=<the CSV>, path_speed=..., path_accel=...)`. The robot's parameters are the
# controller's nominal model and the centre of the `paper` scenario's ±20 % spreads; its
# actuators limit every rollout; its control period is the default. The tuned controller
# keeps the anti-windup (`options=`). In quick mode the run is tiny (two iterations of
# two 4-second runs): the shape of a real run, not a real tuning.

# %%
config = TuneConfig(ctrl="fsmc", robot=robot, reference=str(PATH_CSV), path_speed=PATH_SPEED,
                    path_accel=PATH_ACCEL, options={"anti_windup": "clamp"}, seed=1, **TUNE)
print({k: getattr(config, k) for k in ("iters", "batch", "heldout", "horizon", "dt",
                                      "control_period", "tuned")})
t0 = time.perf_counter()
run = tune(config, progress=False)
print(f"tuned in {time.perf_counter() - t0:.0f} s (with compilation)")
units = {"track": "m", "heading": "rad", "chatter": "N m/s", "effort": "N m", "cost": ""}
table({f"{k} ({units[k]})" if units[k] else k: {
    "initial gains": run.heldout_before[k], "tuned": run.heldout_after[k],
    "ratio": run.heldout_after[k] / run.heldout_before[k]} for k in units})
table({g: {"initial X": float(np.ravel(getattr(run.initial_gains, g))[0]),
           "tuned X": float(np.ravel(getattr(run.gains, g))[0]),
           "initial Y": float(np.ravel(getattr(run.initial_gains, g))[-1]),
           "tuned Y": float(np.ravel(getattr(run.gains, g))[-1])} for g in config.tuned})

# %% [markdown]
# The held-out figures are the measure: realisations never trained on, the exact
# controller. Each term of the cost is normalised by its value at the initial gains on the
# first training batch (so their cost there is 1.7, the sum of the weights; on the
# held-out runs it differs by the batches' spread). Two iterations in quick mode say
# nothing. A full run (`QUICK` off: 24 iterations of eight 18-second runs, about a minute
# and a half on a 2-core CPU) lowered the held-out cost by about 6 % in our run, mostly
# by cutting chattering and effort (by 15-20 %) at the same tracking error: at 0.5 m/s
# the default gains already track to a millimetre, and the cost values chattering at half
# of tracking. The command line does the same with `python -m tuning.optimise --ctrl fsmc
# --robot pioneer3dx --reference notebooks/data/waypoints_square.csv --path-speed 0.5
# --path-accel 0.5 --anti-windup clamp --out runs/p3dx`.
#
# ## 5. Robustness
#
# `wmrjax.montecarlo.evaluate` with `robot=`: `N_MC` realisations of the `paper` scenario
# (each parameter drawn within ±20 % of the Pioneer's, a torque disturbance, measurement
# noise), every run through the robot's actuators, the same realisations for both sets of
# gains. It checks the path against the robot first, like the programs.

# %%
ensembles = {}
for label, g in (("initial", run.initial_gains), ("tuned", run.gains)):
    t0 = time.perf_counter()
    ensembles[label] = mc.evaluate(run.controller, g, "paper", n=N_MC, robot=robot,
                                   reference=ref, horizon=T_MC, settle_time=SETTLE, dt=DT)
    print(f"{label}: {N_MC} runs of {T_MC:g} s in {time.perf_counter() - t0:.1f} s")
rows = {}
for label, res in ensembles.items():
    s = res.summary()
    st = s["stats"]
    rows[f"{label} gains"] = {
        "RMS |e|, t ≥ settle: median (mm)": 1e3 * st["rms_pos_settled"]["median"],
        "p95 (mm)": 1e3 * st["rms_pos_settled"]["p95"],
        "worst (mm)": 1e3 * st["rms_pos_settled"]["worst"],
        "peak |T_R| worst (N m)": st["peak_torque_R"]["worst"],
        "chattering median (N m/s)": st["chattering_index"]["median"],
        "saturated, mean": f"{st['saturated']['mean']:.2%}",
        "diverged": f"{s['n_diverged']} of {s['n_runs']}"}
table(rows)

fig, ax = plt.subplots(figsize=(6.5, 3.8))
for label, res in ensembles.items():
    v = np.sort(1e3 * np.asarray(res.metrics["rms_pos_settled"]))
    ax.step(v, np.arange(1, v.size + 1) / v.size, where="post", label=f"{label} gains")
ax.set(xlabel=f"RMS |e| for t ≥ {SETTLE:g} s [mm]", ylabel="fraction of runs ≤",
       title=f"{robot.name}, 'paper' scenario, {N_MC} runs")
ax.legend()
plt.show()

# %% [markdown]
# The metrics are those of notebook 04, of the *applied* torque, plus the fraction of
# samples at which a limit bound: none here, at 0.5 m/s the motors have room to spare even
# for a robot 20 % off its nominal parameters. In our full run (256 runs) neither set of
# gains diverged, both kept the settled error under 1.3 mm in every run, and the tuned gains'
# lower chattering came with the same spread of tracking errors. Things to try from here:
# your own robot file (`ROBOT`), your own path (`PATH_CSV`, its limits), a path that the
# check refuses (how close to it can the tuned gains go?), or `offset0=` in `evaluate` (an
# initial offset added to every run) to see the limits bind under the scenario.

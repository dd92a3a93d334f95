# Cell sources of notebooks/01_model.ipynb (percent format; run notebooks/_build.py).

# %% [markdown]
# # 01 · The robot, its conventions and the paper's errata
#
# The robot of Keighobadi & Mohamadi (2011) is a differential drive: two driven wheels on
# one axle and a caster that carries no load in the model. Its centre of mass (CoM) is a
# distance `a` **ahead** of the axle midpoint, and the paper writes the dynamics for the
# CoM position `q = (X, Y)`. This notebook draws the robot with the conventions wmrjax
# uses, shows the evidence for each of the paper's errata that `shared/MODEL.md` records,
# and runs three open-loop experiments that anyone can check by hand.
#
# *Stored without outputs.* Run it in Jupyter, or all four notebooks with
# `pytest tests/test_notebooks.py` (which runs them with `WMRJAX_QUICK=1`). Before
# committing, `python notebooks/strip_outputs.py` removes outputs and execution counts
# (the test suite checks that). The notebooks are generated from
# `notebooks/_cells/*.py` by `python notebooks/_build.py`; edit those sources.

# %%
# Every size of this notebook is set here. WMRJAX_QUICK=1: small sizes (the test suite).
# (This notebook writes no files.)
import os

QUICK = os.environ.get("WMRJAX_QUICK", "0") == "1"
DT = 1e-3                              # RK4 step of every simulation below, s
T_OPEN = 20.0 if QUICK else 40.0       # every open-loop run (one compiled rollout), s
T_ENERGY = 3.0                         # part shown of the energy runs (MODEL.md's 3 s), s
T_TORQUE = 5.0                         # part shown of the equal / opposite torque runs, s
T_EQ25 = 10.0 if QUICK else 40.0       # eq. 25 experiment, s
N_RANDOM = 64 if QUICK else 4096       # random states for the kinematics checks
print(f"QUICK={QUICK}")

# %%
# What the command-line programs do first, before JAX starts its backend: one CPU device
# per core and XLA-CPU's code generation flags (wmrjax.cli.program_start). Without it the
# notebook gives the same results to rounding, more slowly (docs/performance.md).
from wmrjax.cli.parsing import program_start

program_start()

import dataclasses

import jax
import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np

# Float64: the checks below go down to 1e-12.
jax.config.update("jax_enable_x64", True)

import wmrjax as W
from wmrjax.plant import dynamics as D
from wmrjax.analysis import metrics
from wmrjax.controllers import (
    Controller,
    FeedbackLinearization,
    FLGains,
    OpenLoopTorque,
    SlidingModeController,
    SMCGains,
    TorqueGains,
    computed_torque,
    tracking_errors,
)
from wmrjax.fuzzy import LABELS, PAPER_RULE_LABELS, paper_engine

plt.rcParams.update({"figure.dpi": 80, "axes.grid": True, "grid.alpha": 0.3})
P = W.RobotParams()          # the defaults of MODEL.md (the paper gives no numbers)
P0 = P.replace(c_w=0.0)      # the same robot without friction
print(P)

# %% [markdown]
# ## 1. Conventions
#
# | symbol | meaning | default |
# |---|---|---|
# | `X, Y` | CoM position, world frame | |
# | `θ` (the paper's ψ) | heading, counter-clockwise; **θ = 0 faces +Y** | |
# | `f = (−sin θ, cos θ)` | the robot's forward direction | |
# | `n = (−cos θ, −sin θ)` | `f` turned by +90° (points to the robot's left) | |
# | `a` | CoM distance ahead of the axle midpoint, along `f` | 0.1 m |
# | `l` (the paper's `b`) | half the distance between the wheels | 3.9596 R = 0.198 m |
# | `R` | wheel radius | 0.05 m |
# | `M`, `I_z`, `I` | mass, body yaw inertia about the CoM, spin inertia of one wheel | 10 kg, 1 kg m², 0.005 kg m² |
# | `T = (T_R, T_L)` | right and left wheel torques | |
#
# The state is `(X, Y, θ, Ẋ, Ẏ)`: the heading rate is not a state, the rolling constraint
# fixes it. The drawing shows the robot from above at θ = 0 and at θ = 35°; the right
# wheel is on the `−n` side.

# %%
from matplotlib.patches import Arc, Circle, Polygon


def box(center, along, half_len, half_wid, **kw):
    """A rectangle centred at ``center`` with its long side along the unit vector ``along``."""
    side = np.array([-along[1], along[0]])
    corners = [center + s1 * half_len * along + s2 * half_wid * side
               for s1, s2 in ((1, 1), (1, -1), (-1, -1), (-1, 1))]
    return Polygon(corners, closed=True, **kw)


def draw_robot(ax, theta, p=P, X=0.0, Y=0.0):
    f = np.array([-np.sin(theta), np.cos(theta)])
    n = np.array([-np.cos(theta), -np.sin(theta)])
    q = np.array([X, Y])
    o = q - p.a * f                                   # axle midpoint
    ax.add_patch(box(o + 0.06 * f, f, 0.2, p.l - 0.035, fc="0.93", ec="0.5"))
    for side, name in ((-1, "right\nwheel"), (1, "left\nwheel")):
        c = o + side * p.l * n
        ax.add_patch(box(c, f, p.R, 0.018, fc="0.25", ec="k"))
        ax.text(*(c + side * 0.1 * n), name, ha="center", va="center", fontsize=8)
    ax.add_patch(Circle(o + 0.21 * f, 0.02, fc="none", ec="0.5", ls="--"))
    ax.annotate("caster (not modelled)", o + 0.21 * f, o + 0.33 * f - 0.2 * n, fontsize=7,
                color="0.4", ha="center", arrowprops=dict(arrowstyle="-", color="0.6"))
    ax.plot(*np.stack([o - p.l * n, o + p.l * n]).T, "k-", lw=1.5)          # the axle
    ax.plot(*o, "ks", ms=5)
    ax.annotate("axle midpoint", o, o - 0.13 * f + 0.08 * n, fontsize=7, ha="center",
                arrowprops=dict(arrowstyle="-", color="0.4"))
    ax.plot(*q, "o", color="tab:red", ms=8)
    ax.text(*(q - 0.09 * n + 0.02 * f), "CoM", color="tab:red", fontsize=9, ha="center")
    ax.annotate("", q, o, arrowprops=dict(arrowstyle="<->", color="tab:red",
                                          shrinkA=0, shrinkB=0))
    ax.text(*((o + q) / 2 - 0.035 * n), "a", color="tab:red", fontsize=10, ha="center",
            va="center")
    for vec, lab, col in ((f, "f", "tab:blue"), (n, "n", "tab:green")):
        ax.annotate("", q + 0.3 * vec, q, arrowprops=dict(arrowstyle="-|>", color=col, lw=2))
        ax.text(*(q + 0.34 * vec + 0.03 * np.array([-vec[1], vec[0]])), lab, color=col,
                fontsize=12, ha="center", va="center")
    if abs(theta) > 1e-9:
        ax.plot([X, X], [Y, Y + 0.42], ":", color="0.3")                    # +Y direction
        ax.add_patch(Arc(q, 0.5, 0.5, theta1=90, theta2=90 + np.degrees(theta), color="k"))
        mid = np.radians(90 + np.degrees(theta) / 2)
        ax.text(X + 0.29 * np.cos(mid), Y + 0.29 * np.sin(mid), "θ", fontsize=12)
    ax.annotate("", (-0.43, -0.33), (-0.53, -0.33), arrowprops=dict(arrowstyle="-|>"))
    ax.annotate("", (-0.53, -0.23), (-0.53, -0.33), arrowprops=dict(arrowstyle="-|>"))
    ax.text(-0.41, -0.33, "X", va="center")
    ax.text(-0.53, -0.21, "Y", ha="center")
    ax.set(xlim=(-0.56, 0.56), ylim=(-0.4, 0.5), aspect="equal", xticks=[], yticks=[],
           title=f"θ = {np.degrees(theta):.0f}°" + ("  (faces +Y)" if theta == 0 else ""))
    ax.grid(False)


fig, axes = plt.subplots(1, 2, figsize=(11, 5))
draw_robot(axes[0], 0.0)
draw_robot(axes[1], np.radians(35))
plt.show()

# %% [markdown]
# ## 2. Kinematics: the paper's eq. 1 is not a rigid-body map
#
# The axle midpoint `o = q − a f` cannot slip sideways, so it moves along `f` with the
# forward speed `v`: `ȯ = v f`. Differentiating `q = o + a f(θ)`, with `df/dθ = n` and
# `θ̇ = ω`:
#
# `q̇ = v f + a ω n`, a map `(v, ω) → (Ẋ, Ẏ)` with matrix `[f, a n]` and determinant `a`
# (constant).
#
# The paper's eq. 1 prints the matrix `[[sin ψ, −a cos ψ], [cos ψ, −a sin ψ]]`. Its second
# column is `a n`, right; its first column `(sin ψ, cos ψ)` is `f` with the sign of one
# entry flipped, and it makes the determinant `a (cos²ψ − sin²ψ) = a cos 2ψ`, which
# vanishes at ψ = 45°. There the map `(v, ω) → (Ẋ, Ẏ)` would be singular and some CoM
# velocities unreachable, while for the real robot (`a ≠ 0`) every CoM velocity comes
# from exactly one `(v, ω)`; that is what makes a Cartesian CoM model possible at all.
# The argument does not depend on the heading convention: in any convention a rigid
# body's matrix is `[f, a n]` with `f`, `n` perpendicular unit vectors, and its
# determinant is `±a`, a constant. (Eq. 2, `ω = ψ̇/a`, is a typo too: eq. 1's own last row
# says `ψ̇ = ω`.) Below, autodiff differentiates `q = o + a f(θ)` to get the rigid-body
# matrix, and the library's inverse map `quasi_velocities` and its slip check
# `axle_lateral_velocity` are checked on random states.

# %%
def f_of(theta):
    return jnp.array([-jnp.sin(theta), jnp.cos(theta)])


def com_velocity(theta, u, p=P):
    """CoM velocity for quasi-velocities u = (v, omega): differentiate q = o + a f(theta)
    along the motion (o' = v f, theta' = omega)."""
    v, omega = u
    _, qdot = jax.jvp(lambda o, th: o + p.a * f_of(th), (jnp.zeros(2), theta),
                      (v * f_of(theta), omega))
    return qdot


def paper_eq1(psi, p=P):
    return jnp.array([[jnp.sin(psi), -p.a * jnp.cos(psi)], [jnp.cos(psi), -p.a * jnp.sin(psi)]])


angles = jnp.linspace(0, 2 * np.pi, 361)
rigid = jax.vmap(lambda th: jax.jacfwd(lambda u: com_velocity(th, u))(jnp.zeros(2)))(angles)
det_rigid = jnp.linalg.det(rigid)
det_paper = jnp.linalg.det(jax.vmap(paper_eq1)(angles))
print(f"rigid body: det = {float(det_rigid.min()):.6f} .. {float(det_rigid.max()):.6f} "
      f"(a = {P.a})")
print(f"paper eq. 1: det = a cos 2psi, max |difference| = "
      f"{float(jnp.max(jnp.abs(det_paper - P.a * jnp.cos(2 * angles)))):.1e}")

# the library's inverse map and the no-slip condition, on random states
key = jax.random.PRNGKey(0)
th, v, om = jax.random.normal(key, (3, N_RANDOM)) * jnp.array([[3.0], [0.5], [2.0]])
qdot = jax.vmap(lambda t, vv, oo: com_velocity(t, (vv, oo)))(th, v, om)
v2, om2 = D.quasi_velocities(P, th, qdot)
states = jnp.concatenate([jnp.zeros((N_RANDOM, 2)), th[:, None], qdot], 1)
print(f"quasi_velocities inverts it: max error {float(jnp.max(jnp.abs(v2 - v))):.1e} m/s, "
      f"{float(jnp.max(jnp.abs(om2 - om))):.1e} rad/s; axle lateral velocity "
      f"{float(jnp.max(jnp.abs(D.axle_lateral_velocity(P, states)))):.1e} m/s")

fig, ax = plt.subplots(figsize=(7, 3))
ax.plot(np.degrees(angles), det_rigid, label="rigid body  [f, a n]")
ax.plot(np.degrees(angles), det_paper, "--", label="paper's eq. 1: a cos 2ψ")
ax.axhline(0, color="k", lw=0.5)
ax.set(xlabel="heading (deg)", ylabel="determinant (m)", xticks=range(0, 361, 45))
ax.legend()
plt.show()

# %% [markdown]
# ## 3. Friction: the paper's "C q̇" adds energy; friction on the wheels does not
#
# Eq. 4 is `T = M(θ) q̈ + V(θ, q̇) + C q̇ + D`. The power the motors put in is `T · φ̇`, with
# `φ̇ = (φ̇_R, φ̇_L)` the wheel rates (checked below: the kinetic energy changes at exactly
# that rate). A constant 2×2 `C` acting on the CoM velocity therefore removes power
# `(C q̇) · φ̇ = q̇ᵀ Cᵀ W(θ) q̇`, where `φ̇ = W(θ) q̇`; `W` is not positive definite, so for
# some motions this "friction" *feeds* energy in. wmrjax reads the term as what it must
# mean physically: viscous friction on each wheel, torque `−c_w φ̇`, removing power
# `c_w |φ̇|² ≥ 0`.
#
# Three zero-torque runs from the same state (0.5 m/s forward, turning at 1 rad/s):
# no friction (energy constant), the paper's literal `C q̇` with `C = 0.3 I` (implemented
# here, it is not in the library), and the library's wheel friction with `c_w = 0.3 R`
# (0.3 N m per m/s of forward speed on each wheel, the size of the literal term).

# %%
C_LIT = 0.3 * jnp.eye(2)    # the paper's C, N m per (m/s) of CoM velocity


def literal_friction_derivative(p, x, C):
    """State derivative with zero torque and the paper's literal 'C qdot' term."""
    theta, qd = x[2], x[3:5]
    qdd = jnp.linalg.solve(D.mass_matrix(p, theta), -D.velocity_terms(p, theta, qd) - C @ qd)
    _, omega = D.quasi_velocities(p, theta, qd)
    return jnp.concatenate([qd, omega[None], qdd])


def rk4_run(deriv, x0, n, h=DT):
    def step(x, _):
        k1 = deriv(x)
        k2 = deriv(x + h / 2 * k1)
        k3 = deriv(x + h / 2 * k2)
        k4 = deriv(x + h * k3)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        return x, x
    _, xs = jax.lax.scan(step, x0, None, length=n)
    return jnp.concatenate([x0[None], xs])


def state_from(theta, v, omega, p=P):
    return jnp.concatenate([jnp.zeros(2), jnp.array([theta]), com_velocity(theta, (v, omega), p)])


x0 = state_from(0.0, 0.5, 1.0)
n_e = int(round(T_ENERGY / DT))


def open_loop(torque, state0, p=P0):
    """An open-loop run of T_OPEN s; torque and parameters are traced, so every call
    reuses one compiled rollout."""
    return W.rollout(OpenLoopTorque(), TorqueGains(torque=torque), p, ref, t_final=T_OPEN,
                     dt=DT, state0=state0)


ref = W.paper_reference(P)            # unused by open-loop runs, but rollout needs one

# with C = 0 the hand-written derivative is the library's frictionless one
x_test = jnp.array([0.3, -0.2, 0.7, 0.4, -0.1])
assert jnp.allclose(literal_friction_derivative(P0, x_test, 0 * C_LIT),
                    D.state_derivative(P0, x_test, jnp.zeros(2)), atol=1e-12)
# and the energy changes at the rate T . phidot (random state and torque)
T_test = jnp.array([0.7, -0.3])
dE = jax.grad(lambda s: D.kinetic_energy(P0, s))(x_test) @ D.state_derivative(P0, x_test, T_test)
print(f"dE/dt = {float(dE):.12f} W,  T . phidot = "
      f"{float(T_test @ D.wheel_rates(P0, x_test[2], x_test[3:5])):.12f} W")

runs = {
    "no friction (library, c_w = 0)": open_loop((0.0, 0.0), x0).state[:n_e],
    "paper's literal C q̇, C = 0.3 I": rk4_run(lambda x: literal_friction_derivative(P0, x, C_LIT),
                                               x0, n_e)[:-1],
    "wheel friction (library, c_w = 0.3 R)": open_loop((0.0, 0.0), x0,
                                                       P0.replace(c_w=0.3 * P.R)).state[:n_e],
}
t_e = np.arange(n_e) * DT
fig, axes = plt.subplots(1, 2, figsize=(11, 3.5))
for name, xs in runs.items():
    E = np.asarray(D.kinetic_energy(P0, xs))
    print(f"{name:40s} E: {E[0]:.3f} J -> {E[-1]:.3f} J "
          f"(max |dE| per step {np.max(np.abs(np.diff(E))):.1e} J)")
    axes[0].plot(t_e, E, label=name)
axes[0].set(xlabel="t (s)", ylabel="kinetic energy (J)", yscale="log")
axes[0].legend(fontsize=8)

# W(theta) = d phidot / d qdot; the power the literal term takes out is -qdot^T C^T W qdot
Wmat = jax.vmap(lambda t: jax.jacfwd(lambda qd: D.wheel_rates(P0, t, qd))(jnp.zeros(2)))(angles)
eig = jnp.linalg.eigvalsh(0.5 * (jnp.swapaxes(Wmat, 1, 2) + Wmat))
axes[1].plot(np.degrees(angles), eig[:, 0], label="smallest")
axes[1].plot(np.degrees(angles), eig[:, 1], label="largest")
axes[1].axhline(0, color="k", lw=0.5)
axes[1].set(xlabel="heading θ (deg)", ylabel="eigenvalues of sym(W) (rad/m)",
            title="W(θ) is indefinite at every heading")
axes[1].legend()
plt.tight_layout()
plt.show()

# %% [markdown]
# The literal term multiplies the energy by about ten in three seconds, with no torque
# applied (MODEL.md reports 2.2 J → 31 J for its initial state). The symmetric part of
# `W` has one negative eigenvalue at every heading, so there is always a direction of
# motion that the literal `C q̇` accelerates. The wheel friction decays the energy
# monotonically, and without friction the energy stays constant to rounding.
#
# ## 4. The reference heading ψ_d cannot be reached: δ* = −2 atan(a / 50R)
#
# Eq. 34 defines the position reference through ψ_d(t) (in closed form it is a circle of
# radius 2.502 m through the origin, closed at t = 39.59 s). The paper then plots
# "orientation error ψ_d − ψ". But a robot whose CoM follows `q_d` exactly has no freedom
# left in its heading: the rolling constraint fixes `θ̇ = n(θ) · q̇_d / a`, the zero
# dynamics. With `δ = θ − ψ_d` and eq. 34's `A = a`, `B = 50 R`,
# `dδ/dψ = −(A cos δ + B sin δ)/a − 1`, which drives δ to `δ* = −2 atan(a/B) = −0.0800`
# rad, not 0. (δ = 0 would be a rest point only for `a = −A`, a CoM *behind* the axle,
# and an unstable one.)
#
# Below: the model heading by integrating the zero dynamics (`wmrjax.plant.reference.model_heading`),
# in closed form (`PaperReference.model_heading_closed_form`), and the heading of a real
# closed-loop run (feedback linearization on the nominal plant, whose position error is
# below a micrometre) all settle at δ*.

# %%
delta_star = -2 * np.arctan(P.a / (50 * P.R))
t_ref = jnp.arange(0, 40.0, 0.01)
psi = ref.heading(t_ref)
theta_ode = W.reference.model_heading(ref, t_ref, P.a)
theta_cf = ref.model_heading_closed_form(t_ref, P.a)
fl = W.rollout(FeedbackLinearization(), FLGains(), P, ref, t_final=40.0, dt=DT)
print(f"delta* = {delta_star:.5f} rad; at t = 39.99 s: ODE {float(theta_ode[-1] - psi[-1]):.5f}, "
      f"closed form {float(theta_cf[-1] - psi[-1]):.5f}, FL robot "
      f"{float(fl.state[-1, 2] - fl.reference.heading[-1]):.5f}; max |ODE - closed form| = "
      f"{float(jnp.max(jnp.abs(theta_ode - theta_cf))):.1e} rad; FL's RMS position error "
      f"{float(metrics.rms_position_error(fl)):.1e} m")
for a_sign in (+1, -1):
    A, B = ref.A, ref.B
    print(f"a = {a_sign * P.a:+.1f} m: d delta/d psi at delta = 0 is "
          f"{float(-(A * 1 + B * 0) / (a_sign * P.a) - 1):+.3f}")

fig, ax = plt.subplots(figsize=(8, 3.5))
ax.plot(t_ref, theta_ode - psi, label="zero dynamics (ODE)")
ax.plot(t_ref, theta_cf - psi, "--", label="closed form")
ax.plot(fl.t[::50], (fl.state[:, 2] - fl.reference.heading)[::50], ":", lw=2,
        label="FL robot on the nominal plant")
ax.axhline(delta_star, color="k", lw=0.8)
ax.text(30, delta_star + 0.004, "δ* = −2 atan(a / 50R)")
ax.set(xlabel="t (s)", ylabel="θ − ψ_d (rad)")
ax.legend()
plt.show()

# %% [markdown]
# So "orientation error" must say which heading it is measured against. wmrjax records
# both: `traj.reference.heading` (the paper's ψ_d) and `traj.heading_model` (the heading
# consistent with the model); `wmrjax.analysis.metrics.heading_error(traj, "paper" | "model")`.
# Against ψ_d, even a perfect tracker shows +0.08 rad forever.
#
# ## 5. Table I: the last row "PL" is PB
#
# Table I has rows NB, NM, NS, Z, PS, PM and **PL**; Fig. 4 defines no set "PL". The table
# is odd-symmetric, `rule(s, ṡ) = −rule(−s, −ṡ)` (mirror both inputs, negate the output),
# and that symmetry holds for all 49 entries exactly when the last row is read as PB,
# the mirror of NB. The table also says `u_f > 0` when `s < 0`, which is why the reaching
# term is `u_r = −K_f u_f` (eq. 32): it then has the sign of `s` and pushes `s` to 0.

# %%
neg = {lab: LABELS[len(LABELS) - 1 - i] for i, lab in enumerate(LABELS)}
header = "s \\ ṡ | " + " | ".join(LABELS)
print(header)
for i, row in enumerate(PAPER_RULE_LABELS):
    name = LABELS[i] if i < 6 else "PB (printed PL)"
    print(f"{name:5s} | " + " | ".join(f"{x:2s}" for x in row))
odd = all(PAPER_RULE_LABELS[i][j] == neg[PAPER_RULE_LABELS[6 - i][6 - j]]
          for i in range(7) for j in range(7))
print("odd symmetry rule(i, j) = -rule(6-i, 6-j) for all 49 entries:", odd)

engine = paper_engine()
s = jnp.linspace(-1.2, 1.2, 121)
S, DS = jnp.meshgrid(s, s, indexing="ij")
U = engine(S, DS)
U_smooth = engine.smooth(S, DS, temperature=0.05)
odd_err = float(jnp.max(jnp.abs(U + U[::-1, ::-1])))
print(f"u_f(-s, -sdot) = -u_f(s, sdot): max error {odd_err:.1e}; "
      f"u_f range [{float(U.min()):.4f}, {float(U.max()):.4f}] (8/9 = {8 / 9:.4f}); "
      f"u_f(s < 0, sdot = 0) > 0: {bool(jnp.all(U[:60, 60] > 0))}")
print(f"smooth engine at temperature 0.05: max |smooth - exact| = "
      f"{float(jnp.max(jnp.abs(U_smooth - U))):.3f}")

fig, axes = plt.subplots(1, 2, figsize=(12, 4.5), constrained_layout=True)
for ax, Z, title in ((axes[0], U, "exact engine u_f(s, ṡ)"),
                     (axes[1], U_smooth, "smooth engine, temperature 0.05")):
    cs = ax.contourf(S, DS, Z, levels=21, cmap="RdBu_r", vmin=-0.9, vmax=0.9)
    ax.set(xlabel="s (normalised)", ylabel="ṡ (normalised)", title=title, aspect="equal")
fig.colorbar(cs, ax=axes, shrink=0.8)
plt.show()

# %% [markdown]
# ## 6. Eq. 25: `M⁻¹` should be `M`
#
# From eq. 24, on the nominal model `ṡ = K_p ė + K_i e + K_d (q̈_d − q̈)` with
# `q̈ = M⁻¹ (T − V − C q̇)`. Setting `ṡ = 0` and solving for `T` gives
#
# `T_eq = M (q̈_d + K_d⁻¹ (K_p ė + K_i e)) + V + C q̇`,
#
# while eq. 25 prints `T_eq = M⁻¹ [K_d⁻¹ K_p ė + K_d⁻¹ K_i e + q̈_d + C q̇ + V]`. The
# printed form does not even have units of torque: the bracket adds accelerations to
# torques, and `M⁻¹` turns torques into accelerations. Below, both versions run as small
# custom controllers (any `Controller` subclass works with `rollout`) on the nominal
# plant, starting on the reference, with no reaching term. With the derived form `s`
# stays at the 10⁻⁴ level (or below) that the zero-order hold of the torque over each
# 1 ms sample leaves (the reference accelerates while the torque is held) and the robot
# tracks to a fraction of a micrometre; with the printed form `s` and the error grow by
# four to five orders of magnitude. The library's
# `SlidingModeController` is the derived form plus the reaching term (checked at the end
# with a negligible `ρ`).

# %%
@dataclasses.dataclass(frozen=True)
class EquivalentControl(Controller):
    """SMC's equivalent control alone: eq. 25 as printed (literal=True) or as derived."""

    name = "equivalent_control"
    literal: bool = False

    def default_gains(self):
        return SMCGains()

    def init(self, gains, nominal, meas, ref, dt):
        return jnp.zeros(2, meas.dtype)          # the integral of e

    def step(self, gains, e_int, nominal, meas, ref, dt):
        e, edot = tracking_errors(meas, ref)
        qdd_cmd = ref.qdd + (gains.kp * edot + gains.ki * e) / gains.kd
        if self.literal:       # M^-1 [K_d^-1 K_p edot + K_d^-1 K_i e + qdd_d + C qdot + V]
            theta, qd = meas[2], meas[3:5]
            bracket = (qdd_cmd + D.friction_torque(nominal, theta, qd)
                       + D.velocity_terms(nominal, theta, qd))
            torque = jnp.linalg.solve(D.mass_matrix(nominal, theta), bracket)
        else:                  # M (qdd_d + K_d^-1 (K_p edot + K_i e)) + V + F
            torque = computed_torque(nominal, meas, qdd_cmd)
        s = gains.kp * e + gains.ki * e_int + gains.kd * edot
        return torque, e_int + e * dt, {"s": s}


fig, axes = plt.subplots(1, 2, figsize=(11, 3.5))
for literal, style in ((False, "-"), (True, "--")):
    tr = W.rollout(EquivalentControl(literal=literal), SMCGains(), P, ref, t_final=T_EQ25, dt=DT)
    err = np.linalg.norm(np.asarray(tr.position_error), axis=1)
    s_norm = np.linalg.norm(np.asarray(tr.signals["s"]), axis=1)
    label = "eq. 25 as printed (M⁻¹)" if literal else "derived (M)"
    print(f"{label:26s} max |s| = {s_norm.max():.2e}, max |q_d - q| = {err.max():.2e} m, "
          f"diverged: {bool(tr.diverged)}")
    axes[0].semilogy(tr.t, np.maximum(err, 1e-16), style, label=label)
    axes[1].semilogy(tr.t, np.maximum(s_norm, 1e-16), style, label=label)
axes[0].set(xlabel="t (s)", ylabel="|q_d − q| (m)")
axes[1].set(xlabel="t (s)", ylabel="|s|")
axes[0].legend()
plt.tight_layout()
plt.show()

smc = W.rollout(SlidingModeController(switch="saturation"), SMCGains(rho=1e-9), P, ref,
                t_final=T_EQ25, dt=DT)
eq = W.rollout(EquivalentControl(), SMCGains(), P, ref, t_final=T_EQ25, dt=DT)
print(f"library SMC with rho = 1e-9 vs the derived equivalent control: max torque difference "
      f"{float(jnp.max(jnp.abs(smc.torque - eq.torque))):.1e} N m")

# %% [markdown]
# ## 7. Open-loop experiments
#
# Three checks with the open-loop torque controller, no friction, in closed form from the
# quasi-velocity equations of MODEL.md,
# `m_v v̇ − M a ω² = (T_R + T_L)/R` and `J ω̇ + M a v ω = l (T_R − T_L)/R`, with
# `m_v = M + 2I/R²` and `J = I_z + M a² + 2 I l²/R²`:
#
# 1. **Equal torques** `T_R = T_L = τ` from rest: ω stays 0, a straight line along +Y,
#    `v̇ = 2τ / (R m_v)`.
# 2. **Opposite torques** `T_R = −T_L = τ` from rest: a differential drive with its CoM on
#    the axle would spin in place. Here the CoM is ahead of the axle, and `m_v v̇ = M a ω²
#    ≥ 0`: while it spins the robot also rolls forward, and the axle midpoint drifts.
# 3. **A spin turning into forward motion**: zero torque, start spinning at ω₀ with v = 0.
#    Energy `½ m_v v² + ½ J ω²` is conserved while `J ω̇ = −M a v ω` brakes the spin: the
#    spin's energy goes into forward motion, `v → √(J ω₀² / m_v)`.

# %%
m_v = P.M + 2 * P.Iw / P.R**2
J = P.Iz + P.M * P.a**2 + 2 * P.Iw * P.l**2 / P.R**2
tau = 0.05
rest = jnp.zeros(5)
n_t = int(round(T_TORQUE / DT))


def first(tr, n):
    """The first n samples of a trajectory's time series."""
    return dataclasses.replace(tr, t=tr.t[:n], state=tr.state[:n], torque=tr.torque[:n])


def axle_path(tr, p=P0):
    th = np.asarray(tr.state[:, 2])
    return np.asarray(tr.state[:, :2]) - p.a * np.stack([-np.sin(th), np.cos(th)], 1)


straight = first(open_loop((tau, tau), rest), n_t)
v_s, om_s = D.quasi_velocities(P0, straight.state[:, 2], straight.state[:, 3:5])
print(f"1. equal torques: max |X| = {float(jnp.max(jnp.abs(straight.state[:, 0]))):.1e} m, "
      f"max |theta| = {float(jnp.max(jnp.abs(straight.state[:, 2]))):.1e} rad, "
      f"max |v - 2 tau t/(R m_v)| = "
      f"{float(jnp.max(jnp.abs(v_s - 2 * tau * straight.t / (P.R * m_v)))):.1e} m/s")

spin = first(open_loop((tau, -tau), rest), n_t)
v_o, om_o = (np.asarray(x) for x in D.quasi_velocities(P0, spin.state[:, 2], spin.state[:, 3:5]))
vdot = np.gradient(v_o, DT)
print(f"2. opposite torques: v >= 0 throughout: {bool(np.all(v_o >= -1e-15))}; "
      f"after {T_TORQUE:g} s v = {v_o[-1]:.3f} m/s, the axle midpoint moved "
      f"{np.linalg.norm(axle_path(spin)[-1]):.3f} m; max |vdot - M a omega^2 / m_v| = "
      f"{np.max(np.abs(vdot - P.M * P.a * om_o**2 / m_v)[2:-2]):.1e} m/s^2 (finite differences)")

omega0 = 2.0
coast = open_loop((0.0, 0.0), state_from(0.0, 0.0, omega0, P0))
v_c, om_c = (np.asarray(x) for x in D.quasi_velocities(P0, coast.state[:, 2], coast.state[:, 3:5]))
E_c = np.asarray(D.kinetic_energy(P0, coast.state))
print(f"3. coasting spin: v({T_OPEN:g} s) = {v_c[-1]:.5f} m/s (limit sqrt(J w0^2/m_v) = "
      f"{np.sqrt(J * omega0**2 / m_v):.5f}), omega = {om_c[-1]:.1e} rad/s, energy drift "
      f"{np.ptp(E_c):.1e} J")
lat = max(float(jnp.max(jnp.abs(D.axle_lateral_velocity(P0, tr.state))))
          for tr in (straight, spin, coast))
print(f"the axle midpoint never slips sideways: max lateral velocity {lat:.1e} m/s")

fig, axes = plt.subplots(2, 3, figsize=(14, 7.5))
ax = axes[0, 0]
ax.plot(*np.asarray(straight.state[:, :2]).T)
ax.set(xlabel="X (m)", ylabel="Y (m)", xlim=(-0.5, 0.5), title="1. equal torques: CoM path")
ax = axes[0, 1]
ax.plot(*np.asarray(spin.state[:, :2]).T, label="CoM")
ax.plot(*axle_path(spin).T, "--", label="axle midpoint")
ax.plot(*axle_path(spin)[0], "ks")
ax.set(xlabel="X (m)", ylabel="Y (m)", aspect="equal", title="2. opposite torques: paths")
ax.legend()
ax = axes[0, 2]
ax.plot(*np.asarray(coast.state[:, :2]).T)
ax.set(xlabel="X (m)", ylabel="Y (m)", aspect="equal", title="3. coasting spin: CoM path")
axes[1, 0].plot(straight.t, v_s, label="v (simulated)")
axes[1, 0].plot(straight.t, 2 * tau * straight.t / (P.R * m_v), ":", lw=3, label="2τt / (R m_v)")
axes[1, 0].set(xlabel="t (s)", ylabel="m/s")
axes[1, 0].legend()
axes[1, 1].plot(spin.t, v_o, label="v (m/s)")
axes[1, 1].plot(spin.t, om_o / 10, label="ω / 10 (rad/s)")
axes[1, 1].set(xlabel="t (s)", title="it rolls forward while it turns")
axes[1, 1].legend()
axes[1, 2].plot(coast.t, v_c, label="v (m/s)")
axes[1, 2].plot(coast.t, om_c, label="ω (rad/s)")
axes[1, 2].axhline(np.sqrt(J * omega0**2 / m_v), color="k", ls=":", label="√(J ω₀² / m_v)")
axes[1, 2].plot(coast.t, E_c, "--", label="energy (J)")
axes[1, 2].set(xlabel="t (s)", title="the spin turns into forward motion")
axes[1, 2].legend()
plt.tight_layout()
plt.show()

# %% [markdown]
# All three behave as the closed forms say, to the accuracy of RK4 at a 1 ms step.
# The second is the one that surprises: with the CoM ahead of the axle, turning on the
# spot is impossible without a forward drift. Notebook 02 runs the paper's controllers on
# its reference.

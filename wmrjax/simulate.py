"""Single runs from the command line: ``python -m wmrjax.simulate --ctrl fl ...``.

Examples::

    python -m wmrjax.simulate --ctrl fl --kp 25 --kd 10 --offset 0.1,0 --t-final 40 \\
        --dt 0.001 --x64 --csv run.csv --plot run.png
    python -m wmrjax.simulate --ctrl torque --torque 0.05,-0.05 --state0 0,0,0,0,0
    python -m wmrjax.simulate --ctrl fsmc --engine exact --kf 0.6 --csv fsmc.csv

The CSV has one row per control sample from t = 0 with columns
``t,X,Y,theta,Xdot,Ydot,T_R,T_L,X_d,Y_d,psi_d,theta_model`` (SI units; ``T_R,T_L`` is the
torque applied from that sample on) followed by the controller's signals (e.g. ``s_X``).
"""

from __future__ import annotations

import csv
import sys
from typing import Any

from wmrjax.cli.parsing import OneLineParser, floats, run_cli

GAIN_OPTIONS = {
    # option: (field, help)
    "kp": ("kp", "proportional gain per axis (X[,Y]): FL 1/s^2; SMC/FSMC surface 1/s"),
    "kd": ("kd", "derivative gain per axis: FL 1/s; SMC/FSMC surface weight of edot (-)"),
    "ki": ("ki", "SMC/FSMC integral gain of the surface per axis, 1/s^2"),
    "rho": ("rho", "SMC reaching gain per axis (units of s per second)"),
    "phi": ("phi", "SMC boundary-layer width for --switch saturation|tanh (units of s)"),
    "kf": ("kf", "FSMC fuzzy output scale K_f per axis (units of s per second)"),
    "gs": ("g_s", "FSMC normalisation of s onto the universe [-1,1] (units of s)"),
    "gds": ("g_ds", "FSMC normalisation of sdot onto [-1,1] (units of s per second)"),
    "tau-ds": ("tau_ds", "FSMC low-pass time constant of sdot, s"),
    "temperature": ("temperature", "temperature of the smooth variants (training only)"),
}


def build_parser() -> OneLineParser:
    p = OneLineParser(prog="python -m wmrjax.simulate",
                      description="Simulate one closed-loop run of the wheeled mobile robot.")
    p.add_argument("--ctrl", default="fl", help="controller: fl, smc, fsmc or torque "
                   "(open-loop constant torque) [fl]")
    p.add_argument("--reference", default="paper",
                   help="reference path: paper (eq. 34), circle or figure8 [paper]")
    for opt, (_, text) in GAIN_OPTIONS.items():
        p.add_argument(f"--{opt}", type=floats(f"--{opt}", (1, 2), positive=True),
                       help=text + " (default: the controller's documented default)")
    p.add_argument("--switch", default="sign", help="SMC switching law: sign, saturation, tanh")
    p.add_argument("--engine", default="exact", help="FSMC fuzzy engine: exact or smooth")
    p.add_argument("--torque", type=floats("--torque", (2,)), default=(0.0, 0.0),
                   help="open-loop wheel torques T_R,T_L for --ctrl torque, N m [0,0]")
    p.add_argument("--offset", type=floats("--offset", (2,)), default=(0.0, 0.0),
                   help="initial CoM offset from q_d(0), dX,dY in m [0,0]")
    p.add_argument("--state0", type=floats("--state0", (5,)),
                   help="initial state X,Y,theta,Xdot,Ydot (m, m, rad, m/s, m/s); overrides "
                   "--offset [at rest on q_d(0), reference heading]")
    p.add_argument("--t-final", type=float, default=40.0, help="horizon, s [40]")
    p.add_argument("--dt", type=float, default=1e-3, help="RK4 integration step, s [0.001]")
    p.add_argument("--control-period", type=float, default=None,
                   help="controller sample period, s, a whole multiple of --dt [= dt]")
    p.add_argument("--x64", action="store_true", help="compute in float64 (default float32)")
    p.add_argument("--csv", help="write the run to this CSV file")
    p.add_argument("--plot", help="write a figure (path, errors, torques) to this PNG file")
    return p


def make_controller_and_gains(args: Any) -> tuple[Any, Any]:
    """The controller and gains the options describe (shared by the CLIs)."""
    from wmrjax.controllers import get_controller

    options: dict[str, Any] = {}
    if args.ctrl == "smc":
        options["switch"] = args.switch
    elif args.ctrl == "fsmc":
        options["engine"] = args.engine
    controller = get_controller(args.ctrl, **options)
    gains = controller.default_gains()
    changes = {}
    fields = set(gains.__dataclass_fields__)
    for opt, (field, _) in GAIN_OPTIONS.items():
        value = getattr(args, opt.replace("-", "_"), None)
        if value is None:
            continue
        if field not in fields:
            raise ValueError(f"--{opt} does not apply to --ctrl {args.ctrl}; its gains are "
                             f"{', '.join(sorted(fields))}")
        changes[field] = value if len(value) == 2 else value[0]
    if args.ctrl == "torque":
        changes["torque"] = args.torque
    import dataclasses

    return controller, dataclasses.replace(gains, **changes)


def write_csv_atomic(path: str, header: list[str], rows: Any) -> None:
    """Write a CSV atomically (see :func:`wmrjax.io.atomic_write_text`)."""
    import io

    from wmrjax.io.atomic import atomic_write_text

    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(header)
    w.writerows(rows)
    atomic_write_text(path, buf.getvalue())


def trajectory_table(traj: Any) -> tuple[list[str], Any]:
    import numpy as np

    cols = {
        "t": traj.t, "X": traj.state[:, 0], "Y": traj.state[:, 1], "theta": traj.state[:, 2],
        "Xdot": traj.state[:, 3], "Ydot": traj.state[:, 4], "T_R": traj.torque[:, 0],
        "T_L": traj.torque[:, 1], "X_d": traj.reference.q[:, 0], "Y_d": traj.reference.q[:, 1],
        "psi_d": traj.reference.heading, "theta_model": traj.heading_model,
    }
    for name, sig in traj.signals.items():
        sig = np.asarray(sig)
        if sig.ndim == 2 and sig.shape[1] == 2:
            cols[f"{name}_X"], cols[f"{name}_Y"] = sig[:, 0], sig[:, 1]
        else:
            cols[name] = sig
    data = np.stack([np.asarray(v, dtype=float) for v in cols.values()], -1)
    return list(cols), data


def plot_trajectory(traj: Any, path: str, title: str = "") -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    t = np.asarray(traj.t)
    fig, ax = plt.subplots(2, 2, figsize=(10, 8))
    ax[0, 0].plot(traj.reference.q[:, 0], traj.reference.q[:, 1], "k--", label="reference")
    ax[0, 0].plot(traj.state[:, 0], traj.state[:, 1], label="robot (CoM)")
    ax[0, 0].set(xlabel="X [m]", ylabel="Y [m]", title="path", aspect="equal")
    ax[0, 0].legend()
    err = np.asarray(traj.position_error)
    ax[0, 1].plot(t, err[:, 0], label="X_d - X")
    ax[0, 1].plot(t, err[:, 1], label="Y_d - Y")
    ax[0, 1].set(xlabel="t [s]", ylabel="error [m]", title="position error")
    ax[0, 1].legend()
    wrap = (np.asarray(traj.reference.heading - traj.state[:, 2]) + np.pi) % (2 * np.pi) - np.pi
    wrap_m = (np.asarray(traj.heading_model - traj.state[:, 2]) + np.pi) % (2 * np.pi) - np.pi
    ax[1, 0].plot(t, wrap, label="psi_d - theta (paper)")
    ax[1, 0].plot(t, wrap_m, label="theta_model - theta")
    ax[1, 0].set(xlabel="t [s]", ylabel="[rad]", title="orientation error")
    ax[1, 0].legend()
    ax[1, 1].plot(t, traj.torque[:, 0], label="T_R")
    ax[1, 1].plot(t, traj.torque[:, 1], label="T_L", alpha=0.7)
    ax[1, 1].set(xlabel="t [s]", ylabel="[N m]", title="wheel torques")
    ax[1, 1].legend()
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    import jax

    from wmrjax.runtime.cache import enable_compilation_cache

    enable_compilation_cache()
    if args.x64:
        jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    import numpy as np

    import wmrjax as W
    from wmrjax.sim.rollout import make_time_grid

    make_time_grid(args.t_final, args.dt, args.control_period)  # fail before compiling
    controller, gains = make_controller_and_gains(args)
    params = W.RobotParams()
    reference = W.get_reference(args.reference, params)
    if args.state0 is not None:
        state0 = jnp.asarray(args.state0)
    else:
        s = reference.sample(jnp.zeros(1))
        state0 = jnp.concatenate([s.q[0] + jnp.asarray(args.offset), s.heading, s.qd[0]])
    traj = W.rollout(controller, gains, params, reference, t_final=args.t_final, dt=args.dt,
                     control_period=args.control_period, state0=state0)
    err = np.hypot(*np.asarray(traj.position_error).T)
    print(f"{args.ctrl}: {traj.n_samples} samples, final |q_d - q| = {err[-1]:.3e} m, "
          f"RMS = {np.sqrt(np.mean(err**2)):.3e} m, peak |T| = "
          f"{float(np.max(np.abs(traj.torque))):.3e} N m"
          + (f", DIVERGED at t = {float(traj.diverged_at):.3f} s" if bool(traj.diverged) else ""))
    if args.csv:
        header, data = trajectory_table(traj)
        write_csv_atomic(args.csv, header, ([f"{v:.17g}" for v in row] for row in data))
    if args.plot:
        plot_trajectory(traj, args.plot, title=f"--ctrl {args.ctrl}")
    return 0


if __name__ == "__main__":
    sys.exit(run_cli(main, None, "python -m wmrjax.simulate"))

"""Single runs from the command line: ``python -m wmrjax.simulate --ctrl fl ...``.

Examples::

    python -m wmrjax.simulate --ctrl fl --kp 25 --kd 10 --offset 0.1,0 --t-final 40 \\
        --dt 0.001 --x64 --csv run.csv --plot run.png
    python -m wmrjax.simulate --ctrl torque --torque 0.05,-0.05 --state0 0,0,0,0,0
    python -m wmrjax.simulate --ctrl fsmc --engine exact --kf 0.6 --csv fsmc.csv
    python -m wmrjax.simulate --ctrl fsmc --robot pioneer3dx --reference figure8 --plot p3.png
    python -m wmrjax.simulate --ctrl fsmc --robot my_robot.toml --reference route.csv \
        --path-speed 0.3 --path-accel 0.5 --anti-windup clamp

A thin program over the library: the options build a controller and its gains
(:mod:`wmrjax.cli.flags`), :func:`wmrjax.rollout` runs them, the CSV is
:func:`wmrjax.io.tables.write_trajectory_csv` (one row per control sample from t = 0,
columns ``t,X,Y,theta,Xdot,Ydot,T_R,T_L,T_R_cmd,T_L_cmd,saturated,X_d,Y_d,psi_d,``
``theta_model`` in SI units, ``T_R,T_L`` the torques the actuators applied and
``T_R_cmd,T_L_cmd`` those the controller commanded, then with a sensing chain
(``--sensors``, ``--estimator``; a real robot's own) its estimate ``X_hat,...,Ydot_hat``,
then the controller's signals, e.g. ``s_X``) and the figure
:func:`wmrjax.plots.trajectory.plot_trajectory`.
"""

from __future__ import annotations

import dataclasses
import sys
from typing import Any

from wmrjax.cli.flags import add_controller_arguments, add_gain_arguments, add_robot_arguments
from wmrjax.cli.parsing import OneLineParser, floats, integer, run_cli, run_script

PROG = "python -m wmrjax.simulate"


def build_parser() -> OneLineParser:
    """The options of the program (``--help`` lists them with their units)."""
    p = OneLineParser(prog=PROG,
                      description="Simulate one closed-loop run of the wheeled mobile robot.")
    p.add_argument("--ctrl", default="fl", help="controller: fl, smc, fsmc or torque "
                   "(open-loop constant torque) [fl]")
    add_robot_arguments(p)
    p.add_argument("--allow-infeasible", action="store_true",
                   help="simulate a reference the robot cannot follow under its actuator "
                   "limits (a warning instead of an error)")
    add_gain_arguments(p)
    add_controller_arguments(p)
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
                   help="controller sample period, s, a whole multiple of --dt [the robot's, "
                   "else = dt]")
    p.add_argument("--seed", type=integer("--seed", 0), default=0,
                   help="PRNG seed of the sensors' noise (with --sensors other than ideal) [0]")
    p.add_argument("--x64", action="store_true", help="compute in float64 (default float32)")
    p.add_argument("--csv", help="write the run to this CSV file")
    p.add_argument("--plot", help="write a figure (path, errors, torques) to this PNG file")
    return p


def summary_line(ctrl: str, traj: Any) -> str:
    """The line the program prints: final and RMS position error, peak torque, divergence."""
    import numpy as np

    err = np.hypot(*np.asarray(traj.position_error).T)
    return (f"{ctrl}: {traj.n_samples} samples, final |q_d - q| = {err[-1]:.3e} m, "
            f"RMS = {np.sqrt(np.mean(err**2)):.3e} m, peak |T| = "
            f"{float(np.max(np.abs(traj.torque))):.3e} N m"
            + (f", saturated {100 * float(traj.saturated_fraction):.1f} % of samples"
               if traj.saturated is not None and bool(np.any(traj.saturated)) else "")
            + (f", DIVERGED at t = {float(traj.diverged_at):.3f} s"
               if bool(traj.diverged) else ""))


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    import jax

    from wmrjax.runtime.cache import enable_compilation_cache

    enable_compilation_cache()
    if args.x64:
        jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp

    import wmrjax as W
    from wmrjax.cli.flags import (
        controller_from_flags,
        gains_from_flags,
        reference_from_flags,
        robot_from_flags,
        with_anti_windup,
    )
    from wmrjax.montecarlo.ensemble import initial_state
    from wmrjax.plant.paths import check_path
    from wmrjax.robots.scaling import robot_gains
    from wmrjax.sim.rollout import make_time_grid

    robot = robot_from_flags(args)
    period = robot.control_period if args.control_period is None else args.control_period
    make_time_grid(args.t_final, args.dt, period)  # fail before compiling
    controller = controller_from_flags(args.ctrl, switch=args.switch, engine=args.engine)
    controller = with_anti_windup(controller, args.anti_windup, robot)
    gains = gains_from_flags(controller, args, base=robot_gains(controller, robot))
    if args.ctrl == "torque":
        gains = dataclasses.replace(gains, torque=args.torque)
    params = robot.params
    reference = reference_from_flags(args, robot)
    if args.ctrl != "torque":
        try:
            check_path(params, robot.actuators, reference, args.t_final,
                       where=f"--reference {args.reference!r} for --robot {robot.name!r}")
        except ValueError as err:
            if not args.allow_infeasible:
                raise ValueError(f"{err} (--allow-infeasible simulates it anyway)") from None
            print(f"warning: {err}", file=sys.stderr)
    if args.state0 is not None:
        state0 = jnp.asarray(args.state0)
    else:
        state0 = initial_state(reference, jnp.asarray([*args.offset, 0.0, 0.0, 0.0]))
    traj = W.rollout(controller, gains, params, reference, t_final=args.t_final, dt=args.dt,
                     control_period=period, state0=state0, actuators=robot.actuators,
                     heading_model=args.heading_model, sensing=robot.sensing,
                     sensor_key=jax.random.PRNGKey(args.seed))
    print(summary_line(args.ctrl, traj))
    if args.csv:
        from wmrjax.io.tables import write_trajectory_csv

        write_trajectory_csv(args.csv, traj)
    if args.plot:
        from wmrjax.plots.trajectory import plot_trajectory

        plot_trajectory(traj, title=f"--ctrl {args.ctrl}").savefig(args.plot, dpi=110)
    return 0


def cli(argv: list[str] | None = None) -> int:
    """:func:`main` with one-line errors: the exit status (2 for a bad option)."""
    return run_cli(main, argv, PROG)


def script() -> int:
    """``python -m wmrjax.simulate`` and the ``wmrjax-simulate`` console script: the programs'
    start-up (devices, XLA flags; before JAX starts), then :func:`cli`."""
    return run_script(main, PROG)


if __name__ == "__main__":
    sys.exit(script())

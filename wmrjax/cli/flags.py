"""The command-line flag tables, in one place: every program builds its options from here.

* :data:`GAIN_FLAGS`: ``--kp 25`` or ``--kp 25,20`` (one number, or one per axis X,Y) →
  a field of the controller's gains;
* :func:`add_controller_arguments` / :func:`controller_from_flags`: ``--switch`` (SMC's
  switching law) and ``--engine`` (FSMC's fuzzy engine) → the controller's static options;
* :func:`add_distributed_arguments` / :func:`distributed_options`: ``--devices``,
  ``--coordinator``, ``--num-processes``, ``--process-id`` → :mod:`wmrjax.runtime.distributed`;
* :func:`add_robot_arguments`: ``--robot NAME|FILE`` (:func:`robot_from_flags`),
  ``--reference NAME|FILE.csv`` with ``--path-speed`` / ``--path-accel``
  (:func:`reference_from_flags`), ``--anti-windup`` (:func:`with_anti_windup`),
  ``--heading-model``, ``--any-robot`` (:func:`check_gains_robot`);
* :func:`add_sensing_arguments` (part of the robot flags): ``--sensors ideal|robot|FILE``,
  ``--estimator``, ``--delay``, ``--hold`` → the robot's :class:`wmrjax.sensing.Sensing`
  (:func:`sensing_from_flags`, applied by :func:`robot_from_flags`).

A bad value is one line naming the flag, the value and what is allowed (exit status 2).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
from typing import Any

from wmrjax.cli.parsing import floats, integer
from wmrjax.runtime.distributed import ENV, DistributedOptions, resolve

__all__ = ["GAIN_FLAGS", "add_controller_arguments", "add_distributed_arguments",
           "add_gain_arguments", "add_robot_arguments", "add_sensing_arguments",
           "check_gains_robot", "check_reference_flag",
           "controller_from_flags", "distributed_options", "gains_from_flags",
           "reference_from_flags", "robot_from_flags", "sensing_from_flags",
           "with_anti_windup"]

#: ``--flag``: (field of the gains, help). Units per controller in the help text.
GAIN_FLAGS: dict[str, tuple[str, str]] = {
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

#: ``--flag``: (controller it applies to, static option of that controller).
CONTROLLER_FLAGS: dict[str, tuple[str, str]] = {
    "switch": ("smc", "switch"),
    "engine": ("fsmc", "engine"),
}


def add_gain_arguments(parser: argparse.ArgumentParser) -> None:
    """Add one ``--<gain>`` per :data:`GAIN_FLAGS` entry (positive numbers, 1 or 2)."""
    for flag, (_, text) in GAIN_FLAGS.items():
        parser.add_argument(f"--{flag}", type=floats(f"--{flag}", (1, 2), positive=True),
                            help=text + " (default: the controller's documented default)")


def add_controller_arguments(parser: argparse.ArgumentParser, *, switch: str | None = None,
                             engine: str | None = None, engine_flag: bool = True) -> None:
    """Add ``--switch`` (and ``--engine`` unless ``engine_flag=False``); ``None`` defaults
    leave the controller's own default (SMC: the paper's sign law; FSMC: the exact engine)."""
    from wmrjax.controllers.fsmc import ENGINES
    from wmrjax.controllers.switching import SWITCHING_LAWS

    parser.add_argument("--switch", default=switch,
                        help=f"SMC switching law: {', '.join(SWITCHING_LAWS)} [sign, the "
                        "paper's eq. 16]")
    if engine_flag:
        parser.add_argument("--engine", default=engine,
                            help=f"FSMC fuzzy engine: {', '.join(ENGINES)} [exact]")


def controller_from_flags(name: str, *, switch: str | None = None,
                          engine: str | None = None) -> Any:
    """The registry controller ``name`` with the static options the flags give (a flag
    that does not apply to ``name`` is ignored, so ``--ctrl fl,smc --switch tanh`` works).
    ``ValueError`` naming the flag, the value and what is allowed for a bad value."""
    from wmrjax.controllers import get_controller
    from wmrjax.controllers.fsmc import ENGINES
    from wmrjax.controllers.switching import SWITCHING_LAWS

    given = {"switch": switch, "engine": engine}
    allowed = {"switch": tuple(SWITCHING_LAWS), "engine": tuple(ENGINES)}
    options = {}
    for flag, (owner, option) in CONTROLLER_FLAGS.items():
        value = given[flag]
        if value is not None and value not in allowed[flag]:
            raise ValueError(f"--{flag}={value!r} is not allowed; allowed: "
                             f"{', '.join(allowed[flag])}")
        if owner == name and value is not None:
            options[option] = value
    return get_controller(name, **options)


def gains_from_flags(controller: Any, args: Any, base: Any = None) -> Any:
    """``base`` (default: the controller's documented gains) with the ``--<gain>`` flags of
    ``args`` applied; ``ValueError`` for a flag that is not one of this controller's gains."""
    gains = controller.default_gains() if base is None else base
    fields = {f.name for f in dataclasses.fields(gains)}
    changes = {}
    for flag, (field, _) in GAIN_FLAGS.items():
        value = getattr(args, flag.replace("-", "_"), None)
        if value is None:
            continue
        if field not in fields:
            raise ValueError(f"--{flag} does not apply to --ctrl {controller.name}; its gains "
                             f"are {', '.join(sorted(fields))}")
        changes[field] = value if len(value) == 2 else value[0]
    return dataclasses.replace(gains, **changes)


def add_distributed_arguments(parser: argparse.ArgumentParser, *,
                              devices: bool = True) -> None:
    """Add ``--devices`` (unless ``devices=False``), ``--coordinator``, ``--num-processes``
    and ``--process-id`` (checked by :func:`distributed_options` and
    :func:`wmrjax.runtime.sharding.ensemble_mesh`)."""
    if devices:
        parser.add_argument("--devices", type=integer("--devices"), default=None,
                            help="devices the runs are split over: the first N that JAX "
                            "sees (every process's, with --coordinator) [all]")
    parser.add_argument("--coordinator", default=None,
                        help="HOST:PORT of process 0 for a multi-process (multi-host) run, "
                        f"or 'auto' to let JAX detect the cluster [${ENV['coordinator']}; "
                        "none: one process]")
    parser.add_argument("--num-processes", type=integer("--num-processes"), default=None,
                        help=f"processes of a multi-process run [${ENV['num_processes']}]")
    parser.add_argument("--process-id", type=integer("--process-id"), default=None,
                        help="this process's index, 0 .. num-processes - 1 "
                        f"[${ENV['process_id']}]")


def distributed_options(args: Any) -> DistributedOptions:
    """:func:`wmrjax.runtime.distributed.resolve` of the flags
    :func:`add_distributed_arguments` added to a namespace."""
    return resolve(getattr(args, "coordinator", None), getattr(args, "num_processes", None),
                   getattr(args, "process_id", None))


# ------------------------------------------------------------------- robot and path flags
def add_robot_arguments(parser: argparse.ArgumentParser, *, reference: bool = True,
                        any_robot: bool = False, heading: bool = True) -> None:
    """``--robot NAME|FILE``, ``--anti-windup``, ``--heading-model`` and (unless
    ``reference=False``) ``--reference NAME|FILE.csv`` with ``--path-speed`` /
    ``--path-accel``; ``--any-robot`` for programs that read gains files."""
    from wmrjax.controllers.sliding_surface import ANTI_WINDUP
    from wmrjax.plant.reference import REFERENCES
    from wmrjax.robots.files import BUILTIN_ROBOTS
    from wmrjax.sim.rollout import HEADING_MODELS

    parser.add_argument("--robot", default="paper",
                        help=f"robot: a built-in ({', '.join(BUILTIN_ROBOTS)}) or a robot "
                        "file (.toml/.json: name, source, [params], [actuators], "
                        "control_period) [paper]")
    if reference:
        parser.add_argument("--reference", default="paper",
                            help=f"reference path: {', '.join(REFERENCES)} (scaled to the "
                            "robot), or a CSV file of t,X,Y samples or of X,Y waypoints "
                            "(with --path-speed and --path-accel) [paper]")
        parser.add_argument("--path-speed", type=float, default=None,
                            help="speed limit of a waypoint --reference file, m/s")
        parser.add_argument("--path-accel", type=float, default=None,
                            help="acceleration limit of a waypoint --reference file, m/s^2")
    parser.add_argument("--anti-windup", choices=ANTI_WINDUP, default=None,
                        help="SMC/FSMC integral anti-windup: none, or clamp (conditional "
                        "integration against the robot's actuator limits) [none]")
    if heading:
        parser.add_argument("--heading-model", choices=HEADING_MODELS, default="plant",
                            help="model heading of the heading error: the plant's a from the "
                            "robot's initial heading, or the nominal a [plant]")
    if any_robot:
        parser.add_argument("--any-robot", action="store_true",
                            help="use --gains tuned for another robot than --robot")
    add_sensing_arguments(parser)


def add_sensing_arguments(parser: argparse.ArgumentParser) -> None:
    """``--sensors``, ``--estimator``, ``--delay``, ``--hold``: what the controller sees
    (:class:`wmrjax.sensing.Sensing`); each changes the robot's own sensing."""
    from wmrjax.sensing.estimators import ESTIMATORS

    parser.add_argument("--sensors", default="robot",
                        help="sensors: robot (the robot file's [sensing]; the paper's robot: "
                        "ideal), ideal (the full state with the scenario's noise), "
                        "paper-realistic (encoders, gyro, 100 Hz mocap fix, EKF), or a "
                        "sensing file (.toml/.json with encoders, gyro, fix tables) [robot]")
    parser.add_argument("--estimator", choices=tuple(ESTIMATORS), default=None,
                        help="state estimator in the loop (default: the sensing's own; "
                        "passthrough for the paper's robot)")
    parser.add_argument("--delay", type=integer("--delay", 0), default=None,
                        help="measurement delay, whole control samples (default: the "
                        "sensing's own, 0 for the paper's robot)")
    parser.add_argument("--hold", type=integer("--hold", 1), default=None,
                        help="send the torque command every HOLD control samples and hold it "
                        "(default: the sensing's own, 1)")


def sensing_from_flags(args: Any, robot: Any) -> Any:
    """The :class:`wmrjax.sensing.Sensing` the flags ask for, starting from ``robot``'s (a
    ``ValueError`` naming the flag)."""
    from wmrjax.sensing.loop import SENSING_PRESETS, Sensing, load_sensing

    sensing = robot.sensing
    choice = getattr(args, "sensors", "robot")
    if choice in SENSING_PRESETS:
        sensing = SENSING_PRESETS[choice]
    elif choice != "robot":
        try:
            sensing = load_sensing(choice)
        except (OSError, ValueError) as err:
            raise ValueError(f"--sensors: {err}") from None
    changes = {}
    for flag in ("estimator", "delay", "hold"):
        value = getattr(args, flag, None)
        if value is not None:
            changes[flag] = value
    try:
        sensing = Sensing(sensors=sensing.sensors,
                          estimator=changes.get("estimator", sensing.estimator),
                          delay=changes.get("delay", sensing.delay),
                          hold=changes.get("hold", sensing.hold))
    except ValueError as err:
        flag = "--estimator" if "estimator" in changes else "--sensors"
        raise ValueError(f"{flag}: {err}") from None
    return sensing


def robot_from_flags(args: Any) -> Any:
    """The :class:`wmrjax.robots.Robot` of ``--robot``, with the sensing of ``--sensors``,
    ``--estimator``, ``--delay``, ``--hold`` (a ``ValueError`` naming the flag)."""
    from wmrjax.robots.select import resolve_robot

    try:
        robot = resolve_robot(args.robot)
    except ValueError as err:
        raise ValueError(f"--robot: {err}") from None
    sensing = sensing_from_flags(args, robot)
    if robot.control_period is not None:
        try:
            sensing.check(robot.control_period)
        except ValueError as err:
            raise ValueError(f"--sensors: {err}") from None
    return robot if sensing == robot.sensing else robot.replace(sensing=sensing)


def check_reference_flag(args: Any) -> None:
    """``--reference`` names a built-in reference or an existing file (a ``ValueError``
    otherwise); starts no JAX backend, unlike reading the file."""
    from wmrjax.plant.reference import REFERENCES

    if args.reference not in REFERENCES and not os.path.exists(args.reference):
        raise ValueError(f"--reference={args.reference!r} is neither a built-in reference nor "
                         f"a file; allowed: {', '.join(REFERENCES)}, or a CSV file of t,X,Y "
                         "samples or X,Y waypoints")


def reference_from_flags(args: Any, robot: Any) -> Any:
    """The reference of ``--reference`` for ``robot``: a built-in one scaled to it, or the
    CSV file's path (``--path-speed`` / ``--path-accel`` for waypoints)."""
    from wmrjax.plant.paths import read_path_csv
    from wmrjax.plant.reference import REFERENCES
    from wmrjax.robots.scaling import robot_reference

    check_reference_flag(args)
    if args.reference in REFERENCES:
        return robot_reference(args.reference, robot)
    try:
        return read_path_csv(args.reference, speed=args.path_speed, accel=args.path_accel)
    except ValueError as err:
        raise ValueError(f"--reference: {err}") from None


def check_gains_robot(path: str, record: Any, robot: Any, any_robot: bool) -> None:
    """Refuse a gains file tuned for another robot than ``robot`` unless ``--any-robot``:
    ``record`` is the file's ``"robot"`` entry (``None`` in files from before robot files:
    they were tuned for the paper's robot)."""
    if any_robot:
        return
    if record is None:
        if robot.name == "paper":
            return
        tuned_for = "the paper's robot (the file predates robot records)"
    elif robot.same_robot(record):
        return
    else:
        tuned_for = f"robot {record.get('name', '?')!r}" if isinstance(record, dict) \
            else "another robot"
    raise ValueError(f"--gains {path!r} was tuned for {tuned_for}, not for --robot "
                     f"{robot.name!r}; allowed: gains tuned for this robot, or --any-robot")


def with_anti_windup(controller: Any, choice: str | None, robot: Any) -> Any:
    """``controller`` with the ``--anti-windup`` ``choice`` (``None``: its own; ignored by
    controllers without the option) and the robot's limits for it to clamp against."""
    from wmrjax.robots.select import controller_for_robot

    if choice is not None and hasattr(controller, "anti_windup"):
        controller = controller.replace(anti_windup=choice)
    return controller_for_robot(controller, robot)

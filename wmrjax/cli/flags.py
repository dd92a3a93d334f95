"""The command-line flag tables, in one place: every program builds its options from here.

* :data:`GAIN_FLAGS`: ``--kp 25`` or ``--kp 25,20`` (one number, or one per axis X,Y) →
  a field of the controller's gains;
* :func:`add_controller_arguments` / :func:`controller_from_flags`: ``--switch`` (SMC's
  switching law) and ``--engine`` (FSMC's fuzzy engine) → the controller's static options;
* :func:`add_distributed_arguments` / :func:`distributed_options`: ``--devices``,
  ``--coordinator``, ``--num-processes``, ``--process-id`` → :mod:`wmrjax.runtime.distributed`.

A bad value is one line naming the flag, the value and what is allowed (exit status 2).
"""

from __future__ import annotations

import argparse
import dataclasses
from typing import Any

from wmrjax.cli.parsing import floats, integer
from wmrjax.runtime.distributed import ENV, DistributedOptions, resolve

__all__ = ["GAIN_FLAGS", "add_controller_arguments", "add_distributed_arguments",
           "add_gain_arguments", "controller_from_flags", "distributed_options",
           "gains_from_flags"]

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

"""The paper's simulations reproduced, with its claims checked: ``python -m tuning.reproduce``.

Example::

    python -m tuning.reproduce --out /tmp/repro [--n 200] [--seed 0] [--quick] [--overwrite]
        [--bounded-torque 1.0] [--bounded-offset 0.1,0.1 | --no-bounded]
        [--sensed paper-realistic | --sensed FILE | --no-sensed]

A thin shell over :func:`wmrjax.analysis.reproduction.reproduce` (what is run, with which
controllers, keys and settings: see that module) and the figures of
:mod:`wmrjax.plots.paper`. Float64 unless ``--float32`` (the nominal-scenario errors are
below float32's resolution at the circle's 2.5 m scale).

Figures (the paper's numbering)
-------------------------------
* Figs. 5-9, ``nominal`` scenario (no uncertainty, disturbance or noise; deterministic,
  one run per controller): ``fig05_paths.png`` tracked paths, ``fig06_x_error.png``
  X_d - X, ``fig07_y_error.png`` Y_d - Y, ``fig08_torque_right.png`` T_R,
  ``fig09_orientation_error.png`` orientation error against both heading references:
  ψ_d - θ (the paper's ψ_d, which this model cannot reach: a perfect tracker settles at
  -0.080 rad, MODEL.md) and θ_model - θ (the heading consistent with the model).
* Figs. 10-14, ``paper`` scenario (±20 % model errors, bounded torque disturbance,
  Gaussian measurement noise; see :mod:`wmrjax.uncertainty.scenarios`): the same plots, (a) FL,
  (b) SMC dotted and FSMC solid, for one representative run per controller: its median
  run by whole-run RMS position error among its non-diverged runs of the ensemble
  (``fig10_paths.png`` ... ``fig14_torque_right.png``). ``error_hist.png``: the ensemble's
  error distributions.

Numbers: ``summary.json`` (both scenarios; statistics over the non-diverged runs; all but
``"throughput"``, ``"machine"`` and ``"total_wall_s"`` a deterministic function of the
options), ``runs.csv`` (per run, the ``paper`` ensemble and the nominal runs) and the
claims table ``claims.json`` / ``claims.md`` (criteria in :mod:`wmrjax.analysis.claims`),
printed at the end. Unless ``--quick`` or ``--no-ablations``, the one-component ablations
of ``paper`` on ``min(n, 32)`` runs are added to ``summary.json`` and ``claims.md``.
``--quick`` runs ``--n 24`` (unless ``--n`` is given) for a fast check.

Bounded torques (a second claims table): unless ``--no-bounded``, the same controllers,
gains and keys are run again on the ``nominal`` scenario (one run) and the ``paper``
ensemble with per-wheel torque limits ``|T| <= --bounded-torque`` N m [1.0] on the paper's
robot and every run started off the path by ``--bounded-offset dX,dY`` m [0.1,0.1]
(:class:`wmrjax.analysis.reproduction.BoundedCase`, which says why these defaults), and
the claims checked again: which of the torque claims C3 and C7 hold once the torques are
bounded. That table, with the fraction of samples at the limit per controller, is printed
after the first one and written to ``claims.md`` (its last section, "Bounded torques"),
``claims.json`` and ``summary.json`` (key ``"bounded"``); the first table and every other
number in those files are the same with or without it, and ``runs.csv`` holds the
unbounded runs only. A limit under which the paper's path cannot be followed is refused
before anything runs.

Realistic sensing (a third claims table): unless ``--no-sensed``, the same controllers,
gains, robot and keys are run again on ``nominal`` (one run) and the ``paper`` ensemble
with a sensing chain between the plant and the controller, ``--sensed SENSORS``: a preset
of :data:`wmrjax.sensing.SENSING_PRESETS` other than ``ideal`` [paper-realistic: 2048-count
wheel encoders, a MEMS rate gyro, a 100 Hz motion-capture fix with 10 ms latency, an EKF]
or a sensing file (:func:`wmrjax.sensing.load_sensing`)
(:class:`wmrjax.analysis.reproduction.SensedCase`), and the claims checked again: do C6
(FSMC more reliable / less chattering than SMC) and C7 hold when the controller sees an
estimate? That section, a verdict column per sensing chain for every claim, the numbers
of C6 and C7 under both and the estimate's errors, is printed last and written to
``claims.md`` (its last section, "Sensing: ..."), ``claims.json`` and ``summary.json``
(key ``"sensed"``); every other number in those files is the same with or without it, and
``runs.csv`` and the figures hold the first table's runs only. A chain whose rates do not
fit the 1 ms control period is refused before anything runs.

Bad options exit with status 2 and one line naming the option, before anything is
computed.
"""

from __future__ import annotations

import argparse
import math
import sys
import time

from wmrjax.analysis.reproduction import (
    ABLATION_RUNS,
    CONTROLLERS,
    DEFAULT_BOUNDED,
    DEFAULT_SENSED,
    DT,
    BoundedCase,
    SensedCase,
    reproduce,
)
from wmrjax.cli.parsing import CliError, OneLineParser, floats, integer, run_cli, run_script
from wmrjax.plant.actuators import Actuators

__all__ = ["build_parser", "cli", "main"]

PROG = "python -m tuning.reproduce"
QUICK_N = 24


def _torque_limit(text: str) -> float:
    """An argparse ``type``: the bounded case's per-wheel torque limit, N m."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(
            f"--bounded-torque={text!r} is not allowed; allowed: a finite number > 0 N m "
            "(the per-wheel torque limit)")
    return value


def bounded_case(args: argparse.Namespace) -> BoundedCase | None:
    """The bounded case of the options (``None`` with ``--no-bounded``)."""
    if args.no_bounded:
        if args.bounded_torque is not None or args.bounded_offset is not None:
            raise CliError("--no-bounded and --bounded-torque/--bounded-offset are both "
                           "given; allowed: one of them")
        return None
    limit = (DEFAULT_BOUNDED.actuators.torque_limit if args.bounded_torque is None
             else args.bounded_torque)
    dx, dy = (DEFAULT_BOUNDED.offset0[:2] if args.bounded_offset is None
              else args.bounded_offset)
    return BoundedCase(Actuators(torque_limit=limit), (dx, dy, 0.0, 0.0, 0.0))


def sensed_case(args: argparse.Namespace) -> SensedCase | None:
    """The sensed case of the options (``None`` with ``--no-sensed``), its rates checked
    against the 1 ms control period; a ``CliError`` naming the option."""
    from wmrjax.sensing import SENSING_PRESETS, load_sensing

    if args.no_sensed:
        if args.sensed is not None:
            raise CliError("--no-sensed and --sensed are both given; allowed: one of them")
        return None
    if args.sensed is None:
        case = DEFAULT_SENSED
    else:
        others = ", ".join(k for k, v in SENSING_PRESETS.items() if not v.ideal)
        allowed = f"allowed: a sensing preset ({others}) or a sensing file (.toml/.json)"
        if args.sensed in SENSING_PRESETS:
            sensing = SENSING_PRESETS[args.sensed]
        elif not args.sensed.lower().endswith((".toml", ".json")):
            raise CliError(f"--sensed={args.sensed!r} is neither a sensing preset nor a "
                           f"sensing file; {allowed}")
        else:
            try:
                sensing = load_sensing(args.sensed)
            except (OSError, ValueError) as err:
                raise CliError(f"--sensed: {err}") from None
        if sensing.ideal:
            raise CliError(f"--sensed={args.sensed!r} is the ideal chain, which the first "
                           f"table already runs; {allowed} that is not ideal")
        case = SensedCase(sensing)
    try:
        case.check(DT)
    except ValueError as err:
        raise CliError(f"--sensed: {err}") from None
    return case


def build_parser() -> OneLineParser:
    p = OneLineParser(prog=PROG, description="Reproduce the paper's Figs. 5-14 and check the "
                      "claims of its section V (see the module docstring).")
    p.add_argument("--out", required=True, help="output directory (must be empty unless "
                   "--overwrite)")
    p.add_argument("--n", type=integer("--n", 1), default=None,
                   help=f"Monte-Carlo runs of the 'paper' scenario per controller [200; "
                   f"{QUICK_N} with --quick]")
    p.add_argument("--seed", type=integer("--seed", 0), default=0,
                   help="keys = jax.random.split(jax.random.PRNGKey(seed), n) [0]")
    p.add_argument("--chunk", type=integer("--chunk", 1), default=None,
                   help="runs per compiled vmap call, split over the devices [128 per "
                   "device]")
    p.add_argument("--quick", action="store_true",
                   help=f"a fast check: --n {QUICK_N}, no ablations")
    p.add_argument("--no-ablations", action="store_true",
                   help="skip the one-component ablations of 'paper' (params_only, "
                   f"disturbance_only, noise_only; min(n, {ABLATION_RUNS}) runs each)")
    p.add_argument("--float32", action="store_true",
                   help="compute in float32 (default float64: the nominal-scenario errors are "
                   "sub-micrometre, below float32's resolution at 2.5 m)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace the files of a non-empty --out")
    d = DEFAULT_BOUNDED
    p.add_argument("--bounded-torque", type=_torque_limit, default=None, metavar="T_MAX",
                   help="the bounded case's per-wheel torque limit |T| <= T_MAX, N m "
                   f"[{d.actuators.torque_limit:g}]")
    p.add_argument("--bounded-offset", type=floats("--bounded-offset", (2,)), default=None,
                   metavar="DX,DY", help="the bounded case's initial offset of the CoM "
                   f"from the path, m [{d.offset0[0]:g},{d.offset0[1]:g}]")
    p.add_argument("--robot", default="paper",
                   help="robot (a built-in or a robot file): its parameters and actuators, "
                   "the paper's path and the default gains scaled to it [paper]")
    p.add_argument("--no-bounded", action="store_true",
                   help="skip the bounded case (the second claims table)")
    p.add_argument("--sensed", default=None, metavar="SENSORS",
                   help="the sensed case's sensing chain: a preset other than ideal, or a "
                   "sensing file (.toml/.json; wmrjax.sensing.load_sensing) "
                   "[paper-realistic: encoders, gyro, 100 Hz mocap fix, EKF]")
    p.add_argument("--no-sensed", action="store_true",
                   help="skip the sensed case (the claims with realistic sensing)")
    return p


def main(argv: list[str] | None = None) -> int:
    from wmrjax.io.atomic import (
        atomic_write_json,
        atomic_write_text,
        check_out_dir,
        prepare_out_dir,
    )

    args = build_parser().parse_args(argv)
    bounded = bounded_case(args)
    sensed = sensed_case(args)
    from wmrjax.cli.flags import robot_from_flags

    robot = robot_from_flags(args)
    check_out_dir(args.out, overwrite=args.overwrite)
    n = args.n if args.n is not None else (QUICK_N if args.quick else 200)
    if not args.float32:
        import jax

        jax.config.update("jax_enable_x64", True)
    from wmrjax.analysis.claims import claims_text
    from wmrjax.montecarlo import controller_options, format_table, machine_info
    from wmrjax.plots import paper as plots

    if bounded is not None:
        bounded.check()  # a limit the paper's path cannot be followed under: one line, exit 2
    out = prepare_out_dir(args.out, overwrite=args.overwrite)
    t_start = time.perf_counter()
    print(f"{PROG}: nominal runs and a 'paper' ensemble of n = {n} (seed {args.seed}), "
          f"40 s at 1 kHz, default gains"
          + ("" if robot.name == "paper" else f", robot {robot.name!r} (path and gains "
             "scaled to it)")
          + ("" if bounded is None else f"; then bounded: {bounded.limits_text()}, "
             f"{bounded.offset_text()}")
          + ("" if sensed is None else f"; then sensed: {sensed.describe()}"), flush=True)
    r = reproduce(n, args.seed, chunk=args.chunk, ablations=not (args.quick
                                                                 or args.no_ablations),
                  progress=True, bounded=bounded, robot=robot, sensed=sensed)

    assert r.representative_trajectories is not None  # reproduce(representatives=True)
    figures = {**plots.nominal_figures(r.nominal_trajectories),
               **plots.paper_figures(r.representative_trajectories, r.representative),
               "error_hist": plots.error_histogram(r.paper)}
    written = []
    for stem, fig in figures.items():
        fig.savefig(out / f"{stem}.png", dpi=100)
        written.append(f"{stem}.png")

    summary = r.summary()
    summary["throughput"] = {c: res.throughput() for c, res in r.paper.items()}
    summary["machine"] = machine_info()
    for c in CONTROLLERS:
        controller = r.controllers[c][0]
        opts = ", ".join(f"{k}={v}" for k, v in controller_options(controller).items())
        print()
        print(format_table(c, summary["controllers"][c], summary["throughput"][c],
                           label=f"'paper' scenario, {c}" + (f" ({opts})" if opts else "")))
    nom_line = ", ".join(
        f"{c}: RMS |e| {summary['nominal'][c]['rms_pos']:.3g} m, RMS T_R "
        f"{summary['nominal'][c]['rms_torque_R']:.3g} N m" for c in CONTROLLERS)
    print(f"\nnominal scenario (one deterministic run each): {nom_line}")

    atomic_write_json(out / "claims.json", r.claims_record())
    atomic_write_text(out / "claims.md", r.claims_markdown())
    atomic_write_text(out / "runs.csv", r.runs_csv())
    summary["total_wall_s"] = time.perf_counter() - t_start
    atomic_write_json(out / "summary.json", summary)
    written += ["summary.json", "runs.csv", "claims.json", "claims.md"]
    if r.ablations is not None:
        print("\n" + r.ablation_markdown())
    print("\nClaims of section V:\n" + claims_text(r.claims))
    print("\nverdicts: " + ", ".join(f"{k} {'holds' if v else 'does not hold'}"
                                     for k, v in r.verdicts().items()))
    if r.bounded is not None:
        print("\n" + r.bounded.text())
    if r.sensed is not None:
        print("\n" + r.sensed.text())
        print(f"verdicts, {r.sensing_label} -> {r.sensed.case.describe()}: " + ", ".join(
            f"{k} {'yes' if v else 'no'} -> {'yes' if r.sensed.verdicts()[k] else 'no'}"
            for k, v in r.verdicts().items()))
    print(f"\nwrote {len(written)} files to {out} ({summary['total_wall_s']:.1f} s in all)")
    return 0


def cli(argv: list[str] | None = None) -> int:
    """:func:`main` with one-line errors: the exit status (2 for a bad option)."""
    return run_cli(main, argv, PROG)


def script() -> int:
    """``python -m tuning.reproduce`` and the ``wmrjax-reproduce`` console script: the programs'
    start-up (devices, XLA flags; before JAX starts), then :func:`cli`."""
    return run_script(main, PROG)


if __name__ == "__main__":
    sys.exit(script())

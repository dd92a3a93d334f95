"""Vectorised Monte-Carlo robustness evaluation: ``python -m tuning.montecarlo``.

Example::

    python -m tuning.montecarlo --ctrl fl,smc,fsmc --scenario paper --n 1000 --seed 0 \\
        --out /tmp/mc1000 [--gains FILE] [--reference paper] [--t-final 40] [--dt 0.001] \\
        [--chunk 128] [--settle-time 5] [--overwrite] [--devices N] \\
        [--coordinator HOST:PORT --num-processes N --process-id I]

A thin shell over :func:`wmrjax.montecarlo.evaluate` (what the engine does, the keys,
chunks, devices and processes: :mod:`wmrjax.montecarlo.chunks`): every controller of
``--ctrl`` is evaluated on the same ``--n`` realisations of ``--scenario`` (keys
``jax.random.split(jax.random.PRNGKey(seed), n)``, common random numbers). Run as a
program on a CPU it asks JAX for one device per core first
(:func:`wmrjax.cli.parsing.program_start`); with ``--coordinator HOST:PORT --num-processes
N --process-id I`` the runs are split over several processes
(:mod:`wmrjax.runtime.distributed`), and only process 0 writes files and prints.

Outputs (in ``--out``, which must be empty unless ``--overwrite``)
------------------------------------------------------------------
* ``summary.json`` (atomic): configuration, per controller the number of runs and of
  diverged runs and, over the **non-diverged** runs only (a diverged run is frozen, its
  metrics are finite but meaningless), mean, std (ddof = 1), median, 95th percentile and
  worst (maximum) of every metric (:func:`wmrjax.montecarlo.build_summary`); under
  ``"throughput"`` the compile and run times, rollout-steps (runs x control samples) and
  rollout-steps/s, under ``"machine"`` the machine and the device split, and
  ``"total_wall_s"``. Everything except those three is a deterministic function of the
  options (same seed, same bytes).
* ``runs.csv``: one row per (controller, run): ``controller,run,<every metric>``.
* Figures (unless ``--no-figures``), from re-simulating the first ``--n-paths`` runs
  (the same keys, full trajectories recorded; :mod:`wmrjax.plots.montecarlo`):
  ``envelopes.png`` (paths overlaid on the reference, and the position-error norm along
  time: median, 5-95 % band and range over those runs), ``error_hist.png`` (distributions
  over the whole ensemble of the RMS position error after the settling time and of the
  maximum position error), ``torque_psd.png`` (mean one-sided power spectral density of
  the right-wheel torque, Hann window, log-log).

What the controllers see is the robot's sensing chain (``--sensors``, ``--estimator``,
``--delay``, ``--hold``; :class:`wmrjax.sensing.Sensing`; ideal for the paper's robot: the
full state plus the scenario's white noise): ``summary.json`` records it in the robot's
record (``config.robot.sensing``, absent for the ideal chain), and the printed header
and the line above the tables name it (:meth:`wmrjax.sensing.Sensing.describe`, e.g.
``encoders+gyro+fix, ekf``). With a sensing chain the metrics include the estimate's own
errors (``rms_estimate_pos``, ``rms_estimate_heading``, ``rms_estimate_speed``). One call
runs one chain for every controller; to compare chains, run the program once per
``--sensors`` with the same ``--seed`` (the same realisations of the scenario).

A table per controller is printed to stdout; a progress bar goes to stderr (quiet when
stderr is not a terminal or ``WMRJAX_NO_PROGRESS=1``), and one line per controller when
its ensemble is done. Bad options exit with status 2 and one line naming the option,
before anything is compiled.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from wmrjax.cli.flags import (
    add_distributed_arguments,
    add_robot_arguments,
    controller_from_flags,
    distributed_options,
)
from wmrjax.cli.parsing import OneLineParser, integer, number, run_cli, run_script
from wmrjax.montecarlo import (
    DEFAULT_CHUNK,
    EnsembleResult,
    build_summary,
    chunk_for,
    controller_options,
    evaluate,
    format_table,
    machine_info,
    runs_csv,
)

__all__ = ["build_parser", "cli", "main", "resolve_controllers", "run_setup", "sensing_text",
           "validate"]

PROG = "python -m tuning.montecarlo"


def tracking_controllers() -> list[str]:
    """Registry names of the controllers that track a reference (``torque`` does not)."""
    from wmrjax.controllers import CONTROLLERS

    return [k for k, v in CONTROLLERS.items() if getattr(v, "tracks_reference", True)]


def parse_controller_list(text: str) -> list[str]:
    """The names of ``--ctrl`` (comma-separated), checked."""
    allowed = tracking_controllers()
    names = [s.strip() for s in text.split(",")]
    if not text.strip() or any(not s for s in names):
        raise ValueError(f"--ctrl={text!r} is not a comma-separated list of controllers; "
                         f"allowed: {', '.join(allowed)}")
    for s in names:
        if s not in allowed:
            raise ValueError(f"--ctrl: unknown controller {s!r}; allowed: {', '.join(allowed)}")
    if len(set(names)) != len(names):
        raise ValueError(f"--ctrl={text!r} names a controller twice")
    return names


def resolve_controllers(names: Sequence[str], gains_file: Mapping[str, tuple[Any, Any]] | None
                        = None, *, switch: str | None = None, engine: str | None = None,
                        robot: Any = None, anti_windup: str | None = None
                        ) -> dict[str, tuple[Any, Any, str]]:
    """``{name: (controller, gains, source)}``: a gains-file entry wins (``source`` is
    ``"gains file"``), else the registry controller with the ``--switch`` / ``--engine``
    options (:func:`wmrjax.cli.flags.controller_from_flags`; by default the paper's sign
    law and the exact engine) and its documented default gains scaled to ``robot``
    (:func:`wmrjax.robots.robot_gains`; default the paper's robot). ``--anti-windup``
    applies to both, with the robot's actuator limits."""
    from wmrjax.cli.flags import with_anti_windup
    from wmrjax.robots.scaling import robot_gains
    from wmrjax.robots.select import resolve_robot

    robot = resolve_robot(robot)
    out = {}
    for name in names:
        if gains_file and name in gains_file:
            controller, gains = gains_file[name]
            source = "gains file"
        else:
            controller = controller_from_flags(name, switch=switch, engine=engine)
            gains, source = robot_gains(controller, robot), "default"
        out[name] = (with_anti_windup(controller, anti_windup, robot), gains, source)
    return out


def build_parser() -> OneLineParser:
    p = OneLineParser(prog=PROG, description="Monte-Carlo robustness evaluation of the "
                      "controllers over a scenario (see the module docstring).")
    p.add_argument("--ctrl", default="fl,smc,fsmc",
                   help="comma-separated controllers (fl, smc, fsmc) [fl,smc,fsmc]")
    p.add_argument("--scenario", default="paper",
                   help="built-in scenario name or a .toml/.json scenario file [paper]")
    p.add_argument("--n", type=integer("--n", 1), default=1000,
                   help="number of runs (>= 1) [1000]")
    p.add_argument("--seed", type=integer("--seed", 0), default=0,
                   help="seed of jax.random.PRNGKey; keys = split(PRNGKey(seed), n) [0]")
    p.add_argument("--gains", help="gains file of tuning.optimise (wmrjax-gains/1): its "
                   "controllers override the defaults of those names")
    p.add_argument("--t-final", type=number("--t-final"), default=40.0,
                   help="horizon, s [40]")
    p.add_argument("--dt", type=number("--dt"), default=1e-3,
                   help="RK4 step, s [0.001]")
    p.add_argument("--control-period", type=number("--control-period"), default=None,
                   help="controller sample period, s, a whole multiple of --dt [the robot's, "
                   "else = dt]")
    p.add_argument("--chunk", type=integer("--chunk", 1), default=None,
                   help=f"runs per compiled vmap call, split over the devices (memory ~6 MB "
                   f"per run for 40 s at 1 kHz, float32) [{DEFAULT_CHUNK} per device]")
    p.add_argument("--settle-time", type=number("--settle-time"), default=5.0,
                   help="start of the window of the *_settled metrics, s, 0 <= it < "
                   "--t-final [5]")
    p.add_argument("--switch", default=None,
                   help="SMC switching law when not from --gains: sign, saturation, tanh "
                   "[sign, the paper's eq. 16]")
    p.add_argument("--engine", default=None,
                   help="FSMC fuzzy engine when not from --gains: exact or smooth [exact]")
    p.add_argument("--n-paths", type=integer("--n-paths", 0), default=32,
                   help="runs re-simulated with full trajectories for the figures [32]")
    p.add_argument("--no-figures", action="store_true", help="write no figures")
    p.add_argument("--x64", action="store_true", help="compute in float64 (default float32)")
    p.add_argument("--out", required=True, help="output directory (must be empty unless "
                   "--overwrite)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace the files of a non-empty --out")
    add_robot_arguments(p, any_robot=True)  # --robot, --reference, --anti-windup, ...
    add_distributed_arguments(p)  # --devices, --coordinator, --num-processes, --process-id
    return p


@dataclasses.dataclass
class Setup:
    """Everything a run needs, validated (built before any compilation)."""

    names: list[str]
    entries: dict[str, tuple[Any, Any, str]]
    scenario: Any
    reference_name: str
    nominal: Any
    reference: Any
    n: int
    seed: int
    t_final: float
    dt: float
    control_period: float | None
    settle_time: float
    chunk: int | None  # None: DEFAULT_CHUNK per device
    n_samples: int
    gains_path: str | None
    devices: int | None = None  # --devices (None: all)
    robot: Any = None  # wmrjax.robots.Robot
    heading_model: str = "plant"
    gains_file: Any = None  # the --gains file's entries
    mesh: Any = None  # set by main once JAX (and jax.distributed) has started


def validate(args: argparse.Namespace) -> Setup:
    """Check every option (ValueError naming it); compiles nothing, and starts no JAX
    backend (``jax.distributed`` must connect first): the reference, the path check and
    the controllers' gains scaled to the robot are made by :func:`complete` after that."""
    from wmrjax.cli.flags import check_gains_robot, check_reference_flag, robot_from_flags
    from wmrjax.io.gains import gains_robot_record, load_gains
    from wmrjax.sim import make_time_grid
    from wmrjax.uncertainty.scenarios import resolve_scenario

    names = parse_controller_list(args.ctrl)
    try:
        scenario = resolve_scenario(args.scenario)
    except ValueError as err:
        raise ValueError(f"--scenario: {err}") from None
    robot = robot_from_flags(args)
    check_reference_flag(args)  # reading the file would start JAX: complete() does it
    control_period = robot.control_period if args.control_period is None \
        else args.control_period
    try:
        grid = make_time_grid(args.t_final, args.dt, control_period)
    except ValueError as err:
        raise ValueError(f"--t-final/--dt/--control-period: {err}") from None
    if not (0.0 <= args.settle_time < grid.t_final):
        raise ValueError(f"--settle-time={args.settle_time!r} is not allowed; allowed: "
                         f"0 <= settle time < --t-final = {grid.t_final:g} s")
    try:
        scenario.check_control_period(grid.control_period)
    except ValueError as err:
        raise ValueError(f"--scenario/--control-period: {err}") from None
    gains_file = None
    if args.gains is not None:
        try:
            gains_file = load_gains(args.gains)
        except ValueError as err:
            raise ValueError(f"--gains: {err}") from None
        check_gains_robot(args.gains, gains_robot_record(args.gains), robot, args.any_robot)
    for name in names:  # the options' own errors, before JAX starts
        if not (gains_file and name in gains_file):
            controller_from_flags(name, switch=args.switch, engine=args.engine)
    return Setup(names=names, entries={}, scenario=scenario,
                 reference_name=args.reference, nominal=robot.params,
                 reference=None, n=args.n, seed=args.seed,
                 t_final=grid.t_final, dt=grid.dt,
                 control_period=control_period, settle_time=args.settle_time,
                 chunk=args.chunk, n_samples=grid.n_samples, gains_path=args.gains,
                 devices=getattr(args, "devices", None), robot=robot,
                 heading_model=args.heading_model, gains_file=gains_file)


def complete(s: Setup, args: argparse.Namespace) -> Setup:
    """What :func:`validate` leaves for after JAX has started (the reference, scaled to
    the robot or read from its file; the check that the robot can follow it; the
    controllers with their gains scaled to the robot): ValueError naming the option,
    still before anything is compiled."""
    from wmrjax.cli.flags import reference_from_flags
    from wmrjax.plant.paths import check_path

    s.reference = reference_from_flags(args, s.robot)
    check_path(s.robot.params, s.robot.actuators, s.reference, s.t_final,
               where=f"--reference {s.reference_name!r} for --robot {s.robot.name!r}")
    s.entries = resolve_controllers(s.names, s.gains_file, switch=args.switch,
                                    engine=args.engine, robot=s.robot,
                                    anti_windup=args.anti_windup)
    return s


def config_dict(s: Setup) -> dict[str, Any]:
    """The ``"config"`` of ``summary.json``."""
    import jax.numpy as jnp

    from wmrjax.sim import DivergenceBound

    return {
        "scenario": s.scenario.to_dict(),
        "reference": s.reference_name,
        "n": s.n,
        "seed": s.seed,
        "keys": "jax.random.split(jax.random.PRNGKey(seed), n); the same keys for every "
                "controller (common random numbers)",
        "t_final_s": s.t_final,
        "dt_s": s.dt,
        "control_period_s": s.control_period if s.control_period is not None else s.dt,
        "control_samples": s.n_samples,
        "settle_time_s": s.settle_time,
        # As asked (None: DEFAULT_CHUNK per device); "throughput" has the chunk used.
        "chunk": None if s.chunk is None else min(s.chunk, s.n),
        "dtype": str(jnp.result_type(float)),
        "nominal": {k: float(v) for k, v in s.nominal.as_dict().items()},
        "robot": None if s.robot is None else s.robot.as_dict(),
        "heading_model": s.heading_model,
        "divergence_bound": dataclasses.asdict(DivergenceBound()),
        "gains_file": s.gains_path,
    }


def sensing_text(s: Setup) -> str:
    """What the controllers of ``s`` see, in a few words
    (:meth:`wmrjax.sensing.Sensing.describe`; ``"ideal, passthrough"``: the full state
    plus the scenario's white noise)."""
    from wmrjax.sensing import Sensing

    return (Sensing() if s.robot is None else s.robot.sensing).describe()


def run_setup(s: Setup, *, keep: int = 0, progress: bool = True) -> dict[str, EnsembleResult]:
    """:func:`wmrjax.montecarlo.evaluate` of every controller of ``s`` (the same keys for
    all), split over ``s.mesh``; the first ``keep`` runs kept with their trajectories."""
    results = {}
    for name in s.names:
        controller, gains, _ = s.entries[name]
        t0 = time.perf_counter()
        res = evaluate(controller, gains, s.scenario, n=s.n, seed=s.seed,
                       robot=s.nominal if s.robot is None else s.robot,
                       heading_model=s.heading_model, check_path=False,
                       reference=s.reference, horizon=s.t_final, dt=s.dt,
                       control_period=s.control_period, settle_time=s.settle_time,
                       chunk=s.chunk, mesh=s.mesh, keep=keep,
                       progress=name if progress else False)
        if progress:  # a record in logs, where the bar stays quiet
            print(f"{name}: {res.n_runs}/{res.n_runs} done in {time.perf_counter() - t0:.1f}s"
                  f" diverged={int(res.diverged.sum())}", file=sys.stderr, flush=True)
        results[name] = res
    return results


def write_figures(out: Path, results: Mapping[str, EnsembleResult], title: str) -> list[str]:
    """Write ``envelopes.png``, ``error_hist.png`` and ``torque_psd.png``
    (:mod:`wmrjax.plots.montecarlo`); returns their names."""
    from wmrjax.plots import montecarlo as plots

    figures = {"envelopes.png": plots.envelopes(results, title),
               "error_hist.png": plots.error_histograms(results, title),
               "torque_psd.png": plots.torque_spectra(results, title)}
    for name, fig in figures.items():
        fig.savefig(out / name, dpi=100)
    return list(figures)


def main(argv: list[str] | None = None) -> int:
    from wmrjax.io.atomic import (
        atomic_write_json,
        atomic_write_text,
        check_out_dir,
        prepare_out_dir,
    )
    from wmrjax.runtime import distributed
    from wmrjax.runtime.sharding import device_summary, ensemble_mesh

    args = build_parser().parse_args(argv)
    # Every option is checked before JAX starts (and before jax.distributed connects).
    dist = distributed_options(args)
    if args.x64:
        import jax

        jax.config.update("jax_enable_x64", True)
    s = validate(args)
    check_out_dir(args.out, overwrite=args.overwrite)
    distributed.initialize(dist)  # before any JAX computation
    s.mesh = ensemble_mesh(args.devices, option="--devices")
    complete(s, args)
    writer = distributed.is_writer()  # only process 0 writes and prints
    out = prepare_out_dir(args.out, overwrite=args.overwrite) if writer else Path(args.out)
    t_start = time.perf_counter()
    dev = device_summary(s.mesh)
    split = (f", {dev['devices']} devices" if dev["devices"] > 1 else "") + (
        f" in {dev['processes']} processes" if dev["processes"] > 1 else "")
    if writer:
        print(f"{PROG}: scenario {s.scenario.name!r}, reference {s.reference_name!r}, "
              f"n = {s.n}, seed = {s.seed}, t_final = {s.t_final:g} s, dt = {s.dt:g} s, "
              f"chunk = {min(chunk_for(s.chunk, dev['devices']), s.n)}{split}, "
              f"sensing {sensing_text(s)!r}", flush=True)
    figures = writer and not args.no_figures and args.n_paths > 0
    results = run_setup(s, keep=min(args.n_paths, s.n) if figures else 0, progress=writer)
    if not writer:
        return 0
    summary = build_summary(config_dict(s), results, s.entries)
    summary["throughput"] = {name: res.throughput() for name, res in results.items()}
    summary["machine"] = {**machine_info(), "sharding": dev}
    print(f"\nsensing of every controller below: {sensing_text(s)}")
    for name in s.names:
        controller = s.entries[name][0]
        opts = ", ".join(f"{k}={v}" for k, v in controller_options(controller).items())
        label = f"{name}" + (f" ({opts})" if opts else "") + f" [gains: {s.entries[name][2]}]"
        print()
        print(format_table(name, summary["controllers"][name], summary["throughput"][name],
                           label=label))
    atomic_write_text(out / "runs.csv", runs_csv(results))
    written = ["summary.json", "runs.csv"]
    if figures:
        written += write_figures(out, results, title=f"scenario {s.scenario.name}, n = {s.n}")
    summary["total_wall_s"] = time.perf_counter() - t_start
    atomic_write_json(out / "summary.json", summary)
    print(f"\nwrote {', '.join(str(out / w) for w in written)} "
          f"({summary['total_wall_s']:.1f} s in all)")
    return 0


def cli(argv: list[str] | None = None) -> int:
    """:func:`main` with one-line errors: the exit status (2 for a bad option)."""
    return run_cli(main, argv, PROG)


def script() -> int:
    """``python -m tuning.montecarlo`` and the ``wmrjax-montecarlo`` console script: the programs'
    start-up (devices, XLA flags; before JAX starts), then :func:`cli`."""
    return run_script(main, PROG)


if __name__ == "__main__":
    sys.exit(script())

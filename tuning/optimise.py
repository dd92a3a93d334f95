"""Gain tuning: ``python -m tuning.optimise --ctrl fl|smc|fsmc [options]``.

A thin program over :func:`wmrjax.tune.tune`: it parses the options, builds a
:class:`wmrjax.tune.TuneConfig` (every option checked before JAX starts, one line naming
the option on error, exit status 2), runs it and prints the held-out before/after table.
What a run does (methods, batches, held-out set, devices) is documented in
:mod:`wmrjax.tune.run` and :mod:`wmrjax.tune.tuner`.

Outputs in ``--out``: ``gains.json`` (the format ``tuning.montecarlo --gains`` reads),
``history.csv``, ``heldout.csv`` (held-out cost against rollouts used), ``checkpoint.npz``
(every ``--checkpoint-every`` iterations, atomic; JSON and arrays, no pickle), figures.
``--resume`` continues a killed run from its checkpoint (with its saved configuration) and
reaches the same result as an uninterrupted run; Ctrl-C saves the state and exits 130.

``--pareto w-chatter=0.05,0.2,1,5`` (generally ``w-<term>=v1,v2,...``, term one of track,
heading, chatter, effort) runs a tracking-chattering front instead
(:func:`wmrjax.tune.pareto.pareto_front`): one run per value of that weight, the other
flags setting the rest of the configuration (that weight's own ``--w-<term>`` is
replaced), all sharing the seed's training and held-out keys. ``--out`` then holds one run
folder per value (``<term>=<value>/``), ``pareto.csv`` (one row per value),
``pareto_reference.csv`` (FL, SMC, FSMC at their initial gains on the same held-out
keys), ``pareto.png`` and ``pareto.json`` (the front's record); ``--resume`` (with or
without ``--pareto``) continues an interrupted front with its saved configuration,
without redoing finished runs.

Devices and hosts (see ``docs/scaling.md``): every batch of runs is split over every device
JAX sees, or the first ``--devices N``; ``--coordinator HOST:PORT --num-processes N
--process-id I`` (or the ``WMRJAX_*`` variables of :mod:`wmrjax.runtime.distributed`)
joins several processes / hosts, all taking the same steps; only process 0 writes and
prints.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

from wmrjax.cli import CliError, OneLineParser, run_cli, run_script

PROG = "python -m tuning.optimise"


def build_parser() -> OneLineParser:
    p = OneLineParser(prog=PROG, description="Tune controller gains against a noisy ensemble.")
    p.add_argument("--ctrl", default=None, help="controller to tune: fl, smc or fsmc "
                   "(required, except with --resume: the saved run's)")
    p.add_argument("--switch", default="sign", help="SMC switching law evaluated (sign, "
                   "saturation, tanh) [sign]")
    p.add_argument("--scenario", default="paper", help="scenario name or TOML/JSON file [paper]")
    p.add_argument("--method", default="adam", help="adam (gradients), cmaes or random [adam]")
    p.add_argument("--iters", type=int, default=None,
                   help="iterations (adam) or generations (cmaes/random) [ctrl default, 40]")
    p.add_argument("--batch", type=int, default=None, help="rollouts per cost evaluation [16]")
    p.add_argument("--budget", type=int, default=None,
                   help="cmaes/random: rollout budget [= iters x batch of adam]")
    p.add_argument("--popsize", type=int, default=8, help="cmaes/random: candidates per "
                   "generation [8]")
    p.add_argument("--lr", type=float, default=None, help="Adam peak learning rate in log-gain "
                   "units [0.1]")
    p.add_argument("--horizon", type=float, default=None,
                   help="horizon of training and held-out runs, s [fl, smc 40; fsmc 20]")
    p.add_argument("--dt", type=float, default=1e-3, help="integration step, s [0.001]")
    p.add_argument("--control-period", type=float, default=None,
                   help="controller period, s [the robot's, else = dt]")
    p.add_argument("--w-track", type=float, default=1.0, help="weight of tracking error [1]")
    p.add_argument("--w-heading", type=float, default=0.1, help="weight of heading error [0.1]")
    p.add_argument("--w-chatter", type=float, default=0.5, help="weight of chattering [0.5]")
    p.add_argument("--w-effort", type=float, default=0.1, help="weight of torque effort [0.1]")
    p.add_argument("--objective", default="mean", help="batch reduction: mean or cvar [mean]")
    p.add_argument("--alpha", type=float, default=0.9, help="CVaR level [0.9]")
    p.add_argument("--grad-mode", default="auto", help="reverse, forward or auto [auto: "
                   "reverse, cheaper with >= 4 gains]")
    p.add_argument("--inputs", default="stream", help="how each run's noise and disturbance "
                   "are made: stream (in the loop, a segment at a time: memory independent "
                   "of the horizon) or arrays (drawn before the loop) [stream]; the same "
                   "numbers either way (to float rounding)")
    p.add_argument("--init", default=None, help="initial gains file (gains.json format)")
    p.add_argument("--heldout", type=int, default=64, help="held-out realisations [64]")
    p.add_argument("--eval-every", type=int, default=10,
                   help="held-out evaluation every N iterations, for the cost-vs-rollouts "
                   "curve [10]")
    p.add_argument("--checkpoint-every", type=int, default=5, help="checkpoint every N "
                   "iterations [5]")
    p.add_argument("--seed", type=int, default=0, help="PRNG seed [0]")
    p.add_argument("--out", default="runs/optimise", help="output directory [runs/optimise]")
    p.add_argument("--pareto", default=None, metavar="w-TERM=V1,V2,...",
                   help="a tracking-chattering front: one run per value of one weight, e.g. "
                   "w-chatter=0.05,0.2,1,5 (TERM: track, heading, chatter, effort), sharing "
                   "the seed's keys; writes pareto.csv, pareto_reference.csv, pareto.png and "
                   "one run folder per value in --out (the other flags set the rest)")
    p.add_argument("--resume", action="store_true", help="continue the run (or the --pareto "
                   "front) saved in --out")
    p.add_argument("--overwrite", action="store_true", help="replace files in a non-empty --out")
    p.add_argument("--no-plots", action="store_true", help="skip the figures")
    p.add_argument("--x64", action="store_true", help="float64 (default float32)")
    from wmrjax.cli.flags import add_distributed_arguments, add_robot_arguments

    add_robot_arguments(p, any_robot=True)  # --robot, --reference, --anti-windup, ...
    add_distributed_arguments(p)  # --devices, --coordinator, --num-processes, --process-id
    return p


def config_from_args(args: Any) -> Any:
    """The :class:`~wmrjax.tune.TuneConfig` the options describe (checked; compiles
    nothing). A bad option is a :class:`~wmrjax.cli.CliError` naming it."""
    from wmrjax.cli.flags import check_gains_robot, controller_from_flags, robot_from_flags
    from wmrjax.io.gains import gains_robot_record, load_gains
    from wmrjax.tune import ConfigError, CostWeights, TuneConfig

    options: dict[str, Any] = {}
    if args.ctrl == "smc":
        controller_from_flags("smc", switch=args.switch)  # checks --switch
        options["switch"] = args.switch
    if args.ctrl == "fsmc":
        options["engine"] = "exact"  # the exact engine is evaluated; training smooths it
    if args.anti_windup is not None and args.ctrl in ("smc", "fsmc"):
        options["anti_windup"] = args.anti_windup
    robot = robot_from_flags(args)
    weights = CostWeights(args.w_track, args.w_heading, args.w_chatter, args.w_effort)
    init = None
    if args.init:
        loaded = load_gains(args.init)
        if args.ctrl not in loaded:
            raise CliError(f"--init {args.init!r} has no gains for --ctrl {args.ctrl}; it "
                           f"has {', '.join(loaded)}")
        init = loaded[args.ctrl][1]
        check_gains_robot(args.init, gains_robot_record(args.init), robot, args.any_robot)
    fields: dict[str, Any] = dict(
        ctrl=args.ctrl, options=options, scenario=args.scenario, reference=args.reference,
        robot=robot, heading_model=args.heading_model, path_speed=args.path_speed,
        path_accel=args.path_accel,
        method=args.method, iters=args.iters, batch=args.batch, budget=args.budget,
        popsize=args.popsize, lr=args.lr, horizon=args.horizon, dt=args.dt,
        control_period=args.control_period, weights=weights, objective=args.objective,
        alpha=args.alpha, grad_mode=args.grad_mode, inputs=args.inputs, init=init,
        heldout=args.heldout, eval_every=args.eval_every,
        checkpoint_every=args.checkpoint_every, seed=args.seed,
        dtype="float64" if args.x64 else "float32", devices=args.devices)
    try:
        return TuneConfig(**fields)
    except ConfigError as err:
        flag = {"options": "--switch", "path_speed": "--path-speed",
                "path_accel": "--path-accel", "heading_model": "--heading-model"}
        raise CliError(err.for_flag(flag.get(err.field))) from None


PARETO_ALLOWED = ("w-<term>=v1,v2,... with <term> one of track, heading, chatter, effort and "
                  "v1,v2,... distinct finite weights >= 0, e.g. w-chatter=0.05,0.2,1,5")


def parse_pareto(text: str) -> tuple[str, tuple[float, ...]]:
    """``--pareto w-<term>=v1,v2,...`` -> ``(term, values)``, checked (pure Python); a bad
    value is a one-line :class:`~wmrjax.cli.CliError` naming the flag, the value and what is
    allowed."""
    import math

    from wmrjax.tune.pareto import check_front

    bad = CliError(f"--pareto={text!r} is not allowed; allowed: {PARETO_ALLOWED}")
    name, sep, listed = text.partition("=")
    if not sep or not name.startswith("w-") or not listed.strip():
        raise bad
    try:
        values = tuple(float(v) for v in listed.split(","))
    except ValueError:
        raise bad from None
    if not all(math.isfinite(v) for v in values):
        raise bad
    try:
        return check_front(name[2:], values)
    except ValueError:
        raise bad from None


def _front(args: Any, dist: Any, out: Path) -> int:
    """``--pareto``: the front (checked before JAX starts), run, and its table."""
    from wmrjax.runtime import distributed
    from wmrjax.tune.pareto import (
        MARKER,
        check_front_folder,
        front_configs,
        load_front_record,
        value_label,
    )

    spec = None if args.pareto is None else parse_pareto(args.pareto)
    if args.resume:
        check_front_folder(out, resume=True)
        from wmrjax.tune import TuneConfig

        record = load_front_record(out)
        saved = (record["weight"], tuple(float(v) for v in record["values"]))
        if spec is not None and spec != saved:
            listed = ",".join(value_label(v) for v in saved[1])
            raise CliError(f"--pareto={args.pareto!r} is not the front saved in "
                           f"{str(out / MARKER)!r} (w-{saved[0]}={listed}); resume it with "
                           "its own, or without --pareto")
        weight, values = saved
        config = TuneConfig.from_dict(record["config"]).replace(devices=args.devices)
    else:
        if args.ctrl is None:
            raise CliError("--ctrl is required (fl, smc or fsmc), unless --resume continues "
                           "a saved run or front")
        assert spec is not None
        weight, values = spec
        config = config_from_args(args)
        check_front_folder(out, overwrite=args.overwrite)
    try:
        front_configs(config, weight, values)
    except ValueError as err:
        raise CliError(f"--pareto={args.pareto!r}: {err}") from None
    distributed.initialize(dist)  # before any JAX computation
    from wmrjax.runtime.cache import enable_compilation_cache
    from wmrjax.runtime.sharding import ensemble_mesh
    from wmrjax.tune import Interrupted
    from wmrjax.tune.pareto import pareto_front

    mesh = ensemble_mesh(config.devices, option="--devices")
    enable_compilation_cache()
    writer = distributed.is_writer()
    if writer and args.resume:
        print(f"resuming the front in {out} (its saved configuration is used)",
              file=sys.stderr)
    try:
        result = pareto_front(config, weight, values, out=out, resume=args.resume,
                              overwrite=args.overwrite, progress=writer,
                              plots=not args.no_plots, mesh=mesh)
    except Interrupted:
        listed = ",".join(value_label(v) for v in values)
        print(f"{PROG}: interrupted; finished runs are in {out / 'pareto.csv'}, continue "
              f"with: {PROG} --out {out} --pareto w-{weight}={listed} --resume",
              file=sys.stderr)
        return 130
    if not writer:
        return 0
    print(f"{config.ctrl} front over w_{weight} (held-out, {config.heldout} runs, exact "
          "controller), before -> after:")
    names = ("track (m)", "chatter (N m/s)", "effort (N m)", "cost")
    print(f"  {'w_' + weight:>10}  " + "  ".join(f"{n:<24}" for n in names) + "  diverged")
    for r in result.rows:
        cells = [f"{r[k + '_before']:>10.4g} -> {r[k + '_after']:<10.4g}"
                 for k in ("track", "chatter", "effort", "cost")]
        print(f"  {value_label(r['value']):>10}  " + "  ".join(cells)
              + f"  {r['diverged_after']:>8}")
    print("at initial gains, same held-out runs:")
    for p in result.reference:
        cells = [f"{p[k]:>10.4g}{'':14}" for k in ("track", "chatter", "effort")]
        print(f"  {p['ctrl'].upper():>10}  " + "  ".join(cells) + f"  {'':24}  {p['diverged']:>8}")
    dominated = result.dominated()
    if dominated:
        pairs = ", ".join(f"{value_label(values[j])} beats {value_label(values[i])}"
                          for i, j in dominated)
        print(f"note: not monotone: less chattering and less tracking error at once "
              f"(w_{weight} {pairs})")
    print(f"written to {out}: pareto.csv, pareto_reference.csv"
          + ("" if args.no_plots else ", pareto.png") + ", one run folder per value")
    return 0


def main(argv: list[str] | None = None) -> int:
    from wmrjax.cli.flags import distributed_options
    from wmrjax.runtime import distributed
    from wmrjax.tune.checkpoint import CHECKPOINT, load_checkpoint
    from wmrjax.tune.pareto import MARKER
    from wmrjax.tune.run import check_run_folder

    args = build_parser().parse_args(argv)
    dist = distributed_options(args)
    out = Path(args.out)
    if args.pareto is not None or (args.resume and (out / MARKER).exists()
                                   and not (out / CHECKPOINT).exists()):
        return _front(args, dist, out)
    # Everything is checked before JAX starts (and before jax.distributed connects).
    if args.resume:
        check_run_folder(out, resume=True)
        from wmrjax.tune import TuneConfig

        record, _ = load_checkpoint(out / CHECKPOINT)
        config = TuneConfig.from_dict(record["config"]).replace(devices=args.devices)
    else:
        if args.ctrl is None:
            raise CliError("--ctrl is required (fl, smc or fsmc), unless --resume continues "
                           "a saved run")
        config = config_from_args(args)
        check_run_folder(out, overwrite=args.overwrite)
    distributed.initialize(dist)  # before any JAX computation
    from wmrjax.runtime.cache import enable_compilation_cache
    from wmrjax.runtime.sharding import device_summary, ensemble_mesh
    from wmrjax.tune import Interrupted, tune

    mesh = ensemble_mesh(config.devices, option="--devices")
    enable_compilation_cache()
    writer = distributed.is_writer()  # only process 0 writes and prints
    if writer and args.resume:
        print(f"resuming {out} at iteration {record['iteration']} (its saved configuration "
              "is used)", file=sys.stderr)
    try:
        result = tune(config, out=out, resume=args.resume, progress=writer,
                      plots=not args.no_plots, overwrite=args.overwrite, mesh=mesh)
    except Interrupted as stop:
        print(f"{PROG}: interrupted at iteration {stop.iteration}; state saved, continue "
              f"with: {PROG} --out {out} --resume", file=sys.stderr)
        return 130
    if not writer:
        return 0
    b, a = result.heldout_before, result.heldout_after
    dev = device_summary(mesh)
    split = (f" over {dev['devices']} devices" if dev["devices"] > 1 else "") + (
        f" in {dev['processes']} processes" if dev["processes"] > 1 else "")
    print(f"held-out ({config.heldout} runs, exact controller), before -> after:")
    for k in ("cost", "track", "heading", "chatter", "effort", "diverged"):
        print(f"  {k:<9} {b[k]:>12.5g} -> {a[k]:>12.5g}")
    print(f"rollouts used: {result.rollouts}{split}, wall time {result.wall_s:.1f} s; "
          f"gains written to {out / 'gains.json'}")
    return 0


def cli(argv: list[str] | None = None) -> int:
    """:func:`main` with one-line errors: the exit status (2 for a bad option)."""
    return run_cli(main, argv, PROG)


def script() -> int:
    """``python -m tuning.optimise`` and the ``wmrjax-optimise`` console script: the programs'
    start-up (devices, XLA flags; before JAX starts), then :func:`cli`."""
    return run_script(main, PROG)


if __name__ == "__main__":
    sys.exit(script())

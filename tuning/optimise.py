"""Gain tuning: ``python -m tuning.optimise --ctrl fl|smc|fsmc [options]``.

Each iteration draws a fresh batch of scenario realisations (keys folded from the seed
and the iteration number, so a run is reproducible and resumable), simulates the batch
with ``vmap`` and steps the gains:

* ``--method adam`` (default): gradients of the cost (see :mod:`wmrjax.tune.cost`)
  through the whole batch of rollouts, reverse mode with ``jax.checkpoint`` over scan
  segments (memory O(sqrt(horizon))) or forward mode (``jacfwd``: memory flat in the
  horizon, cost grows with the number of gains); optax Adam with global-norm clipping and
  a warm-up/cosine schedule, non-finite gradients zeroed before they reach the gains.
  Training uses the controller's smooth variant (``tanh`` for the sign law, the smooth
  fuzzy engine) with a temperature annealed geometrically; every reported evaluation
  uses the exact controller.
* ``--method cmaes``: CMA-ES (the ``cma`` package) on the same parametrisation, cost,
  batches and held-out set, exact controller; ``--method random``: random search (the
  incumbent runs again beside each generation's candidates on the same keys, so it is
  kept or replaced on common random numbers).

Held-out evaluation: ``--heldout`` realisations drawn from a key stream never used in
training; before/after metrics and the cost-vs-rollouts curve are computed there.

Outputs in ``--out``: ``gains.json`` (the format ``tuning.montecarlo --gains`` reads),
``history.csv``, ``heldout.csv`` (held-out cost against rollouts used), ``checkpoint.pkl``
(every ``--checkpoint-every`` iterations, atomic), figures. ``--resume`` continues a
killed run from its checkpoint and reaches the same result as an uninterrupted run.

Devices and hosts (see ``docs/scaling.md``): every batch of runs (training, held-out, each
CMA-ES / random-search candidate's) is split over every device JAX sees, or the first
``--devices N``; ``--coordinator HOST:PORT --num-processes N --process-id I`` (or the
``WMRJAX_*`` variables of :mod:`wmrjax.runtime.distributed`) joins several processes / hosts, all
taking the same steps, and only process 0 writes and prints. Padded runs (when a batch is
not a multiple of the device count) are in no cost, term, count or gradient; the gains
agree with a one-device run to rounding.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import math
import platform
import signal
import sys
import time
from pathlib import Path
from typing import Any

from wmrjax.cli.parsing import CliError, OneLineParser, run_cli

PROG = "python -m tuning.optimise"

DEFAULTS = {
    # per controller: (iters, batch, lr, temperature start, temperature end, horizon s).
    # Sized so the default run ends in under 5 minutes on a 2-core CPU (FSMC's were set
    # when one gradient step over 8 x 20 s cost ~8 s there; since the engine's partials
    # are taken by complex step it is ~1 s, and the default run takes ~1 minute; kept so
    # results stay comparable, see docs/performance.md).
    "fl": (40, 16, 0.1, 1.0, 1.0, 40.0),
    "smc": (40, 16, 0.1, 0.05, 0.002, 40.0),
    "fsmc": (24, 8, 0.1, 0.1, 0.01, 20.0),
}


def build_parser() -> OneLineParser:
    p = OneLineParser(prog=PROG, description="Tune controller gains against a noisy ensemble.")
    p.add_argument("--ctrl", required=True, help="controller to tune: fl, smc or fsmc")
    p.add_argument("--switch", default="sign", help="SMC switching law evaluated (sign, "
                   "saturation, tanh) [sign]")
    p.add_argument("--scenario", default="paper", help="scenario name or TOML/JSON file [paper]")
    p.add_argument("--reference", default="paper", help="paper, circle or figure8 [paper]")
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
                   help="controller period, s [= dt]")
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
    p.add_argument("--resume", action="store_true", help="continue the run saved in --out")
    p.add_argument("--overwrite", action="store_true", help="replace files in a non-empty --out")
    p.add_argument("--no-plots", action="store_true", help="skip the figures")
    p.add_argument("--x64", action="store_true", help="float64 (default float32)")
    from wmrjax.cli.flags import add_distributed_arguments

    add_distributed_arguments(p)  # --devices, --coordinator, --num-processes, --process-id
    return p


def make_config(args: Any) -> dict[str, Any]:
    """Validate every option (before any compilation) and return the run configuration."""
    from wmrjax.controllers import CONTROLLERS
    from wmrjax.plant.reference import REFERENCES
    from wmrjax.sim.rollout import make_time_grid
    from wmrjax.tune.cost import CostWeights
    from wmrjax.uncertainty.scenarios import resolve_scenario

    if args.ctrl not in DEFAULTS:
        raise CliError(f"--ctrl={args.ctrl!r} is not allowed; allowed: "
                       f"{', '.join(k for k in DEFAULTS if k in CONTROLLERS)}")
    if args.method not in ("adam", "cmaes", "random"):
        raise CliError(f"--method={args.method!r} is not allowed; allowed: adam, cmaes, random")
    if args.grad_mode not in ("reverse", "forward", "auto"):
        raise CliError(f"--grad-mode={args.grad_mode!r} is not allowed; allowed: reverse, "
                       "forward, auto")
    if args.inputs not in ("stream", "arrays"):
        raise CliError(f"--inputs={args.inputs!r} is not allowed; allowed: stream, arrays")
    if args.objective not in ("mean", "cvar"):
        raise CliError(f"--objective={args.objective!r} is not allowed; allowed: mean, cvar")
    if not (0.0 <= args.alpha < 1.0):
        raise CliError(f"--alpha={args.alpha!r} is not allowed; allowed: 0 <= alpha < 1")
    if args.reference not in REFERENCES:
        raise CliError(f"--reference={args.reference!r} is not allowed; allowed: "
                       f"{', '.join(REFERENCES)}")
    iters0, batch0, lr0, t0, t1, horizon0 = DEFAULTS[args.ctrl]
    horizon = horizon0 if args.horizon is None else args.horizon
    iters = iters0 if args.iters is None else args.iters
    batch = batch0 if args.batch is None else args.batch
    lr = lr0 if args.lr is None else args.lr
    for name, value in (("--iters", iters), ("--batch", batch), ("--heldout", args.heldout),
                        ("--eval-every", args.eval_every),
                        ("--checkpoint-every", args.checkpoint_every),
                        ("--popsize", args.popsize)):
        if value < 1:
            raise CliError(f"{name}={value} is not allowed; allowed: an integer >= 1")
    if args.method == "cmaes" and args.popsize < 2:
        raise CliError(f"--popsize={args.popsize} is not allowed for cmaes; allowed: >= 2")
    if not (math.isfinite(lr) and lr > 0):
        raise CliError(f"--lr={lr!r} is not allowed; allowed: a finite number > 0")
    try:
        grid = make_time_grid(horizon, args.dt, args.control_period)
    except ValueError as err:
        raise CliError(str(err).replace("t_final", "--horizon")) from None
    try:
        weights = CostWeights(args.w_track, args.w_heading, args.w_chatter, args.w_effort)
    except ValueError as err:
        raise CliError(str(err)) from None
    scenario = resolve_scenario(args.scenario)
    budget = args.budget if args.budget is not None else iters * batch
    if budget < 1:
        raise CliError(f"--budget={budget} is not allowed; allowed: an integer >= 1")
    if args.method == "cmaes":
        try:
            import cma  # noqa: F401
        except ImportError:
            raise CliError("--method cmaes needs the 'cma' package: pip install cma") from None
    options: dict[str, Any] = {}
    if args.ctrl == "smc":
        options["switch"] = args.switch
        from wmrjax.controllers.switching import SWITCHING_LAWS

        if args.switch not in SWITCHING_LAWS:
            raise CliError(f"--switch={args.switch!r} is not allowed; allowed: "
                           f"{', '.join(SWITCHING_LAWS)}")
    if args.ctrl == "fsmc":
        options["engine"] = "exact"
    return {
        "ctrl": args.ctrl, "options": options, "scenario": scenario.to_dict(),
        "reference": args.reference, "method": args.method, "iters": iters, "batch": batch,
        "budget": budget, "popsize": args.popsize, "lr": lr, "horizon": grid.t_final,
        "dt": grid.dt, "control_period": grid.control_period,
        "weights": dataclasses.asdict(weights), "objective": args.objective,
        "alpha": args.alpha, "grad_mode": args.grad_mode, "inputs": args.inputs,
        "init": args.init,
        "heldout": args.heldout, "eval_every": args.eval_every,
        "checkpoint_every": args.checkpoint_every, "seed": args.seed,
        "temperature": [t0, t1], "x64": bool(args.x64),
    }


class Tuner:
    """Everything jitted that a tuning run needs, built from its configuration.

    The runs of every batch (training batch, held-out set, each candidate's batch of
    CMA-ES / random search) are split over ``mesh`` (default
    :func:`wmrjax.runtime.sharding.ensemble_mesh` of ``devices``: every device of every process):
    inside each jitted function the keys are padded with copies of the last key to a
    multiple of the device count, each device simulates its slice (``shard_map``), and
    the per-run outputs are cut back to the real runs before the batch cost, its
    gradient, the terms and the counts. The gradient is summed over the devices by XLA;
    the gains agree with a one-device run to rounding (the batch mean is summed in
    another order), and on one device they are the same bits as without a mesh.
    """

    def __init__(self, config: dict[str, Any], devices: int | None = None,
                 mesh: Any = None) -> None:
        import jax
        import jax.numpy as jnp
        from jax.sharding import NamedSharding
        from jax.sharding import PartitionSpec as P

        import wmrjax as W
        from wmrjax.controllers import get_controller
        from wmrjax.io.gains import load_gains
        from wmrjax.montecarlo.ensemble import ensemble_terms
        from wmrjax.runtime.sharding import (
            AXIS,
            ensemble_mesh,
            pad_rows,
            pad_to_multiple,
            replicate,
            runs_sharded,
        )
        from wmrjax.sim.rollout import sqrt_segment
        from wmrjax.tune.cost import CostWeights, reduce_batch, run_cost
        from wmrjax.tune.gain_space import gain_space_for
        from wmrjax.uncertainty.scenarios import Scenario

        self.config = c = config
        self.mesh = mesh = ensemble_mesh(devices, option="--devices") if mesh is None else mesh
        n_dev = int(mesh.size)
        # Every argument and result is whole on every device of the mesh (the keys are
        # split inside the functions), so every process can read every result.
        whole = NamedSharding(mesh, P())

        def jit(fn: Any, n_args: int) -> Any:
            return jax.jit(fn, in_shardings=(whole,) * n_args, out_shardings=whole)

        self.controller = get_controller(c["ctrl"], **c["options"])  # exact: evaluation
        self.train_controller = self.controller.smooth()
        self.nominal = W.RobotParams()
        self.reference = W.get_reference(c["reference"], self.nominal)
        self.scenario = Scenario.from_dict(c["scenario"])
        self.weights = CostWeights(**c["weights"])
        self.space = gain_space_for(c["ctrl"], self.controller)
        template = self.controller.default_gains()
        if c["init"]:
            loaded = load_gains(c["init"])
            if c["ctrl"] not in loaded:
                raise CliError(f"--init {c['init']!r} has no gains for --ctrl {c['ctrl']}; it "
                               f"has {', '.join(loaded)}")
            template = loaded[c["ctrl"]][1]
        self.template = template
        # Gains live whole on every device of the mesh, as the optimiser's results do (the
        # mesh is part of an array's type: host gains would compile a second program).
        self.replicate = lambda tree: replicate(tree, mesh)
        self.z0 = self.replicate(self.space.from_gains(template))
        self.n_samples = round(c["horizon"] / c["control_period"])
        kw = dict(t_final=c["horizon"], dt=c["dt"], control_period=c["control_period"])
        seed_key = jax.random.PRNGKey(c["seed"])
        self.train_key = jax.random.fold_in(seed_key, 0)
        self.heldout_keys = jax.random.split(jax.random.fold_in(seed_key, 1), c["heldout"])
        t0, t1 = c["temperature"]
        self.t0, self.t1 = t0, t1
        # Reverse mode through 40 000 steps: rematerialise scan segments of ~sqrt(N) steps.
        seg = sqrt_segment(self.n_samples)

        def gains_at(z: Any, temperature: Any) -> Any:
            g = self.space.to_gains(z, template)
            if hasattr(g, "temperature"):
                g = dataclasses.replace(g, temperature=temperature)
            return g

        # Runs saved before --inputs existed drew arrays: a resumed one goes on doing so.
        stream = c.get("inputs", "arrays") == "stream"

        def terms_of(controller: Any, gains: Any, keys: Any, checkpoint: bool) -> Any:
            # The terms accumulated in the loop (wmrjax.sim.running): no per-sample record; with
            # the inputs streamed (wmrjax.uncertainty.streams) nothing of length N at all, so forward
            # mode's memory is flat in the horizon and reverse mode's grows as sqrt(N).
            rt = ensemble_terms(controller, gains, self.scenario, keys, self.nominal,
                                self.reference, checkpoint_every=seg if checkpoint else None,
                                stream=stream, **kw)
            return rt.terms, rt.diverged

        self.gains_at = gains_at

        def split(per_run: Any, keys: Any, *shared: Any) -> Any:
            """``per_run(*shared, keys)`` with the runs split over the mesh: ``keys`` padded
            with copies of the last key to a multiple of the device count, each device
            simulating its slice, and the outputs cut back to the real runs (the padded
            ones never reach a reduction, nor get a gradient)."""
            n = int(keys.shape[0])
            padded = pad_rows(keys, pad_to_multiple(n, n_dev))
            specs = (*(P() for _ in shared), P(AXIS))
            out = runs_sharded(per_run, mesh, specs, P(AXIS))(*shared, padded)
            return jax.tree_util.tree_map(lambda v: v[:n], out)

        def eval_terms(z: Any, keys: Any) -> Any:
            def per_run(z: Any, keys: Any) -> Any:
                return terms_of(self.controller, gains_at(z, t1), keys, False)

            return split(per_run, keys, z)

        self.eval_terms = jit(eval_terms, 2)

        def train_loss(z: Any, keys: Any, temperature: Any, norms: Any) -> Any:
            checkpoint = self.grad_mode == "reverse"

            def per_run(z: Any, temperature: Any, norms: Any, keys: Any) -> Any:
                terms, div = terms_of(self.train_controller, gains_at(z, temperature), keys,
                                      checkpoint)
                return run_cost(terms, div, self.weights, norms), terms, div

            costs, terms, div = split(per_run, keys, z, temperature, norms)
            loss = reduce_batch(costs, c["objective"], c["alpha"])
            return loss, ({k: jnp.mean(v) for k, v in terms.items()}, jnp.sum(div))

        self.train_loss_value = lambda z, keys, temperature, norms: train_loss(
            z, keys, temperature, norms)[0]
        n_params = sum(2 for _ in self.space.names)
        mode = c["grad_mode"]
        self.grad_mode = ("forward" if n_params < 4 else "reverse") if mode == "auto" else mode
        if self.grad_mode == "reverse":
            self.value_and_grad = jit(jax.value_and_grad(train_loss, has_aux=True), 4)
        else:
            def fwd(z: Any, keys: Any, temperature: Any, norms: Any) -> Any:
                def f(zz: Any) -> Any:
                    loss, aux = train_loss(zz, keys, temperature, norms)
                    return loss, (loss, aux)

                jac, (loss, aux) = jax.jacfwd(f, has_aux=True)(z)
                return (loss, aux), jac

            self.value_and_grad = jit(fwd, 4)

        def heldout_cost(z: Any, norms: Any) -> Any:
            terms, div = eval_terms(z, self.heldout_keys)
            costs = run_cost(terms, div, self.weights, norms)
            return reduce_batch(costs, c["objective"], c["alpha"]), terms, div

        self.heldout_cost = jit(heldout_cost, 2)

        def population_cost(zs: Any, keys: Any, norms: Any) -> Any:  # exact controller, ES
            def per_run(zs: Any, norms: Any, keys: Any) -> Any:
                def one(z: Any) -> Any:
                    terms, div = terms_of(self.controller, gains_at(z, t1), keys, False)
                    return run_cost(terms, div, self.weights, norms)

                return jax.vmap(one)(zs).T  # (runs, population): runs lead, to be split

            costs = split(per_run, keys, zs, norms).T  # (population, runs)
            return jax.vmap(lambda cc: reduce_batch(cc, c["objective"], c["alpha"]))(costs)

        self.population_cost = jit(population_cost, 3)

    def batch_keys(self, iteration: int) -> Any:
        import jax

        return jax.random.split(jax.random.fold_in(self.train_key, iteration),
                                self.config["batch"])

    def temperature(self, iteration: int) -> float:
        n = max(1, self.config["iters"] - 1)
        return float(self.t0 * (self.t1 / self.t0) ** (min(iteration, n) / n))

    def norms(self) -> dict[str, float]:
        """Batch means of each term for the initial gains (exact controller, batch 0)."""
        import numpy as np

        terms, div = self.eval_terms(self.z0, self.batch_keys(0))
        keep = ~np.asarray(div)
        if not keep.any():
            raise CliError("every run of the first batch diverges with the initial gains; "
                           "start from gains that keep the loop stable (--init)")
        out = {}
        for k, v in terms.items():
            m = float(np.mean(np.asarray(v)[keep]))
            out[k] = m if m > 0 and math.isfinite(m) else 1.0
        return out

    def heldout_report(self, z: Any, norms: dict[str, float]) -> dict[str, Any]:
        import numpy as np

        cost, terms, div = self.heldout_cost(self.replicate(z), norms)
        keep = ~np.asarray(div)
        rep = {"cost": float(cost), "diverged": int((~keep).sum())}
        for k, v in terms.items():
            v = np.asarray(v)[keep]
            rep[k] = float(np.mean(v)) if v.size else float("nan")
        return rep


def _flat(z: dict[str, Any]) -> Any:
    import numpy as np

    return np.concatenate([np.asarray(z[k], dtype=float).ravel() for k in sorted(z)])


def _unflat(x: Any, like: dict[str, Any]) -> dict[str, Any]:
    import jax.numpy as jnp
    import numpy as np

    out, i = {}, 0
    for k in sorted(like):
        n = np.size(like[k])
        out[k] = jnp.asarray(np.asarray(x[i:i + n]).reshape(np.shape(like[k])))
        i += n
    return out


def _gains_row(tuner: Tuner, z: Any) -> dict[str, float]:
    import numpy as np

    g = tuner.space.to_gains(z, tuner.template)
    row = {}
    for n in tuner.space.names:
        v = np.asarray(getattr(g, n), dtype=float)
        row[f"{n}_X"], row[f"{n}_Y"] = float(v[0]), float(v[1])
    return row


def run_adam(tuner: Tuner, state: dict[str, Any], out: Path, progress: Any) -> dict[str, Any]:
    import jax
    import jax.numpy as jnp
    import numpy as np
    import optax

    c = tuner.config
    schedule = optax.warmup_cosine_decay_schedule(
        init_value=c["lr"] / 10, peak_value=c["lr"], warmup_steps=max(1, c["iters"] // 10),
        decay_steps=c["iters"], end_value=c["lr"] / 10)
    optimiser = optax.chain(optax.zero_nans(), optax.clip_by_global_norm(1.0),
                            optax.adam(schedule))
    z = tuner.replicate({k: jnp.asarray(v) for k, v in state["z"].items()})
    opt_state = state.get("opt_state")
    opt_state = optimiser.init(z) if opt_state is None else jax.tree_util.tree_map(
        jnp.asarray, opt_state)
    norms = state["norms"]
    while state["iteration"] < c["iters"]:
        it = state["iteration"]
        t_start = time.perf_counter()
        temp = tuner.temperature(it)
        (loss, (terms, n_div)), grads = tuner.value_and_grad(z, tuner.batch_keys(it), temp, norms)
        gnorm = float(optax.global_norm(grads))
        finite = math.isfinite(float(loss)) and math.isfinite(gnorm)
        if finite:
            updates, opt_state = optimiser.update(grads, opt_state, z)
            z = optax.apply_updates(z, updates)
        # else: skip the step entirely: nothing non-finite reaches the gains.
        state["rollouts"] += c["batch"]
        row = {"iteration": it, "loss": float(loss), "grad_norm": gnorm,
               "temperature": temp, "diverged": int(n_div), "skipped": int(not finite),
               "rollouts": state["rollouts"], **{f"term_{k}": float(v) for k, v in terms.items()},
               **_gains_row(tuner, z), "wall_s": time.perf_counter() - t_start}
        state["history"].append(row)
        state["iteration"] = it + 1
        state["z"] = {k: np.asarray(v) for k, v in z.items()}
        state["opt_state"] = jax.tree_util.tree_map(np.asarray, opt_state)
        if (it + 1) % c["eval_every"] == 0 or it + 1 == c["iters"]:
            rep = tuner.heldout_report(z, norms)
            state["heldout_curve"].append({"rollouts": state["rollouts"], **rep})
        progress.update(1, loss=f"{float(loss):.4f}")
        if (it + 1) % c["checkpoint_every"] == 0:
            _save(out, state)
    return state


def run_blackbox(tuner: Tuner, state: dict[str, Any], out: Path,
                 progress: Any) -> dict[str, Any]:
    """CMA-ES or random search in the unconstrained space; same batches, exact controller."""
    import jax.numpy as jnp
    import numpy as np

    c = tuner.config
    pop = c["popsize"]
    x0 = _flat(tuner.z0)
    norms = state["norms"]
    if c["method"] == "cmaes":
        import cma

        es: Any = state.get("es")
        if es is None:
            es = cma.CMAEvolutionStrategy(x0, 0.5, {"popsize": pop, "seed": c["seed"] + 1,
                                                    "verbose": -9})
    rng_state = state.get("rng")
    rng = np.random.default_rng(c["seed"] + 2)
    if rng_state is not None:
        rng.bit_generator.state = rng_state
    per_generation = (pop if c["method"] == "cmaes" else pop + 1) * c["batch"]
    generations = max(1, c["budget"] // per_generation)
    while state["iteration"] < generations:
        it = state["iteration"]
        t_start = time.perf_counter()
        if c["method"] == "cmaes":
            cands = np.asarray(es.ask())
        else:  # random search: around the initial gains, +-1.5 in z (a factor ~4 in gain)
            cands = x0 + rng.uniform(-1.5, 1.5, size=(pop, x0.size))
            # The incumbent runs again on this generation's keys, beside the candidates:
            # comparing a candidate's cost on this batch with the incumbent's cost on an
            # earlier batch would favour whichever drew the easier batch (winner's curse).
            cands = np.concatenate([_flat(state["z"])[None], cands])
        zs = {k: jnp.stack([_unflat(x, tuner.z0)[k] for x in cands]) for k in tuner.z0}
        costs = np.asarray(tuner.population_cost(zs, tuner.batch_keys(it), norms), dtype=float)
        costs = np.where(np.isfinite(costs), costs, 1e6)
        best = int(np.argmin(costs))
        if c["method"] == "cmaes":
            es.tell(list(cands), list(costs))
            if costs[best] < state.get("best_cost", np.inf):
                state["best_cost"] = float(costs[best])
        else:  # the best of incumbent and candidates on common keys
            state["best_cost"] = float(costs[best])
            state["z"] = {k: np.asarray(v) for k, v in _unflat(cands[best], tuner.z0).items()}
        if c["method"] == "cmaes":
            # CMA-ES's own estimate of the optimum: its mean, not the luckiest sample.
            state["z"] = {k: np.asarray(v) for k, v in _unflat(es.mean, tuner.z0).items()}
        state["rollouts"] += len(cands) * c["batch"]
        row = {"iteration": it, "loss": float(np.min(costs)), "loss_mean": float(np.mean(costs)),
               "rollouts": state["rollouts"], **_gains_row(tuner, state["z"]),
               "wall_s": time.perf_counter() - t_start}
        state["history"].append(row)
        state["iteration"] = it + 1
        if c["method"] == "cmaes":
            state["es"] = es
        state["rng"] = rng.bit_generator.state
        if (it + 1) % c["eval_every"] == 0 or it + 1 == generations:
            rep = tuner.heldout_report(state["z"], norms)
            state["heldout_curve"].append({"rollouts": state["rollouts"], **rep})
        progress.update(1, best=f"{state['best_cost']:.4f}")
        if (it + 1) % c["checkpoint_every"] == 0:
            _save(out, state)
    return state


def _csv_text(rows: list[dict[str, Any]]) -> str:
    if not rows:
        return ""
    keys: list[str] = []
    for r in rows:
        keys += [k for k in r if k not in keys]
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=keys)
    w.writeheader()
    for r in rows:
        w.writerow({k: (f"{v:.10g}" if isinstance(v, float) else v) for k, v in r.items()})
    return buf.getvalue()


def _versions() -> dict[str, str]:
    import jax
    import numpy as np
    import optax

    import wmrjax

    return {"wmrjax": wmrjax.__version__, "jax": jax.__version__, "optax": optax.__version__,
            "numpy": np.__version__, "python": platform.python_version()}


def write_outputs(tuner: Tuner, state: dict[str, Any], out: Path, plots: bool,
                  write: bool = True) -> dict[str, Any]:
    """The held-out evaluation of the final gains (every process: it is a sharded
    computation) and, if ``write``, ``gains.json``, the CSVs and (``plots``) figures."""
    from wmrjax.io.atomic import atomic_write_text
    from wmrjax.io.gains import gains_to_dict, save_gains
    from wmrjax.runtime.sharding import device_summary

    c = tuner.config
    z_final = state["z"]
    before = state["heldout_before"]
    after = tuner.heldout_report(z_final, state["norms"])
    gains = tuner.gains_at(z_final, tuner.t1)
    gains = dataclasses.replace(gains, **{f.name: getattr(tuner.template, f.name)
                                          for f in dataclasses.fields(gains)
                                          if f.name not in tuner.space.names})
    import numpy as np

    gains = dataclasses.replace(gains, **{n: np.asarray(getattr(gains, n), dtype=float)
                                          for n in tuner.space.names})
    result = {
        "heldout_before": before, "heldout_after": after, "norms": state["norms"],
        "rollouts": state["rollouts"], "wall_s": state["wall_s"],
        "grad_mode": tuner.grad_mode if c["method"] == "adam" else None,
        "initial_gains": gains_to_dict(tuner.template),
        "sharding": device_summary(tuner.mesh),
    }
    if not write:
        return result
    save_gains(out / "gains.json", {c["ctrl"]: (tuner.controller, gains)}, config=c,
               result=result, versions=_versions())
    atomic_write_text(out / "history.csv", _csv_text(state["history"]))
    atomic_write_text(out / "heldout.csv", _csv_text(
        [{"rollouts": 0, **before}, *state["heldout_curve"]]))
    if plots:
        plot_outputs(tuner, state, out, gains)
    return result


def plot_outputs(tuner: Tuner, state: dict[str, Any], out: Path, gains: Any) -> None:
    import jax
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from wmrjax.montecarlo.ensemble import run_one

    hist = state["history"]
    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    ax[0].plot([h["iteration"] for h in hist], [h["loss"] for h in hist])
    ax[0].set(xlabel="iteration", ylabel="training cost", title="training cost")
    curve = [{"rollouts": 0, **state["heldout_before"]}, *state["heldout_curve"]]
    ax[1].plot([h["rollouts"] for h in curve], [h["cost"] for h in curve], "o-")
    ax[1].set(xlabel="rollouts used", ylabel="held-out cost (exact controller)",
              title="held-out cost")
    fig.tight_layout()
    fig.savefig(out / "cost_history.png", dpi=100)
    plt.close(fig)
    c = tuner.config
    key = tuner.heldout_keys[0]
    runs = {}
    for label, g in (("initial", tuner.template), ("tuned", gains)):
        runs[label] = jax.device_get(run_one(tuner.controller, g, tuner.scenario, key,
                                             tuner.nominal, tuner.reference, t_final=c["horizon"],
                                             dt=c["dt"], control_period=c["control_period"]))
    fig, ax = plt.subplots(1, 3, figsize=(15, 4))
    ref = runs["initial"].reference.q
    ax[0].plot(ref[:, 0], ref[:, 1], "k--", label="reference")
    for label, tr in runs.items():
        ax[0].plot(tr.state[:, 0], tr.state[:, 1], label=label)
        err = np.hypot(*np.asarray(tr.position_error).T)
        ax[1].semilogy(tr.t, np.maximum(err, 1e-9), label=label)
        ax[2].plot(tr.t, tr.torque[:, 0], label=f"{label} T_R", alpha=0.7)
    ax[0].set(xlabel="X [m]", ylabel="Y [m]", aspect="equal", title="path (held-out run 0)")
    ax[1].set(xlabel="t [s]", ylabel="|q_d - q| [m]", title="position error")
    ax[2].set(xlabel="t [s]", ylabel="T_R [N m]", title="right-wheel torque")
    for a in ax:
        a.legend()
    fig.tight_layout()
    fig.savefig(out / "before_after.png", dpi=100)
    plt.close(fig)


class _Quiet:
    """Progress of the processes that do not print (multi-process runs)."""

    def update(self, *args: Any, **kwargs: Any) -> None:
        pass

    def close(self) -> None:
        pass


def _save(out: Path, state: dict[str, Any]) -> None:
    """Checkpoint, from process 0 only (every process holds the same state)."""
    from wmrjax.runtime.distributed import is_writer
    from wmrjax.tune.checkpoint import save_checkpoint

    if is_writer():
        save_checkpoint(out / "checkpoint.pkl", state)


def main(argv: list[str] | None = None) -> int:
    from wmrjax.runtime import distributed

    args = build_parser().parse_args(argv)
    from wmrjax.cli.flags import distributed_options

    dist = distributed_options(args)
    from wmrjax.io.atomic import prepare_out_dir

    out = Path(args.out)
    # Everything is checked before JAX starts (and before jax.distributed connects).
    if args.resume:
        prepare_out_dir(out, overwrite=False, resume=True, marker="checkpoint.pkl",
                        create=False)
        from wmrjax.tune.checkpoint import load_checkpoint

        state = load_checkpoint(out / "checkpoint.pkl")
        config = state["config"]
        resume_at = state["iteration"]
    else:
        config = make_config(args)
        prepare_out_dir(out, overwrite=args.overwrite, create=False)
        state = None
    import jax

    if config["x64"]:
        jax.config.update("jax_enable_x64", True)
    distributed.initialize(dist)  # before any JAX computation
    from wmrjax.runtime.sharding import device_summary, ensemble_mesh

    mesh = ensemble_mesh(args.devices, option="--devices")
    from wmrjax.runtime.cache import enable_compilation_cache

    enable_compilation_cache()
    writer = distributed.is_writer()  # only process 0 writes and prints
    if writer:
        prepare_out_dir(out, overwrite=args.overwrite, resume=args.resume)
        if args.resume:
            print(f"resuming {out} at iteration {resume_at} (its saved configuration is "
                  "used)", file=sys.stderr)
    from tuning.progress import Progress

    tuner = Tuner(config, mesh=mesh)
    if state is None:
        norms = tuner.norms()
        state = {"config": config, "iteration": 0, "rollouts": 0, "history": [],
                 "heldout_curve": [], "z": {k: v for k, v in tuner.z0.items()},
                 "opt_state": None, "norms": norms, "wall_s": 0.0,
                 "heldout_before": tuner.heldout_report(tuner.z0, norms)}
        _save(out, state)
    total = config["iters"] if config["method"] == "adam" else max(
        1, config["budget"] // (config["popsize"] * config["batch"]))
    progress: Any = (Progress(total, desc=f"{config['method']} {config['ctrl']}") if writer
                     else _Quiet())
    progress.update(state["iteration"])
    stopped = {"flag": False}
    old = signal.getsignal(signal.SIGINT)
    t_wall = time.perf_counter()
    try:
        run = run_adam if config["method"] == "adam" else run_blackbox
        state = run(tuner, state, out, progress)
    except KeyboardInterrupt:
        stopped["flag"] = True
    finally:
        signal.signal(signal.SIGINT, old)
        progress.close()
    state["wall_s"] = state.get("wall_s", 0.0) + time.perf_counter() - t_wall
    _save(out, state)
    if stopped["flag"]:
        print(f"{PROG}: interrupted at iteration {state['iteration']}; state saved, continue "
              f"with: {PROG} --out {out} --resume", file=sys.stderr)
        return 130
    result = write_outputs(tuner, state, out, plots=not args.no_plots and writer,
                           write=writer)
    if not writer:
        return 0
    b, a = result["heldout_before"], result["heldout_after"]
    dev = device_summary(mesh)
    split = (f" over {dev['devices']} devices" if dev["devices"] > 1 else "") + (
        f" in {dev['processes']} processes" if dev["processes"] > 1 else "")
    print(f"held-out ({config['heldout']} runs, exact controller), before -> after:")
    for k in ("cost", "track", "heading", "chatter", "effort", "diverged"):
        print(f"  {k:<9} {b[k]:>12.5g} -> {a[k]:>12.5g}")
    print(f"rollouts used: {state['rollouts']}{split}, wall time {state['wall_s']:.1f} s; "
          f"gains written to {out / 'gains.json'}")
    return 0


if __name__ == "__main__":
    from wmrjax.cli.parsing import program_start

    program_start()  # devices and XLA flags, before JAX starts
    sys.exit(run_cli(main, None, PROG))

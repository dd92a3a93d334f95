"""The compiled pieces of a tuning run: :class:`Tuner`, built from a :class:`TuneConfig`.

Each iteration draws a fresh batch of scenario realisations (keys folded from the seed and
the iteration number, so a run is reproducible and resumable) and simulates it with
``vmap``. Training uses the controller's smooth variant (``tanh`` for the sign law, the
smooth fuzzy engine) at an annealed temperature; every reported evaluation uses the exact
controller. Held-out realisations come from a key stream never used in training.

Notation: ``z`` is the dict of unconstrained log-gains (:mod:`wmrjax.tune.gain_space`),
``keys`` an (n, 2) array of raw PRNG keys (one run each), ``norms`` the per-term
normalisers of the cost (:mod:`wmrjax.tune.cost`).

Devices: the runs of every batch (training batch, held-out set, each black-box
candidate's batch) are split over ``mesh`` (default
:func:`wmrjax.runtime.sharding.ensemble_mesh` of ``config.devices``): inside each jitted
function the keys are padded with copies of the last key to a multiple of the device
count, each device simulates its slice (``shard_map``), and the per-run outputs are cut
back to the real runs before the batch cost, its gradient, the terms and the counts. The
gains agree with a one-device run to rounding (the batch mean is summed in another order),
and on one device they are the same bits as without a mesh.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import NamedSharding
from jax.sharding import PartitionSpec as P

from wmrjax.montecarlo.ensemble import ensemble_terms, run_one
from wmrjax.plant.paths import check_path
from wmrjax.runtime.sharding import (
    AXIS,
    ensemble_mesh,
    pad_rows,
    pad_to_multiple,
    replicate,
    runs_sharded,
)
from wmrjax.sim.rollout import sqrt_segment
from wmrjax.tune.config import TuneConfig
from wmrjax.tune.cost import reduce_batch, run_cost
from wmrjax.tune.gain_space import gain_space_for
from wmrjax.uncertainty.inputs import Drawn, Streamed

__all__ = ["Tuner"]


@dataclasses.dataclass(frozen=True)
class _Structure:
    """What a tuning run's compiled programs depend on: static structure only (hashable).
    Every value that can be tuned, drawn or chosen per run (gains, weights, plant, reference,
    keys, temperatures, normalisers) is a traced argument instead."""

    controller: Any  # exact: evaluation
    train_controller: Any  # its smooth variant: training
    scenario: Any
    space: Any  # GainSpace
    t_final: float
    dt: float
    control_period: float
    inputs: Any  # Drawn() | Streamed()
    segment: int  # scan segment rematerialised by reverse mode
    objective: str
    alpha: float
    grad_mode: str  # "reverse" | "forward"
    mesh: Any
    actuators: Any = None  # the robot's Actuators (None: ideal)
    heading_model: str = "plant"
    sensing: Any = None  # the robot's Sensing (None: ideal)


def _gains_at(st: _Structure, z: Any, temperature: Any, template: Any) -> Any:
    g = st.space.to_gains(z, template)
    if hasattr(g, "temperature"):
        g = dataclasses.replace(g, temperature=temperature)
    return g


def _terms_of(st: _Structure, controller: Any, gains: Any, keys: Any, fixed: Any,
              checkpoint: bool) -> Any:
    # The terms accumulated in the loop (wmrjax.sim.running): no per-sample record; with
    # the inputs streamed nothing of length N at all, so forward mode's memory is flat in
    # the horizon and reverse mode's grows as sqrt(N).
    rt = ensemble_terms(controller, gains, st.scenario, keys, fixed["nominal"],
                        fixed["reference"], t_final=st.t_final, dt=st.dt,
                        control_period=st.control_period,
                        checkpoint_every=st.segment if checkpoint else None, inputs=st.inputs,
                        actuators=st.actuators, heading_model=st.heading_model,
                        sensing=st.sensing)
    return rt.terms, rt.diverged


def _split(st: _Structure, per_run: Any, keys: Any, *shared: Any) -> Any:
    """``per_run(*shared, keys)`` with the runs split over the mesh: ``keys`` padded with
    copies of the last key to a multiple of the device count, each device simulating its
    slice, and the outputs cut back to the real runs (the padded ones never reach a
    reduction, nor get a gradient)."""
    n = int(keys.shape[0])
    padded = pad_rows(keys, pad_to_multiple(n, int(st.mesh.size)))
    specs = (*(P() for _ in shared), P(AXIS))
    out = runs_sharded(per_run, st.mesh, specs, P(AXIS))(*shared, padded)
    return jax.tree_util.tree_map(lambda v: v[:n], out)


def _eval_terms(st: _Structure, z: Any, keys: Any, fixed: Any) -> Any:
    def per_run(z: Any, fixed: Any, keys: Any) -> Any:
        gains = _gains_at(st, z, fixed["t_end"], fixed["template"])
        return _terms_of(st, st.controller, gains, keys, fixed, False)

    return _split(st, per_run, keys, z, fixed)


def _train_loss(st: _Structure, z: Any, keys: Any, temperature: Any, norms: Any,
                fixed: Any) -> Any:
    def per_run(z: Any, temperature: Any, norms: Any, fixed: Any, keys: Any) -> Any:
        gains = _gains_at(st, z, temperature, fixed["template"])
        terms, div = _terms_of(st, st.train_controller, gains, keys, fixed,
                               st.grad_mode == "reverse")
        return run_cost(terms, div, fixed["weights"], norms), terms, div

    costs, terms, div = _split(st, per_run, keys, z, temperature, norms, fixed)
    loss = reduce_batch(costs, st.objective, st.alpha)
    return loss, ({k: jnp.mean(v) for k, v in terms.items()}, jnp.sum(div))


def _value_and_grad(st: _Structure, z: Any, keys: Any, temperature: Any, norms: Any,
                    fixed: Any) -> Any:
    if st.grad_mode == "reverse":
        return jax.value_and_grad(lambda zz: _train_loss(st, zz, keys, temperature, norms,
                                                         fixed), has_aux=True)(z)

    def f(zz: Any) -> Any:
        loss, aux = _train_loss(st, zz, keys, temperature, norms, fixed)
        return loss, (loss, aux)

    jac, (loss, aux) = jax.jacfwd(f, has_aux=True)(z)
    return (loss, aux), jac


def _heldout_cost(st: _Structure, z: Any, norms: Any, fixed: Any) -> Any:
    terms, div = _eval_terms(st, z, fixed["heldout_keys"], fixed)
    costs = run_cost(terms, div, fixed["weights"], norms)
    return reduce_batch(costs, st.objective, st.alpha), terms, div


def _population_cost(st: _Structure, zs: Any, keys: Any, norms: Any, fixed: Any) -> Any:
    def per_run(zs: Any, norms: Any, fixed: Any, keys: Any) -> Any:
        def one(z: Any) -> Any:  # exact controller
            gains = _gains_at(st, z, fixed["t_end"], fixed["template"])
            terms, div = _terms_of(st, st.controller, gains, keys, fixed, False)
            return run_cost(terms, div, fixed["weights"], norms)

        return jax.vmap(one)(zs).T  # (runs, population): runs lead, to be split

    costs = _split(st, per_run, keys, zs, norms, fixed).T  # (population, runs)
    return jax.vmap(lambda cc: reduce_batch(cc, st.objective, st.alpha))(costs)


@functools.lru_cache(maxsize=32)
def _programs(st: _Structure) -> dict[str, Any]:
    """The jitted programs of a structure, made once per process: two tuners that differ
    only in values (seed, weights, initial gains, plant, held-out keys) share them."""
    whole = NamedSharding(st.mesh, P())

    def jit(fn: Any, n_args: int) -> Any:
        # Every argument and result is whole on every device of the mesh (the keys are
        # split inside the functions), so every process can read every result.
        return jax.jit(functools.partial(fn, st), in_shardings=(whole,) * n_args,
                       out_shardings=whole)

    return {"eval_terms": jit(_eval_terms, 3), "value_and_grad": jit(_value_and_grad, 5),
            "heldout_cost": jit(_heldout_cost, 3), "population_cost": jit(_population_cost, 4)}


class _Bound:
    """A shared jitted program with this run's traced values (``fixed``) bound as its
    last argument; it traces and runs at the run's precision (``jax.enable_x64`` on or
    off), whatever the caller's default is."""

    def __init__(self, fn: Any, x64: bool, fixed: Any) -> None:
        self.fn, self.x64, self.fixed = fn, x64, fixed

    def __call__(self, *args: Any) -> Any:
        with jax.enable_x64(self.x64):
            return self.fn(*args, self.fixed)

    def lower(self, *args: Any) -> Any:
        with jax.enable_x64(self.x64):
            return self.fn.lower(*args, self.fixed)

    def __getattr__(self, name: str) -> Any:  # the jitted function's other attributes
        return getattr(self.fn, name)


class Tuner:
    """Everything jitted that a tuning run needs (see the module docstring).

    Attributes:
        config: the :class:`TuneConfig`.
        controller / train_controller: the exact controller and its smooth variant.
        space: the :class:`~wmrjax.tune.gain_space.GainSpace` of the tuned gains.
        template: the initial gains (untuned fields are kept from it).
        z0: the initial ``z``, replicated on the mesh.
        grad_mode: ``"reverse"`` or ``"forward"`` (``auto`` resolved).

    Jitted methods: ``value_and_grad(z, keys, temperature, norms)`` ->
    ``((loss, (terms, n_diverged)), dloss/dz)`` of the smooth training loss;
    ``eval_terms(z, keys)`` -> per-run ``(terms, diverged)`` of the exact controller;
    ``heldout_cost(z, norms)``; ``population_cost(zs, keys, norms)`` -> the batch cost of
    each candidate (leading axis of ``zs``) on the same keys. They are compiled once per
    structure (controller, scenario, tuned gains, time grid, inputs, objective, gradient
    mode, mesh) and shared by every tuner of that structure in the process: the weights,
    initial gains, plant, reference and keys are traced arguments.
    """

    def __init__(self, config: TuneConfig, mesh: Any = None) -> None:
        if not isinstance(config, TuneConfig):
            raise TypeError(f"Tuner needs a TuneConfig, got {type(config).__name__}")
        self.x64 = config.dtype == "float64"
        with jax.enable_x64(self.x64):
            self._build(config, mesh)

    def _build(self, config: TuneConfig, mesh: Any) -> None:
        self.config = c = config
        self.mesh = mesh = ensemble_mesh(c.devices, option="devices") if mesh is None else mesh
        self.controller = c.controller()  # exact: evaluation
        self.train_controller = self.controller.smooth()
        self.robot = c.robot
        self.nominal = c.robot.params
        self.actuators = None if c.robot.actuators.ideal else c.robot.actuators
        self.sensing = None if c.robot.sensing.ideal else c.robot.sensing
        self.reference = c.reference_path()
        # A path the robot cannot follow under its actuator limits: said now, not found
        # out as diverged runs (ValueError naming what it needs and what is available).
        check_path(self.nominal, c.robot.actuators, self.reference, c.horizon,
                   where=f"reference {c.reference!r} for robot {c.robot.name!r}")
        self.scenario = c.scenario
        self.space = gain_space_for(c.ctrl, self.controller, names=c.tuned)
        self.template = template = c.initial_gains()
        # Gains live whole on every device of the mesh, as the optimiser's results do (the
        # mesh is part of an array's type: host gains would compile a second program).
        self.replicate = lambda tree: replicate(tree, mesh)
        self.z0 = self.replicate(self.space.from_gains(template))
        self.n_samples = c.n_samples
        self._grid: dict[str, Any] = dict(t_final=c.horizon, dt=c.dt,
                                          control_period=c.control_period,
                                          actuators=self.actuators,
                                          heading_model=c.heading_model,
                                          sensing=self.sensing)
        seed_key = jax.random.PRNGKey(c.seed)
        self.train_key = jax.random.fold_in(seed_key, 0)
        self.heldout_keys = jax.random.split(jax.random.fold_in(seed_key, 1), c.heldout)
        self.t0, self.t1 = c.temperature
        n_params = 2 * len(self.space.names)
        mode = c.grad_mode
        self.grad_mode = ("forward" if n_params < 4 else "reverse") if mode == "auto" else mode
        st = _Structure(
            controller=self.controller, train_controller=self.train_controller,
            scenario=self.scenario, space=self.space, t_final=c.horizon, dt=c.dt,
            control_period=c.control_period,
            inputs=Streamed() if c.inputs == "stream" else Drawn(),
            # Reverse mode through the whole horizon: rematerialise segments of ~sqrt(N).
            segment=sqrt_segment(self.n_samples), objective=c.objective, alpha=c.alpha,
            grad_mode=self.grad_mode, mesh=mesh, actuators=self.actuators,
            heading_model=c.heading_model, sensing=self.sensing)
        # The run's traced values, bound as the programs' last argument.
        fixed = self.replicate({
            "weights": c.weights, "template": template, "t_end": self.t1,
            "nominal": self.nominal, "reference": self.reference,
            "heldout_keys": self.heldout_keys})
        programs = _programs(st)
        self.eval_terms = _Bound(programs["eval_terms"], self.x64, fixed)
        self.value_and_grad = _Bound(programs["value_and_grad"], self.x64, fixed)
        self.heldout_cost = _Bound(programs["heldout_cost"], self.x64, fixed)
        self.population_cost = _Bound(programs["population_cost"], self.x64, fixed)
        #: The training loss alone, unjitted (to time or differentiate it the caller's way).
        self.train_loss_value = lambda z, keys, temperature, norms: _train_loss(
            st, z, keys, temperature, norms, fixed)[0]
        self.gains_at = lambda z, temperature, template: _gains_at(st, z, temperature,
                                                                   template)

    def batch_keys(self, iteration: int) -> Any:
        """The training batch of ``iteration``: ``config.batch`` keys."""
        with jax.enable_x64(self.x64):
            return jax.random.split(jax.random.fold_in(self.train_key, iteration),
                                    self.config.batch)

    def temperature(self, iteration: int) -> float:
        """The smooth controller's temperature at ``iteration`` (geometric annealing)."""
        n = max(1, self.config.iters - 1)
        return float(self.t0 * (self.t1 / self.t0) ** (min(iteration, n) / n))

    def norms(self) -> dict[str, float]:
        """Batch means of each term for the initial gains (exact controller, batch 0).

        ``ValueError`` if every run of that batch diverges: there is nothing to normalise
        by, and the initial gains do not keep the loop stable."""
        terms, div = self.eval_terms(self.z0, self.batch_keys(0))
        keep = ~np.asarray(div)
        if not keep.any():
            raise ValueError("every run of the first batch diverges with the initial gains; "
                             "start from gains that keep the loop stable (init / --init)")
        out = {}
        for k, v in terms.items():
            m = float(np.mean(np.asarray(v)[keep]))
            out[k] = m if m > 0 and math.isfinite(m) else 1.0
        return out

    def heldout_report(self, z: Any, norms: dict[str, float]) -> dict[str, Any]:
        """Held-out cost, diverged count and each term's mean over the non-diverged runs
        (exact controller)."""
        cost, terms, div = self.heldout_cost(self.replicate(z), norms)
        keep = ~np.asarray(div)
        rep = {"cost": float(cost), "diverged": int((~keep).sum())}
        for k, v in terms.items():
            v = np.asarray(v)[keep]
            rep[k] = float(np.mean(v)) if v.size else float("nan")
        return rep

    def final_gains(self, z: Any) -> Any:
        """The exact controller's gains at ``z``: tuned fields from ``z`` (host float
        arrays), every other field as in the initial gains."""
        gains = self.gains_at(z, self.t1, self.template)
        gains = dataclasses.replace(gains, **{f.name: getattr(self.template, f.name)
                                              for f in dataclasses.fields(gains)
                                              if f.name not in self.space.names})
        return dataclasses.replace(gains, **{n: np.asarray(getattr(gains, n), dtype=float)
                                             for n in self.space.names})

    def heldout_run(self, gains: Any, index: int = 0) -> Any:
        """The full trajectory (host arrays) of held-out run ``index`` with ``gains``."""
        with jax.enable_x64(self.x64):
            return jax.device_get(run_one(self.controller, gains, self.scenario,
                                          self.heldout_keys[index], self.nominal,
                                          self.reference, **self._grid))

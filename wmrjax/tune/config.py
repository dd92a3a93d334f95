"""What a tuning run is: :class:`TuneConfig`, a frozen, validated description of the run.

Every field is checked when the config is made, before anything is compiled; a bad value
raises :class:`ConfigError` (a ``ValueError``) naming the field, the value and what is
allowed. Fields left ``None`` take the controller's documented defaults
(:data:`CONTROLLER_DEFAULTS`), so ``config.iters`` etc. are always concrete numbers.

Units: ``horizon``, ``dt``, ``control_period`` in s; ``lr`` in units of the unconstrained
log-gain ``z`` of :mod:`wmrjax.tune.gain_space`; temperatures in the units of the smooth
controller's ``temperature`` gain.

A config is saved with the run (``gains.json``, checkpoints) as plain JSON
(:meth:`TuneConfig.to_dict`) and read back with :meth:`TuneConfig.from_dict`.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import os
from collections.abc import Mapping
from typing import Any

from wmrjax.controllers import get_controller
from wmrjax.plant.params import RobotParams
from wmrjax.plant.reference import REFERENCES
from wmrjax.robots.files import Robot
from wmrjax.robots.select import controller_for_robot, resolve_robot
from wmrjax.sim.rollout import HEADING_MODELS, make_time_grid
from wmrjax.tune.cost import CostWeights
from wmrjax.tune.gain_space import TUNED, gain_space_for
from wmrjax.uncertainty.scenarios import Scenario, resolve_scenario

__all__ = ["CONTROLLER_DEFAULTS", "METHODS", "ConfigError", "TuneConfig"]

#: Per controller: (iters, batch, lr, temperature start, temperature end, horizon s) of a
#: run that ends in a few minutes on a 2-core CPU.
CONTROLLER_DEFAULTS: dict[str, tuple[int, int, float, float, float, float]] = {
    "fl": (40, 16, 0.1, 1.0, 1.0, 40.0),
    "smc": (40, 16, 0.1, 0.05, 0.002, 40.0),
    "fsmc": (24, 8, 0.1, 0.1, 0.01, 20.0),
}

METHODS = ("adam", "cmaes", "random")
GRAD_MODES = ("reverse", "forward", "auto")
INPUTS = ("stream", "arrays")
OBJECTIVES = ("mean", "cvar")
DTYPES = ("float32", "float64")


class ConfigError(ValueError):
    """A bad :class:`TuneConfig` field: ``field``, ``value`` and what is ``allowed``.

    ``str(err)`` names the field as ``TuneConfig.<field>``; :meth:`for_flag` words the
    same error for a command-line flag (``--<field>``)."""

    def __init__(self, field: str, value: Any, allowed: str, *, detail: str | None = None):
        self.field, self.value, self.allowed, self.detail = field, value, allowed, detail
        super().__init__(self.render(f"TuneConfig.{field}"))

    def render(self, name: str) -> str:
        if self.detail is not None:
            return f"{name}: {self.detail}"
        return f"{name}={self.value!r} is not allowed; allowed: {self.allowed}"

    def for_flag(self, flag: str | None = None) -> str:
        return self.render(flag or "--" + self.field.replace("_", "-"))


def _integer(field: str, value: Any, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < minimum:
        raise ConfigError(field, value, f"an integer >= {minimum}")
    return int(value)


def _finite(field: str, value: Any, allowed: str, ok: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(
            value) or not ok(value):
        raise ConfigError(field, value, allowed)
    return float(value)


def _choice(field: str, value: Any, allowed: tuple[str, ...]) -> str:
    if value not in allowed:
        raise ConfigError(field, value, ", ".join(allowed))
    return str(value)


@dataclasses.dataclass(frozen=True)
class TuneConfig:
    """A tuning run (see the module docstring for units and defaults).

    Attributes:
        ctrl: controller to tune: ``"fl"``, ``"smc"`` or ``"fsmc"``.
        options: the controller's static options (e.g. ``{"switch": "tanh"}``); the
            evaluation uses this controller, training its smooth variant.
        scenario: a built-in scenario name, a scenario file, or a :class:`Scenario`.
        reference: a built-in reference's name (:data:`wmrjax.plant.reference.REFERENCES`,
            scaled to the robot by :func:`wmrjax.robots.robot_reference`) or a path CSV
            file (:func:`wmrjax.plant.paths.read_path_csv`: ``t,X,Y`` samples, or ``X,Y``
            waypoints with ``path_speed`` and ``path_accel``).
        path_speed, path_accel: a waypoint file's speed (m/s) and acceleration (m/s^2)
            limits.
        robot: the robot (a built-in name, a robot file, a :class:`wmrjax.robots.Robot`
            or :class:`RobotParams`; default the paper's): its parameters are the nominal
            model the controller uses (and the scenario perturbs), its actuators limit
            the torque, its sensing chain (:class:`wmrjax.sensing.Sensing`) is what the
            controller sees, its control period is the default one.
        heading_model: the model heading of the heading error, ``"plant"`` or
            ``"nominal"`` (:data:`wmrjax.sim.rollout.HEADING_MODELS`).
        method: ``"adam"`` (gradients), ``"cmaes"`` or ``"random"`` (black box).
        iters: Adam iterations, or the number of generations for ``budget=None``.
        batch: rollouts per cost evaluation.
        budget: black-box rollout budget (default ``iters * batch``).
        popsize: black-box candidates per generation.
        lr: Adam's peak learning rate.
        horizon, dt, control_period: the time grid of every run (s).
        weights: the cost's weights (:class:`wmrjax.tune.cost.CostWeights` or a mapping).
        objective, alpha: batch reduction ``"mean"`` or ``"cvar"`` at level ``alpha``.
        grad_mode: ``"reverse"``, ``"forward"`` or ``"auto"`` (forward below 4 gains).
        inputs: ``"stream"`` (noise and disturbance made in the loop) or ``"arrays"``.
        init: initial gains (the controller's gains pytree; default its documented ones,
            scaled to the robot by :func:`wmrjax.robots.robot_gains`).
        tuned: names of the gains to tune (default :func:`wmrjax.tune.gain_space.
            gain_space_for`'s set: the paper's, plus ``phi`` for a smooth SMC law); the
            others stay as in ``init``.
        heldout: held-out realisations for the before/after evaluation.
        eval_every, checkpoint_every: held-out evaluation / checkpoint cadence.
        seed: the PRNG seed of training batches, held-out set and black-box samplers.
        dtype: ``"float32"`` or ``"float64"`` (the run executes under that precision).
        devices: devices the batches are split over (``None``: every device).
        temperature: (start, end) of the smooth controller's annealed temperature.
    """

    ctrl: str
    options: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    scenario: Any = "paper"
    reference: str = "paper"
    robot: Robot = None  # type: ignore[assignment]
    method: str = "adam"
    # None: the controller's default (CONTROLLER_DEFAULTS); always concrete once made.
    iters: int = None  # type: ignore[assignment]
    batch: int = None  # type: ignore[assignment]
    budget: int = None  # type: ignore[assignment]
    popsize: int = 8
    lr: float = None  # type: ignore[assignment]
    horizon: float = None  # type: ignore[assignment]
    dt: float = 1e-3
    control_period: float = None  # type: ignore[assignment]
    weights: Any = dataclasses.field(default_factory=CostWeights)
    objective: str = "mean"
    alpha: float = 0.9
    grad_mode: str = "auto"
    inputs: str = "stream"
    init: Any = None
    tuned: tuple[str, ...] = None  # type: ignore[assignment]
    heldout: int = 64
    eval_every: int = 10
    checkpoint_every: int = 5
    seed: int = 0
    dtype: str = "float32"
    devices: int | None = None
    temperature: tuple[float, float] = None  # type: ignore[assignment]
    heading_model: str = "plant"
    path_speed: float | None = None
    path_accel: float | None = None

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        ctrl = _choice("ctrl", self.ctrl, tuple(k for k in CONTROLLER_DEFAULTS if k in TUNED))
        if not isinstance(self.options, Mapping):
            raise ConfigError("options", self.options, "a mapping of static options")
        set_(self, "options", dict(self.options))
        try:
            controller = get_controller(ctrl, **self.options)
        except ValueError as err:
            raise ConfigError("options", self.options, "", detail=str(err)) from None
        if not isinstance(self.scenario, Scenario):
            try:
                set_(self, "scenario", resolve_scenario(self.scenario))
            except ValueError as err:
                raise ConfigError("scenario", self.scenario, "", detail=str(err)) from None
        try:
            set_(self, "robot", resolve_robot(self.robot))
        except ValueError as err:
            raise ConfigError("robot", self.robot, "", detail=str(err)) from None
        for field in ("path_speed", "path_accel"):
            if getattr(self, field) is not None:
                set_(self, field, _finite(field, getattr(self, field), "a finite number > 0",
                                          lambda v: v > 0))
        if not isinstance(self.reference, str):
            raise ConfigError("reference", self.reference, ", ".join(REFERENCES)
                              + " or a path CSV file")
        # A path file must exist; its contents are read (and checked) by the tuner, before
        # it compiles anything: reading makes JAX arrays, and a configuration is made
        # before jax.distributed connects, when no JAX backend may start yet.
        if self.reference not in REFERENCES and not os.path.isfile(self.reference):
            raise ConfigError("reference", self.reference, ", ".join(REFERENCES)
                              + ", or a CSV file of t,X,Y samples or X,Y waypoints")
        _choice("heading_model", self.heading_model, HEADING_MODELS)
        method = _choice("method", self.method, METHODS)
        iters0, batch0, lr0, t0, t1, horizon0 = CONTROLLER_DEFAULTS[ctrl]
        set_(self, "iters", _integer("iters", iters0 if self.iters is None else self.iters, 1))
        set_(self, "batch", _integer("batch", batch0 if self.batch is None else self.batch, 1))
        set_(self, "budget", _integer("budget", self.iters * self.batch if self.budget is None
                                      else self.budget, 1))
        popsize = _integer("popsize", self.popsize, 1)
        if method == "cmaes" and popsize < 2:
            raise ConfigError("popsize", popsize, "an integer >= 2 for cmaes")
        set_(self, "lr", _finite("lr", lr0 if self.lr is None else self.lr,
                                 "a finite number > 0", lambda v: v > 0))
        horizon = _finite("horizon", horizon0 if self.horizon is None else self.horizon,
                          "a finite number > 0 s", lambda v: v > 0)
        dt = _finite("dt", self.dt, "a finite number > 0 s", lambda v: v > 0)
        try:
            grid = make_time_grid(horizon, dt, self.robot.control_period
                                  if self.control_period is None else self.control_period)
        except ValueError as err:
            raise ConfigError("control_period", self.control_period, "",
                              detail=str(err).replace("t_final", "horizon")) from None
        set_(self, "horizon", grid.t_final)
        set_(self, "dt", grid.dt)
        set_(self, "control_period", grid.control_period)
        try:
            self.scenario.check_control_period(grid.control_period)
        except ValueError as err:
            raise ConfigError("scenario", self.scenario.name, "", detail=str(err)) from None
        try:
            self.robot.sensing.check(grid.control_period)
        except ValueError as err:
            raise ConfigError("robot", self.robot.name, "",
                              detail=f"its sensing: {err}") from None
        if isinstance(self.weights, Mapping):
            set_(self, "weights", CostWeights(**self.weights))  # its errors name the weight
        elif not isinstance(self.weights, CostWeights):
            raise ConfigError("weights", self.weights, "a CostWeights or a mapping")
        _choice("objective", self.objective, OBJECTIVES)
        set_(self, "alpha", _finite("alpha", self.alpha, "0 <= alpha < 1",
                                    lambda v: 0.0 <= v < 1.0))
        _choice("grad_mode", self.grad_mode, GRAD_MODES)
        _choice("inputs", self.inputs, INPUTS)
        if self.init is not None:
            template = controller.default_gains()
            if type(self.init) is not type(template):
                raise ConfigError("init", type(self.init).__name__,
                                  f"a {type(template).__name__} (the gains of {ctrl!r})")
        fields = [f.name for f in dataclasses.fields(controller.default_gains())]
        tuned = gain_space_for(ctrl, controller).names if self.tuned is None else self.tuned
        if (isinstance(tuned, str) or not tuned or len(set(tuned)) != len(tuned)
                or any(n not in fields or n == "temperature" for n in tuned)):
            raise ConfigError("tuned", self.tuned, "distinct names among "
                              + ", ".join(n for n in fields if n != "temperature"))
        set_(self, "tuned", tuple(tuned))
        for field in ("heldout", "eval_every", "checkpoint_every"):
            _integer(field, getattr(self, field), 1)
        _integer("seed", self.seed, 0)
        _choice("dtype", self.dtype, DTYPES)
        if self.devices is not None:
            _integer("devices", self.devices, 1)
        temperature = (t0, t1) if self.temperature is None else self.temperature
        if (not isinstance(temperature, (tuple, list)) or len(temperature) != 2 or not all(
                isinstance(t, numbers.Real) and math.isfinite(t) and t > 0
                for t in temperature)):
            raise ConfigError("temperature", self.temperature,
                              "two finite numbers > 0 (start, end)")
        set_(self, "temperature", (float(temperature[0]), float(temperature[1])))
        if method == "cmaes":
            try:
                import cma  # noqa: F401
            except ImportError:
                raise ConfigError("method", method, "", detail="'cmaes' needs the 'cma' "
                                  "package: pip install cma") from None

    # ------------------------------------------------------------------ derived values
    @property
    def n_samples(self) -> int:
        """Control samples per run."""
        return round(self.horizon / self.control_period)

    @property
    def generations(self) -> int:
        """Black-box generations the budget pays for (random search re-runs its
        incumbent beside each generation's candidates)."""
        per = (self.popsize if self.method == "cmaes" else self.popsize + 1) * self.batch
        return max(1, self.budget // per)

    @property
    def steps(self) -> int:
        """Iterations (Adam) or generations (black box) of the whole run."""
        return self.iters if self.method == "adam" else self.generations

    def controller(self) -> Any:
        """The controller evaluated (exact; training uses its ``smooth()`` variant); an
        anti-windup clamps against the robot's actuator limits."""
        return controller_for_robot(get_controller(self.ctrl, **self.options), self.robot)

    def initial_gains(self) -> Any:
        """``init``, or the controller's defaults scaled to the robot."""
        from wmrjax.robots.scaling import robot_gains

        return robot_gains(self.controller(), self.robot) if self.init is None else self.init

    def reference_path(self) -> Any:
        """The reference: a built-in one scaled to the robot, or read from the CSV file."""
        from wmrjax.plant.paths import read_path_csv
        from wmrjax.robots.scaling import robot_reference

        if self.reference in REFERENCES:
            return robot_reference(self.reference, self.robot)
        return read_path_csv(self.reference, speed=self.path_speed, accel=self.path_accel)

    def replace(self, **changes: Any) -> TuneConfig:
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    # ---------------------------------------------------------------------- JSON form
    def to_dict(self) -> dict[str, Any]:
        """Plain JSON: what ``gains.json`` and checkpoints record of the run."""
        from wmrjax.io.gains import gains_to_dict

        return {
            "ctrl": self.ctrl, "options": dict(self.options),
            "scenario": self.scenario.to_dict(), "reference": self.reference,
            "method": self.method, "iters": self.iters, "batch": self.batch,
            "budget": self.budget, "popsize": self.popsize, "lr": self.lr,
            "horizon": self.horizon, "dt": self.dt, "control_period": self.control_period,
            "weights": dataclasses.asdict(self.weights), "objective": self.objective,
            "alpha": self.alpha, "grad_mode": self.grad_mode, "inputs": self.inputs,
            "init": None if self.init is None else gains_to_dict(self.init),
            "tuned": list(self.tuned),
            "heldout": self.heldout, "eval_every": self.eval_every,
            "checkpoint_every": self.checkpoint_every, "seed": self.seed,
            "temperature": list(self.temperature), "x64": self.dtype == "float64",
            "robot": self.robot.as_dict(),
            "devices": self.devices, "heading_model": self.heading_model,
            "path_speed": self.path_speed, "path_accel": self.path_accel,
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> TuneConfig:
        """Inverse of :meth:`to_dict` (validated); unknown keys are an error."""
        d = dict(data)
        known = {f.name for f in dataclasses.fields(cls)} | {"x64"}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"tuning configuration: unknown key(s) {unknown}")
        if "x64" in d:
            d.setdefault("dtype", "float64" if d.pop("x64") else "float32")
        if isinstance(d.get("scenario"), Mapping):
            d["scenario"] = Scenario.from_dict(d["scenario"])
        if isinstance(d.get("robot"), Mapping):
            # A record of Robot.as_dict(); before robot files, the bare parameters.
            d["robot"] = (Robot.from_dict(d["robot"]) if "params" in d["robot"]
                          else RobotParams(**d["robot"]))
        if d.get("tuned") is not None:
            d["tuned"] = tuple(d["tuned"])
        if d.get("temperature") is not None:
            d["temperature"] = tuple(d["temperature"])
        if d.get("init") is not None:
            controller = get_controller(d["ctrl"], **d.get("options", {}))
            template = controller.default_gains()
            d["init"] = dataclasses.replace(template, **{
                k: v for k, v in d["init"].items()})
        return cls(**d)

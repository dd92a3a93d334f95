"""What the controller sees: sensors, an estimator, a measurement delay and a held
command, joined into the two functions the rollout's loop calls.

Per control sample ``k`` (``t_k = k tc``; ``tc`` the control period, s)::

    reading_k      = sensors(x_k)                    x_k the TRUE state (X, Y, θ, Ẋ, Ẏ)
    x̂_k            = estimator(reading_k)            the estimate of x_k, (5,)
    x_seen_k       = x̂_{k - delay}                   what the controller is handed
    T_cmd_k        = controller(x_seen_k)            every sample (its integrators run at tc)
    T_k            = T_cmd_k if k % hold == 0 else T_{k-1}     the command sent, held

:class:`Sensing` is the static choice of all four (a hashable value, a ``jit`` static
argument); its magnitudes (noise levels, the estimator's gains and covariances) are a
separate traced pytree, :class:`SensingParams` (:meth:`Sensing.params`), so new noise
levels or filter covariances never recompile and ``jax.grad`` reaches them.

``Sensing()`` — ideal sensors (the full state plus the scenario's white noise), no
filter, no delay, no hold — is the loop as it always was: the rollout then runs its
original program, bit for bit (tested). A :class:`~wmrjax.sensing.sensors.SensorSuite`
has its own noise; the scenario's ``measurement_noise_std`` is the ideal sensor's and a
suite does not use it.

Randomness: the sensors draw their normals from the run's ``sensor_key`` (the
ensemble derives it from the run's key with ``jax.random.fold_in``, so the scenario's
own draws are untouched): sample ``k`` uses the Threefry counters ``n k .. n k + n - 1``
of the key's step half (``n`` = :func:`~wmrjax.sensing.sensors.n_normals`), the start
its init half; the same key gives the same numbers in every mode (arrays or streamed
inputs, recorded or accumulated, any batch).

The estimator's error is the estimate ``x̂_k`` against the true ``x_k`` (before the
delay): the recorded trajectory keeps ``x̂`` (``Trajectory.estimate``), the accumulated
loop the sum of ``|q̂ - q|^2`` (``RunTerms.estimate_error``, RMS, m).
"""

from __future__ import annotations

import dataclasses
import json
import numbers
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import tomllib

from wmrjax.pytree import pytree_dataclass
from wmrjax.sensing.estimators import EKF, ESTIMATORS, AlphaBeta, PassThrough
from wmrjax.sensing.sensors import (
    Encoders,
    Gyro,
    IdealSensors,
    PositionFix,
    Reading,
    SensorSuite,
    init_sensors,
    n_init_normals,
    n_normals,
    read_sensors,
)
from wmrjax.uncertainty.streams import normals_at

__all__ = ["PAPER_REALISTIC", "SENSING_PRESETS", "SENSOR_KEY_SALT", "Sensing", "SensingParams",
           "SensingState", "check_sensing", "hold_command", "load_sensing",
           "rms_estimate_error", "sensing_start", "sensing_step", "sensor_key",
           "sensor_key_halves"]

Array = Any

#: ``jax.random.fold_in`` constant that makes a run's sensor key from its key.
SENSOR_KEY_SALT = 0x5E15


def _estimator_name(est: Any) -> str:
    return next(name for name, cls in ESTIMATORS.items() if isinstance(est, cls))


def _whole(value: Any, field: str, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < minimum:
        raise ValueError(f"Sensing.{field}={value!r} is not allowed; allowed: a whole number "
                         f">= {minimum} of control samples")
    return int(value)


@dataclasses.dataclass(frozen=True)
class Sensing:
    """The sensing chain between the plant and the controller (static, hashable).

    Attributes:
        sensors: :class:`~wmrjax.sensing.sensors.IdealSensors` (the full state plus the
            scenario's noise) or a :class:`~wmrjax.sensing.sensors.SensorSuite` (wheel
            encoders, a rate gyro, an external position fix).
        estimator: ``PassThrough()``, ``AlphaBeta(...)`` or ``EKF(...)``
            (:mod:`wmrjax.sensing.estimators`), or its name (``"passthrough"``,
            ``"alpha-beta"``, ``"ekf"``) for its defaults.
        delay: the controller at sample ``k`` gets the estimate of sample ``k - delay``
            (whole control samples, >= 0; the estimate of sample 0 before that).
        hold: the torque command is sampled every ``hold`` control samples and held in
            between (>= 1; 1: sent every sample). The controller still runs every sample.

    Raises:
        ValueError: an unknown estimator, a bad delay or hold, or an estimator that needs
            a sensor the suite lacks (the message names it).
    """

    sensors: IdealSensors | SensorSuite = dataclasses.field(default_factory=IdealSensors)
    estimator: PassThrough | AlphaBeta | EKF = dataclasses.field(default_factory=PassThrough)
    delay: int = 0
    hold: int = 1

    def __post_init__(self) -> None:
        put = lambda f, v: object.__setattr__(self, f, v)  # noqa: E731
        if not isinstance(self.sensors, (IdealSensors, SensorSuite)):
            raise ValueError(f"Sensing.sensors={self.sensors!r} is not allowed; allowed: "
                             "IdealSensors() or a SensorSuite")
        est = self.estimator
        if isinstance(est, str):
            if est not in ESTIMATORS:
                raise ValueError(f"Sensing.estimator={est!r} is not allowed; allowed: "
                                 f"{', '.join(ESTIMATORS)}")
            est = ESTIMATORS[est]()
            put("estimator", est)
        if not isinstance(est, tuple(ESTIMATORS.values())):
            raise ValueError(f"Sensing.estimator={est!r} is not allowed; allowed: "
                             f"{', '.join(ESTIMATORS)} (or one of their objects)")
        put("delay", _whole(self.delay, "delay", 0))
        put("hold", _whole(self.hold, "hold", 1))
        est.check(self.sensors)

    @property
    def ideal(self) -> bool:
        """Ideal sensors, no filter, no delay, no hold: the loop as it always was."""
        return (isinstance(self.sensors, IdealSensors) and isinstance(self.estimator, PassThrough)
                and self.delay == 0 and self.hold == 1)

    @property
    def estimator_name(self) -> str:
        return _estimator_name(self.estimator)

    def check(self, control_period: float) -> None:
        """``ValueError`` unless the sensors' rates and latencies fit ``control_period``."""
        if isinstance(self.sensors, SensorSuite):
            self.sensors.check(control_period)

    def params(self, nominal: Any, control_period: float, dtype: Any = None) -> SensingParams:
        """The traced magnitudes: the sensors' noise levels and the estimator's tunables
        (its defaults follow from the sensors, so the filter is consistent with them)."""
        dtype = jnp.result_type(float) if dtype is None else dtype
        self.check(control_period)
        sp = (self.sensors.params(dtype) if isinstance(self.sensors, SensorSuite) else None)
        ep = self.estimator.params(self.sensors, nominal, control_period, dtype)
        return SensingParams(sensors=sp, estimator=ep)

    def replace(self, **changes: Any) -> Sensing:
        return dataclasses.replace(self, **changes)

    def as_dict(self) -> dict[str, Any]:
        """Plain dict (what a robot file's ``[sensing]`` table holds)."""
        out: dict[str, Any] = {"estimator": self.estimator_name}
        opts = {f.name: _plain(getattr(self.estimator, f.name))
                for f in dataclasses.fields(self.estimator)
                if getattr(self.estimator, f.name) is not None}  # TOML has no null
        if opts:
            out["estimator_options"] = opts
        out["delay"] = self.delay
        out["hold"] = self.hold
        if isinstance(self.sensors, SensorSuite):
            out.update(self.sensors.as_dict())
        else:
            out["sensors"] = "ideal"
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], *, where: str = "sensing") -> Sensing:
        """Build from :meth:`as_dict`'s form; unknown keys and bad values raise
        ``ValueError`` prefixed by ``where`` (e.g. a file and table name)."""
        if not isinstance(data, Mapping):
            raise ValueError(f"{where}: expected a table of sensing fields, got "
                             f"{type(data).__name__}")
        data = dict(data)
        own = ("estimator", "estimator_options", "delay", "hold", "sensors")
        sensor_keys = ("encoders", "gyro", "fix")
        unknown = sorted(set(data) - set(own) - set(sensor_keys))
        if unknown:
            raise ValueError(f"{where}: unknown key(s) {', '.join(map(repr, unknown))}; "
                             f"allowed: {', '.join(own + sensor_keys)}")
        try:
            kind = data.pop("sensors", None)
            suite_part = {k: data.pop(k) for k in sensor_keys if k in data}
            if kind not in (None, "ideal", "suite"):
                raise ValueError(f"sensors={kind!r} is not allowed; allowed: 'ideal' (the "
                                 "full state with the scenario's noise) or tables encoders, "
                                 "gyro, fix")
            if kind == "ideal" and suite_part:
                raise ValueError("sensors='ideal' cannot be given with encoders/gyro/fix tables")
            sensors: IdealSensors | SensorSuite = (
                SensorSuite.from_dict(suite_part, where=where) if suite_part else IdealSensors())
            name = data.get("estimator", "passthrough")
            if name not in ESTIMATORS:
                raise ValueError(f"estimator={name!r} is not allowed; allowed: "
                                 f"{', '.join(ESTIMATORS)}")
            options = data.get("estimator_options", {})
            if not isinstance(options, Mapping):
                raise ValueError(f"estimator_options={options!r} is not allowed; allowed: a "
                                 "table of the estimator's options")
            est_cls = ESTIMATORS[name]
            fields = {f.name for f in dataclasses.fields(est_cls)}
            bad = sorted(set(options) - fields)
            if bad:
                raise ValueError(f"estimator_options: unknown option(s) {', '.join(bad)} "
                                 f"for {name!r}; allowed: {', '.join(sorted(fields)) or 'none'}")
            est = est_cls(**{k: tuple(v) if isinstance(v, list) else v
                             for k, v in options.items()})
            return cls(sensors=sensors, estimator=est, delay=data.get("delay", 0),
                       hold=data.get("hold", 1))
        except (TypeError, ValueError) as err:
            msg = str(err)
            raise ValueError(msg if msg.startswith(where) else f"{where}: {msg}") from None

    def describe(self) -> str:
        """One line for tables and legends, e.g. ``'encoders+gyro+fix, ekf'``."""
        if isinstance(self.sensors, IdealSensors):
            parts = ["ideal"]
        else:
            parts = [n for n in ("encoders", "gyro", "fix") if getattr(self.sensors, n) is not None]
        text = "+".join(parts) + f", {self.estimator_name}"
        if self.delay:
            text += f", delay {self.delay}"
        if self.hold > 1:
            text += f", hold {self.hold}"
        return text


#: A realistic sensing chain for the paper's 10 kg robot at its 1 kHz control rate (the
#: paper states none): 2048-count wheel encoders (a 512-line quadrature encoder on each
#: wheel) read by the 1/T method (a count difference over 1 ms would quantise the speed
#: to 3 rad/s), a MEMS rate gyro (ICM-20648-class: 2.6e-4 rad/s/sqrt(Hz)), a motion-capture
#: fix at 100 Hz with 10 ms latency and 2 mm / 0.01 rad noise (the scenario's own noise
#: levels), fused by the EKF.
PAPER_REALISTIC = Sensing(
    SensorSuite(encoders=Encoders(2048, "timing"),
                gyro=Gyro(noise_density=2.6e-4, bias_walk=3e-5, bias_std=2e-3),
                fix=PositionFix(rate=100.0, latency=0.01, std=(0.002, 0.002, 0.01))),
    EKF())

#: Named sensing chains (``--sensors NAME``): ``ideal`` and :data:`PAPER_REALISTIC`.
SENSING_PRESETS = {"ideal": Sensing(), "paper-realistic": PAPER_REALISTIC}


def _plain(value: Any) -> Any:
    return list(value) if isinstance(value, tuple) else value


@pytree_dataclass
class SensingParams:
    """The traced magnitudes of a :class:`Sensing`: ``sensors`` (a
    :class:`~wmrjax.sensing.sensors.SensorParams`, ``None`` for ideal sensors) and
    ``estimator`` (the estimator's tunables, e.g. the EKF's covariances)."""

    sensors: Any
    estimator: Any


@pytree_dataclass
class SensingState:
    """What the sensing chain carries from sample to sample (one run).

    ``sensors``: the sensors' state (``None`` for ideal sensors); ``estimator``: the
    estimator's; ``buffer``: (delay, 5) the estimates not yet handed over, oldest first
    (``None`` without a delay); ``held``: (2,) the command being held, N m; ``k``: ()
    int32, the next sample's index; ``err_sq``: () the sum of ``|q̂ - q|^2`` so far, m^2;
    ``first``: (5,) the estimate of sample 0 (made by :func:`sensing_start`, handed over
    again by the loop's step at sample 0, which must not read the sensors twice).
    """

    sensors: Any
    estimator: Any
    buffer: Any
    held: Array
    k: Array
    err_sq: Array
    first: Array


def sensor_key(key: Array) -> Array:
    """A run's sensor key from its scenario key (independent of the scenario's draws)."""
    return jax.random.fold_in(key, SENSOR_KEY_SALT)


def sensor_key_halves(key: Array) -> tuple[Array, Array]:
    """``(start, step)``: the halves of a run's sensor key that :func:`sensing_start` and
    :func:`sensing_step` draw from. Derived once per run, before the time loop (not in
    every sample's step)."""
    return jax.random.fold_in(key, 0), jax.random.fold_in(key, 1)


def _reading_ideal(meas: Array) -> Reading:
    return Reading(wheel_speed=None, wheel_angle=None, gyro=None, fix=None, fix_new=None,
                   full=meas)


def sensing_start(sensing: Sensing, params: SensingParams, x0: Array, noise0: Array,
                  plant: Any, nominal: Any, tc: float, key: Array
                  ) -> tuple[Array, SensingState]:
    """The start of a run (sample 0): ``(x_seen_0, state)``, ``x_seen_0`` (5,) what the
    controller's ``init`` is handed. ``noise0``: the ideal sensor's noise at sample 0;
    ``key``: the start half of the run's sensor key (:func:`sensor_key_halves`)."""
    dtype = x0.dtype
    suite = sensing.sensors
    if isinstance(suite, SensorSuite):
        z0 = normals_at(key, 0, n_init_normals(suite), dtype)
        sstate, reading = init_sensors(suite, params.sensors, x0, plant, tc, z0)
    else:
        sstate, reading = None, _reading_ideal(x0 + noise0)
    x_hat, estate = sensing.estimator.init(params.estimator, suite, reading, nominal, tc)
    x_hat = jnp.asarray(x_hat, dtype)
    buffer = (jnp.broadcast_to(x_hat, (sensing.delay, 5)) if sensing.delay else None)
    state = SensingState(sensors=sstate, estimator=estate, buffer=buffer,
                         held=jnp.zeros(2, dtype), k=jnp.zeros((), jnp.int32),
                         err_sq=jnp.zeros((), dtype), first=x_hat)
    return x_hat, state


def sensing_step(sensing: Sensing, params: SensingParams, state: SensingState, x_k: Array,
                 noise_k: Array, plant: Any, nominal: Any, tc: float, key: Array
                 ) -> tuple[Array, Array, SensingState]:
    """Sample ``state.k`` of a run: ``(x_seen_k, x̂_k, state)``. ``x_k``: the true state;
    ``noise_k``: the ideal sensor's noise at this sample (5,), unused by a suite; ``key``:
    the step half of the run's sensor key (:func:`sensor_key_halves`). At sample 0 it
    hands over :func:`sensing_start`'s estimate (the sensors were read there).

    ``state.k`` is the same for every run of a batch (the rollout never freezes it), so
    under ``vmap`` it stays unbatched and the branch on it (here, and the estimators' on
    ``fix_new``) is a real branch, not a select computing both sides."""
    k = state.k

    def first(_: Any) -> tuple[Array, Array, SensingState]:
        return state.first, state.first, dataclasses.replace(state, k=k + 1)

    def later(_: Any) -> tuple[Array, Array, SensingState]:
        return _advance(sensing, params, state, x_k, noise_k, plant, nominal, tc, key)

    seen, x_hat, new = jax.lax.cond(k == 0, first, later, None)
    new = dataclasses.replace(new, err_sq=state.err_sq + jnp.sum((x_hat[0:2] - x_k[0:2]) ** 2))
    return seen, x_hat, new


def _advance(sensing: Sensing, params: SensingParams, state: SensingState, x_k: Array,
             noise_k: Array, plant: Any, nominal: Any, tc: float, key: Array
             ) -> tuple[Array, Array, SensingState]:
    """Read the sensors at sample ``state.k >= 1`` and run the estimator and the delay."""
    dtype = x_k.dtype
    suite = sensing.sensors
    k = state.k
    if isinstance(suite, SensorSuite):
        n = n_normals(suite)
        z = normals_at(key, k.astype(jnp.uint32) * jnp.uint32(n), n, dtype)
        reading, sstate = read_sensors(suite, params.sensors, state.sensors, x_k, plant, k, z,
                                       tc)
    else:
        reading, sstate = _reading_ideal(x_k + noise_k), None
    x_hat, estate = sensing.estimator.step(params.estimator, suite, state.estimator, reading,
                                           nominal, tc)
    x_hat = jnp.asarray(x_hat, dtype)
    if sensing.delay:
        seen = state.buffer[0]
        buffer = jnp.concatenate([state.buffer[1:], x_hat[None]], axis=0)
    else:
        seen, buffer = x_hat, None
    return seen, x_hat, SensingState(sensors=sstate, estimator=estate, buffer=buffer,
                                     held=state.held, k=k + 1, err_sq=state.err_sq,
                                     first=state.first)


def hold_command(sensing: Sensing, state: SensingState, torque: Array, k: Array
                 ) -> tuple[Array, SensingState]:
    """The command sent at sample ``k``: ``torque`` when ``k % hold == 0``, else the one
    held since; ``(sent, state)`` with the held command updated."""
    if sensing.hold == 1:
        return torque, state
    fresh = (k % sensing.hold) == 0
    sent = jnp.where(fresh, torque, state.held)
    return sent, dataclasses.replace(state, held=sent)


def rms_estimate_error(state: SensingState, n: int) -> Array:
    """RMS ``|q̂ - q|`` (m) over the ``n`` samples of a run (from its final state)."""
    # (imported here: importing wmrjax.sim at module level would start wmrjax/sim/__init__,
    # whose rollout imports this module)
    from wmrjax.sim.running import safe_sqrt

    return safe_sqrt(state.err_sq / n)


def load_sensing(path: str | os.PathLike[str]) -> Sensing:
    """A :class:`Sensing` from a TOML or JSON file: the keys of :meth:`Sensing.as_dict` at
    the top level, or under a ``[sensing]`` table (so a robot file's table can be copied
    as is). Nothing in the file is executed; errors name the file and the key."""
    p = Path(path)
    where = str(p)
    if p.suffix.lower() not in (".toml", ".json"):
        raise ValueError(f"sensing file {where!r}: allowed: a .toml or .json file")
    if not p.is_file():
        raise ValueError(f"sensing file {where!r} does not exist")
    text = p.read_text(encoding="utf-8")
    try:
        data = tomllib.loads(text) if p.suffix.lower() == ".toml" else json.loads(text)
    except (tomllib.TOMLDecodeError, json.JSONDecodeError) as err:
        raise ValueError(f"sensing file {where!r} is not valid "
                         f"{p.suffix[1:].upper()}: {err}") from None
    if isinstance(data, Mapping) and set(data) == {"sensing"}:
        data = data["sensing"]
    return Sensing.from_dict(data, where=f"sensing file {where!r}")


def check_sensing(sensing: Any, control_period: float) -> Sensing | None:
    """``None`` for the ideal chain (the original loop), else the checked ``sensing``."""
    if sensing is None:
        return None
    if not isinstance(sensing, Sensing):
        raise TypeError(f"sensing must be a wmrjax.sensing.Sensing or None, got "
                        f"{type(sensing).__name__}")
    sensing.check(control_period)
    return None if sensing.ideal else sensing

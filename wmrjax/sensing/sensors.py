"""What a real robot measures: wheel encoders, a rate gyro and an external pose fix.

Notation, shapes and units (stated once)
----------------------------------------
* Control samples ``k = 0, 1, ...`` at ``t_k = k tc``; ``tc`` (s) is a static Python float.
* State ``x = (X, Y, theta, Xdot, Ydot)`` (m, rad, m/s), the paper's convention (see
  :mod:`wmrjax.plant.dynamics`). Wheel order is (right, left) everywhere.
* ``plant`` is the TRUE :class:`~wmrjax.plant.params.RobotParams` of the run: sensors measure
  the truth. Estimators (:mod:`wmrjax.sensing.estimators`) may use only their nominal model.
* ``z_k`` are :func:`n_normals` standard normal draws per sample, ``z0`` are
  :func:`n_init_normals` of them for :func:`init_sensors`; the loop draws them from the run's
  key. Their order: gyro (bias step or initial bias, then white noise), then fix (X, Y, theta).

Static structure vs traced magnitudes
-------------------------------------
:class:`Encoders`, :class:`Gyro`, :class:`PositionFix`, :class:`SensorSuite` and
:class:`IdealSensors` are frozen, hashable, validated dataclasses of Python numbers (static
``jit`` arguments: a different suite compiles a new program). The magnitudes that may be
randomised, vmapped or differentiated are the leaves of :class:`SensorParams`
(``SensorSuite.params(dtype)``). They are stored as the suite's *densities*, and
:func:`read_sensors` converts them with the static ``tc``:

* ``gyro_noise`` rad/s/sqrt(Hz): per-sample white std ``gyro_noise / sqrt(tc)`` (rad/s);
* ``gyro_walk`` rad/s/sqrt(s): per-sample bias step std ``gyro_walk * sqrt(tc)`` (rad/s);
* ``gyro_bias_std`` rad/s: std of the initial bias ``b_0`` (drawn once per run);
* ``fix_std`` (3,) m, m, rad: white noise of each fix.

Absent sensors have zero magnitudes (unused).

Encoders (``counts_per_rev = N``, count step ``D = 2 pi / N`` rad)
--------------------------------------------------------------------
The wheel angles ``phi`` (2,) integrate the true wheel rates ``wheel_rates(plant, theta, qdot)``
by the trapezoid rule on the rates at ``t_{k-1}, t_k``; ``phi_0 = 0``. Its error against the
exact integral is ``tc^3 r''/12`` per sample (``r''`` the wheel's angular jerk): 1e-8 rad at
``tc`` = 1 ms and ``r''`` = 100 rad/s^3, far below a count (1.5e-3 rad at N = 4096). The reading's
``wheel_angle`` is ``quantise(phi) = floor(phi / D) D``. Wheel speeds:

* ``"difference"``: ``(quantise(phi_k) - quantise(phi_{k-1})) / tc``. Closed forms: its error
  ``e`` against the mean speed over the period ``(phi_k - phi_{k-1}) / tc`` is below ``D / tc``
  in magnitude. On a constant speed of ``n + p`` counts per period (whole ``n``,
  ``0 <= p < 1``) with a uniformly random count phase, ``e tc / D`` takes the two values
  ``-p`` and ``1 - p`` with probabilities ``1 - p`` and ``p``: mean 0, variance ``p (1 - p)``.
  Over speeds whose fraction ``p`` is uniform (any speed that varies by a count per period or
  more; equivalently, independent phases at the two samples) ``e`` is triangular on
  ``(-D/tc, D/tc)`` with std ``D / (sqrt(6) tc)``: the variance ``D^2 / (6 tc^2)`` an
  estimator should assume.
* ``"timing"`` (the 1/T method): ``D`` divided by the time between the two latest count edges,
  edge times by linear interpolation of ``phi`` inside the period; with two edges or more in
  the latest period that is exactly the mean speed ``(phi_k - phi_{k-1}) / tc``. With no edge
  in the latest period the estimate is ``min(|held|, D / (time since the last edge))`` with
  the held sign (it decays to 0 when the wheel stops). An interval needs two edges in the
  same direction: after a reversal (and before the first edge) the estimate is 0 until the
  next edge.
* ``counts_per_rev=None`` (infinite resolution, no quantisation): ``wheel_angle = phi``,
  ``"difference"`` gives ``(phi_k - phi_{k-1}) / tc``, computed as the trapezoid mean
  ``(r_{k-1} + r_k) / 2`` of the true rates (bit for bit), ``"timing"`` the true wheel rate
  ``r_k`` at ``t_k`` (bit for bit).

At ``k = 0`` the encoders read as if the wheels had been turning at their ``t_0`` rates
before (at rest, the default start, everything reads 0): "difference" gives
``ceil(r_0 tc / D) D / tc`` (``r_0`` without quantisation), "timing" gives ``r_0``.

Precision (float32): a wheel turns ~1000 rad in a 40 s run, where a float32 angle has a
resolution of 6e-5 rad (4 % of a count at N = 4096), and summing 40 000 increments into it
would drift by far more. The state therefore carries the angle as a whole number of counts
(int32; whole turns when ``N`` is None) plus a fraction of a count in [0, 1): the count and
every speed (from integer count differences and the small per-sample increment) are exact
whatever the run length; only the returned ``wheel_angle = count * D`` is rounded to the
dtype's resolution (exact below 2^24 counts). :func:`quantise` itself is the plain
``floor(angle / D) D`` (for references and tests), as accurate as its input.

Gyro (rate gyro about the vertical axis)
----------------------------------------
``gyro_k = heading_rate(plant, theta_k, qdot_k) + b_k + (gyro_noise / sqrt(tc)) w_k`` rad/s,
``b_0 = gyro_bias_std z``, ``b_k = b_{k-1} + gyro_walk sqrt(tc) z`` (a bias random walk), so
``Var b_k = gyro_bias_std^2 + k tc gyro_walk^2``.

Position fix (mocap, UWB, lidar localisation)
---------------------------------------------
Rate ``1/(m tc)`` and latency ``d tc`` for whole ``m >= 1``, ``d >= 0`` (checked by
:meth:`SensorSuite.check`). A fix is the true pose ``(X, Y, theta)`` of ``d`` samples earlier
plus ``fix_std * z``, its ``theta`` wrapped to (-pi, pi]. Fixes taken at samples
``j = 0, m, 2m, ...`` arrive at ``k = j + d``: ``fix_new`` is true there and ``fix`` holds the
latest fix in between. The robot is taken to have been at rest at its initial pose before
``t = 0`` (the delay buffer of the last ``d + 1`` true poses starts filled with it), and the
reading at ``k = 0`` holds an initial fix of that pose (noise from ``z0``), ``fix_new = True``.

Everything traced works under ``jit``, ``vmap`` (keys, states, parameters) and ``jax.grad`` /
``jax.jvp`` where it is smooth. The quantised angle is piecewise constant (derivative 0
between edges); the "difference" speed with a finite count has the *straight-through*
derivative of the mean speed ``(phi_k - phi_{k-1}) / tc`` it quantises (its value is
untouched): its true derivative is 0 almost everywhere, which would hide from a tuner's
gradient every path through the encoders; the quantisation error is then treated as the
noise it is. The timing speed is smooth in the edge times.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from collections.abc import Mapping
from typing import Any

import jax
import jax.numpy as jnp

from wmrjax.plant.angles import wrap_angle
from wmrjax.plant.dynamics import heading_rate, wheel_rates
from wmrjax.plant.params import RobotParams
from wmrjax.pytree import pytree_dataclass

__all__ = [
    "SPEED_METHODS",
    "Encoders",
    "Gyro",
    "IdealSensors",
    "PositionFix",
    "Reading",
    "SensorParams",
    "SensorState",
    "SensorSuite",
    "init_sensors",
    "n_init_normals",
    "n_normals",
    "quantise",
    "read_sensors",
    "true_wheel_angle",
]

Array = Any

#: the encoder speed estimates (see the module docstring)
SPEED_METHODS = ("difference", "timing")

_WHOLE_TOL = 1e-9  # relative tolerance of "a whole number of control periods"


def _is_real(value: Any) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def _nonneg(owner: str, name: str, value: Any, unit: str) -> float:
    if not _is_real(value) or not math.isfinite(float(value)) or float(value) < 0:
        raise ValueError(f"{owner}.{name}={value!r} is not allowed; allowed: a finite number "
                         f">= 0 {unit}")
    return float(value)


def _whole(x: float) -> bool:
    return abs(x - round(x)) <= _WHOLE_TOL * max(1.0, abs(x))


def _check_tc(tc: Any, where: str) -> float:
    if not _is_real(tc) or not math.isfinite(float(tc)) or float(tc) <= 0:
        raise ValueError(f"{where}: tc={tc!r} is not allowed; allowed: a finite number > 0 s")
    return float(tc)


# ----------------------------------------------------------------------------------------------
# static structure
# ----------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class IdealSensors:
    """Today's sensor: the full state plus the scenario's white measurement noise (the loop
    handles it; :func:`read_sensors` is never called for it)."""


@dataclasses.dataclass(frozen=True)
class Encoders:
    """Wheel encoders on both wheels.

    ``counts_per_rev``: counts per WHEEL revolution (after any gearing and x4 decoding), an
    int >= 1, or None for infinite resolution (no quantisation at all). ``speed``: the speed
    estimate, one of :data:`SPEED_METHODS` (see the module docstring).

    Raises:
        ValueError: naming the field, the value and what is allowed.
    """

    counts_per_rev: int | None = None
    speed: str = "difference"

    def __post_init__(self) -> None:
        n = self.counts_per_rev
        if n is not None:
            if not isinstance(n, numbers.Integral) or isinstance(n, bool) or int(n) < 1:
                raise ValueError(f"Encoders.counts_per_rev={n!r} is not allowed; allowed: an "
                                 "int >= 1 (counts per wheel revolution), or None (infinite "
                                 "resolution)")
            object.__setattr__(self, "counts_per_rev", int(n))
        if not isinstance(self.speed, str) or self.speed not in SPEED_METHODS:
            raise ValueError(f"Encoders.speed={self.speed!r} is not allowed; allowed: "
                             f"{', '.join(map(repr, SPEED_METHODS))}")

    @property
    def step(self) -> float | None:
        """The count step ``D = 2 pi / counts_per_rev`` (rad), None without quantisation."""
        return None if self.counts_per_rev is None else 2.0 * math.pi / self.counts_per_rev

    def as_dict(self) -> dict[str, Any]:
        """The fields by name; ``counts_per_rev`` is left out when None (TOML has no null)."""
        out: dict[str, Any] = {"speed": self.speed}
        if self.counts_per_rev is not None:
            out["counts_per_rev"] = self.counts_per_rev
        return out


@dataclasses.dataclass(frozen=True)
class Gyro:
    """A rate gyro about the vertical axis.

    ``noise_density`` rad/s/sqrt(Hz) (white noise: per-sample std ``noise_density/sqrt(tc)``),
    ``bias_walk`` rad/s/sqrt(s) (bias random walk: per-sample step std ``bias_walk*sqrt(tc)``),
    ``bias_std`` rad/s (std of the initial bias, drawn once per run). All finite >= 0.
    """

    noise_density: float = 0.0
    bias_walk: float = 0.0
    bias_std: float = 0.0

    def __post_init__(self) -> None:
        for name, unit in (("noise_density", "rad/s/sqrt(Hz)"), ("bias_walk", "rad/s/sqrt(s)"),
                           ("bias_std", "rad/s")):
            object.__setattr__(self, name, _nonneg("Gyro", name, getattr(self, name), unit))

    def as_dict(self) -> dict[str, Any]:
        return {"noise_density": self.noise_density, "bias_walk": self.bias_walk,
                "bias_std": self.bias_std}


@dataclasses.dataclass(frozen=True)
class PositionFix:
    """An external pose fix (mocap, UWB, lidar localisation).

    ``rate`` Hz (> 0; ``1/(rate tc)`` must be a whole number ``m >= 1`` of control periods,
    checked by :meth:`SensorSuite.check`), ``latency`` s (>= 0, a whole number ``d`` of control
    periods), ``std`` (m, m, rad): white noise of each fix on ``(X, Y, theta)``.
    """

    rate: float = 50.0
    latency: float = 0.0
    std: tuple[float, float, float] = (0.002, 0.002, 0.01)

    def __post_init__(self) -> None:
        rate = self.rate
        if not _is_real(rate) or not math.isfinite(float(rate)) or float(rate) <= 0:
            raise ValueError(f"PositionFix.rate={rate!r} is not allowed; allowed: a finite "
                             "number > 0 Hz (with 1/(rate tc) a whole number of control periods)")
        object.__setattr__(self, "rate", float(rate))
        object.__setattr__(self, "latency",
                           _nonneg("PositionFix", "latency", self.latency,
                                   "s (a whole number of control periods)"))
        std = self.std
        allowed = "3 finite numbers >= 0 (m, m, rad)"
        if isinstance(std, (str, bytes)) or not hasattr(std, "__len__") or len(std) != 3:
            raise ValueError(f"PositionFix.std={std!r} is not allowed; allowed: {allowed}")
        for s in std:
            if not _is_real(s) or not math.isfinite(float(s)) or float(s) < 0:
                raise ValueError(f"PositionFix.std={std!r} is not allowed; allowed: {allowed}")
        object.__setattr__(self, "std", tuple(float(s) for s in std))

    def as_dict(self) -> dict[str, Any]:
        return {"rate": self.rate, "latency": self.latency, "std": list(self.std)}


_SENSOR_KINDS: dict[str, type] = {"encoders": Encoders, "gyro": Gyro, "fix": PositionFix}


@dataclasses.dataclass(frozen=True)
class SensorSuite:
    """The sensors of a robot; a field that is None is a sensor it does not have.

    Raises:
        ValueError: a field that is neither its sensor class nor None.
    """

    encoders: Encoders | None = Encoders()
    gyro: Gyro | None = None
    fix: PositionFix | None = PositionFix()

    def __post_init__(self) -> None:
        for name, kind in _SENSOR_KINDS.items():
            value = getattr(self, name)
            if value is not None and not isinstance(value, kind):
                raise ValueError(f"SensorSuite.{name}={value!r} is not allowed; allowed: a "
                                 f"{kind.__name__} or None (no such sensor)")

    def check(self, tc: float) -> None:
        """Raise ValueError unless the fix rate and latency are whole multiples of ``tc`` (s)."""
        tc = _check_tc(tc, "SensorSuite.check")
        if self.fix is None:
            return
        m = 1.0 / (self.fix.rate * tc)
        if not _whole(m) or round(m) < 1:
            near = max(1, round(m))
            raise ValueError(
                f"SensorSuite.fix.rate={self.fix.rate!r} Hz is not allowed with tc={tc!r} s "
                f"(1/(rate tc) = {m:.6g}); allowed: 1/(m tc) Hz for a whole m >= 1, e.g. "
                f"{1.0 / (near * tc):.6g} Hz")
        d = self.fix.latency / tc
        if not _whole(d):
            raise ValueError(
                f"SensorSuite.fix.latency={self.fix.latency!r} s is not allowed with tc={tc!r} "
                f"s (latency/tc = {d:.6g}); allowed: a whole number d >= 0 of control periods, "
                f"e.g. {math.floor(d) * tc:.6g} or {math.ceil(d) * tc:.6g} s")

    def _need_fix(self, what: str) -> PositionFix:
        if self.fix is None:
            raise ValueError(f"SensorSuite.{what}: fix=None; allowed: a suite with a "
                             "PositionFix")
        return self.fix

    def fix_period(self, tc: float) -> int:
        """``m``: control samples per fix (checked)."""
        fix = self._need_fix("fix_period")
        self.check(tc)
        return round(1.0 / (fix.rate * tc))

    def fix_delay(self, tc: float) -> int:
        """``d``: the fix latency in control samples (checked)."""
        fix = self._need_fix("fix_delay")
        self.check(tc)
        return round(fix.latency / tc)

    def params(self, dtype: Any = None) -> SensorParams:
        """The traced magnitudes (densities, see the module docstring); zeros for absent
        sensors. ``dtype`` default: JAX's default float."""
        dtype = jnp.result_type(float) if dtype is None else dtype
        g = self.gyro if self.gyro is not None else Gyro()
        std = self.fix.std if self.fix is not None else (0.0, 0.0, 0.0)
        return SensorParams(
            gyro_noise=jnp.asarray(g.noise_density, dtype),
            gyro_walk=jnp.asarray(g.bias_walk, dtype),
            gyro_bias_std=jnp.asarray(g.bias_std, dtype),
            fix_std=jnp.asarray(std, dtype),
        )

    def as_dict(self) -> dict[str, Any]:
        """``{"encoders": {...}, "gyro": {...}, "fix": {...}}``, absent sensors left out (what
        a robot or scenario file's ``[sensors]`` table holds)."""
        out: dict[str, Any] = {}
        for name in _SENSOR_KINDS:
            value = getattr(self, name)
            if value is not None:
                out[name] = value.as_dict()
        return out

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], *, where: str) -> SensorSuite:
        """The inverse of :meth:`as_dict`: a missing key is a sensor the robot does not have,
        an empty table one with its defaults. Unknown keys raise; errors are prefixed by
        ``where`` (e.g. a file name)."""
        if not isinstance(d, Mapping):
            raise ValueError(f"{where}: sensors={d!r} is not allowed; allowed: a table with "
                             f"keys {', '.join(_SENSOR_KINDS)}")
        unknown = sorted(set(map(str, d)) - set(_SENSOR_KINDS))
        if unknown:
            raise ValueError(f"{where}: sensors: unknown key(s) {unknown}; allowed: "
                             f"{', '.join(_SENSOR_KINDS)}")
        built: dict[str, Any] = {}
        for name, kind in _SENSOR_KINDS.items():
            if name not in d:
                built[name] = None
                continue
            table = d[name]
            fields = [f.name for f in dataclasses.fields(kind)]
            if not isinstance(table, Mapping):
                raise ValueError(f"{where}: sensors.{name}={table!r} is not allowed; allowed: "
                                 f"a table with keys {', '.join(fields)}")
            bad = sorted(set(map(str, table)) - set(fields))
            if bad:
                raise ValueError(f"{where}: sensors.{name}: unknown key(s) {bad}; allowed: "
                                 f"{', '.join(fields)}")
            kwargs = dict(table)
            if name == "fix" and isinstance(kwargs.get("std"), list):
                kwargs["std"] = tuple(kwargs["std"])
            try:
                built[name] = kind(**kwargs)
            except ValueError as err:
                raise ValueError(f"{where}: sensors.{name}: {err}") from None
        return cls(**built)


def n_normals(suite: SensorSuite | IdealSensors) -> int:
    """Standard normals :func:`read_sensors` uses per sample: gyro 2 (bias step, white),
    fix 3 (X, Y, theta); 0 for :class:`IdealSensors` (the loop draws its own noise)."""
    if isinstance(suite, IdealSensors):
        return 0
    return 2 * (suite.gyro is not None) + 3 * (suite.fix is not None)


def n_init_normals(suite: SensorSuite | IdealSensors) -> int:
    """Standard normals :func:`init_sensors` uses: gyro 2 (initial bias, white), fix 3."""
    return n_normals(suite)


# ----------------------------------------------------------------------------------------------
# traced parts
# ----------------------------------------------------------------------------------------------


@pytree_dataclass
class SensorParams:
    """The traced sensor magnitudes (densities; ``read_sensors`` converts them with ``tc``)."""

    gyro_noise: Array       # ()  rad/s/sqrt(Hz): white std per sample = gyro_noise / sqrt(tc)
    gyro_walk: Array        # ()  rad/s/sqrt(s): bias step std per sample = gyro_walk * sqrt(tc)
    gyro_bias_std: Array    # ()  rad/s: std of the initial bias
    fix_std: Array          # (3,) m, m, rad

    def gyro_sample_std(self, tc: float) -> Array:
        """Per-sample white noise std of the gyro (rad/s)."""
        return self.gyro_noise / math.sqrt(tc)

    def gyro_step_std(self, tc: float) -> Array:
        """Per-sample std of the bias random-walk step (rad/s)."""
        return self.gyro_walk * math.sqrt(tc)


@pytree_dataclass
class Reading:
    """What the sensors report at one sample (a field is None when the sensor is absent)."""

    wheel_speed: Array | None   # (2,) rad/s (right, left): the encoders' speed estimate
    wheel_angle: Array | None   # (2,) rad: the quantised wheel angles (count * 2 pi / N)
    gyro: Array | None          # () rad/s: measured heading rate = thetadot + bias + noise
    fix: Array | None           # (3,) (X, Y, theta) of the LATEST fix, held between fixes
    fix_new: Array | None       # () bool: a new fix arrived at this sample
    full: Array | None = None   # (5,) IdealSensors only (the loop fills it)


@pytree_dataclass
class SensorState:
    """The sensors' memory between samples (None where a sensor or method needs none)."""

    count: Array | None     # (2,) int32: whole counts (whole turns when counts_per_rev is None)
    frac: Array | None      # (2,) fraction of a count (turn) in [0, 1): phi = (count+frac) unit
    rate: Array | None      # (2,) rad/s: the true wheel rates at the last sample
    held: Array | None      # (2,) rad/s: timing, the speed estimate at the last edge
    age: Array | None       # (2,) time since the last edge, in control periods
    edge_dir: Array | None  # (2,) -1/+1: direction of the last edge, 0: none known
    bias: Array | None      # () rad/s: the gyro bias b_k
    poses: Array | None     # (d+1, 3): true poses of samples k-d, ..., k
    fix: Array | None       # (3,): the latest fix


def quantise(angle: Array, counts_per_rev: int | None) -> Array:
    """``floor(angle / D) * D`` with ``D = 2 pi / counts_per_rev`` (rad): the angle of the
    count; ``angle`` itself (the same object) when ``counts_per_rev`` is None."""
    if counts_per_rev is None:
        return angle
    Encoders(counts_per_rev)  # validates
    step = 2.0 * math.pi / counts_per_rev
    return jnp.floor(jnp.asarray(angle) / step) * step


def _unit(enc: Encoders) -> float:
    return 2.0 * math.pi if enc.step is None else enc.step


def true_wheel_angle(suite: SensorSuite, sstate: SensorState) -> Array:
    """The unquantised wheel angles ``phi`` (2,) rad carried by ``sstate``."""
    if suite.encoders is None:
        raise ValueError("true_wheel_angle: SensorSuite.encoders=None; allowed: a suite with "
                         "Encoders")
    assert sstate.count is not None and sstate.frac is not None
    return (sstate.count.astype(sstate.frac.dtype) + sstate.frac) * _unit(suite.encoders)


def _float_dtype(x: Array) -> Any:
    dtype = jnp.asarray(x).dtype
    return dtype if jnp.issubdtype(dtype, jnp.floating) else jnp.result_type(float)


def _prepare(name: str, suite: Any, x: Array, z: Array, n: int, tc: float,
             sparams: SensorParams) -> tuple[Array, Array, SensorParams]:
    if not isinstance(suite, SensorSuite):
        raise ValueError(f"{name}: suite={suite!r} is not allowed; allowed: a SensorSuite "
                         "(IdealSensors is handled by the loop)")
    suite.check(tc)
    x = jnp.asarray(x)
    dtype = _float_dtype(x)
    x = x.astype(dtype)
    if x.shape != (5,):
        raise ValueError(f"{name}: state shape {x.shape} is not allowed; allowed: (5,)")
    z = jnp.asarray(z, dtype)
    if z.shape != (n,):
        raise ValueError(f"{name}: normals shape {z.shape} is not allowed; allowed: ({n},) "
                         "(n_normals / n_init_normals of the suite)")
    sp = SensorParams(*(jnp.asarray(getattr(sparams, f.name), dtype)
                        for f in dataclasses.fields(SensorParams)))
    return x, z, sp


def _safe(cond: Array, value: Array) -> Array:
    """``value`` where ``cond``, else 1 (so an unused branch never divides by 0 or gives a
    NaN gradient)."""
    return jnp.where(cond, value, 1.0)


def init_sensors(suite: SensorSuite, sparams: SensorParams, x0: Array, plant: RobotParams,
                 tc: float, z0: Array) -> tuple[SensorState, Reading]:
    """The sensor state and the reading at ``k = 0`` (see the module docstring)."""
    x0, z0, sp = _prepare("init_sensors", suite, x0, z0, n_init_normals(suite), tc, sparams)
    dtype = x0.dtype
    count = frac = rate = held = age = edge_dir = bias = poses = fix = None
    wheel_speed = wheel_angle = gyro = fix_reading = fix_new = None
    enc = suite.encoders
    if enc is not None:
        rate = wheel_rates(plant, x0[2], x0[3:5]).astype(dtype)
        count = jnp.zeros(2, jnp.int32)
        frac = jnp.zeros(2, dtype)
        wheel_angle = jnp.zeros(2, dtype)
        step = enc.step
        if step is None or enc.speed == "timing":
            wheel_speed = rate
        else:  # steady rates before t_0, phase 0 at t_0: count_{-1} = floor(-r0 tc / D)
            wheel_speed = -jnp.floor(-rate * tc / step) * step / tc
        if step is not None and enc.speed == "timing":
            back = rate < 0  # the last edge (count 1 -> 0) was one count ago
            age = jnp.where(back, step / (tc * _safe(back, -rate)), 0.0).astype(dtype)
            held = rate
            edge_dir = jnp.sign(rate).astype(dtype)
    i = 0
    if suite.gyro is not None:
        bias = sp.gyro_bias_std * z0[i]
        gyro = heading_rate(plant, x0[2], x0[3:5]) + bias + sp.gyro_sample_std(tc) * z0[i + 1]
        i += 2
    if suite.fix is not None:
        d = suite.fix_delay(tc)
        pose = x0[0:3]
        poses = jnp.broadcast_to(pose, (d + 1, 3))
        fix = _measure_fix(pose, sp.fix_std, z0[i:i + 3])
        fix_reading, fix_new = fix, jnp.asarray(True)
    state = SensorState(count=count, frac=frac, rate=rate, held=held, age=age,
                        edge_dir=edge_dir, bias=bias, poses=poses, fix=fix)
    return state, Reading(wheel_speed=wheel_speed, wheel_angle=wheel_angle, gyro=gyro,
                          fix=fix_reading, fix_new=fix_new)


def _measure_fix(pose: Array, std: Array, z: Array) -> Array:
    noisy = pose + std * z
    return noisy.at[2].set(wrap_angle(noisy[2]))


def read_sensors(suite: SensorSuite, sparams: SensorParams, sstate: SensorState, x_k: Array,
                 plant: RobotParams, k: Array, z_k: Array,
                 tc: float) -> tuple[Reading, SensorState]:
    """The reading at sample ``k >= 1`` (int32 scalar, may be traced) of the true state
    ``x_k`` and the new sensor state (see the module docstring)."""
    x, z, sp = _prepare("read_sensors", suite, x_k, z_k, n_normals(suite), tc, sparams)
    dtype = x.dtype
    k = jnp.asarray(k, jnp.int32)
    st = sstate
    count, frac, rate, held, age, edge_dir = (st.count, st.frac, st.rate, st.held, st.age,
                                              st.edge_dir)
    bias, poses, fix = st.bias, st.poses, st.fix
    wheel_speed = wheel_angle = gyro = fix_new = None
    enc = suite.encoders
    if enc is not None:
        assert count is not None and frac is not None and st.rate is not None
        rate_prev = st.rate.astype(dtype)
        rate = wheel_rates(plant, x[2], x[3:5]).astype(dtype)
        mean = 0.5 * (rate_prev + rate)  # rad/s: the trapezoid mean over the period
        unit = _unit(enc)
        inc = mean * (tc / unit)  # counts (turns) gained over the period
        frac_prev = frac.astype(dtype)
        w = frac_prev + inc
        whole = jnp.floor(w)
        frac = w - whole
        over = frac >= 1.0  # rounding of w - floor(w) for w just below a whole number
        whole = jnp.where(over, whole + 1.0, whole)
        frac = jnp.where(over, frac - 1.0, frac)
        dc = whole.astype(jnp.int32)
        count = count + dc
        if enc.step is None:
            wheel_angle = (count.astype(dtype) + frac) * unit
            wheel_speed = mean if enc.speed == "difference" else rate
        else:
            step = enc.step
            wheel_angle = count.astype(dtype) * step
            if enc.speed == "difference":
                # Straight-through derivative: the value is the quantised count difference,
                # the tangent that of the mean speed (mean - stop_gradient(mean) is exactly
                # 0), so gradients see the feedback through the encoders.
                wheel_speed = dc.astype(dtype) * step / tc + (mean - jax.lax.stop_gradient(mean))
            else:
                assert held is not None and age is not None and edge_dir is not None
                wheel_speed, held, age, edge_dir = _timing(
                    dc, inc, frac_prev, mean, held.astype(dtype), age.astype(dtype),
                    edge_dir.astype(dtype), step, tc)
    i = 0
    if suite.gyro is not None:
        assert bias is not None
        bias = bias.astype(dtype) + sp.gyro_step_std(tc) * z[i]
        gyro = heading_rate(plant, x[2], x[3:5]) + bias + sp.gyro_sample_std(tc) * z[i + 1]
        i += 2
    if suite.fix is not None:
        assert poses is not None and fix is not None
        m, d = suite.fix_period(tc), suite.fix_delay(tc)
        poses = jnp.concatenate([poses.astype(dtype)[1:], x[None, 0:3]], axis=0)
        fix_new = jnp.logical_and(k >= d, jnp.mod(k - d, m) == 0)
        fix = jnp.where(fix_new, _measure_fix(poses[0], sp.fix_std, z[i:i + 3]),
                        fix.astype(dtype))
    state = SensorState(count=count, frac=frac, rate=rate, held=held, age=age,
                        edge_dir=edge_dir, bias=bias, poses=poses, fix=fix)
    return Reading(wheel_speed=wheel_speed, wheel_angle=wheel_angle, gyro=gyro,
                   fix=fix, fix_new=fix_new), state


def _timing(dc: Array, inc: Array, frac_prev: Array, mean: Array, held: Array, age: Array,
            edge_dir: Array, step: float,
            tc: float) -> tuple[Array, Array, Array, Array]:
    """The 1/T speed estimate: ``(speed, held, age, edge_dir)`` after a period in which the
    count changed by ``dc`` (int32) and the angle by ``inc`` counts, from ``frac_prev``."""
    n = jnp.abs(dc)
    some, many = n >= 1, n >= 2
    direction = jnp.sign(dc).astype(inc.dtype)
    # fraction s of the period at which the latest edge was crossed (linear interpolation):
    # forward it is the level count_prev + dc, backward count_prev + dc + 1
    level = jnp.where(dc > 0, dc, dc + 1).astype(inc.dtype) - frac_prev
    s = level / _safe(some, inc)
    interval = age + s  # control periods between the previous edge and the latest one
    valid = jnp.logical_and(some, edge_dir == direction)  # same-direction pair of edges
    one = jnp.logical_and(valid, jnp.logical_not(many))
    speed_one = direction * step / (tc * _safe(one, jnp.maximum(interval, 1e-30)))
    at_edge = jnp.where(many, mean, jnp.where(valid, speed_one, 0.0))
    new_age = jnp.where(some, 1.0 - s, age + 1.0)
    new_held = jnp.where(some, at_edge, held)
    new_dir = jnp.where(some, direction, edge_dir)
    decay = step / (tc * _safe(~some, new_age))  # new_age >= 1 without an edge
    coasting = jnp.sign(held) * jnp.minimum(jnp.abs(held), decay)
    speed = jnp.where(some, at_edge, coasting)
    return speed, new_held, new_age, new_dir

"""Robot files: a robot's parameters, actuators, sensors and control period, in TOML or JSON.

A robot file describes one differential-drive robot in SI units (the conventions of
:mod:`wmrjax.plant.dynamics`: ``l`` is HALF the distance between the wheels, ``a`` the
distance of the centre of mass ahead of the axle midpoint)::

    name = "my_robot"                  # required, a non-empty string
    source = "where the numbers come from"   # free text (optional, default "")
    control_period = 0.01              # s, optional (> 0)

    [params]                           # RobotParams fields; missing ones take the paper's
    M = 9.0                            # kg          defaults (RobotParams())
    Iz = 0.285                         # kg m^2
    Iw = 0.0051                        # kg m^2
    R = 0.0975                         # m
    l = 0.165                          # m (half track)
    a = 0.05                           # m
    c_w = 0.014                        # N m s/rad

    [actuators]                        # optional; a missing key turns that effect off
    torque_limit = 4.0                 # N m   |T| <= T_max per wheel
    stall_torque = 4.0                 # N m   at the wheel (with no_load_speed)
    no_load_speed = 16.4               # rad/s of the wheel (with stall_torque)
    torque_lag = 0.01                  # s     first-order lag of the delivered torque

    [sensing]                          # optional; default: ideal sensors, no estimator
    estimator = "ekf"                  # passthrough | alpha-beta | ekf
    delay = 0                          # control samples between measurement and controller
    hold = 1                           # the torque command is sent every `hold` samples
    [sensing.encoders]                 # wheel encoders
    counts_per_rev = 4096              # per wheel revolution (omit: infinite resolution)
    speed = "difference"               # or "timing"
    [sensing.gyro]                     # rate gyro
    noise_density = 1.7e-4             # rad/s/sqrt(Hz)
    bias_walk = 1e-5                   # rad/s/sqrt(s)
    [sensing.fix]                      # external position fix (mocap, UWB, lidar)
    rate = 20                          # Hz
    latency = 0.05                     # s
    std = [0.01, 0.01, 0.02]           # m, m, rad

(:class:`wmrjax.sensing.Sensing`: the full list of keys is there.)

The JSON form is the same object: ``{"name": ..., "params": {"M": 9.0}, ...}`` (a JSON
``null`` in ``actuators`` means off). :meth:`Robot.as_dict` writes that object and
:meth:`Robot.from_dict` reads it with the same checks as a file, so the record a program
writes into its results can be read back and compared (:meth:`Robot.same_robot`).

Every problem is a :class:`RobotFileError` (a ``ValueError``) with one line naming the file,
the key and what is allowed: not TOML/JSON at all, an unknown key, a key in the wrong table,
a string or a boolean where a number belongs, a value out of range (the ranges of
:data:`~wmrjax.plant.params.PARAM_BOUNDS` and :data:`~wmrjax.plant.actuators.ACTUATOR_FIELDS`),
only one of ``stall_torque`` / ``no_load_speed``, a missing or empty name. Nothing in a file
is executed.

The built-in robots (:data:`BUILTIN_ROBOTS`) are robot files shipped in
``wmrjax/robots/data``; :func:`load_robot` takes a built-in name or a path.
"""

from __future__ import annotations

import dataclasses
import functools
import importlib.resources
import json
import math
import numbers
import os
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from wmrjax.plant.actuators import ACTUATOR_FIELDS, Actuators
from wmrjax.plant.params import PARAM_BOUNDS, RobotParams
from wmrjax.sensing.loop import Sensing

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

__all__ = ["BUILTIN_ROBOTS", "Robot", "RobotFileError", "builtin_robot", "load_robot"]

#: The robots shipped with the library (``wmrjax/robots/data/<name>.toml``).
BUILTIN_ROBOTS: tuple[str, ...] = ("paper", "turtlebot3_burger", "pioneer3dx")

_TOP_LEVEL = ("name", "source", "control_period", "params", "actuators", "sensing")
_TOP_LEVEL_TEXT = "name, source, control_period, [params], [actuators], [sensing]"
_PARAM_FIELDS = RobotParams.field_names()
_SUFFIXES = (".toml", ".json")
#: Relative tolerance of :meth:`Robot.same_robot`.
_SAME_RTOL = 1e-12


class RobotFileError(ValueError):
    """A robot file (or record) that cannot be used; the message is one line naming the
    file, the key and what is allowed."""


def _kind(value: Any) -> str:
    """What a value is, in the words of a file's author."""
    if isinstance(value, bool):
        return "a boolean"
    if isinstance(value, str):
        return "a string"
    if isinstance(value, Mapping):
        return "a table"
    if isinstance(value, (list, tuple)):
        return "an array"
    if value is None:
        return "null"
    if isinstance(value, numbers.Real):
        return "a number"
    return f"a {type(value).__name__}"


def _show(value: Any) -> str:
    """A value as a file's author wrote it (booleans and null in TOML/JSON spelling)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if value is None:
        return "null"
    return repr(value)


def _number(value: Any, prefix: str, key: str, allowed: str) -> float:
    """A finite real number (int or float, not bool) or a :class:`RobotFileError`."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise RobotFileError(f"{prefix}{key} = {_show(value)} is {_kind(value)}; allowed: a number "
                             f"{allowed}")
    number = float(value)
    if not math.isfinite(number):
        raise RobotFileError(f"{prefix}{key} = {_show(value)} is not finite; allowed: {allowed}")
    return number


def _table(data: Any, prefix: str, name: str) -> Mapping[str, Any]:
    if not isinstance(data, Mapping):
        raise RobotFileError(f"{prefix}{name} = {_show(data)} is {_kind(data)}; allowed: a table "
                             f"[{name}]")
    return data


def _param_value(key: str, value: Any, prefix: str) -> float:
    lo, inclusive, allowed = PARAM_BOUNDS[key]
    number = _number(value, prefix, f"[params].{key}", allowed)
    if key == "a":
        bad = number == 0.0
    elif inclusive:
        bad = number < lo
    else:
        bad = number <= lo
    if bad:
        raise RobotFileError(f"{prefix}[params].{key} = {number!r} is out of range; allowed: "
                             f"{allowed}")
    return number


def _read_params(data: Any, prefix: str) -> RobotParams:
    table = _table(data, prefix, "params")
    values: dict[str, float] = {}
    for key, value in table.items():
        if key in ACTUATOR_FIELDS:
            raise RobotFileError(f"{prefix}[params].{key}: {key} belongs in [actuators]; "
                                 f"allowed in [params]: {', '.join(_PARAM_FIELDS)}")
        if key not in _PARAM_FIELDS:
            raise RobotFileError(f"{prefix}unknown key [params].{key}; allowed in [params]: "
                                 f"{', '.join(_PARAM_FIELDS)}")
        values[key] = _param_value(key, value, prefix)
    try:
        return RobotParams(**values)
    except ValueError as err:  # pragma: no cover - every bound is checked above
        raise RobotFileError(f"{prefix}[params]: {err}") from None


def _read_actuators(data: Any, prefix: str) -> Actuators:
    table = _table(data, prefix, "actuators")
    values: dict[str, float] = {}
    for key, value in table.items():
        if key in _PARAM_FIELDS:
            raise RobotFileError(f"{prefix}[actuators].{key}: {key} belongs in [params]; "
                                 f"allowed in [actuators]: {', '.join(ACTUATOR_FIELDS)}")
        if key not in ACTUATOR_FIELDS:
            raise RobotFileError(f"{prefix}unknown key [actuators].{key}; allowed in "
                                 f"[actuators]: {', '.join(ACTUATOR_FIELDS)}")
        if value is None:  # JSON null: the effect is off
            continue
        unit = ACTUATOR_FIELDS[key][0]
        number = _number(value, prefix, f"[actuators].{key}", f"> 0 {unit}")
        if number <= 0.0:
            raise RobotFileError(f"{prefix}[actuators].{key} = {number!r} is out of range; "
                                 f"allowed: > 0 {unit}")
        values[key] = number
    if ("stall_torque" in values) != ("no_load_speed" in values):
        have, lack = (("stall_torque", "no_load_speed") if "stall_torque" in values
                      else ("no_load_speed", "stall_torque"))
        raise RobotFileError(f"{prefix}[actuators] has {have} but not {lack}; allowed: both "
                             "(the DC-motor torque-speed line) or neither")
    try:
        return Actuators(**values)
    except ValueError as err:  # pragma: no cover - every rule is checked above
        raise RobotFileError(f"{prefix}[actuators]: {err}") from None


@dataclasses.dataclass(frozen=True)
class Robot:
    """One robot: its name, where its numbers come from, its parameters (SI units, see
    :class:`~wmrjax.plant.params.RobotParams`), its actuator limits (all ``None``: ideal)
    its sensing chain (:class:`wmrjax.sensing.Sensing`: what it measures, how it estimates
    its state; default ideal) and its controller's sample period ``control_period`` (s,
    ``None``: not stated).

    Raises:
        ValueError: an empty name, a field of the wrong type or a control period that is
            not a finite number > 0.
    """

    name: str
    source: str
    params: RobotParams
    actuators: Actuators = dataclasses.field(default_factory=Actuators)
    control_period: float | None = None
    sensing: Sensing = dataclasses.field(default_factory=Sensing)

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name.strip():
            raise ValueError(f"Robot.name={self.name!r} is not allowed; allowed: a non-empty "
                             "string")
        if not isinstance(self.source, str):
            raise ValueError(f"Robot.source={self.source!r} is not allowed; allowed: a string")
        if not isinstance(self.params, RobotParams):
            raise ValueError(f"Robot.params={self.params!r} is not allowed; allowed: a "
                             "RobotParams")
        if not isinstance(self.actuators, Actuators):
            raise ValueError(f"Robot.actuators={self.actuators!r} is not allowed; allowed: an "
                             "Actuators")
        if not isinstance(self.sensing, Sensing):
            raise ValueError(f"Robot.sensing={self.sensing!r} is not allowed; allowed: a "
                             "wmrjax.sensing.Sensing")
        period = self.control_period
        if period is not None:
            if (isinstance(period, bool) or not isinstance(period, (int, float))
                    or not math.isfinite(period) or period <= 0):
                raise ValueError(f"Robot.control_period={period!r} is not allowed; allowed: "
                                 "a finite number > 0 s, or None")
            object.__setattr__(self, "control_period", float(period))

    def as_dict(self) -> dict[str, Any]:
        """The JSON-able record of this robot: ``name``, ``source``, ``params`` (every field,
        floats), ``actuators`` (only the effects that are on) and ``control_period`` (only
        when set). :meth:`from_dict` reads it back equal."""
        out: dict[str, Any] = {
            "name": self.name,
            "source": self.source,
            "params": {f: float(getattr(self.params, f)) for f in _PARAM_FIELDS},
            "actuators": {k: v for k, v in self.actuators.as_dict().items() if v is not None},
        }
        if self.control_period is not None:
            out["control_period"] = self.control_period
        if not self.sensing.ideal:
            out["sensing"] = self.sensing.as_dict()
        return out

    def replace(self, **changes: Any) -> Robot:
        """A copy with some fields changed (e.g. ``robot.replace(sensing=Sensing(...))``)."""
        return dataclasses.replace(self, **changes)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], where: str = "robot") -> Robot:
        """A robot from the object of a robot file (or :meth:`as_dict`'s record), checked as
        a file is (see the module docstring); ``where`` names the file in the errors.

        Raises:
            RobotFileError: the first problem found, in one line.
        """
        prefix = f"robot file {where!r}: "
        if not isinstance(data, Mapping):
            raise RobotFileError(f"{prefix}the top level is {_kind(data)}; allowed: a table "
                                 f"with {_TOP_LEVEL_TEXT}")
        for key in data:
            if key in _TOP_LEVEL:
                continue
            if key in _PARAM_FIELDS:
                raise RobotFileError(f"{prefix}{key} belongs in [params]; allowed at the top "
                                     f"level: {_TOP_LEVEL_TEXT}")
            if key in ACTUATOR_FIELDS:
                raise RobotFileError(f"{prefix}{key} belongs in [actuators]; allowed at the "
                                     f"top level: {_TOP_LEVEL_TEXT}")
            raise RobotFileError(f"{prefix}unknown key {key!r}; allowed at the top level: "
                                 f"{_TOP_LEVEL_TEXT}")
        if "name" not in data:
            raise RobotFileError(f"{prefix}name is missing; allowed: a non-empty string")
        name = data["name"]
        if not isinstance(name, str):
            raise RobotFileError(f"{prefix}name = {_show(name)} is {_kind(name)}; allowed: a "
                                 "non-empty string")
        if not name.strip():
            raise RobotFileError(f"{prefix}name = {name!r} is empty; allowed: a non-empty "
                                 "string")
        source = data.get("source", "")
        if not isinstance(source, str):
            raise RobotFileError(f"{prefix}source = {_show(source)} is {_kind(source)}; allowed: "
                                 "a string (free text)")
        period = data.get("control_period")
        if period is not None:
            period = _number(period, prefix, "control_period", "> 0 s")
            if period <= 0.0:
                raise RobotFileError(f"{prefix}control_period = {period!r} is out of range; "
                                     "allowed: > 0 s")
        params = _read_params(data.get("params", {}), prefix)
        actuators = _read_actuators(data.get("actuators", {}), prefix)
        sensing = Sensing()
        if "sensing" in data:
            try:
                sensing = Sensing.from_dict(_table(data["sensing"], prefix, "sensing"),
                                           where="[sensing]")
            except ValueError as err:
                raise RobotFileError(f"{prefix}{err}") from None
        robot = cls(name=name, source=source, params=params, actuators=actuators,
                    control_period=period, sensing=sensing)
        if period is not None:
            try:
                sensing.check(period)
            except ValueError as err:
                raise RobotFileError(f"{prefix}[sensing]: {err}") from None
        return robot

    def same_robot(self, record: Mapping[str, Any]) -> bool:
        """Whether ``record`` (written by :meth:`as_dict`) describes this robot: the same
        name, every parameter and the same actuator effects with the same values (to a
        relative 1e-12). The source text, the control period and the sensing are not
        compared (the same robot with other sensors is the same robot). A record
        that is not a valid robot is not this robot."""
        if isinstance(record, Mapping):  # the sensing is not compared (nor checked)
            record = {k: v for k, v in record.items() if k != "sensing"}
        try:
            other = Robot.from_dict(record, where="record")
        except RobotFileError:
            return False
        if other.name != self.name:
            return False

        def close(x: float | None, y: float | None) -> bool:
            if x is None or y is None:
                return x is y
            return math.isclose(float(x), float(y), rel_tol=_SAME_RTOL, abs_tol=0.0)

        return (all(close(getattr(self.params, f), getattr(other.params, f))
                    for f in _PARAM_FIELDS)
                and all(close(getattr(self.actuators, f), getattr(other.actuators, f))
                        for f in ACTUATOR_FIELDS))


def _parse(text: str, suffix: str, where: str) -> Any:
    """The object of a file's text (TOML or JSON by ``suffix``), or a one-line error."""
    if suffix == ".toml":
        try:
            return tomllib.loads(text)
        except tomllib.TOMLDecodeError as err:
            detail = " ".join(str(err).split())
            raise RobotFileError(f"robot file {where!r} is not valid TOML: {detail}; allowed: "
                                 f"a TOML document with {_TOP_LEVEL_TEXT}") from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as err:
        raise RobotFileError(f"robot file {where!r} is not valid JSON: {err.msg} at line "
                             f"{err.lineno}, column {err.colno}; allowed: a JSON object with "
                             f"{_TOP_LEVEL_TEXT}") from None


def _read_file(path: Path, where: str) -> Robot:
    suffix = path.suffix.lower()
    if suffix not in _SUFFIXES:
        raise RobotFileError(f"robot file {where!r}: unknown extension {path.suffix!r}; "
                             f"allowed: {', '.join(_SUFFIXES)}")
    try:
        raw = path.read_bytes()
    except OSError as err:
        raise RobotFileError(f"robot file {where!r}: cannot read it ({err.strerror or err}); "
                             "allowed: a readable .toml or .json file") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as err:
        raise RobotFileError(f"robot file {where!r} is not valid {suffix[1:].upper()}: not "
                             f"UTF-8 text (byte {err.start}); allowed: a UTF-8 text file") from None
    return Robot.from_dict(_parse(text, suffix, where), where=where)


@functools.cache
def builtin_robot(name: str) -> Robot:
    """A built-in robot by name (one of :data:`BUILTIN_ROBOTS`).

    Raises:
        RobotFileError: an unknown name (the message lists the built-ins).
    """
    if name not in BUILTIN_ROBOTS:
        raise RobotFileError(f"unknown built-in robot {name!r}; allowed: "
                             f"{', '.join(BUILTIN_ROBOTS)}")
    resource = importlib.resources.files("wmrjax.robots") / "data" / f"{name}.toml"
    where = f"wmrjax/robots/data/{name}.toml"
    return Robot.from_dict(_parse(resource.read_text(encoding="utf-8"), ".toml", where),
                           where=where)


def load_robot(spec: str | os.PathLike[str]) -> Robot:
    """A robot from a built-in name (:data:`BUILTIN_ROBOTS`) or a path to a ``.toml`` /
    ``.json`` robot file (see the module docstring). A built-in name wins over a file of
    the same name in the working directory.

    Raises:
        RobotFileError: a name that is neither a built-in nor a file (the message lists the
            built-ins), or anything wrong with the file.
    """
    if isinstance(spec, str) and spec in BUILTIN_ROBOTS:
        return builtin_robot(spec)
    path = Path(spec)
    where = os.fspath(spec)
    if not path.exists():
        raise RobotFileError(f"robot {where!r} is neither a built-in robot nor a file; "
                             f"allowed: {', '.join(BUILTIN_ROBOTS)}, or a path to a .toml / "
                             ".json robot file")
    return _read_file(path, where)

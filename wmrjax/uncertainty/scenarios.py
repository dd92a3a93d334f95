"""Scenarios: how a simulated run departs from the nominal model.

A :class:`Scenario` is a static description (plain Python floats, hashable, never traced)
of four independent departures from the nominal robot; :meth:`Scenario.sample` turns a
PRNG key into one :class:`Realisation` of them, and ``jax.vmap`` over keys gives an
ensemble.

Notation (used throughout this module)
--------------------------------------
State  ``x = (X, Y, θ, Ẋ, Ẏ)``: CoM position (m), heading (rad), CoM velocity (m/s), as in
``MODEL.md``. Wheels are ordered ``(right, left)``. ``n_ctrl`` is the number of control
periods of a run and ``Tc = control_period`` (s) their length; sample ``k`` covers
``t ∈ [k Tc, (k+1) Tc)``.

The plant is ``T = M(θ) q̈ + V(θ, q̇) + F(q̇) + D`` (eq. 4 of the paper, friction ``F`` on the
wheels as in ``MODEL.md``), so the exogenous torque ``D`` enters with the sign of a load:
a positive ``D_R`` *opposes* a positive actuator torque ``T_R``.

==========================  ============  =====  ===========================================
Realisation field           shape         unit   meaning
==========================  ============  =====  ===========================================
``plant``                   RobotParams   SI     true parameters of this run
``disturbance``             (n_ctrl, 2)   N m    ``D`` on (right, left), held over period k
``measurement_noise``       (n_ctrl, 5)   mixed  added to the measured ``x`` at sample k
``state_offset``            (5,)          mixed  added to the initial state ``x(0)``
==========================  ============  =====  ===========================================

The controller keeps the *nominal* parameters; only the simulated plant uses ``plant``.

The four components
-------------------
1. **Parameter uncertainty** (``param_spread``, dimensionless): each RobotParams field ``p``
   is drawn independently as ``p_true = p_nom · (1 + w_p · U(−1, 1))`` with ``0 ≤ w_p < 1``,
   so every parameter stays positive and ``a`` keeps its sign.
2. **Torque disturbance** (N m, per wheel), bounded::

       D_i(t_k) = clip(β_i + σ_i · g_i(k), −B_i, B_i),   β_i ~ U(−b_i, b_i) once per run

   where ``g_i`` is unit-variance Gaussian white noise (one sample per control period)
   passed through a 2nd-order Butterworth low-pass with −3 dB cut-off ``disturbance_cutoff``
   (Hz), discretised at ``Tc`` by the bilinear transform with pre-warping (identical to
   ``scipy.signal.butter(2, fc, fs=1/Tc)``) and run 64 samples at a time (a
   ``lax.scan`` over block-start states and two matrix products; equal to
   ``scipy.signal.lfilter`` up to rounding). The filter state
   starts from its *stationary* distribution, so ``g_i`` has unit variance at every
   sample, with no start-up transient. Its power falls as ``f⁻⁴`` above the cut-off (about
   3.5 % of the power lies above twice the cut-off). ``B_i = disturbance_bound`` or, when
   that is ``None``, ``b_i + 3 σ_i`` (which never clips the bias and clips the random part
   at three standard deviations). The two wheels are independent.
3. **Measurement noise** (``measurement_noise_std``; m, m, rad, m/s, m/s): Gaussian, white
   in time, independent between channels and runs.
4. **Initial-state offset** (``initial_offset_std``; m, m, rad, m/s, m/s): Gaussian,
   independent per channel, added to the initial state. Any (Ẋ, Ẏ) is consistent with
   the rolling constraints, because θ̇ follows from them (``MODEL.md``).

Randomness
----------
``sample`` splits its key into one subkey per component, in a fixed order (parameters,
disturbance bias, band-limited disturbance, measurement noise, initial offset); the
parameter subkey gives one U(−1, 1) number per RobotParams field (always all of them,
whatever the spreads). Draws are standardised and then scaled, so the same key gives
bit-identical realisations, and scenarios that share a component give that component
*identically* for the same key (common random numbers: the plant drawn by
``params_only`` equals the plant drawn by ``paper``). Components whose magnitudes are
all zero are exact zeros (nothing is drawn). Runs of an ensemble use different keys
(``jax.random.split``), hence independent draws. The Gaussian draws (measurement noise,
the disturbance filter's input) come from :func:`wmrjax.uncertainty._threefry.normal`: the bits of
``jax.random.normal``, from a hash XLA-CPU fuses into one loop.

``sample`` compiles once per (scenario, n_ctrl, control_period) and then runs from the
cache; inside a caller's ``jit`` / ``vmap`` it is simply traced in.

``stream`` gives the same realisation with its noise and disturbance as a
:class:`~wmrjax.uncertainty.streams.InputStream` that the loop draws a segment at a time (the noise
bit-identical, the disturbance equal to rounding): no ``(n_ctrl, ...)`` arrays at all,
which :func:`wmrjax.montecarlo.ensemble.ensemble_terms` uses with
``inputs=Streamed()`` (:mod:`wmrjax.uncertainty.inputs`); it needs Threefry keys.

dtype: everything a realisation holds has JAX's default float dtype (float32 unless
``jax_enable_x64`` is on).

Built-in scenarios
------------------
Looked up with :func:`get_scenario` / :data:`SCENARIOS`:

* ``nominal``: no departure (nominal plant; zero D, noise and offset).
* ``paper``: the paper's "modelling uncertainties and Gaussian white noises" (Figs. 10-14)
  plus its "unknown but bounded" exogenous input D. The paper gives no magnitudes; ours
  are realistic values for the 10 kg robot of ``MODEL.md``, chosen without looking at
  any controller's performance:

  ==============================  ==============  ==========================================
  quantity                        value           why
  ==============================  ==============  ==========================================
  M, Iz, a (relative)             ±20 %           a payload of up to ±2 kg moves mass, yaw
                                                  inertia and CoM (±2 cm of a) together
  Iw, c_w (relative)              ±20 %           wheel+gearbox reflected inertia and
                                                  viscous friction are rarely identified
                                                  better than that
  R (relative)                    ±2 %            tyre wear / compression under load, ±1 mm
  l (relative)                    ±1 %            tyre contact patch ~4 mm on a 0.4 m track
  D bias, per wheel               U(±0.01) N m    a ~0.25° floor slope or a rolling
                                                  resistance mismatch of ~0.004; 5-10 % of
                                                  the 0.02-0.18 N m per wheel the reference
                                                  needs (nominal model, eq. 34)
  D random part, per wheel        σ 0.01 N m,     floor irregularities, cable drag:
                                  cut-off 2 Hz    wavelengths >= 0.35 m at the top speed
                                                  0.72 m/s
  D bound                         0.04 N m        bias + 3σ; a fifth of the largest
                                                  reference torque
  noise X, Y                      σ 2 mm          a good indoor positioning system (mocap
                                                  < 1 mm, UWB/odometry fusion ~1 cm)
  noise θ                         σ 0.01 rad      gyro + magnetometer / mocap heading
                                  (0.57°)
  noise Ẋ, Ẏ                      σ 0.01 m/s      2 mm positions differentiated over a
                                                  ~0.3 s smoothing window
                                                  (√2 · 0.002 / 0.28 ≈ 0.01 m/s)
  initial offset                  0               the paper mentions no initial error
  ==============================  ==============  ==========================================

  (Real differentiated-position noise is coloured and correlated with the position
  noise; like the paper we model white, independent noise.)
* ``params_only``, ``disturbance_only``, ``noise_only``: one component of ``paper`` each
  (ablations; for the same key they reproduce that component of ``paper`` exactly).
* ``offset_only``: initial placement error only, σ = 1 cm in X and Y, 0.01 rad in θ, at
  rest (a robot put down by hand); not part of ``paper``.

Files: :func:`load_scenario`, :func:`save_scenario`; either a name or a file:
:func:`resolve_scenario`.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import numbers
import os
import sys
import types
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from wmrjax.plant.params import RobotParams
from wmrjax.pytree import pytree_dataclass
from wmrjax.uncertainty import _threefry as threefry
from wmrjax.uncertainty._filter import band_limited_noise, filter_design, filter_start
from wmrjax.uncertainty.streams import InputStream

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

__all__ = [
    "DISTURBANCE_BOUND_SIGMAS",
    "PAPER",
    "SCENARIOS",
    "STATE_CHANNELS",
    "WHEELS",
    "ParamSpread",
    "Realisation",
    "Scenario",
    "get_scenario",
    "load_scenario",
    "resolve_scenario",
    "save_scenario",
    "scenario_keys",
]

#: Order and names of the state / measurement channels (units m, m, rad, m/s, m/s).
STATE_CHANNELS: tuple[str, ...] = ("X", "Y", "theta", "Xdot", "Ydot")
#: Order of the wheels in torque-like arrays.
WHEELS: tuple[str, ...] = ("right", "left")
#: With ``disturbance_bound=None`` the bound is ``bias + DISTURBANCE_BOUND_SIGMAS · std``.
DISTURBANCE_BOUND_SIGMAS: float = 3.0

_N_STATE = len(STATE_CHANNELS)
_N_WHEEL = len(WHEELS)
# Fixed order of the per-component subkeys (changing it changes every realisation).
_COMPONENTS = ("params", "disturbance_bias", "disturbance_band", "measurement", "offset")


# --------------------------------------------------------------------------- validation
def _real(value: Any, where: str, allowed: str) -> float:
    """``value`` as a finite Python float, or ValueError naming ``where``."""
    # bool is an int subclass; ``std = true`` in a file is a mistake, not 1.0.
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValueError(
            f"{where}={value!r} has type {type(value).__name__}; expected a real number ({allowed})"
        )
    out = float(value)
    if not math.isfinite(out):
        raise ValueError(f"{where}={value!r} is not finite; allowed: {allowed}")
    return out


def _nonneg(value: Any, where: str, unit: str) -> float:
    allowed = f">= 0 {unit}".strip()
    out = _real(value, where, allowed)
    if out < 0.0:
        raise ValueError(f"{where}={value!r} is negative; allowed: {allowed}")
    return out


def _vector(
    value: Any, where: str, names: Sequence[str], units: Sequence[str], *, broadcast: bool
) -> tuple[float, ...]:
    """A tuple of ``len(names)`` non-negative floats (a scalar is broadcast if allowed)."""
    n = len(names)
    layout = ", ".join(f"{name} [{unit}]" for name, unit in zip(names, units))
    if isinstance(value, numbers.Real) and not isinstance(value, bool) and broadcast:
        value = (value,) * n
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if isinstance(value, (str, bytes)) or not isinstance(value, Sequence):
        hint = "a number or " if broadcast else ""
        raise ValueError(
            f"{where}={value!r} has type {type(value).__name__}; expected {hint}"
            f"a list of {n} non-negative numbers ({layout})"
        )
    if len(value) != n:
        raise ValueError(f"{where}={value!r} has {len(value)} values; expected {n} ({layout})")
    return tuple(
        _nonneg(v, f"{where}[{i}] ({name})", unit)
        for i, (v, name, unit) in enumerate(zip(value, names, units))
    )


def _text(value: Any, where: str) -> str:
    if not isinstance(value, str):
        raise ValueError(f"{where}={value!r} has type {type(value).__name__}; expected a string")
    return value


# ------------------------------------------------------------------------ param spread
@dataclasses.dataclass(frozen=True)
class ParamSpread:
    """Relative half-width ``w`` (dimensionless, ``0 <= w < 1``) per RobotParams field.

    The true value is ``nominal · (1 + w · U(−1, 1))``: ``w = 0.2`` means ±20 %. Field names
    are those of :class:`~wmrjax.plant.params.RobotParams`.
    """

    M: float = 0.0
    Iz: float = 0.0
    Iw: float = 0.0
    R: float = 0.0
    l: float = 0.0
    a: float = 0.0
    c_w: float = 0.0

    def __post_init__(self) -> None:
        allowed = "0 <= w < 1 (relative half-width, dimensionless; w = 0.2 means ±20 %)"
        for f in dataclasses.fields(self):
            where = f"Scenario.param_spread.{f.name}"
            value = _real(getattr(self, f.name), where, allowed)
            # w >= 1 would allow zero or sign-flipped parameters (a singular mass matrix).
            if not 0.0 <= value < 1.0:
                raise ValueError(
                    f"{where}={getattr(self, f.name)!r} is out of range; allowed: {allowed}"
                )
            object.__setattr__(self, f.name, value)

    @classmethod
    def from_mapping(cls, mapping: Mapping[str, Any]) -> ParamSpread:
        """From ``{field: w}``; missing fields are 0, unknown ones raise ValueError."""
        if not isinstance(mapping, Mapping):
            raise ValueError(
                f"Scenario.param_spread={mapping!r} has type {type(mapping).__name__}; "
                f"expected a table/dict keyed by {', '.join(cls.field_names())}"
            )
        unknown = sorted(set(mapping) - set(cls.field_names()))
        if unknown:
            raise ValueError(
                f"Scenario.param_spread: unknown key(s) {', '.join(map(repr, unknown))}; "
                f"allowed: {', '.join(cls.field_names())}"
            )
        return cls(**mapping)

    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in dataclasses.fields(cls))

    def as_dict(self) -> dict[str, float]:
        return {name: getattr(self, name) for name in self.field_names()}


# ------------------------------------------------------------------------- realisation
@pytree_dataclass
class Realisation:
    """One random draw of a scenario (a pytree; a batch has a leading run axis everywhere).

    Attributes:
        plant: true plant parameters of this run (RobotParams of 0-d arrays).
        disturbance: ``(n_ctrl, 2)`` exogenous torque ``D`` on (right, left), N m, held over
            each control period; enters as ``T = M q̈ + V + F + D`` (opposes the actuators).
        measurement_noise: ``(n_ctrl, 5)`` additive noise on the measured (X, Y, θ, Ẋ, Ẏ)
            at each control sample; m, m, rad, m/s, m/s.
        state_offset: ``(5,)`` added to the initial state (X, Y, θ, Ẋ, Ẏ).
    """

    plant: RobotParams
    disturbance: jax.Array
    measurement_noise: jax.Array
    state_offset: jax.Array

    @classmethod
    def zero(cls, nominal: RobotParams, n_ctrl: int) -> Realisation:
        """The nominal plant with no disturbance, noise or offset (what ``nominal`` samples)."""
        dtype = jnp.result_type(float)
        return cls(
            plant=_as_dtype(nominal, dtype),
            disturbance=jnp.zeros((n_ctrl, _N_WHEEL), dtype),
            measurement_noise=jnp.zeros((n_ctrl, _N_STATE), dtype),
            state_offset=jnp.zeros((_N_STATE,), dtype),
        )


def _map_params(params: RobotParams, fn: Any) -> RobotParams:
    """``params`` with every leaf replaced by ``fn(field_name, leaf)``.

    Goes through the pytree protocol (unflattening skips RobotParams' validation, so this
    works on tracers under jit / vmap and leaves any static fields alone).
    """
    path_leaves, treedef = jax.tree_util.tree_flatten_with_path(params)
    names = RobotParams.field_names()
    new = []
    for i, (path, leaf) in enumerate(path_leaves):
        key = path[0] if path else None
        name = key.name if isinstance(key, jax.tree_util.GetAttrKey) else names[i]
        new.append(fn(name, leaf))
    return jax.tree_util.tree_unflatten(treedef, new)


def _as_dtype(params: RobotParams, dtype: Any) -> RobotParams:
    return _map_params(params, lambda _name, leaf: jnp.asarray(leaf, dtype))


# ---------------------------------------------------------------------------- scenario
_WHEEL_UNITS = ("N m", "N m")
_STATE_UNITS = ("m", "m", "rad", "m/s", "m/s")


@dataclasses.dataclass(frozen=True)
class Scenario:
    """How a simulated run departs from the nominal model (static, hashable, all floats).

    Per-wheel fields are ``(right, left)`` and accept one number for both wheels;
    per-channel fields are ``(X, Y, θ, Ẋ, Ẏ)``. Lists are stored as tuples; ``param_spread``
    accepts a dict ``{field: w}``.

    Attributes:
        name: label (built-ins use their registry name; files default to the file stem).
        description: free text.
        param_spread: relative half-width ``w`` per RobotParams field (dimensionless,
            ``0 <= w < 1``); true value ``nominal · (1 + U(−w, w))``.
        disturbance_bias: half-width ``b`` (N m) of the constant bias ``U(−b, b)`` per wheel.
        disturbance_std: standard deviation ``σ`` (N m) of the band-limited random torque per
            wheel (before clipping).
        disturbance_cutoff: −3 dB cut-off (Hz, > 0) of the 2nd-order Butterworth low-pass
            that shapes the random torque; must be below the Nyquist frequency
            ``1/(2 Tc)`` of the control period used to sample (checked by ``sample``).
        disturbance_bound: ``B`` (N m, per wheel): ``|D_i| <= B_i`` always. ``None`` means
            ``b + 3 σ``.
        measurement_noise_std: std of the white Gaussian noise added to each measured
            channel (m, m, rad, m/s, m/s).
        initial_offset_std: std of the Gaussian offset added to the initial state
            (m, m, rad, m/s, m/s).

    Raises:
        ValueError: negative or non-finite magnitudes, ``w >= 1``, wrong lengths or types,
            a cut-off <= 0; the message names the field, the value and what is allowed.
    """

    name: str = "custom"
    description: str = ""
    param_spread: ParamSpread = ParamSpread()
    disturbance_bias: tuple[float, ...] = (0.0, 0.0)
    disturbance_std: tuple[float, ...] = (0.0, 0.0)
    disturbance_cutoff: float = 1.0
    disturbance_bound: tuple[float, ...] | None = None
    measurement_noise_std: tuple[float, ...] = (0.0,) * _N_STATE
    initial_offset_std: tuple[float, ...] = (0.0,) * _N_STATE

    def __post_init__(self) -> None:
        def put(field: str, value: Any) -> None:
            object.__setattr__(self, field, value)

        put("name", _text(self.name, "Scenario.name"))
        put("description", _text(self.description, "Scenario.description"))
        if not isinstance(self.param_spread, ParamSpread):
            put("param_spread", ParamSpread.from_mapping(self.param_spread))
        for field in ("disturbance_bias", "disturbance_std"):
            put(
                field,
                _vector(
                    getattr(self, field), f"Scenario.{field}", WHEELS, _WHEEL_UNITS, broadcast=True
                ),
            )
        if self.disturbance_bound is not None:
            put(
                "disturbance_bound",
                _vector(
                    self.disturbance_bound,
                    "Scenario.disturbance_bound",
                    WHEELS,
                    _WHEEL_UNITS,
                    broadcast=True,
                ),
            )
        cutoff = _real(self.disturbance_cutoff, "Scenario.disturbance_cutoff", "> 0 Hz")
        if cutoff <= 0.0:
            raise ValueError(
                f"Scenario.disturbance_cutoff={self.disturbance_cutoff!r} is out "
                "of range; allowed: > 0 Hz"
            )
        put("disturbance_cutoff", cutoff)
        for field in ("measurement_noise_std", "initial_offset_std"):
            put(
                field,
                _vector(
                    getattr(self, field),
                    f"Scenario.{field}",
                    STATE_CHANNELS,
                    _STATE_UNITS,
                    broadcast=False,
                ),
            )

    # ------------------------------------------------------------------ derived values
    @property
    def resolved_disturbance_bound(self) -> tuple[float, ...]:
        """The bound ``B`` (N m, per wheel) that ``sample`` applies: ``|D_i| <= B_i``."""
        if self.disturbance_bound is not None:
            return self.disturbance_bound
        return tuple(
            b + DISTURBANCE_BOUND_SIGMAS * s
            for b, s in zip(self.disturbance_bias, self.disturbance_std)
        )

    @property
    def is_nominal(self) -> bool:
        """True when every realisation is the nominal plant with zero D, noise and offset."""
        return (
            max(self.param_spread.as_dict().values()) == 0.0
            and max(self.disturbance_bias + self.disturbance_std) == 0.0
            and max(self.measurement_noise_std + self.initial_offset_std) == 0.0
        )

    def replace(self, **changes: Any) -> Scenario:
        """A copy with some fields changed (validated like the constructor)."""
        return dataclasses.replace(self, **changes)

    # ------------------------------------------------------------------------ sampling
    def sample(
        self, key: jax.Array, nominal: RobotParams, n_ctrl: int, control_period: float
    ) -> Realisation:
        """Draw one realisation (pure JAX; ``n_ctrl`` and ``control_period`` are static).

        Args:
            key: a PRNG key (typed or raw uint32); the same key gives the same realisation.
            nominal: the nominal parameters (the controller's model); its leaves may be
                traced, so ``nominal`` can be a jit argument.
            n_ctrl: number of control periods (Python int >= 1).
            control_period: ``Tc`` in s (Python float > 0); sets the disturbance filter.

        Returns:
            A :class:`Realisation` (see the module docstring for shapes and units).

        Raises:
            ValueError: bad ``n_ctrl`` / ``control_period``, or a disturbance cut-off at or
                above the Nyquist frequency ``1/(2 Tc)``.
        """
        n_ctrl, period = _check_horizon(n_ctrl, control_period)
        self.check_control_period(period)
        # Compiled once per (scenario, n_ctrl, period): eager calls would otherwise re-trace
        # the filter's scan every time. Inside an outer jit / vmap this simply inlines.
        return _sample_jit(self, key, nominal, n_ctrl, period)

    def check_control_period(self, period: float) -> None:
        """``ValueError`` unless the disturbance's cut-off is below the Nyquist frequency
        ``1/(2 period)`` of the control period ``period`` (s): the one place this is checked."""
        if max(self.disturbance_std) > 0.0 and self.disturbance_cutoff >= 0.5 / period:
            raise ValueError(
                f"Scenario {self.name!r}: disturbance_cutoff={self.disturbance_cutoff!r} Hz "
                f"must be below the Nyquist frequency 1/(2·control_period) = {0.5 / period:g} Hz"
            )

    def _sample(
        self, key: jax.Array, nominal: RobotParams, n_ctrl: int, period: float
    ) -> Realisation:
        dtype = jnp.result_type(float)
        keys = dict(zip(_COMPONENTS, jax.random.split(key, len(_COMPONENTS))))
        return Realisation(
            plant=self._sample_plant(keys["params"], nominal, dtype),
            disturbance=self._sample_disturbance(
                keys["disturbance_bias"], keys["disturbance_band"], n_ctrl, period, dtype
            ),
            measurement_noise=_gaussian(
                keys["measurement"], self.measurement_noise_std, (n_ctrl,), dtype
            ),
            state_offset=_gaussian(keys["offset"], self.initial_offset_std, (), dtype),
        )

    def stream(
        self, key: jax.Array, nominal: RobotParams, n_ctrl: int, control_period: float
    ) -> tuple[RobotParams, jax.Array, InputStream]:
        """The realisation of ``key`` with its noise and disturbance as an
        :class:`~wmrjax.uncertainty.streams.InputStream` (made inside the loop, a segment at
        a time) instead of arrays: ``(plant, state_offset, stream)``, the plant and offset
        bit-identical to :meth:`sample`'s.

        Raises:
            ValueError: as :meth:`sample`, and when ``key`` is not a Threefry key under
                ``jax_threefry_partitionable`` (JAX's default): the stream draws single
                elements of the arrays :meth:`sample` would draw, which only that
                generator allows (use :meth:`sample` for other keys).
        """
        n_ctrl, period = _check_horizon(n_ctrl, control_period)
        self.check_control_period(period)
        dtype = jnp.result_type(float)
        keys = dict(zip(_COMPONENTS, jax.random.split(key, len(_COMPONENTS))))
        if not (threefry.supports_elements(keys["measurement"])
                and threefry.supports_elements(keys["disturbance_band"])):
            config: Any = jax.config  # its flags are dynamic attributes
            what = (f"a {jax.random.key_impl(key)} key"
                    if jnp.issubdtype(key.dtype, jax.dtypes.prng_key)
                    else f"a raw key with jax_default_prng_impl={config.jax_default_prng_impl}")
            raise ValueError(
                f"Scenario.stream: {what} under jax_threefry_partitionable="
                f"{config.jax_threefry_partitionable} cannot be streamed; allowed: Threefry "
                "keys under jax_threefry_partitionable=True (JAX's default), the only "
                "generator whose single elements the loop can draw. For other keys draw the "
                "inputs as arrays (Scenario.sample, inputs=wmrjax.uncertainty.Drawn())")
        plant = self._sample_plant(keys["params"], nominal, dtype)
        offset = _gaussian(keys["offset"], self.initial_offset_std, (), dtype)
        bias = self._disturbance_bias(keys["disturbance_bias"], dtype)
        band = max(self.disturbance_std) > 0.0
        gain, x0 = jnp.zeros((), dtype), jnp.zeros((_N_WHEEL, 2), dtype)
        if band:  # the first two rows of the (N + 2, 2) draw, as band_limited_noise
            _, _, _, L, g = filter_design(self.disturbance_cutoff, period)
            gain = jnp.asarray(g, dtype)
            z = threefry.normal_elements(keys["disturbance_band"], jnp.uint32(0), 4, dtype)
            x0 = filter_start(z.reshape(2, _N_WHEEL), jnp.asarray(L, dtype))
        stream = InputStream(
            noise_key=keys["measurement"], band_key=keys["disturbance_band"],
            noise_std=jnp.asarray(self.measurement_noise_std, dtype), bias=bias,
            band_std=jnp.asarray(self.disturbance_std, dtype),
            bound=jnp.asarray(self.resolved_disturbance_bound, dtype),
            gain=gain, x0=x0, cutoff=float(self.disturbance_cutoff),
            period=float(period),
            noise=max(self.measurement_noise_std) > 0.0, band=band,
            clip=self._disturbed)
        return plant, offset, stream

    def sample_ensemble(
        self, key: jax.Array, nominal: RobotParams, n_ctrl: int, control_period: float, n_runs: int
    ) -> Realisation:
        """``n_runs`` realisations with a leading run axis; run ``i`` is
        ``self.sample(jax.random.split(key, n_runs)[i], nominal, n_ctrl, control_period)``."""
        n_ctrl, period = _check_horizon(n_ctrl, control_period)
        if isinstance(n_runs, bool) or not isinstance(n_runs, numbers.Integral) or n_runs < 1:
            raise ValueError(f"n_runs={n_runs!r} must be a Python int >= 1")
        self.check_control_period(period)
        return _sample_ensemble_jit(self, key, nominal, n_ctrl, period, int(n_runs))

    def _sample_plant(self, key: jax.Array, nominal: RobotParams, dtype: Any) -> RobotParams:
        names = RobotParams.field_names()
        scalar = all(jnp.ndim(leaf) == 0 for leaf in jax.tree_util.tree_leaves(nominal))
        if scalar:
            # One draw for all fields (cheaper to compile than one per field). Its size does
            # not depend on the spreads, so a field's draw does not depend on the others'
            # spreads: ablations share random numbers.
            u_all = jax.random.uniform(key, (len(names),), dtype, minval=-1.0, maxval=1.0)

        def draw(name: str, leaf: Any) -> jax.Array:
            value = jnp.asarray(leaf, dtype)
            # A RobotParams field that ParamSpread does not know (yet) stays nominal.
            w = getattr(self.param_spread, name, 0.0)
            if w == 0.0:
                return value
            if scalar:
                u = u_all[names.index(name)]
            else:  # batched nominal: an independent draw per element, keyed by field index
                u = jax.random.uniform(
                    jax.random.fold_in(key, names.index(name)),
                    value.shape,
                    dtype,
                    minval=-1.0,
                    maxval=1.0,
                )
            return value * (1.0 + w * u)

        return _map_params(nominal, draw)

    def _sample_disturbance(
        self, k_bias: jax.Array, k_band: jax.Array, n_ctrl: int, period: float, dtype: Any
    ) -> jax.Array:
        out = jnp.zeros((n_ctrl, _N_WHEEL), dtype) + self._disturbance_bias(k_bias, dtype)
        if max(self.disturbance_std) > 0.0:
            band = band_limited_noise(k_band, n_ctrl, period, self.disturbance_cutoff, dtype)
            out = out + jnp.asarray(self.disturbance_std, dtype) * band
        if not self._disturbed:
            return out
        bound = jnp.asarray(self.resolved_disturbance_bound, dtype)
        return jnp.clip(out, -bound, bound)

    def _disturbance_bias(self, key: jax.Array, dtype: Any) -> jax.Array:
        """The run's constant bias ``β`` (2,), N m: zeros (nothing drawn) without one."""
        if max(self.disturbance_bias) == 0.0:
            return jnp.zeros(_N_WHEEL, dtype)
        return jnp.asarray(self.disturbance_bias, dtype) * jax.random.uniform(
            key, (_N_WHEEL,), dtype, minval=-1.0, maxval=1.0)

    @property
    def _disturbed(self) -> bool:
        """Whether there is any disturbance (then it is clipped to its bound)."""
        return max(self.disturbance_bias + self.disturbance_std) > 0.0

    # ----------------------------------------------------------------------- (de)serial
    def to_dict(self) -> dict[str, Any]:
        """Plain dict (lists, floats, strings) with the keys :func:`load_scenario` reads.

        ``disturbance_bound`` is left out when it is ``None`` (TOML has no null).
        """
        out: dict[str, Any] = {"name": self.name, "description": self.description}
        for f in dataclasses.fields(self):
            if f.name in ("name", "description", "param_spread"):
                continue
            value = getattr(self, f.name)
            if value is None:
                continue
            out[f.name] = list(value) if isinstance(value, tuple) else value
        out["param_spread"] = self.param_spread.as_dict()  # last: a TOML table goes last
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], *, source: str | None = None) -> Scenario:
        """Build from a dict with the keys of :meth:`to_dict` (unknown keys raise).

        ``source`` (e.g. a file name) prefixes every error message.
        """
        prefix = f"{source}: " if source else ""
        if not isinstance(data, Mapping):
            raise ValueError(
                f"{prefix}expected a table/object of scenario fields, got {type(data).__name__}"
            )
        allowed = scenario_keys()
        unknown = sorted(set(data) - set(allowed))
        if unknown:
            raise ValueError(
                f"{prefix}unknown key(s) {', '.join(map(repr, unknown))}; "
                f"allowed: {', '.join(allowed)}"
            )
        try:
            return cls(**data)
        except ValueError as err:
            raise ValueError(f"{prefix}{err}") from err


@functools.partial(jax.jit, static_argnums=(0, 3, 4))
def _sample_jit(
    scenario: Scenario, key: jax.Array, nominal: RobotParams, n_ctrl: int, period: float
) -> Realisation:
    return scenario._sample(key, nominal, n_ctrl, period)


@functools.partial(jax.jit, static_argnums=(0, 3, 4, 5))
def _sample_ensemble_jit(
    scenario: Scenario,
    key: jax.Array,
    nominal: RobotParams,
    n_ctrl: int,
    period: float,
    n_runs: int,
) -> Realisation:
    keys = jax.random.split(key, n_runs)
    return jax.vmap(lambda k: scenario._sample(k, nominal, n_ctrl, period))(keys)


def scenario_keys() -> tuple[str, ...]:
    """The top-level keys a scenario file or dict may have."""
    return tuple(f.name for f in dataclasses.fields(Scenario))


def _check_horizon(n_ctrl: Any, control_period: Any) -> tuple[int, float]:
    if isinstance(n_ctrl, bool) or not isinstance(n_ctrl, numbers.Integral) or n_ctrl < 1:
        raise ValueError(f"n_ctrl={n_ctrl!r} must be a Python int >= 1 (static under jit)")
    try:
        period = float(control_period)
    except (TypeError, jax.errors.ConcretizationTypeError):
        raise ValueError(
            f"control_period={control_period!r} must be a concrete number of "
            "seconds (static under jit)"
        ) from None
    if not (math.isfinite(period) and period > 0.0):
        raise ValueError(f"control_period={control_period!r} must be finite and > 0 s")
    return int(n_ctrl), period


def _gaussian(
    key: jax.Array, std: tuple[float, ...], lead: tuple[int, ...], dtype: Any
) -> jax.Array:
    shape = (*lead, len(std))
    if max(std) == 0.0:
        return jnp.zeros(shape, dtype)
    return jnp.asarray(std, dtype) * threefry.normal(key, shape, dtype)


# ------------------------------------------------------------------------------ files
def _toml_value(value: Any) -> str:
    if isinstance(value, str):
        # A JSON string is a valid TOML basic string, except that TOML also wants DEL escaped.
        return json.dumps(value, ensure_ascii=False).replace("\x7f", "\\u007F")
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    return repr(float(value))  # repr round-trips floats exactly and is valid TOML


def _to_toml(scenario: Scenario) -> str:
    lines: list[str] = []
    tables: list[tuple[str, dict[str, Any]]] = []
    for key, value in scenario.to_dict().items():
        if isinstance(value, dict):
            tables.append((key, value))
        else:
            lines.append(f"{key} = {_toml_value(value)}")
    for key, table in tables:
        lines += ["", f"[{key}]"] + [f"{k} = {_toml_value(v)}" for k, v in table.items()]
    return "\n".join(lines) + "\n"


_SUFFIXES = (".toml", ".json")


def load_scenario(path: str | os.PathLike[str]) -> Scenario:
    """Read a scenario from a ``.toml`` or ``.json`` file (format chosen by the extension).

    Keys are the :class:`Scenario` field names; all are optional (defaults: zero, i.e. no
    departure); ``name`` defaults to the file stem. Example (TOML)::

        name = "my_lab"
        description = "payload of 0-4 kg, mocap at 100 Hz"
        disturbance_bias = [0.01, 0.01]        # N m, half-width, (right, left); or one number
        disturbance_std = 0.01                 # N m, band-limited part, before clipping
        disturbance_cutoff = 2.0               # Hz
        disturbance_bound = 0.04               # N m; omit for bias + 3 std
        measurement_noise_std = [0.002, 0.002, 0.01, 0.01, 0.01]   # m, m, rad, m/s, m/s
        initial_offset_std = [0.01, 0.01, 0.01, 0.0, 0.0]          # m, m, rad, m/s, m/s

        [param_spread]                         # relative half-widths, 0 <= w < 1
        M = 0.2
        a = 0.2

    The JSON form is the same object, ``{"name": ..., "param_spread": {"M": 0.2}, ...}``.

    Raises:
        ValueError: missing/unreadable file, unknown extension, syntax error, unknown key,
            wrong type or out-of-range value; the message names the file and the key.
    """
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix not in _SUFFIXES:
        raise ValueError(
            f"{p}: unknown scenario file extension {p.suffix!r}; allowed: {', '.join(_SUFFIXES)}"
        )
    try:
        raw = p.read_bytes()
    except OSError as err:
        raise ValueError(f"{p}: cannot read scenario file ({err.strerror or err})") from err
    try:
        if suffix == ".toml":
            data = tomllib.loads(raw.decode("utf-8"))
        else:
            data = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, ValueError) as err:  # TOMLDecodeError/JSONDecodeError too
        raise ValueError(f"{p}: not valid {suffix[1:].upper()}: {err}") from err
    if isinstance(data, dict):
        data = {"name": p.stem, **data}
    return Scenario.from_dict(data, source=str(p))


def save_scenario(scenario: Scenario, path: str | os.PathLike[str]) -> Path:
    """Write ``scenario`` as ``.toml`` or ``.json`` (by extension); ``load_scenario`` reads it
    back equal. Returns the path."""
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix == ".toml":
        text = _to_toml(scenario)
    elif suffix == ".json":
        text = json.dumps(scenario.to_dict(), indent=2, ensure_ascii=False) + "\n"
    else:
        raise ValueError(
            f"{p}: unknown scenario file extension {p.suffix!r}; allowed: {', '.join(_SUFFIXES)}"
        )
    p.write_text(text, encoding="utf-8")
    return p


# --------------------------------------------------------------------------- built-ins
_PAPER_PARAM_SPREAD = ParamSpread(M=0.2, Iz=0.2, Iw=0.2, R=0.02, l=0.01, a=0.2, c_w=0.2)
_PAPER_DISTURBANCE: dict[str, Any] = {
    "disturbance_bias": (0.01, 0.01),
    "disturbance_std": (0.01, 0.01),
    "disturbance_cutoff": 2.0,
    "disturbance_bound": (0.04, 0.04),
}
_PAPER_NOISE = (0.002, 0.002, 0.01, 0.01, 0.01)

#: The ``paper`` scenario; its magnitudes and their justification are in the module docstring.
PAPER = Scenario(
    name="paper",
    description="The paper's 'modelling uncertainties and Gaussian white noises' (Figs. "
    "10-14), with magnitudes of our choosing: ±20 % on M, Iz, Iw, a, c_w; "
    "±2 % R, ±1 % l; |D| <= 0.04 N m; noise 2 mm, 0.01 rad, 0.01 m/s.",
    param_spread=_PAPER_PARAM_SPREAD,
    measurement_noise_std=_PAPER_NOISE,
    **_PAPER_DISTURBANCE,
)

_BUILTINS = (
    Scenario(
        name="nominal", description="No departure: the nominal plant, zero D, noise and offset."
    ),
    PAPER,
    Scenario(
        name="params_only",
        description="Ablation: only the parameter spread of 'paper'.",
        param_spread=_PAPER_PARAM_SPREAD,
    ),
    Scenario(
        name="disturbance_only",
        description="Ablation: only the torque disturbance of 'paper'.",
        **_PAPER_DISTURBANCE,
    ),
    Scenario(
        name="noise_only",
        description="Ablation: only the measurement noise of 'paper'.",
        measurement_noise_std=_PAPER_NOISE,
    ),
    Scenario(
        name="offset_only",
        description="Initial placement error only: 1 cm in X and Y, 0.01 rad in θ, "
        "starting at rest (a robot put down by hand).",
        initial_offset_std=(0.01, 0.01, 0.01, 0.0, 0.0),
    ),
)

#: Read-only registry of the built-in scenarios, by name.
SCENARIOS: Mapping[str, Scenario] = types.MappingProxyType({s.name: s for s in _BUILTINS})


def get_scenario(name: str) -> Scenario:
    """The built-in scenario ``name`` (ValueError listing the known names otherwise)."""
    try:
        return SCENARIOS[name]
    except (KeyError, TypeError):
        raise ValueError(f"unknown scenario {name!r}; known: {', '.join(SCENARIOS)}") from None


def resolve_scenario(spec: str | os.PathLike[str] | Scenario) -> Scenario:
    """A :class:`Scenario` from a built-in name, a ``.toml``/``.json`` path, or a Scenario.

    A string that is a built-in name wins over a file of that name in the working directory.
    """
    if isinstance(spec, Scenario):
        return spec
    if isinstance(spec, str) and spec in SCENARIOS:
        return SCENARIOS[spec]
    if isinstance(spec, (str, os.PathLike)):
        p = Path(spec)
        if p.suffix.lower() in _SUFFIXES or p.exists():
            return load_scenario(p)
    raise ValueError(
        f"{spec!r} is neither a built-in scenario ({', '.join(SCENARIOS)}) nor a "
        f"scenario file ({' or '.join(_SUFFIXES)})"
    )

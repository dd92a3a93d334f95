"""State estimators in the loop: from a sensor :class:`~wmrjax.sensing.sensors.Reading` to
the state estimate the controller sees.

Notation (stated once; every function here follows it)
------------------------------------------------------
* State estimate ``x_hat`` (5,): ``(X, Y, theta, Xdot, Ydot)`` as the plant's state: CoM
  position (m), heading (rad, counter-clockwise, ``theta = 0`` faces +Y), CoM velocity (m/s).
  The heading estimate is continuous (it is *not* wrapped; it follows the plant's heading
  through whole turns); heading residuals are wrapped with
  :func:`~wmrjax.plant.angles.wrap_angle`.
* Samples ``k = 0, 1, ...`` at ``t_k = k tc`` (``tc`` the control period, s). ``init`` gives
  the estimate of sample 0 from the reading of sample 0; ``step`` advances from sample
  ``k - 1`` to ``k`` (``k >= 1``) and folds in the reading of sample ``k``.
* A position fix arrives every ``m = fix_period(tc)`` samples and measures the pose of
  ``d = fix_delay(tc)`` samples earlier (:class:`~wmrjax.sensing.sensors.PositionFix`).
* Wheel speeds ``(w_R, w_L)`` (rad/s) give, with the *nominal* radius ``R`` and half-track
  ``l``, the forward speed ``v = R (w_R + w_L)/2`` (m/s) and turn rate
  ``omega = R (w_R - w_L)/(2 l)`` (rad/s); a gyro gives ``omega = gyro - bias`` instead. The
  CoM velocity follows from the inverse map with the nominal ``a`` (m)::

      Xdot = -v sin(theta) - a omega cos(theta),   Ydot = v cos(theta) - a omega sin(theta)

  Estimators use the controller's ``nominal`` :class:`~wmrjax.plant.params.RobotParams`
  only, never the true plant.

The estimators
--------------
Each is a static, hashable choice object (a frozen dataclass of Python floats, bools and
tuples) with the same methods: ``check(suite)`` (``ValueError`` naming a sensor the
estimator needs and ``suite`` lacks), ``params(suite, nominal, tc, dtype)`` (its traced
tunables, consistent with the sensors by default), ``init(eparams, suite, reading0,
nominal, tc) -> (x_hat0, state)`` and ``step(eparams, suite, state, reading, nominal, tc)
-> (x_hat, state)``. ``suite`` is an ``IdealSensors()`` or a ``SensorSuite``.

* :class:`PassThrough`: no filtering. With ideal sensors ``x_hat = reading.full``, bit for
  bit. With a suite (needs encoders and a fix): the pose of the latest fix (held between
  fixes, its heading unwrapped against the previous one), the velocity from the encoder
  speeds (``omega`` from the gyro when there is one, its bias not removed).
* :class:`AlphaBeta`: an alpha-beta (g-h) tracking filter per pose channel ``X, Y, theta``
  with the rates ``(Xdot, Ydot, thetadot)``. It predicts every sample (``pose += tc rate``)
  and corrects when a fix arrives, with the fix period ``T = m tc``::

      r = z - (pose - d tc rate)            (heading: wrapped)
      pose += (alpha + beta d / m) r,       rate += (beta / T) r

  ``pose - d tc rate`` is the estimate's pose at the time the fix was taken; the gain
  ``alpha + beta d/m`` is the delayed correction carried forward over the ``d`` samples:
  for ``d < m`` the estimate at an arrival is exactly the undelayed filter's estimate at the
  fix time, predicted ``d`` samples on (the prediction is linear). With ideal sensors it
  filters ``reading.full[0:3]`` every sample (``T = tc``, ``d = 0``). Default gains:
  Kalata's steady-state Kalman gains (:func:`alpha_beta_gains`) for the tracking index
  ``lambda = sigma_a T^2 / sigma_n`` (``sigma_a`` = ``accel_std`` for X, Y,
  ``yaw_accel_std`` for theta; ``sigma_n`` the fix std, or ``ideal_std`` for ideal
  sensors): the optimal filter for a target of piecewise-constant white acceleration seen
  through white position noise.
* :class:`EKF`: an extended Kalman filter on the robot's own kinematics (needs encoders and
  a fix; a gyro is optional). State ``(X, Y, theta[, b][, s])`` with ``b`` the gyro bias
  (rad/s) when there is a gyro and ``with_bias``, and ``s`` the odometry's scale error
  (dimensionless: the forward speed is ``(1 + s) v``) when ``scale_std > 0``. Prediction
  every sample from the inputs of the sample (encoder speeds, gyro), midpoint heading over
  the period::

      theta_m = theta + omega tc/2
      X += tc (-v sin theta_m - a omega cos theta_m),  Y += tc (v cos theta_m - a omega sin theta_m)
      theta += tc omega,   b += 0,   s += 0          (v = (1 + s) R (w_R + w_L) / 2)

  Process noise: the input noise mapped through the input Jacobian ``G = df/du``,
  ``Q = G diag(s_w^2, s_w^2[, s_g^2]) G^T`` (+ ``bias_walk^2 tc`` on ``b``). Fix update
  (when ``reading.fix_new``) on ``h(x) = (X, Y, theta)`` with ``R = diag(fix_std^2)``.
  Latency ``d > 0``: the innovation is taken against the pose estimate of ``d`` samples ago
  (kept in a buffer), the gain from the *current* covariance, and the correction is applied
  to the current state (and added to the buffered poses so that a later fix sees it). This
  is the usual cheap approximation: it ignores that the odometry noise of the last ``d``
  samples is not in the fix (the update trusts the odometry increment as exact), which is
  right when ``d`` samples of odometry drift are small next to the fix noise. ``x_hat``'s
  velocity comes from the current inputs and the estimated heading (and bias). (The gyro
  reading of sample ``k`` is paired with the bias estimate of ``k - 1``; the sensors' bias
  moves by ``bias_walk sqrt(tc)`` in between, which the walk's process noise covers.)

Noise defaults (the leaves of :class:`EKFParams`; each a std, entering squared):
``wheel_speed_std = sqrt(D^2/(6 tc^2) + speed_floor^2)`` with ``D = 2 pi / counts_per_rev``
for the "difference" method (the variance of a differenced quantised angle), which treats
the speed errors as white although differenced quantisation errors telescope
(conservative for the heading drift); the "timing" method (the period's mean speed
whenever two edges fall in it) and infinite resolution get the floor alone. The floor
stands for what the quantisation model leaves out and keeps the covariance
well-conditioned. The scale state ``s`` (prior std ``scale_std``, 2 % by default: the
``paper`` scenario draws the wheel radius within +-2 %) is what a radius the model gets
wrong does to the odometry: a *bias* of the forward speed, not white noise. As white
noise it would average out between fixes, and the filter, trusting the odometry, would
let the drift build up between the rare fixes (an error of ~1 cm from 1 cm fixes at
10 Hz on the Pioneer 3-DX's ``paper`` runs); as a state the fixes estimate it.
``gyro_std = sqrt(noise_density^2/tc + rate_floor^2)``;
``fix_std = sqrt(std^2 + fix_floor^2)`` per channel; ``bias_walk``, ``bias_std`` are the
gyro's own.

The Kalman core
---------------
:func:`kf_predict` and :func:`kf_update` are generic (any state and measurement size; ``f``,
``h`` pure functions, their Jacobians by ``jax.jacfwd``): a Joseph-form covariance update,
``S`` solved (never inverted), covariances symmetrised after every step, so that they stay
symmetric and positive in float32 too. On a linear model they are the Kalman filter.

Everything is pure, jittable, vmappable, and differentiable (``jax.grad``, ``jax.jvp``)
with respect to the traced parameters and the readings; a fix's arrival only selects
(``jnp.where``) between the updated and the predicted state.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp

from wmrjax.plant.angles import wrap_angle
from wmrjax.pytree import pytree_dataclass
from wmrjax.sensing.sensors import IdealSensors, Reading, SensorSuite

__all__ = [
    "EKF",
    "ESTIMATORS",
    "AlphaBeta",
    "AlphaBetaParams",
    "AlphaBetaState",
    "EKFParams",
    "EKFState",
    "PassThrough",
    "PassThroughState",
    "alpha_beta_gains",
    "alpha_beta_variance",
    "kf_predict",
    "kf_update",
]

Array = Any
Suite = IdealSensors | SensorSuite


# ------------------------------------------------------------------------------------------
# The Kalman core
# ------------------------------------------------------------------------------------------


def _sym(P: Array) -> Array:
    return 0.5 * (P + jnp.swapaxes(P, -1, -2))


def _mm(A: Array, B: Array) -> Array:
    """``A @ B`` for small matrices as a broadcast product and a sum: under ``vmap`` a batched
    ``dot`` of 3x3 or 4x4 matrices is a slow library call on CPU, this fuses into the loop."""
    return jnp.sum(A[..., :, :, None] * B[..., None, :, :], axis=-2)


def _mv(A: Array, x: Array) -> Array:
    return jnp.sum(A * x[..., None, :], axis=-1)


_UNROLL = 4  # solve systems up to this size by an unrolled Cholesky factorisation


def _solve_spd(S: Array, B: Array) -> Array:
    """``S^-1 B`` for a symmetric positive-definite ``S`` (p, p), ``B`` (p, q).

    Up to ``p = 4`` an unrolled Cholesky factorisation and two triangular substitutions in
    elementwise arithmetic (fused, differentiable; the pivots are clamped at the smallest
    normal number so that a rounding-singular ``S`` gives large numbers, not NaNs); larger
    systems go to ``jnp.linalg.solve``.
    """
    p = S.shape[-1]
    if p > _UNROLL:
        return jnp.linalg.solve(S, B)
    tiny = jnp.finfo(S.dtype).tiny
    L: list[list[Array]] = [[None] * p for _ in range(p)]
    inv_diag: list[Array] = []
    for j in range(p):
        acc = S[..., j, j]
        for k in range(j):
            acc = acc - L[j][k] ** 2
        d = jnp.sqrt(jnp.maximum(acc, tiny))
        inv_diag.append(1.0 / d)
        L[j][j] = d
        for i in range(j + 1, p):
            acc = S[..., i, j]
            for k in range(j):
                acc = acc - L[i][k] * L[j][k]
            L[i][j] = acc * inv_diag[j]
    rows = [B[..., i, :] for i in range(p)]
    y: list[Array] = []
    for i in range(p):  # L y = B
        acc = rows[i]
        for k in range(i):
            acc = acc - L[i][k][..., None] * y[k]
        y.append(acc * inv_diag[i][..., None])
    x: list[Array] = [None] * p
    for i in reversed(range(p)):  # L^T x = y
        acc = y[i]
        for k in range(i + 1, p):
            acc = acc - L[k][i][..., None] * x[k]
        x[i] = acc * inv_diag[i][..., None]
    return jnp.stack(x, axis=-2)


def kf_predict(f: Callable[[Array, Any], Array], x: Array, P: Array, u: Any, Q: Array
               ) -> tuple[Array, Array]:
    """Kalman (EKF) prediction ``x' = f(x, u)``, ``P' = F P F^T + Q`` with ``F = df/dx`` at
    ``(x, u)`` (``jax.jacfwd``). ``x`` (n,), ``P`` and ``Q`` (n, n); ``u`` any pytree.
    ``P'`` is symmetrised."""
    F = jax.jacfwd(f, argnums=0)(x, u)
    x_new = f(x, u)
    return x_new, _sym(_mm(_mm(F, P), F.T) + Q)


def kf_update(h: Callable[[Array], Array], x: Array, P: Array, z: Array, R: Array, *,
              residual: Callable[[Array, Array], Array] | None = None
              ) -> tuple[Array, Array, Array, Array]:
    """Kalman (EKF) measurement update of ``(x, P)`` with ``z ~ h(x) + N(0, R)``.

    ``x`` (n,), ``P`` (n, n), ``z`` (p,), ``R`` (p, p); ``H = dh/dx`` at ``x`` (``jax.jacfwd``).
    ``residual(z, h(x))`` is the innovation (default ``z - h(x)``; pass one that wraps angles).
    ``S = H P H^T + R``; ``K = P H^T S^-1`` by a Cholesky solve (never an inverse; unrolled
    elementwise up to ``p = 4``, fast under ``vmap`` on CPU); the covariance in Joseph form
    ``(I - K H) P (I - K H)^T + K R K^T``, symmetrised (it stays positive semi-definite in
    rounding, unlike ``(I - K H) P``).

    Returns:
        ``(x + K nu, P', nu, S)``: the updated state and covariance, the innovation ``nu``
        (p,) and its covariance ``S`` (p, p).
    """
    H = jax.jacfwd(h)(x)
    z_hat = h(x)
    nu = z - z_hat if residual is None else residual(z, z_hat)
    PHt = _mm(P, H.T)
    S = _sym(_mm(H, PHt) + R)
    K = _solve_spd(S, PHt.T).T
    A = jnp.eye(x.shape[0], dtype=P.dtype) - _mm(K, H)
    P_new = _sym(_mm(_mm(A, P), A.T) + _mm(_mm(K, R), K.T))
    return x + _mv(K, nu), P_new, nu, S


# ------------------------------------------------------------------------------------------
# Alpha-beta closed forms
# ------------------------------------------------------------------------------------------


def alpha_beta_gains(tracking_index: Array) -> tuple[Array, Array]:
    """Kalata's steady-state gains ``(alpha, beta)`` for the tracking index
    ``lambda = sigma_a T^2 / sigma_n`` (> 0; any shape).

    ``sigma_a`` (m/s^2) is the std of a piecewise-constant white acceleration (constant over
    each period ``T``, s), ``sigma_n`` (m) that of white position noise. These are the
    steady-state Kalman gains ``K = (alpha, beta / T)`` of the constant-velocity model
    ``F = [[1, T], [0, 1]]``, ``Q = sigma_a^2 [[T^4/4, T^3/2], [T^3/2, T^2]]``,
    ``H = [1, 0]``, ``R = sigma_n^2`` (Kalata 1984; Bar-Shalom, Li & Kirubarajan sec. 6.5)::

        r = (4 + lambda - sqrt(lambda^2 + 8 lambda)) / 4,  alpha = 1 - r^2,  beta = 2 (1 - r)^2

    written without cancellation (``r = 4 / (4 + lambda + sqrt(lambda^2 + 8 lambda))``), so it
    is accurate in float32 for tiny and huge ``lambda`` alike.
    """
    lam = jnp.asarray(tracking_index)
    s = jnp.sqrt(lam * (lam + 8.0))
    den = 4.0 + lam + s
    one_minus_r = (lam + s) / den
    r = 4.0 / den
    return one_minus_r * (1.0 + r), 2.0 * one_minus_r**2


def alpha_beta_variance(alpha: Array, beta: Array) -> tuple[Array, Array, Array]:
    """Steady-state error covariance of an alpha-beta filter on a constant-velocity track
    seen through white position noise of variance ``sigma^2`` (no manoeuvre), right after an
    update, as ratios::

        var_pos / sigma^2         = (2 alpha^2 + 2 beta - 3 alpha beta) / den
        var_vel T^2 / sigma^2     = 2 beta^2 / den
        cov_pos_vel T / sigma^2   = beta (2 alpha - beta) / den,   den = alpha (4 - 2 alpha - beta)

    (the stationary solution of ``e_k = A e_{k-1} + K n_k``, ``A = (I - K H) F``; finite
    inside the stability triangle ``0 < alpha < 2``, ``0 < beta < 4 - 2 alpha``).

    Returns:
        ``(var_pos / sigma^2, var_vel T^2 / sigma^2, cov T / sigma^2)``.
    """
    alpha = jnp.asarray(alpha)
    beta = jnp.asarray(beta)
    den = alpha * (4.0 - 2.0 * alpha - beta)
    return ((2.0 * alpha**2 + 2.0 * beta - 3.0 * alpha * beta) / den, 2.0 * beta**2 / den,
            beta * (2.0 * alpha - beta) / den)


# ------------------------------------------------------------------------------------------
# Shared helpers
# ------------------------------------------------------------------------------------------


def _need(value: Array | None, what: str) -> Array:
    if value is None:
        raise ValueError(f"{what} is None; the estimator needs it (a sensor missing from the "
                         "reading?)")
    return value


def _get(reading: Reading, name: str) -> Array:
    """``reading.<name>``, which the estimator needs (``ValueError`` when it is None)."""
    return _need(getattr(reading, name), f"Reading.{name}")


def _finite_nonneg(owner: str, name: str, value: Any, unit: str, *, positive: bool) -> float:
    ok = (not isinstance(value, bool) and isinstance(value, (int, float))
          and math.isfinite(value) and (value > 0 if positive else value >= 0))
    if not ok:
        allowed = "> 0" if positive else ">= 0"
        raise ValueError(f"{owner}.{name}={value!r} is not allowed; allowed: a finite number "
                         f"{allowed} {unit}")
    return float(value)


def _suite_name(suite: Any) -> str:
    if isinstance(suite, IdealSensors):
        return "IdealSensors()"
    if isinstance(suite, SensorSuite):
        present = [n for n in ("encoders", "gyro", "fix") if getattr(suite, n) is not None]
        return f"a SensorSuite with {'+'.join(present) or 'no sensors'}"
    return repr(suite)


def _require(owner: str, suite: Any, needs: tuple[str, ...], what: dict[str, str]) -> None:
    """``ValueError`` unless ``suite`` is a SensorSuite with every sensor in ``needs``."""
    if not isinstance(suite, SensorSuite):
        raise ValueError(f"{owner} needs a SensorSuite with {' and '.join(needs)}; got "
                         f"{_suite_name(suite)}")
    missing = [n for n in needs if getattr(suite, n) is None]
    if missing:
        raise ValueError(
            f"{owner} needs {' and '.join(f'{n} ({what[n]})' for n in missing)}; the suite "
            f"has none ({_suite_name(suite)}); allowed: a SensorSuite with "
            f"{' and '.join(needs)}")


def _check_suite_type(owner: str, suite: Any) -> None:
    if not isinstance(suite, (IdealSensors, SensorSuite)):
        raise ValueError(f"{owner}: suite={suite!r} is not allowed; allowed: IdealSensors() "
                         "or a SensorSuite")


def _nominal(nominal: Any, dtype: Any) -> tuple[Array, Array, Array]:
    """Nominal ``(R, l, a)`` as arrays of ``dtype`` (so a float64 model never promotes a
    float32 loop)."""
    return (jnp.asarray(nominal.R, dtype), jnp.asarray(nominal.l, dtype),
            jnp.asarray(nominal.a, dtype))


def _com_velocity(theta: Array, v: Array, omega: Array, a: Array) -> Array:
    s, c = jnp.sin(theta), jnp.cos(theta)
    return jnp.stack([-v * s - a * omega * c, v * c - a * omega * s])


def _encoder_v_omega(wheel_speed: Array, R: Array, l: Array) -> tuple[Array, Array]:
    v = 0.5 * R * (wheel_speed[0] + wheel_speed[1])
    omega = 0.5 * R * (wheel_speed[0] - wheel_speed[1]) / l
    return v, omega


def _suite_velocity(suite: SensorSuite, reading: Reading, theta: Array, nominal: Any,
                    dtype: Any, bias: Array | None = None) -> Array:
    """CoM velocity (2,) from the encoders (and the gyro, minus ``bias``, when present)."""
    R, l, a = _nominal(nominal, dtype)
    v, omega = _encoder_v_omega(_get(reading, "wheel_speed"), R, l)
    if suite.gyro is not None:
        omega = _get(reading, "gyro") if bias is None else _get(reading, "gyro") - bias
    return _com_velocity(theta, v, omega, a)


def _pose_residual(z: Array, z_hat: Array) -> Array:
    """``z - z_hat`` for poses ``(X, Y, theta)``, the heading wrapped to (-pi, pi]."""
    r = z - z_hat
    return r.at[2].set(wrap_angle(r[2]))


def _fix_timing(suite: Suite, tc: float) -> tuple[int, int]:
    """``(m, d)``: samples per fix and fix latency in samples (ideal sensors: ``(1, 0)``)."""
    if isinstance(suite, SensorSuite):
        return int(suite.fix_period(tc)), int(suite.fix_delay(tc))
    return 1, 0


# ------------------------------------------------------------------------------------------
# PassThrough
# ------------------------------------------------------------------------------------------


@pytree_dataclass
class PassThroughState:
    """``theta``: () the last heading handed out (rad, unwrapped), for a suite's fixes."""

    theta: Array


@dataclasses.dataclass(frozen=True)
class PassThrough:
    """No filtering: what the sensors say, turned into a state (see the module docstring).

    With :class:`~wmrjax.sensing.sensors.IdealSensors` ``x_hat = reading.full`` bit for bit
    (state ``None``); with a suite (needs encoders and a fix) the held fix pose and the
    encoder (and gyro) velocity.
    """

    def check(self, suite: Suite) -> None:
        """``ValueError`` unless ``suite`` is ideal, or a suite with encoders and a fix."""
        _check_suite_type("PassThrough", suite)
        if isinstance(suite, SensorSuite):
            _require("PassThrough", suite, ("encoders", "fix"),
                     {"encoders": "the velocity", "fix": "the pose"})

    def params(self, suite: Suite, nominal: Any, tc: float, dtype: Any = None) -> None:
        """No tunables: ``None``."""
        self.check(suite)
        return None

    def init(self, eparams: Any, suite: Suite, reading0: Reading, nominal: Any, tc: float
             ) -> tuple[Array, PassThroughState | None]:
        if isinstance(suite, IdealSensors):
            return _get(reading0, "full"), None
        self.check(suite)
        fix = _get(reading0, "fix")
        x_hat = jnp.concatenate([fix, _suite_velocity(suite, reading0, fix[2], nominal,
                                                      fix.dtype)])
        return x_hat, PassThroughState(theta=fix[2])

    def step(self, eparams: Any, suite: Suite, estate: PassThroughState | None,
             reading: Reading, nominal: Any, tc: float
             ) -> tuple[Array, PassThroughState | None]:
        if isinstance(suite, IdealSensors):
            return _get(reading, "full"), estate
        assert estate is not None
        fix = _get(reading, "fix")
        theta = estate.theta + wrap_angle(fix[2] - estate.theta)
        vel = _suite_velocity(suite, reading, theta, nominal, fix.dtype)
        x_hat = jnp.concatenate([fix[0:2], theta[None], vel])
        return x_hat, PassThroughState(theta=theta)


# ------------------------------------------------------------------------------------------
# AlphaBeta
# ------------------------------------------------------------------------------------------


@pytree_dataclass
class AlphaBetaParams:
    """Gains of the three channels ``(X, Y, theta)``: ``alpha`` (3,), ``beta`` (3,)
    (dimensionless; the rate gain is ``beta / T``)."""

    alpha: Array
    beta: Array


@pytree_dataclass
class AlphaBetaState:
    """``pose`` (3,): ``(X, Y, theta)`` (m, m, rad, heading unwrapped); ``rate`` (3,):
    ``(Xdot, Ydot, thetadot)`` (m/s, m/s, rad/s)."""

    pose: Array
    rate: Array


@dataclasses.dataclass(frozen=True)
class AlphaBeta:
    """Alpha-beta (g-h) tracking filter per pose channel on the position fixes.

    Attributes:
        alpha, beta: fixed gains for all three channels (both given, inside the stability
            triangle ``0 < alpha < 2``, ``0 < beta < 4 - 2 alpha``), or both ``None``:
            Kalata's optimal gains per channel (:func:`alpha_beta_gains`).
        accel_std: m/s^2, the white-acceleration std of the X, Y channels (Kalata's gains).
        yaw_accel_std: rad/s^2, the same for the heading channel.
        ideal_std: (m, m, rad), the pose noise std assumed for ideal sensors' readings (the
            ``paper`` scenario's by default; a suite uses its fix's std).

    Raises:
        ValueError: a value out of range, or only one of ``alpha``/``beta``.
    """

    alpha: float | None = None
    beta: float | None = None
    accel_std: float = 0.5
    yaw_accel_std: float = 5.0
    ideal_std: tuple[float, float, float] = (0.002, 0.002, 0.01)

    def __post_init__(self) -> None:
        put = lambda f, v: object.__setattr__(self, f, v)  # noqa: E731
        if (self.alpha is None) != (self.beta is None):
            raise ValueError(f"AlphaBeta: alpha={self.alpha!r} and beta={self.beta!r}; allowed: "
                             "both (fixed gains) or neither (Kalata's optimal gains)")
        if self.alpha is not None:
            alpha = _finite_nonneg("AlphaBeta", "alpha", self.alpha, "", positive=True)
            if alpha >= 2.0:
                raise ValueError(f"AlphaBeta.alpha={self.alpha!r} is not allowed; allowed: "
                                 "0 < alpha < 2 (the stability triangle)")
            beta = _finite_nonneg("AlphaBeta", "beta", self.beta, "", positive=True)
            if beta >= 4.0 - 2.0 * alpha:
                raise ValueError(f"AlphaBeta.beta={self.beta!r} is not allowed with alpha="
                                 f"{alpha!r}; allowed: 0 < beta < 4 - 2 alpha = "
                                 f"{4.0 - 2.0 * alpha!r} (the stability triangle)")
            put("alpha", alpha)
            put("beta", beta)
        put("accel_std", _finite_nonneg("AlphaBeta", "accel_std", self.accel_std, "m/s^2",
                                        positive=True))
        put("yaw_accel_std", _finite_nonneg("AlphaBeta", "yaw_accel_std", self.yaw_accel_std,
                                            "rad/s^2", positive=True))
        std = self.ideal_std
        if not isinstance(std, (tuple, list)) or len(std) != 3:
            raise ValueError(f"AlphaBeta.ideal_std={std!r} is not allowed; allowed: three "
                             "finite numbers > 0 (m, m, rad)")
        put("ideal_std", tuple(_finite_nonneg("AlphaBeta", "ideal_std", s, "(m, m, rad)",
                                              positive=True) for s in std))

    def check(self, suite: Suite) -> None:
        """``ValueError`` unless ``suite`` is ideal or has a fix."""
        _check_suite_type("AlphaBeta", suite)
        if isinstance(suite, SensorSuite):
            _require("AlphaBeta", suite, ("fix",), {"fix": "the pose it filters"})

    def params(self, suite: Suite, nominal: Any, tc: float, dtype: Any = None
               ) -> AlphaBetaParams:
        """The gains per channel: the fixed ``alpha``, ``beta``, or Kalata's for the fix
        period ``T = m tc`` (ideal sensors: ``T = tc``) and the fix std."""
        self.check(suite)
        dtype = jnp.result_type(float) if dtype is None else dtype
        if self.alpha is not None and self.beta is not None:
            return AlphaBetaParams(alpha=jnp.full(3, self.alpha, dtype),
                                   beta=jnp.full(3, self.beta, dtype))
        m, _ = _fix_timing(suite, tc)
        T = m * tc
        std = (tuple(suite.fix.std) if isinstance(suite, SensorSuite) and suite.fix is not None
               else self.ideal_std)
        accel = (self.accel_std, self.accel_std, self.yaw_accel_std)
        # lambda = inf for an exact fix (std 0): the limit alpha = 1, beta = 2 (deadbeat)
        lam = [a_std * T**2 / s if s > 0 else math.inf for a_std, s in zip(accel, std)]
        finite = jnp.asarray([x if math.isfinite(x) else 1.0 for x in lam], dtype)
        alpha, beta = alpha_beta_gains(finite)  # no cancellation: float32 is fine
        exact = jnp.asarray([not math.isfinite(x) for x in lam])
        return AlphaBetaParams(alpha=jnp.where(exact, 1.0, alpha).astype(dtype),
                               beta=jnp.where(exact, 2.0, beta).astype(dtype))

    @staticmethod
    def _measured_pose(suite: Suite, reading: Reading) -> Array:
        if isinstance(suite, IdealSensors):
            return _get(reading, "full")[0:3]
        return _get(reading, "fix")

    def init(self, eparams: AlphaBetaParams, suite: Suite, reading0: Reading, nominal: Any,
             tc: float) -> tuple[Array, AlphaBetaState]:
        """The first fix's pose; rates from the reading's velocity (ideal sensors), the
        encoders (and gyro) when there are any, else 0 (at rest)."""
        self.check(suite)
        pose = self._measured_pose(suite, reading0)
        dtype = pose.dtype
        if isinstance(suite, IdealSensors):
            vel = _get(reading0, "full")[3:5]
            _, _, a = _nominal(nominal, dtype)
            omega = -(vel[0] * jnp.cos(pose[2]) + vel[1] * jnp.sin(pose[2])) / a
            rate = jnp.concatenate([vel, omega[None]])
        elif suite.encoders is not None:
            R, l, a = _nominal(nominal, dtype)
            v, omega = _encoder_v_omega(_get(reading0, "wheel_speed"), R, l)
            if suite.gyro is not None:
                omega = _get(reading0, "gyro")
            rate = jnp.concatenate([_com_velocity(pose[2], v, omega, a), omega[None]])
        else:
            rate = jnp.zeros(3, dtype)
        state = AlphaBetaState(pose=pose, rate=rate.astype(dtype))
        return jnp.concatenate([state.pose, state.rate[0:2]]), state

    def step(self, eparams: AlphaBetaParams, suite: Suite, estate: AlphaBetaState,
             reading: Reading, nominal: Any, tc: float) -> tuple[Array, AlphaBetaState]:
        m, d = _fix_timing(suite, tc)
        z = self._measured_pose(suite, reading)
        dtype = estate.pose.dtype
        alpha = jnp.asarray(eparams.alpha, dtype)
        beta = jnp.asarray(eparams.beta, dtype)
        pose = estate.pose + tc * estate.rate
        rate = estate.rate
        r = _pose_residual(z, pose - (d * tc) * rate)
        pose_c = pose + (alpha + beta * (d / m)) * r
        rate_c = rate + beta / (m * tc) * r
        if isinstance(suite, IdealSensors):
            pose, rate = pose_c, rate_c
        else:
            new = jnp.asarray(_get(reading, "fix_new"), bool)
            pose = jnp.where(new, pose_c, pose)
            rate = jnp.where(new, rate_c, rate)
        state = AlphaBetaState(pose=pose, rate=rate)
        return jnp.concatenate([pose, rate[0:2]]), state


# ------------------------------------------------------------------------------------------
# EKF
# ------------------------------------------------------------------------------------------


@pytree_dataclass
class EKFParams:
    """The EKF's noise model, as stds (each enters squared; the tunable leaves).

    Attributes:
        wheel_speed_std: () rad/s, white noise of each encoder wheel speed.
        scale_std: () dimensionless, the prior std of the odometry scale error ``s``
            (``None`` without a scale state).
        gyro_std: () rad/s per sample, white gyro noise (``None`` without a gyro).
        bias_walk: () rad/s/sqrt(s), the gyro bias random walk (``None`` without a bias state).
        bias_std: () rad/s, the std of the initial bias (``None`` without a bias state).
        fix_std: (3,) m, m, rad: the fix noise (also the initial pose std).
    """

    wheel_speed_std: Array
    scale_std: Array | None
    gyro_std: Array | None
    bias_walk: Array | None
    bias_std: Array | None
    fix_std: Array


@pytree_dataclass
class EKFState:
    """What the EKF carries (one run).

    Attributes:
        x: (n,) ``(X, Y, theta[, b])`` (m, m, rad unwrapped[, rad/s]); ``n = 3`` or 4.
        P: (n, n) its covariance.
        hist: (d, 3) the pose estimates of samples ``k-d .. k-1`` (oldest first), ``None``
            without latency.
        innovation: (3,) the latest fix's innovation (held between fixes; zeros at first).
        innovation_cov: (3, 3) its covariance ``S``.
    """

    x: Array
    P: Array
    hist: Array | None
    innovation: Array
    innovation_cov: Array


@dataclasses.dataclass(frozen=True)
class EKF:
    """Extended Kalman filter on the robot's own kinematics (see the module docstring).

    Attributes:
        with_bias: estimate the gyro bias as a fourth state (when the suite has a gyro).
        speed_floor: rad/s, added in quadrature to the encoders' quantisation std in the
            default ``wheel_speed_std`` (>= 0).
        scale_std: the prior std of the odometry scale state (>= 0; 0 leaves the state
            out; 0.02, the ``paper`` scenario's radius spread).
        rate_floor: rad/s, the same for the default ``gyro_std`` (>= 0).
        fix_floor: (m, m, rad), the same for the default ``fix_std`` (> 0: an exact fix
            would make the innovation covariance singular).

    Raises:
        ValueError: a value out of range.
    """

    with_bias: bool = True
    speed_floor: float = 0.01
    scale_std: float = 0.02
    rate_floor: float = 1e-3
    fix_floor: float = 1e-4

    def __post_init__(self) -> None:
        if not isinstance(self.with_bias, bool):
            raise ValueError(f"EKF.with_bias={self.with_bias!r} is not allowed; allowed: "
                             "true or false")
        object.__setattr__(self, "speed_floor", _finite_nonneg(
            "EKF", "speed_floor", self.speed_floor, "rad/s", positive=False))
        object.__setattr__(self, "scale_std", _finite_nonneg(
            "EKF", "scale_std", self.scale_std, "(dimensionless)", positive=False))
        object.__setattr__(self, "rate_floor", _finite_nonneg(
            "EKF", "rate_floor", self.rate_floor, "rad/s", positive=False))
        object.__setattr__(self, "fix_floor", _finite_nonneg(
            "EKF", "fix_floor", self.fix_floor, "(m, m, rad)", positive=True))

    def check(self, suite: Suite) -> None:
        """``ValueError`` unless ``suite`` is a SensorSuite with encoders and a fix."""
        _check_suite_type("EKF", suite)
        _require("EKF", suite, ("encoders", "fix"),
                 {"encoders": "the odometry prediction", "fix": "the position update"})

    def has_bias(self, suite: SensorSuite) -> bool:
        """Whether the state carries a gyro bias (a gyro and ``with_bias``)."""
        return self.with_bias and suite.gyro is not None

    def has_scale(self) -> bool:
        """Whether the state carries the odometry scale error (``scale_std > 0``)."""
        return self.scale_std > 0.0

    def _i_scale(self, suite: SensorSuite) -> int:
        return 3 + int(self.has_bias(suite))

    def n_states(self, suite: SensorSuite) -> int:
        return 3 + int(self.has_bias(suite)) + int(self.has_scale())

    def params(self, suite: Suite, nominal: Any, tc: float, dtype: Any = None) -> EKFParams:
        """Defaults consistent with the sensors (see the module docstring)."""
        self.check(suite)
        assert isinstance(suite, SensorSuite) and suite.encoders is not None
        assert suite.fix is not None
        dtype = jnp.result_type(float) if dtype is None else dtype
        n = suite.encoders.counts_per_rev
        quant_var = (0.0 if n is None or suite.encoders.speed == "timing"
                     else (2.0 * math.pi / n) ** 2 / (6.0 * tc**2))
        wheel = math.sqrt(quant_var + self.speed_floor**2)
        arr = lambda v: jnp.asarray(v, dtype)  # noqa: E731
        gyro = bias_walk = bias_std = None
        if suite.gyro is not None:
            gyro = arr(math.sqrt(suite.gyro.noise_density**2 / tc + self.rate_floor**2))
            if self.has_bias(suite):
                bias_walk = arr(suite.gyro.bias_walk)
                bias_std = arr(suite.gyro.bias_std)
        return EKFParams(wheel_speed_std=arr(wheel),
                         scale_std=arr(self.scale_std) if self.has_scale() else None,
                         gyro_std=gyro, bias_walk=bias_walk,
                         bias_std=bias_std,
                         fix_std=arr(tuple(math.sqrt(s**2 + self.fix_floor**2)
                                           for s in suite.fix.std)))

    # -- the model ------------------------------------------------------------------------

    def _inputs(self, suite: SensorSuite, reading: Reading) -> Array:
        if suite.gyro is None:
            return _get(reading, "wheel_speed")
        gyro = jnp.reshape(_get(reading, "gyro"), (1,))
        return jnp.concatenate([_get(reading, "wheel_speed"), gyro])

    def _omega(self, suite: SensorSuite, x: Array, u: Array, R: Array, l: Array) -> Array:
        if suite.gyro is None:
            return 0.5 * R * (u[0] - u[1]) / l
        return u[2] - x[3] if self.has_bias(suite) else u[2]

    def motion(self, suite: SensorSuite, nominal: Any, tc: float, dtype: Any
               ) -> Callable[[Array, Array], Array]:
        """The discrete motion model ``f(x, u)`` over one period, ``u`` the measured
        inputs ``(w_R, w_L[, gyro])`` (rad/s)."""
        R, l, a = _nominal(nominal, dtype)

        def f(x: Array, u: Array) -> Array:
            v = self._speed(suite, x, u, R)
            omega = self._omega(suite, x, u, R, l)
            th_m = x[2] + (0.5 * tc) * omega
            s, c = jnp.sin(th_m), jnp.cos(th_m)
            pose = x[0:3] + tc * jnp.stack([-v * s - a * omega * c, v * c - a * omega * s,
                                            omega])
            return jnp.concatenate([pose, x[3:]])

        return f

    def _speed(self, suite: SensorSuite, x: Array, u: Array, R: Array) -> Array:
        """The forward speed from the wheel speeds, scaled by ``1 + s`` with a scale state."""
        v = 0.5 * R * (u[0] + u[1])
        return v * (1.0 + x[self._i_scale(suite)]) if self.has_scale() else v

    def _velocity(self, suite: SensorSuite, x: Array, u: Array, nominal: Any) -> Array:
        R, l, a = _nominal(nominal, x.dtype)
        v = self._speed(suite, x, u, R)
        return _com_velocity(x[2], v, self._omega(suite, x, u, R, l), a)

    # -- the filter -----------------------------------------------------------------------

    def init(self, eparams: EKFParams, suite: Suite, reading0: Reading, nominal: Any,
             tc: float) -> tuple[Array, EKFState]:
        """The first fix's pose with the fix's covariance (bias and scale 0 with their
        prior variances ``bias_std^2``, ``scale_std^2``)."""
        self.check(suite)
        assert isinstance(suite, SensorSuite)
        _, d = _fix_timing(suite, tc)
        pose = _get(reading0, "fix")
        dtype = pose.dtype
        fix_var = jnp.asarray(eparams.fix_std, dtype) ** 2
        x, var = pose, fix_var
        extra = ([eparams.bias_std] if self.has_bias(suite) else []) + (
            [eparams.scale_std] if self.has_scale() else [])
        if extra:
            x = jnp.concatenate([pose, jnp.zeros(len(extra), dtype)])
            var = jnp.concatenate([fix_var, jnp.stack(
                [jnp.asarray(e, dtype) ** 2 for e in extra])])
        hist = jnp.broadcast_to(pose, (d, 3)) if d else None
        state = EKFState(x=x, P=jnp.diag(var), hist=hist, innovation=jnp.zeros(3, dtype),
                         innovation_cov=jnp.diag(fix_var))
        u = self._inputs(suite, reading0)
        return jnp.concatenate([x[0:3], self._velocity(suite, x, u, nominal)]), state

    def step(self, eparams: EKFParams, suite: Suite, estate: EKFState, reading: Reading,
             nominal: Any, tc: float) -> tuple[Array, EKFState]:
        """Predict over ``(t_{k-1}, t_k]`` with the inputs of sample ``k``; update with the
        fix when one arrives."""
        assert isinstance(suite, SensorSuite)
        _, d = _fix_timing(suite, tc)
        x, P = estate.x, estate.P
        dtype = x.dtype
        f = self.motion(suite, nominal, tc, dtype)
        u = self._inputs(suite, reading).astype(dtype)
        # process noise: the input noise through G = df/du (+ the bias walk)
        u_var = jnp.full(2, jnp.asarray(eparams.wheel_speed_std, dtype) ** 2)
        if suite.gyro is not None:
            u_var = jnp.concatenate([u_var, jnp.reshape(
                jnp.asarray(eparams.gyro_std, dtype) ** 2, (1,))])
        G = jax.jacfwd(f, argnums=1)(x, u)
        Q = _mm(G * u_var, G.T)
        if self.has_bias(suite):
            walk = jnp.asarray(eparams.bias_walk, dtype) ** 2 * tc
            Q = Q.at[3, 3].add(walk)
        x, P = kf_predict(f, x, P, u, Q)
        # fix update (latency: the innovation against the pose estimate of d samples ago)
        Rm = jnp.diag(jnp.asarray(eparams.fix_std, dtype) ** 2)
        past = _need(estate.hist, "EKFState.hist")[0] if d else x[0:3]
        z = _get(reading, "fix").astype(dtype) + (x[0:3] - past)
        new = jnp.asarray(_get(reading, "fix_new"), bool)

        def update(_: Any) -> tuple[Array, Array, Array, Array]:
            return kf_update(lambda s: s[0:3], x, P, z, Rm, residual=_pose_residual)

        def keep(_: Any) -> tuple[Array, Array, Array, Array]:
            return x, P, estate.innovation.astype(dtype), estate.innovation_cov.astype(dtype)

        # A branch, not a select: the fix arrives at the same samples in every run of a
        # batch (``fix_new`` depends on the sample index only, which the rollout keeps
        # unbatched), so under vmap only the samples with a fix pay for the update.
        x_next, P_next, nu, S = jax.lax.cond(new, update, keep, None)
        hist = None
        if d:
            shift = x_next[0:3] - x[0:3]
            hist = jnp.concatenate([_need(estate.hist, "EKFState.hist")[1:] + shift,
                                    x_next[None, 0:3]], axis=0)
        state = EKFState(x=x_next, P=P_next, hist=hist, innovation=nu, innovation_cov=S)
        x_hat = jnp.concatenate([x_next[0:3], self._velocity(suite, x_next, u, nominal)])
        return x_hat, state


#: The estimators by name (what a robot or scenario file names).
ESTIMATORS: dict[str, type[Any]] = {
    "passthrough": PassThrough,
    "alpha-beta": AlphaBeta,
    "ekf": EKF,
}

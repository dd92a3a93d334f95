"""Scalar and per-wheel metrics of a closed-loop run (a :class:`~wmrjax.sim.trajectory.Trajectory`).

Notation (one run; a batched run adds the same leading axes ``...`` to every leaf, and
every metric here accepts them and returns them in front of its own shape):

* ``t_k = k * Δ``, ``k = 0 .. N-1``: the control samples, s (``traj.t``, shape (N,)).
  ``Δ = t_1 - t_0`` is the control period and ``N * Δ`` the horizon ``t_final``.
* ``e_k = q_d(t_k) - q(t_k)``: position error of the CoM, m (``traj.position_error``,
  (N, 2)); ``|e_k|`` its Euclidean norm.
* ``θ_k`` the robot's heading and ``ψ_k`` a reference heading, rad; the heading error is
  ``wrap(ψ_k - θ_k)`` in (-π, π]. Two references exist (MODEL.md): ``"paper"``, the
  reference's own heading ``traj.reference.heading`` (the paper's ψ_d for its eq. 34), and
  ``"model"``, ``traj.heading_model``, the heading a robot tracking ``q_d`` exactly would
  have in this model. For the paper's path a perfect tracker settles at
  ``θ - ψ_d -> -0.07996 rad``, so the ``"paper"`` heading error never goes to zero there.
* ``T_k = (T_R, T_L)``: wheel torques applied (zero-order hold) on ``[t_k, t_{k+1})``, N m
  (``traj.torque``, (N, 2)).

Settling: ``settle_time`` (s) restricts a metric to the samples with ``t_k >= settle_time``
(up to ``Δ/100``, so round-off in the time grid neither drops nor adds the sample lying at
``settle_time``). The restriction is a 0/1 weight on every sample, never boolean indexing,
so shapes stay static and every metric works under ``jit``, ``vmap`` and ``grad``; a
traced ``settle_time`` is fine (its own gradient is zero). A window holding no sample
gives ``nan``.

Chattering (the torque's fast switching, the paper's concern with the SMC):

* ``torque_total_variation``: ``sum_k |T_{k+1} - T_k| / (N Δ)`` per wheel, N m/s, the
  total variation of the held torque signal per second of run. A sine of amplitude A and
  frequency f gives ``4 A f``; a smooth torque gives about ``|dT/dt|`` averaged.
* ``chattering_index``: the mean over the two wheels of that rate, N m/s (one number).
* ``high_frequency_power_fraction``: the share of the torque's (mean-removed, by default
  Hann-windowed) power above ``cutoff_hz``, per wheel, in [0, 1]. The default cut-off
  ``DEFAULT_CUTOFF_HZ = 5`` Hz: the paper's reference is slow (one loop in about 40 s, so
  its content and the torque needed to follow it lie well below 1 Hz), and the tracking
  loops are about 1 Hz wide (the default FL gains: natural frequency 5 rad/s = 0.8 Hz);
  chattering of a switching law sits near the sample rate (up to the Nyquist frequency,
  500 Hz at the default 1 kHz control). 5 Hz is several times the loop bandwidth and two
  decades below Nyquist, so it separates the two cleanly. The Hann window stops the
  record's non-periodic ends (the paper's reference speeds up all the time) from leaking
  power above the cut-off (a rectangular window leaks ~1/f² from a ramp).

Diverged runs: a rollout freezes the state and records zero torque from the first
divergent sample on (see :class:`~wmrjax.sim.trajectory.Trajectory`), so every metric is
finite, but it then mixes a frozen robot with a moving reference and a torque jump to 0.
Callers must look at ``traj.diverged`` (``summarise`` reports it) before trusting them.

Differentiability: the position, heading and torque metrics are differentiable in the
trajectory (the square roots are guarded, a zero error has gradient 0, not ``nan``);
maxima and absolute values have the usual sub-gradients; ``settle_time`` and the cut-off
enter only through 0/1 weights.
"""

from __future__ import annotations

from typing import Any

import jax.numpy as jnp
import numpy as np

from wmrjax.plant.angles import wrap_angle
from wmrjax.pytree import is_concrete
from wmrjax.sim.running import safe_sqrt

__all__ = [
    "DEFAULT_CUTOFF_HZ",
    "ESTIMATE_METRIC_DOCS",
    "HEADINGS",
    "METRIC_DOCS",
    "WINDOWS",
    "chattering_index",
    "estimate_errors",
    "heading_error",
    "high_frequency_power_fraction",
    "max_axis_error",
    "max_position_error",
    "peak_torque",
    "rms_axis_error",
    "rms_heading_error",
    "rms_position_error",
    "rms_torque",
    "settle_weights",
    "summarise",
    "torque_total_variation",
    "wrap_angle",
]

Array = Any

DEFAULT_CUTOFF_HZ = 5.0
"""Default cut-off of :func:`high_frequency_power_fraction`, Hz (module docstring: why)."""

HEADINGS = ("paper", "model")
"""Heading references of :func:`heading_error`: the reference's own, or the model's."""

WINDOWS = ("hann", "none")
"""Windows of :func:`high_frequency_power_fraction`: periodic Hann, or rectangular."""

METRIC_DOCS: dict[str, str] = {
    "rms_pos": "RMS of the CoM position error norm |q_d - q| over the whole run, m",
    "max_pos": "maximum of the CoM position error norm |q_d - q| over the whole run, m",
    "rms_pos_settled": "RMS of |q_d - q| over t >= settle_time, m",
    "max_pos_settled": "maximum of |q_d - q| over t >= settle_time, m",
    "rms_heading_paper": "RMS of wrap(psi_d - theta), psi_d the paper's heading, rad "
                         "(does not go to 0: a perfect tracker settles at -0.07996 rad)",
    "rms_heading_model": "RMS of wrap(theta_model - theta), theta_model the heading "
                         "consistent with the model, rad",
    "rms_torque_R": "RMS of the right wheel torque T_R, N m",
    "rms_torque_L": "RMS of the left wheel torque T_L, N m",
    "peak_torque_R": "maximum of |T_R|, N m",
    "peak_torque_L": "maximum of |T_L|, N m",
    "tv_R": "total variation of T_R per second of run, sum|T_R[k+1] - T_R[k]| / t_final, N m/s",
    "tv_L": "total variation of T_L per second of run, sum|T_L[k+1] - T_L[k]| / t_final, N m/s",
    "chattering_index": "mean of tv_R and tv_L (torque total variation rate), N m/s",
    "hf_fraction_R": "fraction of T_R's power above 5 Hz (mean removed, Hann window), 1",
    "hf_fraction_L": "fraction of T_L's power above 5 Hz (mean removed, Hann window), 1",
    "saturated": "fraction of control samples at which an actuator limit bound (0 with "
                 "ideal actuators); the torque metrics above are of the applied torque, 1",
    "diverged": "the run left the divergence bound (its other metrics are then of a frozen "
                "robot), bool",
    "diverged_at": "time of the first divergent sample, s (inf if it never diverged)",
}
"""One line per :func:`summarise` key: what it is, with units (for CLIs and reports)."""

ESTIMATE_METRIC_DOCS: dict[str, str] = {
    "rms_estimate_pos": "RMS of |q_hat - q|, the sensing chain's position estimate against "
                        "the true position, m",
    "rms_estimate_heading": "RMS of wrap(theta_hat - theta), the estimated heading against "
                            "the true one, rad",
    "rms_estimate_speed": "RMS of |qdot_hat - qdot|, the estimated CoM velocity against the "
                          "true one, m/s",
}
"""The keys :func:`summarise` adds after :data:`METRIC_DOCS` when the trajectory has a
sensing chain's estimate (:mod:`wmrjax.sensing`), with units."""


# --------------------------------------------------------------------------- helpers


def _times(traj: Any) -> Array:
    t = jnp.asarray(traj.t)
    if t.ndim < 1:
        raise ValueError(f"traj.t has shape {t.shape}; allowed: (..., N) sample times")
    return t


def _period(t: Array) -> Array:
    """Control period ``Δ = t_1 - t_0`` (s), shape (...). Needs N >= 2."""
    if t.shape[-1] < 2:
        raise ValueError(f"this metric needs at least 2 samples, got N = {t.shape[-1]}")
    return t[..., 1] - t[..., 0]


def _whole_run(settle_time: Array) -> bool:
    """True when ``settle_time`` is a concrete number <= 0: every sample is in the window
    (sample times are ``t_k = k Δ >= 0``), which the metrics then know statically."""
    if not is_concrete(settle_time):
        return False
    value = np.asarray(settle_time, dtype=float)
    return value.ndim == 0 and bool(value <= 0.0)


def settle_weights(traj: Any, settle_time: Array = 0.0) -> Array:
    """0/1 weights (..., N) of the samples with ``t_k >= settle_time`` (s, up to ``Δ/100``)."""
    t = _times(traj)
    if _whole_run(settle_time):
        # Constant ones, not a comparison per sample: XLA then drops the weights entirely.
        return jnp.ones(t.shape, t.dtype)
    tol = _period(t)[..., None] / 100.0 if t.shape[-1] >= 2 else 0.0
    return (t >= jnp.asarray(settle_time, t.dtype) - tol).astype(t.dtype)


def _wmean(x: Array, w: Array, axis: int) -> Array:
    """Weighted mean along ``axis`` (weights broadcast to ``x``); ``nan`` if no weight."""
    den = jnp.sum(w * jnp.ones_like(x), axis=axis)
    num = jnp.sum(w * x, axis=axis)
    has = den > 0
    return jnp.where(has, num / jnp.where(has, den, 1.0), jnp.nan)


def _wmax(x: Array, w: Array, axis: int) -> Array:
    """Maximum along ``axis`` over the samples of weight > 0; ``nan`` if there are none."""
    w = w * jnp.ones_like(x)
    has = jnp.any(w > 0, axis=axis)
    return jnp.where(has, jnp.max(jnp.where(w > 0, x, -jnp.inf), axis=axis), jnp.nan)


# ------------------------------------------------------------------- position error


def _channels_first(x: Array) -> Array:
    """(..., N, C) -> (..., C, N). Most metrics reduce along time with the channels in
    front: XLA-CPU vectorises a reduction over a long minor axis, not over a minor axis
    of 2 (the transpose fuses into the reduction; docs/performance.md)."""
    return jnp.swapaxes(x, -1, -2)


def _pos_error(traj: Any) -> Array:
    """``q_d - q`` (..., N, 2), m."""
    return jnp.asarray(traj.reference.q) - jnp.asarray(traj.state)[..., 0:2]


def _pos_error_sq(traj: Any) -> Array:
    """``|q_d - q|^2`` (..., N), m^2."""
    e = _channels_first(_pos_error(traj))
    return e[..., 0, :] ** 2 + e[..., 1, :] ** 2


def rms_position_error(traj: Any, settle_time: Array = 0.0) -> Array:
    """RMS of the error norm ``|q_d - q|`` over the samples ``t_k >= settle_time``, m. (...)."""
    ms = _wmean(_pos_error_sq(traj), settle_weights(traj, settle_time), axis=-1)
    return safe_sqrt(ms)


def estimate_errors(traj: Any) -> dict[str, Array]:
    """RMS errors of the sensing chain's estimate ``traj.estimate`` against the true state
    over the whole run: ``{"rms_estimate_pos" (m), "rms_estimate_heading" (rad),
    "rms_estimate_speed" (m/s)}``, each of the batch shape; ``{}`` when the trajectory has
    no estimate (ideal sensing)."""
    if traj.estimate is None:
        return {}
    d = jnp.asarray(traj.estimate) - jnp.asarray(traj.state)
    return {
        "rms_estimate_pos": safe_sqrt(jnp.mean(jnp.sum(d[..., 0:2] ** 2, -1), -1)),
        "rms_estimate_heading": safe_sqrt(jnp.mean(wrap_angle(d[..., 2]) ** 2, -1)),
        "rms_estimate_speed": safe_sqrt(jnp.mean(jnp.sum(d[..., 3:5] ** 2, -1), -1)),
    }


def max_position_error(traj: Any, settle_time: Array = 0.0) -> Array:
    """Maximum over the samples ``t_k >= settle_time`` of ``|q_d - q|``, m. Shape (...)."""
    norm = safe_sqrt(_pos_error_sq(traj))
    return _wmax(norm, settle_weights(traj, settle_time), axis=-1)


def rms_axis_error(traj: Any, settle_time: Array = 0.0) -> Array:
    """RMS per axis of ``q_d - q`` over ``t_k >= settle_time``, m. Shape (..., 2): (X, Y)."""
    e = _channels_first(_pos_error(traj))
    w = settle_weights(traj, settle_time)[..., None, :]
    return safe_sqrt(_wmean(e**2, w, axis=-1))


def max_axis_error(traj: Any, settle_time: Array = 0.0) -> Array:
    """Maximum per axis of ``|X_d - X|``, ``|Y_d - Y|`` over ``t_k >= settle_time``, m. (..., 2)."""
    e = _channels_first(_pos_error(traj))
    w = settle_weights(traj, settle_time)[..., None, :]
    return _wmax(jnp.abs(e), w, axis=-1)


# -------------------------------------------------------------------- heading error


def heading_error(traj: Any, heading: str = "paper") -> Array:
    """``wrap(ψ_k - θ_k)`` in (-π, π], rad, shape (..., N).

    Args:
        heading: ``"paper"``: ψ is the reference's own heading (``traj.reference.heading``,
            the paper's ψ_d); ``"model"``: ψ is ``traj.heading_model``, the heading
            consistent with this model (see the module docstring).
    """
    if heading == "paper":
        psi = jnp.asarray(traj.reference.heading)
    elif heading == "model":
        psi = jnp.asarray(traj.heading_model)
    else:
        raise ValueError(f"heading={heading!r} is not allowed; allowed: "
                         + ", ".join(repr(h) for h in HEADINGS))
    return wrap_angle(psi - jnp.asarray(traj.state)[..., 2])


def rms_heading_error(traj: Any, heading: str = "paper", settle_time: Array = 0.0) -> Array:
    """RMS of :func:`heading_error` over ``t_k >= settle_time``, rad. Shape (...)."""
    err = heading_error(traj, heading)
    return safe_sqrt(_wmean(err**2, settle_weights(traj, settle_time), axis=-1))


# ------------------------------------------------------------------------- torques


def _torque(traj: Any) -> Array:
    T = jnp.asarray(traj.torque)
    if T.shape[-1:] != (2,):
        raise ValueError(f"traj.torque has shape {T.shape}; allowed: (..., N, 2)")
    return T


def rms_torque(traj: Any, settle_time: Array = 0.0) -> Array:
    """RMS per wheel of ``(T_R, T_L)`` over ``t_k >= settle_time``, N m. Shape (..., 2)."""
    # Time-major on purpose (unlike the others): reduced channels-first, XLA splits this
    # sum differently in the 1-device and 4-device programs (1 ulp apart), breaking the
    # bit-identity across device counts that tests/test_sharding.py checks.
    w = settle_weights(traj, settle_time)[..., None]
    return safe_sqrt(_wmean(_torque(traj) ** 2, w, axis=-2))


def peak_torque(traj: Any, settle_time: Array = 0.0) -> Array:
    """Maximum per wheel of ``|T_R|``, ``|T_L|`` over ``t_k >= settle_time``, N m. (..., 2)."""
    w = settle_weights(traj, settle_time)[..., None, :]
    return _wmax(jnp.abs(_channels_first(_torque(traj))), w, axis=-1)


def torque_total_variation(traj: Any, settle_time: Array = 0.0) -> Array:
    """Total variation of the held torque per second, per wheel, N m/s. Shape (..., 2).

    ``sum_k |T_{k+1} - T_k| / (N Δ)``: the sum of the jumps of the zero-order-hold torque
    over the run divided by its horizon ``N Δ = t_final``. With ``settle_time``, only the
    jumps between two samples of the window count, divided by the window's length
    (``Δ`` times its number of samples). Needs N >= 2.
    """
    T = _channels_first(_torque(traj))  # (..., 2, N)
    t = _times(traj)
    dt = _period(t)
    w = settle_weights(traj, settle_time)
    pair = (w[..., 1:] * w[..., :-1])[..., None, :]
    jumps = jnp.sum(pair * jnp.abs(jnp.diff(T, axis=-1)), axis=-1)
    n_in = jnp.sum(w, axis=-1)
    duration = (n_in * dt)[..., None]
    has = duration > 0
    return jnp.where(has, jumps / jnp.where(has, duration, 1.0), jnp.nan)


def chattering_index(traj: Any, settle_time: Array = 0.0) -> Array:
    """Chattering index, N m/s, shape (...): the mean over the two wheels of
    :func:`torque_total_variation` (the total variation of the torque per second of run).

    Zero for a constant torque; a smooth controller scores about the mean ``|dT/dt|`` it
    needs to follow the reference; a torque switching between ``±A`` adds ``2 A`` per
    switch, i.e. ``2 A`` times its switching rate (switches per second).
    """
    return jnp.mean(torque_total_variation(traj, settle_time), axis=-1)


def high_frequency_power_fraction(
    traj: Any,
    cutoff_hz: Array = DEFAULT_CUTOFF_HZ,
    window: str = "hann",
    settle_time: Array = 0.0,
) -> Array:
    """Fraction of each wheel torque's power above ``cutoff_hz``, in [0, 1]. Shape (..., 2).

    Over the samples ``t_k >= settle_time``: remove each wheel's mean, multiply by the
    window (``"hann"``: periodic Hann ``sin²(π j / M)``, ``j = 0 .. M-1`` over the ``M``
    samples of the window; ``"none"``: rectangular), take ``rfft`` over all N samples (the
    samples before the window are zero) and return ``sum_{f_j > cutoff} P_j / sum_j P_j``,
    with ``P_j`` the one-sided power (``|X_j|²``, doubled except at 0 Hz and Nyquist) at
    ``f_j = j / (N Δ)`` Hz. A constant torque gives 0. A cut-off at or above the Nyquist
    frequency ``1 / (2 Δ)`` gives 0.

    Args:
        cutoff_hz: Hz, > 0 (default :data:`DEFAULT_CUTOFF_HZ`, see the module docstring).
        window: one of :data:`WINDOWS`.
    """
    if window not in WINDOWS:
        raise ValueError(f"window={window!r} is not allowed; allowed: "
                         + ", ".join(repr(w) for w in WINDOWS))
    if is_concrete(cutoff_hz):
        c = np.asarray(cutoff_hz, dtype=float)
        if not np.all(np.isfinite(c)) or np.any(c <= 0):
            raise ValueError(f"cutoff_hz={cutoff_hz!r} is not allowed; allowed: finite, > 0 Hz")
    t = _times(traj)
    n = t.shape[-1]
    dt = _period(t)
    x = _channels_first(_torque(traj))  # (..., 2, N)
    w = settle_weights(traj, settle_time)[..., None, :]  # (..., 1, N)
    mean = _wmean(x, w, axis=-1)
    x = (x - mean[..., None]) * w
    if window == "hann" and _whole_run(settle_time):
        # The window spans all N samples (j = k, M = N): a constant, not a sin per sample.
        hann = np.sin(np.pi * np.arange(n) / n) ** 2
        x = x * jnp.asarray(hann, x.dtype)
    elif window == "hann":
        m = jnp.sum(w, axis=-1, keepdims=True)
        # The window is a suffix of the record (t_k >= settle_time), so the position in it
        # is j = k - (N - M): no cumulative sum needed.
        j = jnp.arange(n, dtype=w.dtype) - (n - m)
        x = x * w * jnp.sin(jnp.pi * j / jnp.where(m > 0, m, 1.0)) ** 2
    spec = jnp.fft.rfft(x, axis=-1)
    power = jnp.real(spec) ** 2 + jnp.imag(spec) ** 2  # (..., 2, n_bins)
    n_bins = n // 2 + 1
    one_sided = np.full(n_bins, 2.0)
    one_sided[0] = 1.0
    if n % 2 == 0:
        one_sided[-1] = 1.0
    power = power * jnp.asarray(one_sided, power.dtype)
    freqs = jnp.arange(n_bins, dtype=t.dtype) / (n * dt[..., None, None])  # (..., 1, n_bins)
    above = (freqs > jnp.asarray(cutoff_hz, t.dtype)).astype(power.dtype)
    total = jnp.sum(power, axis=-1)
    high = jnp.sum(power * above, axis=-1)
    has = total > 0
    frac = jnp.where(has, high / jnp.where(has, total, 1.0), 0.0)
    # No sample in the window: nan, like the other metrics.
    return jnp.where(jnp.sum(w, axis=-1) > 0, frac, jnp.nan)


# ------------------------------------------------------------------------- summary


def summarise(traj: Any, settle_time: Array = 5.0,
              cutoff_hz: Array = DEFAULT_CUTOFF_HZ) -> dict[str, Array]:
    """All scalar metrics of a run, keyed as in :data:`METRIC_DOCS` (which gives units),
    then, with a sensing chain's estimate, :data:`ESTIMATE_METRIC_DOCS`.

    Every value has the trajectory's batch shape (0-d for one run), so ``vmap`` over
    ``summarise`` or a batched trajectory both work. ``settle_time`` (s) applies to the
    ``*_settled`` entries only; the rest cover the whole run. A ``settle_time`` at or past
    the horizon makes the settled entries ``nan``. Check ``diverged`` first (module
    docstring). ``hf_fraction_*`` use ``cutoff_hz`` (the doc strings say 5 Hz, the default).
    """
    rt, pt = rms_torque(traj), peak_torque(traj)
    tv = torque_total_variation(traj)
    hf = high_frequency_power_fraction(traj, cutoff_hz)
    return {
        "rms_pos": rms_position_error(traj),
        "max_pos": max_position_error(traj),
        "rms_pos_settled": rms_position_error(traj, settle_time),
        "max_pos_settled": max_position_error(traj, settle_time),
        "rms_heading_paper": rms_heading_error(traj, "paper"),
        "rms_heading_model": rms_heading_error(traj, "model"),
        "rms_torque_R": rt[..., 0],
        "rms_torque_L": rt[..., 1],
        "peak_torque_R": pt[..., 0],
        "peak_torque_L": pt[..., 1],
        "tv_R": tv[..., 0],
        "tv_L": tv[..., 1],
        "chattering_index": jnp.mean(tv, axis=-1),
        "hf_fraction_R": hf[..., 0],
        "hf_fraction_L": hf[..., 1],
        "saturated": traj.saturated_fraction,
        "diverged": jnp.asarray(traj.diverged),
        "diverged_at": jnp.asarray(traj.diverged_at),
        **estimate_errors(traj),
    }

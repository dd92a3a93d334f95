"""The state estimators (wmrjax.sensing.estimators) against independent references.

References: the steady-state Kalman gain of the constant-velocity model by a NumPy Riccati
iteration (Kalata's closed form), a NumPy discrete Lyapunov iteration and a Monte-Carlo
ensemble (the alpha-beta error variance), a textbook NumPy float64 Kalman filter (the
EKF core on a linear model), chi-square bounds from SciPy (NEES, innovation whiteness on a
1000-run ensemble), central finite differences (gradients through the EKF).

The readings are built here, not drawn by the sensors: a synthetic truth that follows the
EKF's own discrete model, with noise of exactly the statistics the filter assumes, so a
consistent filter must pass the statistical tests and an inconsistent one fails them.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.stats import chi2

from wmrjax.plant.params import RobotParams
from wmrjax.sensing.estimators import (
    EKF,
    ESTIMATORS,
    AlphaBeta,
    EKFParams,
    PassThrough,
    alpha_beta_gains,
    alpha_beta_variance,
    kf_predict,
    kf_update,
)
from wmrjax.sensing.sensors import Encoders, Gyro, IdealSensors, PositionFix, Reading, SensorSuite

NOMINAL = RobotParams()
R_W, L_W, A_COM = NOMINAL.R, NOMINAL.l, NOMINAL.a


def _wrap(a):
    return np.pi - np.mod(np.pi - a, 2.0 * np.pi)


def _reading(wheel=None, gyro=None, fix=None, fix_new=None, full=None) -> Reading:
    return Reading(wheel_speed=wheel, wheel_angle=None, gyro=gyro, fix=fix, fix_new=fix_new,
                   full=full)


# ------------------------------------------------------------------------------------------
# alpha-beta: Kalata's gains and the steady-state variance
# ------------------------------------------------------------------------------------------


def _cv_kalman_gain(lam: float, T: float = 0.1, sigma_n: float = 1.0) -> tuple[float, float]:
    """(alpha, beta) of the steady-state Kalman gain of the constant-velocity model with
    piecewise-constant white acceleration (NumPy Riccati iteration)."""
    sigma_a = lam * sigma_n / T**2
    F = np.array([[1.0, T], [0.0, 1.0]])
    Gam = np.array([[T**2 / 2.0], [T]])
    Q = sigma_a**2 * Gam @ Gam.T
    H = np.array([[1.0, 0.0]])
    P = np.eye(2)
    K = np.zeros((2, 1))
    for _ in range(200_000):
        Pp = F @ P @ F.T + Q
        S = H @ Pp @ H.T + sigma_n**2
        K_new = Pp @ H.T / S
        P = (np.eye(2) - K_new @ H) @ Pp
        if np.max(np.abs(K_new - K)) < 1e-15:
            K = K_new
            break
        K = K_new
    return float(K[0, 0]), float(K[1, 0] * T)


@pytest.mark.parametrize("lam", [1e-3, 0.05, 0.3, 1.0, 4.0, 30.0, 500.0])
def test_kalata_gains_are_the_steady_state_kalman_gains(lam):
    alpha, beta = alpha_beta_gains(jnp.asarray(lam, jnp.float64))
    ref = _cv_kalman_gain(lam)
    np.testing.assert_allclose([float(alpha), float(beta)], ref, rtol=1e-9)
    # and the tracking-index identity lambda^2 = beta^2 / (1 - alpha)
    np.testing.assert_allclose(float(beta) ** 2 / (1.0 - float(alpha)), lam**2, rtol=1e-9)


def test_kalata_gains_are_accurate_in_float32():
    lam = np.array([1e-7, 1e-4, 1.0, 1e4, 1e7])
    a32, b32 = alpha_beta_gains(jnp.asarray(lam, jnp.float32))
    a64, b64 = alpha_beta_gains(jnp.asarray(lam, jnp.float64))
    assert a32.dtype == jnp.float32
    np.testing.assert_allclose(np.asarray(a32), np.asarray(a64), rtol=2e-6)
    np.testing.assert_allclose(np.asarray(b32), np.asarray(b64), rtol=2e-6)


def test_alpha_beta_params_are_kalata_for_the_fix_period_and_std():
    tc = 0.01
    suite = SensorSuite(fix=PositionFix(rate=25.0, std=(0.003, 0.004, 0.02)))
    est = AlphaBeta(accel_std=0.7, yaw_accel_std=6.0)
    p = est.params(suite, NOMINAL, tc, jnp.float64)
    T = 4 * tc
    for i, (acc, std) in enumerate([(0.7, 0.003), (0.7, 0.004), (6.0, 0.02)]):
        np.testing.assert_allclose([float(p.alpha[i]), float(p.beta[i])],
                                   _cv_kalman_gain(acc * T**2 / std, T=T, sigma_n=std),
                                   rtol=1e-9)
    ideal = est.params(IdealSensors(), NOMINAL, tc, jnp.float64)  # T = tc, the ideal std
    np.testing.assert_allclose([float(ideal.alpha[2]), float(ideal.beta[2])],
                               _cv_kalman_gain(6.0 * tc**2 / 0.01, T=tc, sigma_n=0.01),
                               rtol=1e-9)
    exact = est.params(SensorSuite(fix=PositionFix(std=(0.0, 0.002, 0.01))), NOMINAL, tc)
    assert (float(exact.alpha[0]), float(exact.beta[0])) == (1.0, 2.0)  # the lambda -> inf limit


@pytest.mark.parametrize("alpha,beta", [(0.36, 0.08), (0.5, 0.2), (0.9, 0.7), (1.5, 0.3),
                                        (0.05, 0.0013)])
def test_alpha_beta_variance_is_the_stationary_covariance(alpha, beta):
    A = np.array([[1 - alpha, 1 - alpha], [-beta, 1 - beta]])  # (I - K H) F, scaled by T
    K = np.array([[alpha], [beta]])
    S = np.zeros((2, 2))
    for _ in range(200_000):
        S_new = A @ S @ A.T + K @ K.T
        if np.max(np.abs(S_new - S)) < 1e-16:
            break
        S = S_new
    got = [float(v) for v in alpha_beta_variance(alpha, beta)]
    np.testing.assert_allclose(got, [S[0, 0], S[1, 1], S[0, 1]], rtol=1e-9)


def _alpha_beta_ensemble(est, suite, tc, n_runs, n_samples, seed):
    """Run ``est`` on constant-velocity tracks (X, Y and heading) seen through the fixes'
    white noise; returns the errors (n_runs, n_samples, 6) of (pose, rates)."""
    m, d = suite.fix_period(tc), suite.fix_delay(tc)
    assert suite.fix is not None
    std = np.asarray(suite.fix.std)
    rng = np.random.default_rng(seed)
    start = rng.uniform(-1.0, 1.0, (n_runs, 3)) * [1.0, 1.0, 3.0]
    rate = np.broadcast_to([0.4, -0.3, 0.5], (n_runs, 3))
    t = np.arange(n_samples) * tc
    pose = start[:, None, :] + rate[:, None, :] * t[None, :, None]
    taken = np.maximum((np.arange(n_samples) - d) // m * m, 0)  # sample the fix was taken
    noise = rng.normal(size=(n_runs, n_samples, 3)) * std
    fresh = np.zeros(n_samples, bool)
    fresh[d::m] = True
    fresh[0] = True
    # a fix is drawn once when taken and held until the next one arrives
    fix = pose[:, taken, :] + noise[:, taken, :]
    fix[..., 2] = _wrap(fix[..., 2])
    ep = est.params(suite, NOMINAL, tc, jnp.float64)

    def run(fixes):
        _, s0 = est.init(ep, suite, _reading(fix=fixes[0], fix_new=jnp.asarray(True)),
                         NOMINAL, tc)

        def body(s, inp):
            f, new = inp
            _, s = est.step(ep, suite, s, _reading(fix=f, fix_new=new), NOMINAL, tc)
            return s, jnp.concatenate([s.pose, s.rate])

        _, out = jax.lax.scan(body, s0, (fixes[1:], jnp.asarray(fresh[1:])))
        return jnp.concatenate([jnp.concatenate([s0.pose, s0.rate])[None], out])

    est_out = np.asarray(jax.jit(jax.vmap(run))(jnp.asarray(fix)))
    err = est_out - np.concatenate([pose, np.broadcast_to(rate[:, None, :], pose.shape)], -1)
    return err, ep, m, d


@pytest.mark.parametrize("latency_samples", [0, 2])
def test_alpha_beta_steady_state_variance_monte_carlo(latency_samples):
    """Monte-Carlo error variance on a constant-velocity track at a fix arrival vs the closed
    form; with latency d the arrival estimate is the no-latency one carried d samples on,
    ``var = sigma^2 (v_pos + 2 (d/m) c + (d/m)^2 v_vel)`` (exact for this filter)."""
    tc, n_runs = 0.01, 4000
    fix = PositionFix(rate=25.0, latency=latency_samples * tc, std=(0.01, 0.02, 0.05))
    suite = SensorSuite(encoders=None, fix=fix)
    est = AlphaBeta(accel_std=20.0, yaw_accel_std=60.0)  # lambda = 3.2, 1.6, 1.9
    err, ep, m, d = _alpha_beta_ensemble(est, suite, tc, n_runs, 401, seed=1)
    k = 400 - (400 - d) % m  # a late fix arrival, long after the transient
    assert (k - d) % m == 0
    T = m * tc
    std = np.asarray(fix.std)
    lo, hi = chi2.ppf([0.0005, 0.9995], n_runs) / n_runs  # 99.9 %, zero-mean known
    for ch in range(3):
        v_pos, v_vel, cov = (float(v) for v in alpha_beta_variance(ep.alpha[ch], ep.beta[ch]))
        r = d / m
        var_pos = std[ch] ** 2 * (v_pos + 2.0 * r * cov + r**2 * v_vel)
        var_vel = std[ch] ** 2 * v_vel / T**2
        ratio_pos = np.mean(err[:, k, ch] ** 2) / var_pos
        ratio_vel = np.mean(err[:, k, 3 + ch] ** 2) / var_vel
        assert lo < ratio_pos < hi, (ch, ratio_pos, lo, hi)
        assert lo < ratio_vel < hi, (ch, ratio_vel, lo, hi)


def test_alpha_beta_latency_compensation_is_exact_on_a_noise_free_track():
    tc = 0.01
    suite = SensorSuite(encoders=None, fix=PositionFix(rate=25.0, latency=0.03,
                                                       std=(0.0, 0.0, 0.0)))
    err, *_ = _alpha_beta_ensemble(AlphaBeta(alpha=0.5, beta=0.2), suite, tc, 3, 600, seed=2)
    assert np.max(np.abs(err[:, 0, 3:])) > 0.3  # it starts at rest on a moving track
    np.testing.assert_allclose(err[:, -1, :], 0.0, atol=1e-9)  # no lag v d tc = 1.2 cm


def test_alpha_beta_with_ideal_sensors_filters_the_full_state():
    tc = 0.01
    est = AlphaBeta(alpha=0.4, beta=0.1)
    ep = est.params(IdealSensors(), NOMINAL, tc, jnp.float64)
    t = np.arange(300) * tc
    vel = np.array([0.3, -0.2])
    full = np.zeros((300, 5))
    full[:, 0:2] = vel * t[:, None]
    full[:, 2] = 0.1 + 0.2 * t
    full[:, 3:5] = 0.0  # the filter's rates come from the poses, not from here
    x, s = est.init(ep, IdealSensors(), _reading(full=jnp.asarray(full[0])), NOMINAL, tc)
    for k in range(1, 300):
        x, s = est.step(ep, IdealSensors(), s, _reading(full=jnp.asarray(full[k])), NOMINAL, tc)
    np.testing.assert_allclose(np.asarray(x[0:3]), full[-1, 0:3], atol=1e-9)
    np.testing.assert_allclose(np.asarray(x[3:5]), vel, atol=1e-9)
    np.testing.assert_allclose(float(s.rate[2]), 0.2, atol=1e-9)


# ------------------------------------------------------------------------------------------
# the Kalman core on a linear model
# ------------------------------------------------------------------------------------------


def test_kalman_core_equals_a_numpy_kalman_filter_on_a_linear_model():
    rng = np.random.default_rng(3)
    n, p, n_steps = 4, 2, 60
    F = np.eye(n) + 0.1 * rng.normal(size=(n, n))
    B = rng.normal(size=(n, 2))
    H = rng.normal(size=(p, n))
    Aq = rng.normal(size=(n, n))
    Q = 0.05 * Aq @ Aq.T + 0.01 * np.eye(n)
    Ar = rng.normal(size=(p, p))
    Rm = 0.2 * Ar @ Ar.T + 0.05 * np.eye(p)
    us = rng.normal(size=(n_steps, 2))
    zs = rng.normal(size=(n_steps, p)) * 3.0
    x0 = rng.normal(size=n)
    P0 = np.eye(n) * 2.0

    # textbook NumPy float64 Kalman filter (standard covariance form, explicit inverse)
    x, P = x0.copy(), P0.copy()
    ref = []
    for u, z in zip(us, zs):
        x = F @ x + B @ u
        P = F @ P @ F.T + Q
        S = H @ P @ H.T + Rm
        K = P @ H.T @ np.linalg.inv(S)
        nu = z - H @ x
        x = x + K @ nu
        P = (np.eye(n) - K @ H) @ P
        ref.append((x.copy(), P.copy(), nu.copy(), S.copy()))

    Fj, Bj, Hj = jnp.asarray(F), jnp.asarray(B), jnp.asarray(H)

    def body(carry, inp):
        x, P = carry
        u, z = inp
        x, P = kf_predict(lambda s, v: Fj @ s + Bj @ v, x, P, u, jnp.asarray(Q))
        x, P, nu, S = kf_update(lambda s: Hj @ s, x, P, z, jnp.asarray(Rm))
        return (x, P), (x, P, nu, S)

    _, out = jax.jit(lambda: jax.lax.scan(body, (jnp.asarray(x0), jnp.asarray(P0)),
                                          (jnp.asarray(us), jnp.asarray(zs))))()
    for i, name in enumerate(("x", "P", "innovation", "S")):
        np.testing.assert_allclose(np.asarray(out[i]), np.stack([r[i] for r in ref]),
                                   rtol=0, atol=1e-10, err_msg=name)


def _ident(s):
    return s


def test_kalman_update_with_a_wrapped_residual_and_a_large_system():
    """The heading residual is wrapped; a 6-dim measurement takes the generic solve path."""
    P = jnp.diag(jnp.array([1e-4, 1e-4, 1e-3]))
    x = jnp.array([0.0, 0.0, np.pi - 0.01])
    z = jnp.array([0.0, 0.0, -np.pi + 0.01])  # 0.02 rad ahead, across the wrap
    from wmrjax.sensing.estimators import _pose_residual
    update = jax.jit(kf_update, static_argnums=0, static_argnames="residual")
    x_new, _, nu, _ = update(_ident, x, P, z, jnp.diag(jnp.full(3, 1e-3)),
                             residual=_pose_residual)
    np.testing.assert_allclose(float(nu[2]), 0.02, atol=1e-12)
    np.testing.assert_allclose(float(x_new[2]), np.pi - 0.01 + 0.01, atol=1e-12)
    rng = np.random.default_rng(4)
    A = rng.normal(size=(6, 6))
    P6 = A @ A.T + np.eye(6)
    z6 = rng.normal(size=6)
    _, P_new, _, _ = update(_ident, jnp.zeros(6), jnp.asarray(P6), jnp.asarray(z6), jnp.eye(6))
    K = P6 @ np.linalg.inv(P6 + np.eye(6))
    np.testing.assert_allclose(np.asarray(P_new), (np.eye(6) - K) @ P6, atol=1e-12)


# ------------------------------------------------------------------------------------------
# the robot EKF: a synthetic truth with the noise the filter assumes
# ------------------------------------------------------------------------------------------

TC = 0.01
SUITE = SensorSuite(encoders=Encoders(counts_per_rev=1024),
                    gyro=Gyro(noise_density=0.005, bias_walk=0.002, bias_std=0.02),
                    fix=PositionFix(rate=20.0, std=(0.01, 0.01, 0.02)))


def _synthetic(eparams: EKFParams, suite: SensorSuite, n_runs: int, n_samples: int, seed: int,
               *, exact: bool = False, start_offset=None):
    """Truth and readings that follow the EKF's model (NumPy float64).

    Returns a dict: ``state`` (n, K, 4) true (X, Y, theta, b) (b only with a gyro),
    ``wheel`` (n, K, 2), ``gyro`` (n, K), ``fix`` (n, K, 3) held, ``new`` (K,) bool. With
    ``exact`` no noise at all (and the initial fix off by ``start_offset``).
    """
    m, d = suite.fix_period(TC), suite.fix_delay(TC)
    rng = np.random.default_rng(seed)
    s = 0.0 if exact else 1.0
    sw = s * float(eparams.wheel_speed_std)
    sg = s * float(eparams.gyro_std) if eparams.gyro_std is not None else 0.0
    walk = s * float(eparams.bias_walk) if eparams.bias_walk is not None else 0.0
    sb = s * float(eparams.bias_std) if eparams.bias_std is not None else 0.0
    sf = s * np.asarray(eparams.fix_std)
    t = np.arange(n_samples) * TC
    ph = rng.uniform(0.0, 2.0 * np.pi, (n_runs, 2))
    v = 0.4 + 0.1 * np.sin(2.0 * np.pi * 0.3 * t + ph[:, :1])
    w = 0.8 * np.sin(2.0 * np.pi * 0.15 * t + ph[:, 1:])
    wheel = np.stack([(v + L_W * w) / R_W, (v - L_W * w) / R_W], -1)
    wheel_meas = wheel + sw * rng.normal(size=wheel.shape)
    pose = np.zeros((n_runs, n_samples, 3))
    pose[:, 0] = rng.uniform(-1.0, 1.0, (n_runs, 3)) * [1.0, 1.0, np.pi]
    bias = np.zeros((n_runs, n_samples))
    b = sb * rng.normal(size=n_runs)
    bias[:, 0] = b
    gyro = np.zeros((n_runs, n_samples))
    gyro[:, 0] = w[:, 0] + b + sg * rng.normal(size=n_runs)
    for k in range(1, n_samples):
        gyro[:, k] = w[:, k] + b + sg * rng.normal(size=n_runs)  # b_{k-1} drives period k
        b = b + walk * math.sqrt(TC) * rng.normal(size=n_runs)
        bias[:, k] = b
        th_m = pose[:, k - 1, 2] + 0.5 * TC * w[:, k]
        pose[:, k, 0] = pose[:, k - 1, 0] + TC * (-v[:, k] * np.sin(th_m)
                                                  - A_COM * w[:, k] * np.cos(th_m))
        pose[:, k, 1] = pose[:, k - 1, 1] + TC * (v[:, k] * np.cos(th_m)
                                                  - A_COM * w[:, k] * np.sin(th_m))
        pose[:, k, 2] = pose[:, k - 1, 2] + TC * w[:, k]
    # fixes of the poses taken at j = 0, m, 2m, ..., arriving at j + d (held in between)
    taken = np.maximum((np.arange(n_samples) - d) // m * m, 0)
    new = np.zeros(n_samples, bool)
    new[d::m] = True
    new[0] = True
    noise = sf * rng.normal(size=(n_runs, n_samples, 3))
    fix = pose[:, taken] + noise[:, taken]
    if d:  # the initial fix (k = 0) of the start pose, and again at k = d: fresh noise
        fix[:, :d] = pose[:, :1] + noise[:, -1:]
    if start_offset is not None:
        fix[:, :max(d, 1)] += start_offset
    fix[..., 2] = _wrap(fix[..., 2])
    state = np.concatenate([pose, bias[..., None]], -1) if suite.gyro is not None else pose
    return dict(state=state, wheel=wheel_meas, gyro=gyro, fix=fix, new=new)


def _run_ekf(est: EKF, eparams, suite, data, dtype=jnp.float64):
    """vmap over runs of (init, scan of step): returns x_hat (n, K, 5), x (n, K, nx),
    P (n, K, nx, nx), innovations (n, K, 3) and S (n, K, 3, 3)."""
    has_gyro = suite.gyro is not None

    def rd(wheel, gyro, fix, new):
        return _reading(wheel=wheel, gyro=gyro if has_gyro else None, fix=fix, fix_new=new)

    def run(ep, wheel, gyro, fix):
        new = jnp.asarray(data["new"])
        xh0, s0 = est.init(ep, suite, rd(wheel[0], gyro[0], fix[0], new[0]), NOMINAL, TC)

        def body(s, inp):
            xh, s = est.step(ep, suite, s, rd(*inp), NOMINAL, TC)
            return s, (xh, s.x, s.P, s.innovation, s.innovation_cov)

        _, out = jax.lax.scan(body, s0, (wheel[1:], gyro[1:], fix[1:], new[1:]))
        first = (xh0, s0.x, s0.P, s0.innovation, s0.innovation_cov)
        return tuple(jnp.concatenate([a[None], b]) for a, b in zip(first, out))

    ep = jax.tree_util.tree_map(lambda a: jnp.asarray(a, dtype), eparams)
    args = [jnp.asarray(data[k], dtype) for k in ("wheel", "gyro", "fix")]
    return jax.jit(jax.vmap(run, in_axes=(None, 0, 0, 0)))(ep, *args)


@pytest.fixture(scope="module")
def ensemble():
    est = EKF(scale_std=0.0)  # the synthetic truth has no radius error
    ep = est.params(SUITE, NOMINAL, TC, jnp.float64)
    data = _synthetic(ep, SUITE, n_runs=1000, n_samples=400, seed=5)
    out = [np.asarray(a) for a in _run_ekf(est, ep, SUITE, data)]
    return data, out


def test_ekf_nees_is_consistent_on_a_1000_run_ensemble(ensemble):
    data, (_, x, P, _, _) = ensemble
    n_runs, _, nx = x.shape
    assert nx == 4  # (X, Y, theta, gyro bias)
    e = data["state"] - x
    e[..., 2] = _wrap(e[..., 2])
    nees = np.einsum("nki,nki->nk", e, np.linalg.solve(P, e[..., None])[..., 0])
    mean = nees.mean(axis=0)  # (K,) the ensemble-average NEES at each sample
    lo, hi = chi2.ppf([0.025, 0.975], n_runs * nx) / n_runs
    inside = (mean > lo) & (mean < hi)
    # each sample's average is inside its two-sided 95 % bounds about 95 % of the time
    assert inside.mean() > 0.85, (inside.mean(), mean.min(), mean.max())
    # the time average (less noisy than any one sample: the same bounds are conservative)
    assert lo < mean.mean() < hi, (mean.mean(), lo, hi)


def test_ekf_innovations_are_white_on_a_1000_run_ensemble(ensemble):
    data, (_, _, _, nu, S) = ensemble
    arrivals = np.flatnonzero(data["new"])[1:]  # the fixes the filter updated with (k >= 1)
    Lc = np.linalg.cholesky(S[:, arrivals])
    w = np.linalg.solve(Lc, nu[:, arrivals, :, None])[..., 0]  # whitened: N(0, I) if consistent
    n_runs, n_fix, nz = w.shape
    # lag 0: the normalised innovation squared, its two-sided 95 % chi-square bounds
    nis = np.sum(w**2) / (n_runs * n_fix)
    lo, hi = chi2.ppf([0.025, 0.975], n_runs * n_fix * nz) / (n_runs * n_fix)
    assert lo < nis < hi, (nis, lo, hi)
    # lags 1..5: normalised autocorrelation pooled over runs and fixes, ~N(0, 1/count);
    # the usual bound z / sqrt(count) with z for 95 % over the five lags together (Sidak)
    per_lag = 1.0 - 0.95 ** (1.0 / 5.0)
    z = float(np.sqrt(chi2.ppf(1.0 - per_lag, 1)))  # two-sided normal quantile, ~2.57
    for lag in range(1, 6):
        a, b = w[:, :-lag], w[:, lag:]
        rho = np.sum(a * b) / np.sqrt(np.sum(a * a) * np.sum(b * b))
        assert abs(rho) < z / np.sqrt(a.size), (lag, rho, z / np.sqrt(a.size))


def test_ekf_without_a_gyro_has_three_states_and_is_consistent():
    suite = SensorSuite(encoders=Encoders(counts_per_rev=2048),
                        fix=PositionFix(rate=10.0, std=(0.01, 0.01, 0.02)))
    est = EKF(scale_std=0.0)  # the synthetic truth has no radius error
    ep = est.params(suite, NOMINAL, TC, jnp.float64)
    assert ep.gyro_std is None and ep.bias_walk is None
    data = _synthetic(ep, suite, n_runs=400, n_samples=300, seed=6)
    _, x, P, _, _ = (np.asarray(a) for a in _run_ekf(est, ep, suite, data))
    assert x.shape[-1] == 3
    e = data["state"] - x
    nees = np.einsum("nki,nki->nk", e, np.linalg.solve(P, e[..., None])[..., 0])
    lo, hi = chi2.ppf([0.025, 0.975], 400 * 3) / 400
    assert lo < nees.mean(axis=0).mean() < hi


@pytest.mark.parametrize("latency", [0.03, 0.07])  # d = 3 < m = 5, and d = 7 > m
def test_ekf_latency_compensation_removes_the_lag(latency):
    """Noise-free odometry and fixes, a wrong start: the estimate converges to the truth. A
    filter that ignored the latency would lag by about v d tc = 1.2 to 2.8 cm."""
    suite = SensorSuite(encoders=Encoders(counts_per_rev=1024), gyro=Gyro(0.005, 0.0, 0.0),
                        fix=PositionFix(rate=20.0, latency=latency, std=(0.01, 0.01, 0.02)))
    est = EKF(scale_std=0.0)  # the synthetic truth has no radius error
    ep = est.params(suite, NOMINAL, TC, jnp.float64)
    data = _synthetic(ep, suite, n_runs=2, n_samples=2500, seed=7, exact=True,
                      start_offset=np.array([0.05, -0.03, 0.05]))
    _, x, *_ = (np.asarray(a) for a in _run_ekf(est, ep, suite, data))
    err = data["state"][..., 0:3] - x[..., 0:3]
    assert np.max(np.abs(err[:, 0])) > 0.02
    np.testing.assert_allclose(err[:, -1], 0.0, atol=1e-6)
    np.testing.assert_allclose(x[:, -1, 3], 0.0, atol=1e-6)  # no bias, none estimated


def test_ekf_velocity_is_the_inverse_map_of_the_inputs(ensemble):
    data, (x_hat, x, *_) = ensemble
    v = R_W * data["wheel"].sum(-1) / 2.0
    w = data["gyro"] - x[..., 3]
    th = x[..., 2]
    np.testing.assert_allclose(x_hat[..., 3], -v * np.sin(th) - A_COM * w * np.cos(th),
                               atol=1e-12)
    np.testing.assert_allclose(x_hat[..., 4], v * np.cos(th) - A_COM * w * np.sin(th),
                               atol=1e-12)
    np.testing.assert_array_equal(x_hat[..., 0:3], x[..., 0:3])


# ------------------------------------------------------------------------------------------
# gradients and float32
# ------------------------------------------------------------------------------------------


def _grad_problem():
    suite = SensorSuite(encoders=Encoders(counts_per_rev=1024),
                        gyro=Gyro(noise_density=0.005, bias_walk=0.002, bias_std=0.02),
                        fix=PositionFix(rate=20.0, latency=0.02, std=(0.01, 0.01, 0.02)))
    est = EKF(scale_std=0.0)  # the synthetic truth has no radius error
    ep = est.params(suite, NOMINAL, TC, jnp.float64)
    data = _synthetic(ep, suite, n_runs=1, n_samples=300, seed=9)
    truth = jnp.asarray(data["state"][0, :, 0:3])

    def loss(p):
        x_hat = _run_ekf(est, p, suite, data)[0][0]
        return jnp.sum((x_hat[:, 0:3] - truth) ** 2) + 1e-3 * jnp.sum(x_hat[:, 3:5] ** 2)

    return jax.jit(loss), ep


def test_gradients_through_the_ekf_match_central_differences():
    loss, ep = _grad_problem()
    leaves, tree = jax.tree_util.tree_flatten(ep)
    grad = jax.tree_util.tree_leaves(jax.grad(loss)(ep))
    for i, leaf in enumerate(leaves):
        flat = np.asarray(leaf, float).ravel()
        for j in range(flat.size):
            h = 1e-5 * max(abs(flat[j]), 1e-3)

            def at(delta, i=i, j=j):
                bumped = [np.asarray(a, float).copy() for a in leaves]
                bumped[i].reshape(-1)[j] += delta
                return float(loss(jax.tree_util.tree_unflatten(
                    tree, [jnp.asarray(b) for b in bumped])))

            fd = (at(h) - at(-h)) / (2.0 * h)
            got = float(np.asarray(grad[i]).ravel()[j])
            assert abs(got - fd) <= 1e-6 * abs(fd) + 1e-9, (i, j, got, fd)
    # forward mode along a random direction
    rng = np.random.default_rng(10)
    tangent = jax.tree_util.tree_unflatten(
        tree, [jnp.asarray(rng.normal(size=np.shape(a)) * np.asarray(a)) for a in leaves])
    _, jvp = jax.jvp(loss, (ep,), (tangent,))
    h = 1e-5
    plus = jax.tree_util.tree_map(lambda a, t: a + h * t, ep, tangent)
    minus = jax.tree_util.tree_map(lambda a, t: a - h * t, ep, tangent)
    fd = (float(loss(plus)) - float(loss(minus))) / (2.0 * h)
    assert abs(float(jvp) - fd) <= 1e-6 * abs(fd) + 1e-9, (float(jvp), fd)


def test_ekf_runs_in_float32():
    est = EKF(scale_std=0.0)  # the synthetic truth has no radius error
    ep = est.params(SUITE, NOMINAL, TC, jnp.float32)
    data = _synthetic(est.params(SUITE, NOMINAL, TC, jnp.float64), SUITE, n_runs=8,
                      n_samples=2000, seed=11)

    def loss(p):  # the run and a gradient through it, in one program
        out = _run_ekf(est, p, SUITE, data, jnp.float32)
        return jnp.sum(out[0][..., 0:2]), out

    g, (x_hat32, _, P32, _, _) = jax.jit(jax.grad(loss, has_aux=True))(ep)
    assert all(v.dtype == jnp.float32 and bool(jnp.all(jnp.isfinite(v)))
               for v in jax.tree_util.tree_leaves(g))
    x_hat64, _, P64, _, _ = _run_ekf(est, ep, SUITE, data, jnp.float64)
    assert x_hat32.dtype == jnp.float32 and P32.dtype == jnp.float32
    x_hat32, P32 = np.asarray(x_hat32, float), np.asarray(P32, float)
    assert np.all(np.isfinite(x_hat32)) and np.all(np.isfinite(P32))
    np.testing.assert_array_equal(P32, np.swapaxes(P32, -1, -2))  # symmetrised
    assert np.all(np.linalg.eigvalsh(P32) > 0)
    # position error ~ 1e-3 m; float32 rounding (with positions ~ 10 m) is far smaller
    np.testing.assert_allclose(x_hat32[..., 0:3], np.asarray(x_hat64[..., 0:3]), atol=2e-5)
    np.testing.assert_allclose(P32, np.asarray(P64), rtol=1e-3, atol=1e-10)


# ------------------------------------------------------------------------------------------
# PassThrough
# ------------------------------------------------------------------------------------------


def test_passthrough_with_ideal_sensors_is_the_reading_bit_for_bit():
    rng = np.random.default_rng(12)
    full = jnp.asarray(rng.normal(size=(100, 5)))
    est = PassThrough()
    assert est.params(IdealSensors(), NOMINAL, TC, jnp.float64) is None  # type: ignore[func-returns-value]
    x0, s0 = est.init(None, IdealSensors(), _reading(full=full[0]), NOMINAL, TC)
    np.testing.assert_array_equal(np.asarray(x0), np.asarray(full[0]))

    def body(s, f):
        return est.step(None, IdealSensors(), s, _reading(full=f), NOMINAL, TC)[::-1]

    _, out = jax.jit(lambda: jax.lax.scan(body, s0, full[1:]))()
    np.testing.assert_array_equal(np.asarray(out), np.asarray(full[1:]))
    assert np.asarray(out).dtype == np.float64


def test_passthrough_with_a_suite_is_the_fix_and_the_encoder_velocity():
    est = PassThrough()
    suite = SensorSuite(encoders=Encoders(), fix=PositionFix())
    wheel = jnp.array([8.0, 6.0])
    v, w = R_W * 7.0, R_W * 2.0 / (2.0 * L_W)
    fix0 = jnp.array([0.1, 0.2, np.pi - 0.01])
    x0, s = est.init(None, suite, _reading(wheel=wheel, fix=fix0, fix_new=True), NOMINAL, TC)
    th = np.pi - 0.01
    np.testing.assert_allclose(np.asarray(x0), [0.1, 0.2, th, -v * np.sin(th) - A_COM * w *
                                                np.cos(th), v * np.cos(th) - A_COM * w *
                                                np.sin(th)], atol=1e-14)
    fix1 = jnp.array([0.1, 0.2, -np.pi + 0.01])  # the fix wraps; the estimate does not
    x1, _ = est.step(None, suite, s, _reading(wheel=wheel, fix=fix1, fix_new=True), NOMINAL, TC)
    np.testing.assert_allclose(float(x1[2]), np.pi + 0.01, atol=1e-12)
    gyro_suite = SensorSuite(encoders=Encoders(), gyro=Gyro(), fix=PositionFix())
    x2, _ = est.init(None, gyro_suite, _reading(wheel=wheel, gyro=jnp.asarray(0.0),
                                                fix=fix0, fix_new=True), NOMINAL, TC)
    np.testing.assert_allclose(np.asarray(x2[3:5]), [-v * np.sin(th), v * np.cos(th)],
                               atol=1e-14)  # omega from the gyro


# ------------------------------------------------------------------------------------------
# validation
# ------------------------------------------------------------------------------------------


def test_estimators_name_the_sensor_they_miss():
    with pytest.raises(ValueError, match=r"EKF needs encoders \(the odometry"):
        EKF().check(SensorSuite(encoders=None))
    with pytest.raises(ValueError, match=r"EKF needs fix \(the position update\)"):
        EKF().check(SensorSuite(fix=None))
    with pytest.raises(ValueError, match=r"EKF needs encoders .* and fix"):
        EKF().check(SensorSuite(encoders=None, gyro=Gyro(), fix=None))
    with pytest.raises(ValueError, match=r"EKF needs a SensorSuite.*got IdealSensors"):
        EKF().params(IdealSensors(), NOMINAL, TC)
    with pytest.raises(ValueError, match="PassThrough needs encoders"):
        PassThrough().check(SensorSuite(encoders=None))
    with pytest.raises(ValueError, match="AlphaBeta needs fix"):
        AlphaBeta().check(SensorSuite(fix=None))
    with pytest.raises(ValueError, match=r"suite=.*not allowed"):
        AlphaBeta().check("ideal")  # type: ignore[arg-type]
    PassThrough().check(IdealSensors())
    AlphaBeta().check(IdealSensors())
    AlphaBeta().check(SensorSuite(encoders=None))
    EKF().check(SensorSuite())


def test_estimator_options_are_validated():
    with pytest.raises(ValueError, match=r"alpha=0.5 and beta=None.*both"):
        AlphaBeta(alpha=0.5)
    with pytest.raises(ValueError, match=r"AlphaBeta.alpha=2.5.*0 < alpha < 2"):
        AlphaBeta(alpha=2.5, beta=0.1)
    with pytest.raises(ValueError, match=r"AlphaBeta.beta=1.5.*0 < beta < 4 - 2 alpha"):
        AlphaBeta(alpha=1.5, beta=1.5)
    with pytest.raises(ValueError, match=r"AlphaBeta.accel_std=0.*> 0 m/s\^2"):
        AlphaBeta(accel_std=0.0)
    with pytest.raises(ValueError, match=r"AlphaBeta.ideal_std"):
        AlphaBeta(ideal_std=(0.1, 0.1))  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"EKF.speed_floor=-1.*>= 0 rad/s"):
        EKF(speed_floor=-1.0)
    with pytest.raises(ValueError, match=r"EKF.fix_floor=0.*> 0"):
        EKF(fix_floor=0.0)
    with pytest.raises(ValueError, match=r"EKF.with_bias=1"):
        EKF(with_bias=1)  # type: ignore[arg-type]
    assert set(ESTIMATORS) == {"passthrough", "alpha-beta", "ekf"}
    assert hash(AlphaBeta(alpha=0.5, beta=0.2)) == hash(AlphaBeta(alpha=0.5, beta=0.2))
    assert AlphaBeta(ideal_std=[0.1, 0.1, 0.1]).ideal_std == (0.1, 0.1, 0.1)  # type: ignore
    assert EKF(speed_floor=0) == EKF(speed_floor=0.0)


def test_the_scale_state_learns_a_wrong_wheel_radius():
    """Odometry from a model whose wheel radius is off by a few per cent (each run its own
    error, as the ``paper`` scenario draws it): the scale state converges to the error
    within its reported uncertainty, and the pose estimate beats the filter without it."""
    n_runs, n_samples = 200, 600
    bare = EKF(scale_std=0.0)
    ep0 = bare.params(SUITE, NOMINAL, TC, jnp.float64)
    data = _synthetic(ep0, SUITE, n_runs=n_runs, n_samples=n_samples, seed=9)
    s_true = np.random.default_rng(3).uniform(-0.03, 0.03, n_runs)
    # the true forward speed is (1 + s) times what the nominal radius makes of the wheels
    data = {**data, "wheel": data["wheel"] / (1.0 + s_true[:, None, None])}
    scaled = EKF(scale_std=0.03)
    ep = scaled.params(SUITE, NOMINAL, TC, jnp.float64)
    assert scaled.n_states(SUITE) == 5
    _, x, P, _, _ = (np.asarray(a) for a in _run_ekf(scaled, ep, SUITE, data))
    _, x0, _, _, _ = (np.asarray(a) for a in _run_ekf(bare, ep0, SUITE, data))
    z = (x[:, -1, 4] - s_true) / np.sqrt(P[:, -1, 4, 4])
    assert np.mean(np.abs(z) < 3.0) > 0.95  # within its own uncertainty
    assert np.sqrt(np.mean(P[:, -1, 4, 4])) < 0.01  # and it learned (prior 0.03)

    def pos_rms(xx):
        return np.sqrt(np.mean(np.sum((xx[:, 100:, 0:2] - data["state"][:, 100:, 0:2]) ** 2, -1)))

    assert pos_rms(x) < 0.9 * pos_rms(x0)

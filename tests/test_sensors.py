"""Sensor models (wmrjax.sensing.sensors): encoders, gyro, position fix.

References: NumPy float64 re-derivations (trapezoid wheel angles, floor quantisation, the 1/T
method from interpolated edge times, the fix schedule and delay), closed forms (the
differencing error bound and its triangular std D/(sqrt 6 tc), the bias variance
b_0^2 + k tc q^2), the true wheel rates bit for bit without quantisation, and central finite
differences.
"""

from __future__ import annotations

import math
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from wmrjax.plant.dynamics import heading_rate, wheel_rates
from wmrjax.plant.params import RobotParams
from wmrjax.sensing.sensors import (
    SPEED_METHODS,
    Encoders,
    Gyro,
    IdealSensors,
    PositionFix,
    Reading,
    SensorParams,
    SensorSuite,
    init_sensors,
    n_init_normals,
    n_normals,
    quantise,
    read_sensors,
    true_wheel_angle,
)

PLANT = RobotParams()
TC = 1e-3


# ------------------------------------------------------------------------------- helpers
def states_from_rates(rates, theta, plant=PLANT):
    """NumPy: states (K, 5) whose true wheel rates are ``rates`` (K, 2) at headings ``theta``."""
    R, l, a = float(plant.R), float(plant.l), float(plant.a)
    v = R * (rates[:, 0] + rates[:, 1]) / 2.0
    w = R * (rates[:, 0] - rates[:, 1]) / (2.0 * l)
    s, c = np.sin(theta), np.cos(theta)
    X = np.cumsum(v) * 1e-3
    Y = np.cos(np.arange(len(v)) * 0.01)
    return np.stack([X, Y, theta, -v * s - a * w * c, v * c - a * w * s], axis=1)


def np_angles(rates, tc=TC):
    """NumPy float64: trapezoid wheel angles, phi_0 = 0."""
    inc = 0.5 * tc * (rates[1:] + rates[:-1])
    return np.concatenate([np.zeros((1, 2)), np.cumsum(inc, axis=0)])


@partial(jax.jit, static_argnames=("suite", "tc"))
def drive(suite, sparams, xs, plant, z0, zs, tc=TC):
    """init_sensors at xs[0], then read_sensors over xs[1:]; also the true rates (same program)."""
    st0, r0 = init_sensors(suite, sparams, xs[0], plant, tc, z0)

    def body(st, inp):
        k, x, z = inp
        reading, st = read_sensors(suite, sparams, st, x, plant, k, z, tc)
        extra = {"rate": wheel_rates(plant, x[2], x[3:5]),
                 "thetadot": heading_rate(plant, x[2], x[3:5]),
                 "bias": st.bias, "phi": (true_wheel_angle(suite, st)
                                          if suite.encoders is not None else None)}
        return st, (reading, extra)

    ks = jnp.arange(1, xs.shape[0], dtype=jnp.int32)
    _, (readings, extra) = jax.lax.scan(body, st0, (ks, xs[1:], zs))
    return st0, r0, readings, extra


def run(suite, xs, *, key=0, sparams=None, plant=PLANT, tc=TC):
    xs = jnp.asarray(xs)
    sp = suite.params(xs.dtype) if sparams is None else sparams
    k0, k1 = jax.random.split(jax.random.PRNGKey(key))
    z0 = jax.random.normal(k0, (n_init_normals(suite),), xs.dtype)
    zs = jax.random.normal(k1, (xs.shape[0] - 1, n_normals(suite)), xs.dtype)
    return drive(suite, sp, xs, plant, z0, zs, tc=tc), (z0, zs)


def timing_reference(phi, step, tc=TC):
    """NumPy 1/T method from the edge times of the piecewise-linear phi (one wheel, phi_0 = 0,
    at rest before t = 0): returns the estimate at every sample."""
    out = np.zeros(len(phi))
    edges: list[tuple[float, int]] = []  # (time, direction)
    held = 0.0
    for k in range(1, len(phi)):
        p0, p1 = phi[k - 1], phi[k]
        c0, c1 = math.floor(p0 / step), math.floor(p1 / step)
        new = []
        if c1 > c0:
            new = [((k - 1 + (n * step - p0) / (p1 - p0)) * tc, +1) for n in range(c0 + 1, c1 + 1)]
        elif c1 < c0:
            new = [((k - 1 + (n * step - p0) / (p1 - p0)) * tc, -1) for n in range(c0, c1, -1)]
        edges += new
        if new:
            if len(edges) >= 2 and edges[-2][1] == edges[-1][1]:
                held = edges[-1][1] * step / (edges[-1][0] - edges[-2][0])
            else:
                held = 0.0
            out[k] = held
        else:
            since = k * tc - edges[-1][0] if edges else math.inf
            out[k] = math.copysign(min(abs(held), step / since), held) if held else 0.0
    return out


def smooth_rates(K, seed, scale=4.0):
    """Random smooth wheel rates (K, 2) starting at rest, with sign changes."""
    rng = np.random.default_rng(seed)
    t = np.arange(K) * TC
    out = []
    for _ in range(2):
        f, ph, b = rng.uniform(0.5, 3.0), rng.uniform(0, 2 * np.pi), rng.uniform(-1, 1)
        out.append(scale * (np.sin(2 * np.pi * f * t + ph) - np.sin(ph) + b * t))
    return np.stack(out, axis=1)


# ------------------------------------------------------------------------- quantise
def test_quantise_floor_and_identity():
    x = np.random.default_rng(0).uniform(-50, 50, 1000)
    for n in (1, 7, 4096):
        d = 2 * np.pi / n
        np.testing.assert_array_equal(np.asarray(quantise(jnp.asarray(x), n)),
                                      np.floor(x / d) * d)
    arr = jnp.asarray(x)
    assert quantise(arr, None) is arr
    with pytest.raises(ValueError, match="counts_per_rev=0"):
        quantise(arr, 0)


# ------------------------------------------------------------------------- encoders
@pytest.mark.parametrize("counts", [None, 64, 1000])
def test_encoder_angles_match_numpy_trapezoid(counts):
    K = 1500
    rates = smooth_rates(K, 1)
    xs = states_from_rates(rates, np.linspace(0, 3, K))
    suite = SensorSuite(encoders=Encoders(counts), fix=None)
    (_, r0, rd, extra), _ = run(suite, xs)
    true_rates = np.concatenate([wheel_rates(PLANT, xs[:1, 2], xs[:1, 3:5]), extra["rate"]])
    phi = np_angles(true_rates)
    np.testing.assert_allclose(np.asarray(extra["phi"]), phi[1:], rtol=0, atol=1e-12)
    angle = np.concatenate([r0.wheel_angle[None], rd.wheel_angle])
    if counts is None:
        np.testing.assert_allclose(angle, phi, rtol=0, atol=1e-12)
    else:
        d = 2 * np.pi / counts
        np.testing.assert_allclose(angle, np.floor(phi / d) * d, rtol=0, atol=1e-12)
        speed = np.concatenate([r0.wheel_speed[None], rd.wheel_speed])
        np.testing.assert_allclose(speed[1:], np.diff(np.floor(phi / d), axis=0) * d / TC,
                                   rtol=1e-12, atol=1e-9)


def test_counts_none_is_the_ideal_sensor_bit_for_bit():
    K = 800
    rates = smooth_rates(K, 2)
    xs = states_from_rates(rates, np.linspace(-1, 2, K))
    for speed in SPEED_METHODS:
        suite = SensorSuite(encoders=Encoders(None, speed), fix=None)
        (_, r0, rd, extra), _ = run(suite, xs)
        r = np.asarray(extra["rate"])
        r_0 = np.asarray(wheel_rates(PLANT, xs[0, 2], xs[0, 3:5]))
        np.testing.assert_array_equal(np.asarray(r0.wheel_speed), r_0)
        if speed == "timing":
            np.testing.assert_array_equal(np.asarray(rd.wheel_speed), r)
        else:  # (phi_k - phi_{k-1}) / tc computed as the trapezoid mean
            prev = np.concatenate([r_0[None], r[:-1]])
            np.testing.assert_array_equal(np.asarray(rd.wheel_speed), 0.5 * (prev + r))
        assert np.all(np.asarray(rd.wheel_angle) == np.asarray(extra["phi"]))


def test_difference_error_closed_forms():
    """The differencing error e against the period's mean speed: |e| < D/tc always; on a
    constant speed of n + p counts per period (p irrational, so the count phase is
    equidistributed over the samples) e tc/D is -p or 1 - p with variance p (1 - p); pooled
    over speeds with uniform p it is triangular with std D / (sqrt 6 tc)."""
    N, K = 256, 20001
    d = 2 * np.pi / N
    counts = np.array([2.0 + math.sqrt(2) - 1.0, -(math.pi - 3.0)])  # counts per period
    rates = np.tile(counts * d / TC, (K, 1))
    xs = states_from_rates(rates, np.zeros(K))
    suite = SensorSuite(encoders=Encoders(N, "difference"), fix=None)
    (_, r0, rd, extra), _ = run(suite, xs)
    # k = 0: as if turning steadily before t_0 with the count phase 0 at t_0
    np.testing.assert_allclose(r0.wheel_speed, np.ceil(counts) * d / TC, rtol=1e-12)
    phi = np_angles(np.concatenate([rates[:1], np.asarray(extra["rate"])]))
    e = (np.asarray(rd.wheel_speed) - np.diff(phi, axis=0) / TC) * TC / d
    assert np.all(np.abs(e) < 1.0)
    p = counts - np.floor(counts)
    for w in range(2):
        np.testing.assert_allclose(np.unique(np.round(e[:, w], 9)), [-p[w], 1 - p[w]], atol=1e-8)
    np.testing.assert_allclose(e.var(axis=0), p * (1 - p), rtol=0.005)
    np.testing.assert_allclose(e.mean(axis=0), 0.0, atol=0.002)
    # pooled over 200 constant speeds with p on a uniform grid (+ an irrational offset)
    J, K = 200, 201
    pj = (np.arange(J) + 0.5) / J + 1e-3 * (math.sqrt(5) - 2)
    cj = np.floor(np.linspace(-3, 3, J)) + pj
    xsj = np.stack([states_from_rates(np.tile([c * d / TC, -c * d / TC], (K, 1)), np.zeros(K))
                    for c in cj])
    sp = suite.params()
    rdj = jax.vmap(lambda x: drive(suite, sp, x, PLANT, jnp.zeros(0), jnp.zeros((K - 1, 0)))[2]
                   )(jnp.asarray(xsj))
    ej = (np.asarray(rdj.wheel_speed) - (cj * d / TC)[:, None, None] * np.array([1, -1])) \
        * TC / d
    ej = ej.ravel()
    np.testing.assert_allclose(ej.std(), 1 / math.sqrt(6), rtol=0.01)
    x = np.linspace(0.05, 0.95, 19)  # triangular: P(|e| < x) = 1 - (1 - x)^2
    np.testing.assert_allclose([np.mean(np.abs(ej) < v) for v in x], 1 - (1 - x) ** 2,
                               atol=0.01)
    # the bound holds on a varying speed too
    rates = smooth_rates(3000, 3, scale=20.0)
    xs = states_from_rates(rates, np.zeros(3000))
    (_, _, rd, extra), _ = run(suite, xs)
    phi = np_angles(np.concatenate([rates[:1], np.asarray(extra["rate"])]))
    assert np.all(np.abs(np.asarray(rd.wheel_speed) - np.diff(phi, axis=0) / TC) < d / TC)


@pytest.mark.parametrize("rate", [3.7, -2.3, 41.0, -55.5])
def test_timing_exact_on_constant_speed(rate):
    """Steady speed (also before t = 0): the 1/T estimate is the speed itself from k = 0,
    whether a period holds no, one or several edges."""
    K, N = 2000, 512
    rates = np.tile([rate, rate / 3.0], (K, 1))
    xs = states_from_rates(rates, np.zeros(K))
    suite = SensorSuite(encoders=Encoders(N, "timing"), fix=None)
    (_, r0, rd, _), _ = run(suite, xs)
    speed = np.concatenate([r0.wheel_speed[None], rd.wheel_speed])
    np.testing.assert_allclose(speed, rates, rtol=1e-8)


def test_timing_matches_numpy_edges_and_decays_when_stopped():
    K, N = 3000, 200
    d = 2 * np.pi / N
    rates = smooth_rates(K, 4, scale=3.0)
    rates[2000:] = 0.0  # the wheels stop
    xs = states_from_rates(rates, np.zeros(K))
    suite = SensorSuite(encoders=Encoders(N, "timing"), fix=None)
    (_, _, rd, extra), _ = run(suite, xs)
    phi = np_angles(np.concatenate([rates[:1], np.asarray(extra["rate"])]))
    speed = np.asarray(rd.wheel_speed)
    for w in range(2):
        ref = timing_reference(phi[:, w], d)
        np.testing.assert_allclose(speed[:, w], ref[1:], rtol=1e-7, atol=1e-9)
        tail = np.abs(speed[2001:, w])
        assert np.all(np.diff(tail) <= 0) and tail[-1] < 0.05 * d / TC
        assert tail[-1] > 0  # it decays as D / (time since the last edge), never jumps to 0


def test_float32_long_run_counts():
    """A 40 s run at 25 rad/s (1000 rad) in float32: the count stays within one of the float64
    reference and the 1/T speed is exact to float32 rounding."""
    K, N = 40001, 4096
    rates = np.tile([25.0, -7.0], (K, 1))
    xs = states_from_rates(rates, np.zeros(K)).astype(np.float32)
    for speed in SPEED_METHODS:
        suite = SensorSuite(encoders=Encoders(N, speed), fix=None)
        (_, _, rd, extra), _ = run(suite, xs)
        assert rd.wheel_angle.dtype == jnp.float32
        r32 = np.asarray(extra["rate"], np.float64)
        phi = np_angles(np.concatenate([r32[:1], r32]))[1:]
        d = 2 * np.pi / N
        counts = np.round(np.asarray(rd.wheel_angle, np.float64) / d)
        assert np.max(np.abs(counts - np.floor(phi / d))) <= 1
        if speed == "timing":
            np.testing.assert_allclose(np.asarray(rd.wheel_speed), r32, rtol=2e-5)
        else:
            assert np.all(np.abs(np.asarray(rd.wheel_speed) - r32) < 1.001 * d / TC)


# ----------------------------------------------------------------------------- gyro
def test_gyro_bias_variance_closed_form():
    runs, K = 3000, 201
    g = Gyro(noise_density=0.002, bias_walk=0.05, bias_std=0.01)
    suite = SensorSuite(encoders=None, gyro=g, fix=None)
    rates = np.tile([2.0, 1.0], (K, 1))
    xs = jnp.asarray(states_from_rates(rates, np.linspace(0, 1, K)))
    sp = suite.params(jnp.float64)
    keys = jax.random.split(jax.random.PRNGKey(7), runs)

    def one(key):
        k0, k1 = jax.random.split(key)
        z0 = jax.random.normal(k0, (n_init_normals(suite),))
        zs = jax.random.normal(k1, (K - 1, n_normals(suite)))
        _, r0, rd, extra = drive(suite, sp, xs, PLANT, z0, zs)
        return r0.gyro, rd.gyro, extra

    g0, gk, extra = jax.vmap(one)(keys)
    bias = np.asarray(extra["bias"])  # (runs, K-1): b_1 .. b_{K-1}
    ks = np.array([1, 50, 200])
    var = bias[:, ks - 1].var(axis=0)
    expect = g.bias_std**2 + ks * TC * g.bias_walk**2
    tol = 6 * math.sqrt(2.0 / runs)  # the relative std of a sample variance is sqrt(2/n)
    np.testing.assert_allclose(var / expect, 1.0, atol=tol)
    white = np.asarray(gk) - np.asarray(extra["thetadot"]) - bias
    np.testing.assert_allclose(white.var() / (g.noise_density**2 / TC), 1.0, atol=0.02)
    # the reading at k = 0: b_0 + white, variance bias_std^2 + noise^2 / tc
    th0 = float(heading_rate(PLANT, xs[0, 2], xs[0, 3:5]))
    v0 = (np.asarray(g0) - th0).var()
    np.testing.assert_allclose(v0 / (g.bias_std**2 + g.noise_density**2 / TC), 1.0, atol=tol)


# ------------------------------------------------------------------------------ fix
@pytest.mark.parametrize("rate,latency,m,d", [(250.0, 0.003, 4, 3), (50.0, 0.0, 20, 0),
                                              (1000.0, 0.002, 1, 2)])
def test_fix_schedule_and_latency(rate, latency, m, d):
    K = 120
    rng = np.random.default_rng(5)
    xs = rng.normal(size=(K, 5))
    xs[:, 2] *= 4.0  # headings beyond pi: the fix wraps them
    suite = SensorSuite(encoders=None, fix=PositionFix(rate, latency, (0.0, 0.0, 0.0)))
    assert (suite.fix_period(TC), suite.fix_delay(TC)) == (m, d)
    (_, r0, rd, _), _ = run(suite, xs)
    fix = np.concatenate([r0.fix[None], rd.fix])
    new = np.concatenate([[bool(r0.fix_new)], np.asarray(rd.fix_new)])
    ks = np.arange(K)
    np.testing.assert_array_equal(new, (ks == 0) | ((ks >= d) & ((ks - d) % m == 0)))
    wrap = lambda a: np.pi - np.mod(np.pi - a, 2 * np.pi)  # noqa: E731
    last = np.zeros(3)
    for k in ks:
        if new[k]:
            pose = xs[max(k - d, 0), :3].copy()  # at rest at the initial pose before t = 0
            pose[2] = wrap(pose[2])
            last = pose
        np.testing.assert_allclose(fix[k], last, rtol=0, atol=1e-15)


def test_fix_noise_and_initial_fix():
    K = 60
    xs = np.random.default_rng(6).normal(size=(K, 5))
    std = (0.01, 0.02, 0.03)
    suite = SensorSuite(encoders=None, gyro=Gyro(0.001), fix=PositionFix(200.0, 0.001, std))
    (_, r0, rd, _), (z0, zs) = run(suite, xs, key=3)
    wrap = lambda a: np.pi - np.mod(np.pi - a, 2 * np.pi)  # noqa: E731
    want0 = xs[0, :3] + np.array(std) * np.asarray(z0[2:5])
    want0[2] = wrap(want0[2])
    assert bool(r0.fix_new)
    np.testing.assert_allclose(r0.fix, want0, atol=1e-15)
    for k in range(1, K):
        if bool(rd.fix_new[k - 1]):
            want = xs[k - 1, :3] + np.array(std) * np.asarray(zs[k - 1, 2:5])
            want[2] = wrap(want[2])
            np.testing.assert_allclose(rd.fix[k - 1], want, atol=1e-15)


# ----------------------------------------------------------------------- validation
@pytest.mark.parametrize("make,match", [
    (lambda: Encoders(0), "counts_per_rev=0"),
    (lambda: Encoders(10.5), "counts_per_rev=10.5"),  # type: ignore[arg-type]
    (lambda: Encoders(True), "counts_per_rev=True"),
    (lambda: Encoders(64, "fast"), "speed='fast'.*'difference', 'timing'"),
    (lambda: Gyro(noise_density=-1.0), "noise_density=-1.0.*>= 0"),
    (lambda: Gyro(bias_walk=float("nan")), "bias_walk=nan"),
    (lambda: Gyro(bias_std="x"), "bias_std='x'"),  # type: ignore[arg-type]
    (lambda: PositionFix(rate=0.0), "rate=0.0.*> 0 Hz"),
    (lambda: PositionFix(rate=float("inf")), "rate=inf"),
    (lambda: PositionFix(latency=-0.01), "latency=-0.01"),
    (lambda: PositionFix(std=(0.1, 0.1)),  # type: ignore[arg-type]
     r"std=\(0.1, 0.1\).*3 finite"),
    (lambda: PositionFix(std=(0.1, 0.1, -1.0)), "std="),
    (lambda: PositionFix(std=(0.1, float("nan"), 0.1)), "std="),
    (lambda: SensorSuite(encoders=Gyro()),  # type: ignore[arg-type]
     "SensorSuite.encoders=.*Encoders or None"),
    (lambda: SensorSuite(fix=PositionFix(30.0)).check(1e-3), r"fix.rate=30.0 Hz.*whole m"),
    (lambda: SensorSuite(fix=PositionFix(2000.0)).check(1e-3), r"fix.rate=2000.0"),
    (lambda: SensorSuite(fix=PositionFix(latency=0.0015)).check(1e-3), "fix.latency=0.0015"),
    (lambda: SensorSuite().check(0.0), "tc=0.0"),
    (lambda: SensorSuite(fix=None).fix_period(1e-3), "fix=None"),
    (lambda: SensorSuite.from_dict({"gps": {}}, where="r.toml"), r"r.toml.*unknown.*'gps'"),
    (lambda: SensorSuite.from_dict({"gyro": {"noise": 1}}, where="r.toml"),
     r"r.toml: sensors.gyro: unknown.*'noise'.*noise_density"),
    (lambda: SensorSuite.from_dict({"encoders": {"counts_per_rev": -4}}, where="r.toml"),
     r"r.toml: sensors.encoders: .*counts_per_rev=-4"),
    (lambda: SensorSuite.from_dict({"fix": 3}, where="r.toml"), r"r.toml: sensors.fix=3"),
])
def test_validation_errors(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_call_errors_and_counts():
    suite = SensorSuite(gyro=Gyro())
    assert (n_normals(suite), n_init_normals(suite)) == (5, 5)
    assert n_normals(SensorSuite(gyro=None, fix=None)) == 0
    assert n_normals(IdealSensors()) == 0
    sp = suite.params()
    x0 = jnp.zeros(5)
    with pytest.raises(ValueError, match=r"normals shape \(3,\).*\(5,\)"):
        init_sensors(suite, sp, x0, PLANT, TC, jnp.zeros(3))
    with pytest.raises(ValueError, match="IdealSensors"):
        init_sensors(IdealSensors(), sp, x0, PLANT, TC, jnp.zeros(0))  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"fix.rate=50.0 Hz is not allowed with tc=0.003"):
        init_sensors(suite, sp, x0, PLANT, 0.003, jnp.zeros(5))


def test_dict_round_trip_and_hashable():
    suites = [SensorSuite(), SensorSuite(Encoders(2048, "timing"), Gyro(1e-3, 2e-4, 0.01),
                                         PositionFix(25.0, 0.04, (0.01, 0.02, 0.05))),
              SensorSuite(None, None, None)]
    for s in suites:
        d = s.as_dict()
        text = repr(d)
        assert "None" not in text  # a TOML table holds it
        assert SensorSuite.from_dict(d, where="t") == s
        assert hash(s) == hash(SensorSuite.from_dict(d, where="t"))
    assert SensorSuite.from_dict({"encoders": {}}, where="t") == SensorSuite(Encoders(), None,
                                                                             None)
    assert SensorSuite(fix=PositionFix(50.0, 0.03)).fix_delay(1e-3) == 30


# ----------------------------------------------------------- jit, vmap, derivatives
SUITE = SensorSuite(Encoders(300, "timing"), Gyro(0.003, 0.02, 0.01),
                    PositionFix(250.0, 0.002, (0.01, 0.01, 0.02)))


def _steps_eager(suite, sp, xs, plant, z0, zs):
    st, r0 = init_sensors(suite, sp, xs[0], plant, TC, z0)
    out = [r0]
    for k in range(1, xs.shape[0]):
        r, st = read_sensors(suite, sp, st, xs[k], plant, k, zs[k - 1], TC)
        out.append(r)
    return out, st


def test_jit_equals_eager():
    K = 40
    xs = jnp.asarray(states_from_rates(smooth_rates(K, 8, scale=30.0), np.linspace(0, 1, K)))
    (_, r0, rd, _), (z0, zs) = run(SUITE, xs, key=11)
    eager, _ = _steps_eager(SUITE, SUITE.params(), xs, PLANT, z0, zs)
    for k, r in enumerate(eager):
        got = r0 if k == 0 else jax.tree.map(lambda a, k=k: a[k - 1], rd)
        for a, b in zip(jax.tree.leaves(r), jax.tree.leaves(got)):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-13, atol=1e-13)


def test_vmap_equals_loop():
    K, B = 200, 3
    rng = np.random.default_rng(9)
    xs = np.stack([states_from_rates(smooth_rates(K, 20 + b, scale=15.0),
                                     np.linspace(0, rng.uniform(1, 3), K)) for b in range(B)])
    plants = jax.tree.map(lambda a: jnp.full(B, a), PLANT).replace(R=jnp.asarray([0.04, 0.05,
                                                                               0.06]))
    sp = SUITE.params()
    sps = jax.tree.map(lambda a: jnp.stack([a, 2 * a, 0.5 * a]), sp)
    keys = jax.random.split(jax.random.PRNGKey(1), B)
    z0 = jax.vmap(lambda k: jax.random.normal(k, (n_init_normals(SUITE),)))(keys)
    zs = jax.vmap(lambda k: jax.random.normal(k, (K - 1, n_normals(SUITE))))(keys)
    vm = jax.vmap(lambda s, x, p, a, b: drive(SUITE, s, x, p, a, b))(sps, jnp.asarray(xs),
                                                                      plants, z0, zs)
    for b in range(B):
        one = drive(SUITE, jax.tree.map(lambda a, b=b: a[b], sps), jnp.asarray(xs[b]),
                    jax.tree.map(lambda a, b=b: a[b], plants), z0[b], zs[b])
        for u, v in zip(jax.tree.leaves(one), jax.tree.leaves(jax.tree.map(
                lambda a, b=b: a[b], vm))):
            np.testing.assert_allclose(np.asarray(u), np.asarray(v), rtol=1e-12, atol=1e-12)


def test_gradients_vs_finite_differences():
    """d/d(R, gyro density, fix std) of a smooth functional of the readings (unquantised
    encoders, gyro, fix): jax.grad and jax.jvp vs central differences."""
    K = 150
    suite = SensorSuite(Encoders(None, "difference"), Gyro(0.003, 0.02, 0.01),
                        PositionFix(250.0, 0.002, (0.01, 0.01, 0.02)))
    xs = jnp.asarray(states_from_rates(smooth_rates(K, 12, scale=10.0), np.linspace(0, 1, K)))
    k0, k1 = jax.random.split(jax.random.PRNGKey(2))
    z0 = jax.random.normal(k0, (n_init_normals(suite),))
    zs = jax.random.normal(k1, (K - 1, n_normals(suite)))
    sp0 = suite.params()

    def f(theta):
        R, gn, fs = theta
        sp = SensorParams(sp0.gyro_noise * gn, sp0.gyro_walk, sp0.gyro_bias_std,
                          sp0.fix_std * fs)
        _, r0, rd, _ = drive(suite, sp, xs, RobotParams(R=R), z0, zs)
        assert isinstance(rd, Reading)
        assert rd.wheel_speed is not None and rd.gyro is not None and rd.fix is not None
        assert rd.wheel_angle is not None and r0.fix is not None
        return (jnp.sum(jnp.sin(rd.wheel_speed)) + jnp.sum(rd.gyro**2) + jnp.sum(rd.fix**2)
                + jnp.sum(rd.wheel_angle) + jnp.sum(r0.fix))

    theta = jnp.asarray([0.05, 1.0, 1.0])
    g = jax.grad(f)(theta)
    h = 1e-6
    fd = np.array([(f(theta + h * e) - f(theta - h * e)) / (2 * h) for e in np.eye(3)])
    np.testing.assert_allclose(np.asarray(g), fd, rtol=1e-6)
    direction = jnp.asarray([0.3, -1.0, 0.5])
    _, jv = jax.jvp(f, (theta,), (direction,))
    np.testing.assert_allclose(float(jv), float(fd @ np.asarray(direction)), rtol=1e-6)
    # the timing speed is smooth in the edge times: its gradient is finite and matches too
    suite_t = SensorSuite(Encoders(4000, "timing"), None, None)

    def ft(R):
        _, _, rd, _ = drive(suite_t, suite_t.params(), xs, RobotParams(R=R), jnp.zeros(0),
                            jnp.zeros((K - 1, 0)))
        return jnp.sum(rd.wheel_speed[-20:])

    gt = jax.grad(ft)(0.05)
    assert np.isfinite(float(gt))
    h = 1e-9  # small enough to cross no edge
    np.testing.assert_allclose(float(gt), float((ft(0.05 + h) - ft(0.05 - h)) / (2 * h)),
                               rtol=1e-4)


def test_quantised_difference_speed_has_the_straight_through_derivative():
    """Its value is a whole number of counts per period; its derivative is that of the
    unquantised mean speed (not the 0 of a step function), so a tuner's gradient sees the
    feedback through the encoders."""
    K = 80
    xs = jnp.asarray(states_from_rates(smooth_rates(K, 5, scale=10.0), np.linspace(0, 1, K)))
    quant = SensorSuite(Encoders(2048, "difference"), None, None)
    exact = SensorSuite(Encoders(None, "difference"), None, None)

    def speeds(suite, R):
        _, _, rd, _ = drive(suite, suite.params(), xs, RobotParams(R=R), jnp.zeros(0),
                            jnp.zeros((K - 1, 0)))
        return rd.wheel_speed

    counts = np.asarray(speeds(quant, 0.05)) * TC / (2 * np.pi / 2048)
    np.testing.assert_allclose(counts, np.round(counts), atol=1e-9)
    assert np.any(counts != 0)
    t_q = jax.jvp(lambda R: speeds(quant, R), (0.05,), (1.0,))[1]
    t_e = jax.jvp(lambda R: speeds(exact, R), (0.05,), (1.0,))[1]
    np.testing.assert_allclose(np.asarray(t_q), np.asarray(t_e), rtol=1e-12, atol=1e-12)
    assert np.max(np.abs(np.asarray(t_e))) > 0

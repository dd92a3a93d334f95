"""Tests of wmrjax.uncertainty.scenarios: exact nominal, ensemble statistics, determinism, files."""

from __future__ import annotations

import dataclasses
import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg
import scipy.signal
import scipy.stats
import tomllib
from hypothesis import given, settings
from hypothesis import strategies as st

from wmrjax.plant.params import RobotParams
from wmrjax.uncertainty import _threefry as threefry
from wmrjax.uncertainty._filter import band_limited_noise, butterworth2, filter_design
from wmrjax.uncertainty.scenarios import (
    PAPER,
    SCENARIOS,
    ParamSpread,
    Realisation,
    Scenario,
    _to_toml,
    get_scenario,
    load_scenario,
    resolve_scenario,
    save_scenario,
    scenario_keys,
)

NOMINAL = RobotParams()
TC = 0.01  # s; 100 Hz control


def leaves(tree):
    return [np.asarray(x) for x in jax.tree_util.tree_leaves(tree)]


def assert_bit_equal(a, b):
    assert jax.tree_util.tree_structure(a) == jax.tree_util.tree_structure(b)
    for x, y in zip(leaves(a), leaves(b)):
        assert x.dtype == y.dtype and x.shape == y.shape
        np.testing.assert_array_equal(x, y)


def assert_close(x, y):
    """Equal up to rounding: XLA may order the filter's float ops differently under vmap
    or jit (the random draws themselves are exact)."""
    x, y = np.asarray(x), np.asarray(y)
    eps = np.finfo(x.dtype).eps
    np.testing.assert_allclose(x, y, rtol=100 * eps, atol=1000 * eps * np.abs(x).max())


def ensemble(scenario, n_runs, n_ctrl, period=TC, seed=0, nominal=NOMINAL):
    out = scenario.sample_ensemble(jax.random.key(seed), nominal, n_ctrl, period, n_runs)
    return jax.tree_util.tree_map(np.asarray, out)


# ----------------------------------------------------------------------------- nominal
def test_nominal_is_exactly_nominal():
    r = get_scenario("nominal").sample(jax.random.key(3), NOMINAL, 50, TC)
    dtype = jnp.result_type(float)
    for name in RobotParams.field_names():
        got = getattr(r.plant, name)
        assert got.dtype == dtype
        assert got == jnp.asarray(getattr(NOMINAL, name), dtype)
    assert r.disturbance.shape == (50, 2) and r.measurement_noise.shape == (50, 5)
    assert r.state_offset.shape == (5,)
    for arr in (r.disturbance, r.measurement_noise, r.state_offset):
        assert arr.dtype == dtype and not np.any(np.asarray(arr))
    assert get_scenario("nominal").is_nominal and not PAPER.is_nominal
    assert_bit_equal(r, Realisation.zero(NOMINAL, 50))


def test_paramspread_mirrors_robotparams():
    assert ParamSpread.field_names() == RobotParams.field_names()


# ------------------------------------------------------------------- ensemble statistics
# One ensemble serves most statistical checks (every compile costs seconds on a CPU).
SPREAD = {"M": 0.2, "Iz": 0.3, "Iw": 0.1, "R": 0.05, "l": 0.02, "a": 0.5, "c_w": 0.9}
NOISE_STD = np.array([0.002, 0.003, 0.01, 0.02, 0.05])
OFFSET_STD = np.array([0.01, 0.02, 0.05, 0.1, 0.0])
SIGMA = np.array([0.01, 0.03])
FC = 2.0  # Hz
STATS = Scenario(
    param_spread=SPREAD,
    disturbance_std=tuple(SIGMA),
    disturbance_cutoff=FC,
    disturbance_bound=10.0,  # far away: the random part is not clipped here
    measurement_noise_std=tuple(NOISE_STD),
    initial_offset_std=tuple(OFFSET_STD),
)
NOMINAL_NEG_A = NOMINAL.replace(a=-0.1)  # a keeps its sign, whatever it is
N_RUNS, N_CTRL = 2000, 512


@pytest.fixture(scope="module")
def stats():
    return ensemble(STATS, N_RUNS, N_CTRL, nominal=NOMINAL_NEG_A)


def relative_draws(r, nominal=NOMINAL_NEG_A):
    return {
        name: getattr(r.plant, name) / getattr(r.plant, name).dtype.type(getattr(nominal, name))
        - 1.0
        for name in RobotParams.field_names()
    }


def test_ensemble_run_i_is_sample_of_split_key_i(stats):
    key_3 = jax.random.split(jax.random.key(0), N_RUNS)[3]
    one = STATS.sample(key_3, NOMINAL_NEG_A, N_CTRL, TC)
    for x, y in zip(leaves(one), leaves(stats)):
        assert_close(x, y[3])


def test_parameter_draws_uniform_within_bounds(stats):
    rel = relative_draws(stats)
    for name, w in SPREAD.items():
        d = rel[name]
        assert d.shape == (N_RUNS,)
        tol = 1e-6  # float32 rounding of nominal * (1 + w u), when x64 is off
        assert d.min() >= -w - tol and d.max() <= w + tol, name
        assert d.min() < -0.98 * w and d.max() > 0.98 * w, name  # the bounds are reached
        assert abs(d.mean()) < 4 * w / math.sqrt(3 * N_RUNS), name  # mean 0 within 4 s.e.
        assert d.std() == pytest.approx(w / math.sqrt(3), rel=0.05), name
        assert scipy.stats.kstest(d, "uniform", args=(-w, 2 * w)).pvalue > 1e-3, name
    assert np.all(stats.plant.a < 0) and np.all(stats.plant.M > 0)
    corr = np.corrcoef(np.stack([rel[n] for n in SPREAD]))
    assert np.abs(corr - np.eye(len(SPREAD))).max() < 0.1  # fields drawn independently


def test_unspread_fields_stay_nominal_and_draws_do_not_depend_on_other_fields():
    key = jax.random.key(11)
    only_m = Scenario(param_spread={"M": 0.2}).sample(key, NOMINAL, 1, TC).plant
    all_ = Scenario(param_spread=SPREAD).sample(key, NOMINAL, 1, TC).plant
    dtype = jnp.result_type(float)
    for name in ("Iz", "Iw", "R", "l", "a", "c_w"):
        assert getattr(only_m, name) == jnp.asarray(getattr(NOMINAL, name), dtype)
    assert only_m.M == all_.M  # the same standardised draw, scaled by the same w


def test_batched_nominal_gets_independent_draws():
    nominal = NOMINAL.replace(M=np.array([10.0, 10.0, 20.0]))
    plant = (
        Scenario(param_spread={"M": 0.2, "a": 0.1}).sample(jax.random.key(0), nominal, 1, TC).plant
    )
    assert plant.M.shape == (3,) and len(set(np.asarray(plant.M / nominal.M).tolist())) == 3
    assert plant.a.shape == ()


def test_measurement_noise_white_gaussian_per_channel(stats):
    noise = stats.measurement_noise
    assert noise.shape == (N_RUNS, N_CTRL, 5)
    flat = noise.reshape(-1, 5)
    np.testing.assert_allclose(flat.std(axis=0), NOISE_STD, rtol=0.01)
    assert np.all(np.abs(flat.mean(axis=0)) < 4 * NOISE_STD / math.sqrt(flat.shape[0]))
    corr = np.corrcoef(flat.T)
    assert np.abs(corr - np.eye(5)).max() < 0.005  # independent channels
    z = noise / NOISE_STD
    assert abs(np.mean(z[:, 1:] * z[:, :-1])) < 0.005  # white in time
    assert abs(np.mean(z[0::2] * z[1::2])) < 0.005  # independent runs
    assert scipy.stats.kstest(z[:, :, 2].ravel()[:20_000], "norm").pvalue > 1e-3


def test_initial_offsets_have_right_std(stats):
    off = stats.state_offset
    assert off.shape == (N_RUNS, 5)
    np.testing.assert_allclose(off.std(axis=0)[:4], OFFSET_STD[:4], rtol=0.07)
    assert not np.any(off[:, 4])  # zero std: exactly zero
    assert np.abs(np.corrcoef(off[:, :4].T) - np.eye(4)).max() < 0.1


def test_components_independent_of_one_another(stats):
    """Per-component subkeys: no correlation between parameters, D, noise and offsets."""
    columns = [
        relative_draws(stats)["M"],
        stats.state_offset[:, 0],
        stats.measurement_noise[:, 0, 0],
        stats.measurement_noise[:, -1, 3],
        stats.disturbance[:, 0, 0],
        stats.disturbance[:, -1, 1],
    ]
    corr = np.corrcoef(np.stack(columns))
    assert np.abs(corr - np.eye(len(columns))).max() < 0.1  # 4.5 s.e. for 2000 runs


def test_disturbance_random_part_stationary_with_given_std(stats):
    d = stats.disturbance
    assert d.shape == (N_RUNS, N_CTRL, 2)
    np.testing.assert_allclose(d.reshape(-1, 2).std(axis=0), SIGMA, rtol=0.03)
    # stationary from the first sample: no start-up transient of the filter
    for k in (0, 1, 2, 100, N_CTRL - 1):
        np.testing.assert_allclose(d[:, k].std(axis=0), SIGMA, rtol=0.07)
    assert np.all(np.abs(d.mean(axis=(0, 1))) < 0.1 * SIGMA)
    assert abs(np.corrcoef(d[:, :, 0].ravel(), d[:, :, 1].ravel())[0, 1]) < 0.03


def test_disturbance_band_limited_spectrum(stats):
    x = np.moveaxis(stats.disturbance / SIGMA, 1, -1).reshape(-1, N_CTRL)  # unit variance
    window = np.hanning(N_CTRL)
    psd = np.mean(np.abs(np.fft.rfft(x * window, axis=-1)) ** 2, axis=0) / np.sum(window**2)
    f = np.fft.rfftfreq(N_CTRL, TC)
    above, below = psd[f > 2 * FC].sum(), psd[f <= 2 * FC].sum()
    assert above / below < 0.06  # theory, 2nd-order Butterworth: about 0.035
    # the estimate follows the designed |H|^2 (unit-variance output) up to 3 fc
    b, a = butterworth2(FC, TC)
    gain = float(filter_design(FC, TC)[-1])
    _, h = scipy.signal.freqz(b, a, worN=f, fs=1 / TC)
    theory = gain**2 * np.abs(h) ** 2
    for lo, hi in ((0.1, 0.7), (0.7, 1.5), (1.5, 2.5), (2.5, 3.5), (3.5, 6.0)):
        band = (f >= lo) & (f < hi)
        assert psd[band].mean() == pytest.approx(theory[band].mean(), rel=0.1), (lo, hi)
    assert psd[np.argmin(np.abs(f - FC))] == pytest.approx(0.5 * psd[1], rel=0.15)  # -3 dB


def test_disturbance_bias_uniform_and_constant():
    b = (0.02, 0.005)
    d = ensemble(Scenario(disturbance_bias=b), 20_000, 4).disturbance
    assert np.all(d == d[:, :1, :])  # a bias: constant over the run
    for i in range(2):
        rel = d[:, 0, i] / b[i]
        assert rel.min() >= -1 - 1e-6 and rel.max() <= 1 + 1e-6
        assert rel.min() < -0.99 and rel.max() > 0.99
        assert rel.std() == pytest.approx(1 / math.sqrt(3), rel=0.02)
        assert abs(rel.mean()) < 0.02
    assert abs(np.corrcoef(d[:, 0, 0], d[:, 0, 1])[0, 1]) < 0.04


def test_disturbance_bounded_by_documented_bound():
    sc = Scenario(disturbance_bias=(0.02, 0.01), disturbance_std=(0.01, 0.02))
    bound = np.array(sc.resolved_disturbance_bound, dtype=jnp.result_type(float))
    np.testing.assert_allclose(bound, [0.05, 0.07])  # b + 3 sigma
    d = ensemble(sc, 1000, 200).disturbance
    assert np.all(np.abs(d) <= bound)
    clipped = np.mean(np.abs(d) == bound)
    assert 0 < clipped < 0.01  # clipping is rare with a 3-sigma margin, but it happens
    # an explicit bound clips the random part and may clip the bias
    tight = sc.replace(disturbance_bound=0.015)
    d = np.asarray(tight.sample(jax.random.key(0), NOMINAL, N, TC).disturbance)
    assert np.abs(d).max() == d.dtype.type(0.015)


@pytest.mark.parametrize(("fc", "period"), [(2.0, 0.01), (0.5, 0.001), (20.0, 0.01)])
def test_filter_design_matches_scipy(fc, period):
    b, a = butterworth2(fc, period)
    b_ref, a_ref = scipy.signal.butter(2, fc, fs=1 / period)
    np.testing.assert_allclose(b, b_ref, rtol=1e-10, atol=1e-15)
    np.testing.assert_allclose(a, a_ref, rtol=1e-10, atol=1e-15)
    A, B, d, L, gain = filter_design(fc, period)
    num, den = scipy.signal.ss2tf(A, B[:, None], np.array([[1.0, 0.0]]), np.array([[d]]))
    np.testing.assert_allclose(num[0], b, atol=1e-12)
    np.testing.assert_allclose(den, a, atol=1e-12)
    P = scipy.linalg.solve_discrete_lyapunov(A, np.outer(B, B))
    np.testing.assert_allclose(L @ L.T, P, rtol=1e-8, atol=1e-14)
    assert gain == pytest.approx(1 / math.sqrt(P[0, 0] + d**2))


@pytest.mark.parametrize(("n_ctrl", "fc", "period"),
                         [(1000, 2.0, 0.001), (1000 + 37, 2.0, 0.001), (5, 20.0, 0.01),
                          (64 * 3, 0.5, 0.01)])
def test_band_limited_noise_equals_scipy_lfilter(n_ctrl, fc, period):
    """The blocked recursion against SciPy's sample-by-sample filter, on the same white
    input and the same stationary initial state: lengths that are, are not, and are less
    than one block."""
    key = jax.random.key(11)
    got = np.asarray(band_limited_noise(key, n_ctrl, period, fc, jnp.float64))
    z = np.asarray(threefry.normal(key, (n_ctrl + 2, 2), jnp.float64))
    _, _, _, L, gain = filter_design(fc, period)
    b, a = butterworth2(fc, period)
    x0 = z[:2].T @ L.T  # transposed direct form II: SciPy's zi is this state
    want = np.stack([gain * scipy.signal.lfilter(b, a, z[2:, w], zi=x0[w])[0]
                     for w in range(2)], axis=1)
    assert got.shape == (n_ctrl, 2)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-11)


def test_cutoff_above_nyquist_raises():
    sc = Scenario(disturbance_std=0.01, disturbance_cutoff=60.0)
    with pytest.raises(ValueError, match="Nyquist"):
        sc.sample(jax.random.key(0), NOMINAL, 10, TC)


# ---------------------------------------------------------------------------- determinism
N = 64  # one horizon for the determinism and registry tests: compiled samplers are reused


def test_same_key_identical_different_keys_differ():
    k1, k2 = jax.random.key(1), jax.random.key(2)
    a = PAPER.sample(k1, NOMINAL, N, TC)
    assert_bit_equal(a, PAPER.sample(k1, NOMINAL, N, TC))
    b = PAPER.sample(k2, NOMINAL, N, TC)
    for name in ("M", "Iz", "Iw", "R", "l", "a", "c_w"):
        assert getattr(a.plant, name) != getattr(b.plant, name)
    assert not np.any(np.asarray(a.disturbance == b.disturbance))
    assert not np.any(np.asarray(a.measurement_noise == b.measurement_noise))
    # raw uint32 keys work too
    assert_bit_equal(
        PAPER.sample(jax.random.PRNGKey(1), NOMINAL, N, TC),
        PAPER.sample(jax.random.PRNGKey(1), NOMINAL, N, TC),
    )


def test_vmap_equals_loop_and_jit_equals_eager():
    keys = jax.random.split(jax.random.key(5), 4)
    batched = jax.vmap(lambda k: PAPER.sample(k, NOMINAL, N, TC))(keys)

    @jax.jit
    def jitted(key, nominal):  # nominal traced too
        return PAPER.sample(key, nominal, N, TC)

    for i, k in enumerate(keys):
        eager = PAPER.sample(k, NOMINAL, N, TC)
        row = jax.tree_util.tree_map(lambda x, i=i: x[i], batched)
        for x, y, z in zip(leaves(eager), leaves(row), leaves(jitted(k, NOMINAL))):
            assert_close(x, y)
            assert_close(x, z)


def test_scenario_hashable_and_static_under_jit():
    g = jax.jit(lambda sc, k: sc.sample(k, NOMINAL, N, TC).state_offset, static_argnums=0)
    assert g(get_scenario("nominal"), jax.random.key(0)).shape == (5,)
    assert hash(PAPER) == hash(dataclasses.replace(PAPER))
    assert dataclasses.replace(PAPER) == PAPER and PAPER != PAPER.replace(name="x")
    with pytest.raises(dataclasses.FrozenInstanceError):
        PAPER.name = "x"  # type: ignore[misc]


def test_components_use_common_random_numbers():
    key = jax.random.key(9)
    paper = PAPER.sample(key, NOMINAL, N, TC)
    assert_bit_equal(paper.plant, get_scenario("params_only").sample(key, NOMINAL, N, TC).plant)
    np.testing.assert_array_equal(
        paper.disturbance, get_scenario("disturbance_only").sample(key, NOMINAL, N, TC).disturbance
    )
    np.testing.assert_array_equal(
        paper.measurement_noise,
        get_scenario("noise_only").sample(key, NOMINAL, N, TC).measurement_noise,
    )


@pytest.mark.parametrize("x64", [False, True])
def test_dtype_follows_jax_default(x64):
    with jax.enable_x64(x64):
        r = PAPER.sample(jax.random.key(0), NOMINAL, N, TC)
        want = np.float64 if x64 else np.float32
        assert all(x.dtype == want for x in leaves(r))


@pytest.mark.parametrize(("n_ctrl", "period"), [(0, TC), (2.5, TC), (10, 0.0), (10, math.nan)])
def test_bad_horizon_raises(n_ctrl, period):
    with pytest.raises(ValueError):
        PAPER.sample(jax.random.key(0), NOMINAL, n_ctrl, period)


# ----------------------------------------------------------------------------- validation
@pytest.mark.parametrize(
    ("kwargs", "needles"),
    [
        (
            {"measurement_noise_std": (0.1, -0.1, 0, 0, 0)},
            ["measurement_noise_std[1]", "-0.1", "negative", ">= 0"],
        ),
        ({"measurement_noise_std": (0.1, 0.1)}, ["measurement_noise_std", "2 values", "5"]),
        ({"initial_offset_std": 0.1}, ["initial_offset_std", "list of 5"]),
        ({"initial_offset_std": (0, 0, math.nan, 0, 0)}, ["initial_offset_std[2]", "finite"]),
        ({"disturbance_std": math.inf}, ["disturbance_std[0]", "finite"]),
        ({"disturbance_bias": (0.1, 0.1, 0.1)}, ["disturbance_bias", "3 values", "2"]),
        ({"disturbance_bias": "0.1"}, ["disturbance_bias", "str"]),
        ({"disturbance_bound": -1.0}, ["disturbance_bound[0]", "negative"]),
        ({"disturbance_cutoff": 0.0}, ["disturbance_cutoff", "> 0 Hz"]),
        ({"disturbance_cutoff": True}, ["disturbance_cutoff", "bool"]),
        ({"param_spread": {"M": 1.0}}, ["param_spread.M", "1.0", "0 <= w < 1"]),
        ({"param_spread": {"a": -0.1}}, ["param_spread.a", "-0.1", "0 <= w < 1"]),
        ({"param_spread": {"mass": 0.1}}, ["param_spread", "'mass'", "M, Iz, Iw"]),
        ({"param_spread": 0.2}, ["param_spread", "float"]),
        ({"name": 3}, ["name", "string"]),
    ],
)
def test_constructor_validation(kwargs, needles):
    with pytest.raises(ValueError) as info:
        Scenario(**kwargs)
    for needle in needles:
        assert needle in str(info.value), (needle, str(info.value))


def test_scalar_broadcast_and_tuples():
    sc = Scenario(
        disturbance_bias=0.01,
        disturbance_std=[0.0, 0.02],
        disturbance_bound=0.1,
        measurement_noise_std=np.zeros(5),
    )
    assert sc.disturbance_bias == (0.01, 0.01) and sc.disturbance_std == (0.0, 0.02)
    assert sc.disturbance_bound == (0.1, 0.1)
    assert sc.measurement_noise_std == (0.0,) * 5 and isinstance(sc.param_spread, ParamSpread)
    hash(sc)


# ------------------------------------------------------------------------------ registry
def test_registry():
    assert {
        "nominal",
        "paper",
        "params_only",
        "disturbance_only",
        "noise_only",
        "offset_only",
    } <= set(SCENARIOS)
    for name, sc in SCENARIOS.items():
        assert sc.name == name and get_scenario(name) is sc and sc.description
        r = sc.sample(jax.random.key(0), NOMINAL, N, TC)
        assert all(np.all(np.isfinite(x)) for x in leaves(r))
    assert get_scenario("paper") is PAPER
    with pytest.raises(ValueError, match=r"unknown scenario 'papers'.*nominal.*paper"):
        get_scenario("papers")
    with pytest.raises(TypeError):
        SCENARIOS["x"] = PAPER  # type: ignore[index]


def test_paper_magnitudes_as_documented():
    ps = PAPER.param_spread
    assert (ps.M, ps.Iz, ps.Iw, ps.a, ps.c_w) == (0.2,) * 5
    assert PAPER.measurement_noise_std == (0.002, 0.002, 0.01, 0.01, 0.01)
    assert PAPER.resolved_disturbance_bound == (0.04, 0.04)
    assert PAPER.initial_offset_std == (0.0,) * 5


def test_resolve_scenario(tmp_path):
    assert resolve_scenario("paper") is PAPER
    assert resolve_scenario(PAPER) is PAPER
    path = save_scenario(PAPER.replace(name="mine"), tmp_path / "mine.toml")
    assert resolve_scenario(str(path)) == PAPER.replace(name="mine")
    assert resolve_scenario(path) == PAPER.replace(name="mine")
    with pytest.raises(ValueError, match="neither a built-in"):
        resolve_scenario("no_such_thing")
    with pytest.raises(ValueError, match="cannot read"):
        resolve_scenario(str(tmp_path / "missing.json"))


# --------------------------------------------------------------------------------- files
CUSTOM = Scenario(
    name='custom-ünï "quoted" \\ path',
    description="line one\nline two\ttab \x7f",
    param_spread={"M": 0.123456789012345, "c_w": 1e-7},
    disturbance_bias=(1e-3, 2.5e-3),
    disturbance_std=(0.0, 1 / 3),
    disturbance_cutoff=1.5,
    measurement_noise_std=(1e-16, 0.002, 0.01, 0.0, 12345.678),
)


@pytest.mark.parametrize("suffix", [".toml", ".json"])
@pytest.mark.parametrize("scenario", [*SCENARIOS.values(), CUSTOM], ids=lambda s: s.name[:8])
def test_file_round_trip(tmp_path, suffix, scenario):
    path = save_scenario(scenario, tmp_path / f"scn{suffix}")
    assert load_scenario(path) == scenario
    assert Scenario.from_dict(json.loads(json.dumps(scenario.to_dict()))) == scenario


def test_load_minimal_toml_and_json(tmp_path):
    (tmp_path / "lab.toml").write_text(
        "disturbance_std = 0.01\nmeasurement_noise_std = [0, 0, 0.01, 0, 0]\n"
        "[param_spread]\nM = 0.2\n",
        encoding="utf-8",
    )
    sc = load_scenario(tmp_path / "lab.toml")
    assert sc.name == "lab" and sc.disturbance_std == (0.01, 0.01)
    assert sc.param_spread == ParamSpread(M=0.2) and sc.disturbance_bound is None
    (tmp_path / "lab.json").write_text(json.dumps({"name": "x", "param_spread": {"a": 0.1}}))
    assert load_scenario(tmp_path / "lab.json") == Scenario(name="x", param_spread={"a": 0.1})
    assert set(PAPER.to_dict()) == set(scenario_keys())


BAD_FILES = [
    # (file name, contents, words the message must contain)
    ("unknown.toml", "noise = 0.1\n", ["unknown.toml", "'noise'", "measurement_noise_std"]),
    ("unknown.json", '{"param_spread": {"mass": 0.1}}', ["unknown.json", "'mass'", "Iz"]),
    (
        "neg.toml",
        "measurement_noise_std = [0.1, -0.1, 0, 0, 0]\n",
        ["neg.toml", "measurement_noise_std[1]", "negative"],
    ),
    ("neg.json", '{"disturbance_std": -1}', ["neg.json", "disturbance_std", "negative"]),
    ("wide.toml", "[param_spread]\nM = 1.0\n", ["wide.toml", "param_spread.M", "0 <= w < 1"]),
    ("wide.json", '{"param_spread": {"a": 2}}', ["wide.json", "param_spread.a", "0 <= w < 1"]),
    ("type.toml", 'disturbance_cutoff = "fast"\n', ["type.toml", "disturbance_cutoff", "str"]),
    (
        "type.json",
        '{"initial_offset_std": [0, 0, true, 0, 0]}',
        ["type.json", "initial_offset_std[2]", "bool"],
    ),
    ("table.toml", "param_spread = 0.2\n", ["table.toml", "param_spread", "table"]),
    (
        "length.toml",
        "measurement_noise_std = [0.1]\n",
        ["length.toml", "measurement_noise_std", "1 values"],
    ),
    ("nan.json", '{"disturbance_bias": NaN}', ["nan.json", "disturbance_bias", "finite"]),
    ("syntax.toml", "measurement_noise_std = [\n", ["syntax.toml", "not valid TOML"]),
    ("syntax.json", "{", ["syntax.json", "not valid JSON"]),
    ("array.json", "[1, 2]", ["array.json", "expected a table"]),
    ("scn.yaml", "name: x\n", ["scn.yaml", "extension", ".toml"]),
]


@pytest.mark.parametrize(("fname", "text", "needles"), BAD_FILES, ids=[b[0] for b in BAD_FILES])
def test_bad_files_raise(tmp_path, fname, text, needles):
    path = tmp_path / fname
    path.write_text(text, encoding="utf-8")
    with pytest.raises(ValueError) as info:
        load_scenario(path)
    for needle in needles:
        assert needle in str(info.value), (needle, str(info.value))


def test_missing_file_raises(tmp_path):
    with pytest.raises(ValueError, match=r"missing\.toml.*cannot read"):
        load_scenario(tmp_path / "missing.toml")


nonneg = st.floats(min_value=0.0, max_value=1e6, allow_nan=False, allow_infinity=False)
spread = st.floats(min_value=0.0, max_value=0.999999, allow_nan=False)


@settings(max_examples=60, deadline=None)
@given(
    name=st.text(max_size=20),
    description=st.text(max_size=40),
    spreads=st.lists(spread, min_size=7, max_size=7),
    wheels=st.lists(nonneg, min_size=4, max_size=4),
    bound=st.none() | st.lists(nonneg, min_size=2, max_size=2),
    cutoff=st.floats(min_value=1e-6, max_value=1e6),
    noise=st.lists(nonneg, min_size=5, max_size=5),
    offset=st.lists(nonneg, min_size=5, max_size=5),
)
def test_toml_and_json_text_round_trip(
    name, description, spreads, wheels, bound, cutoff, noise, offset
):
    sc = Scenario(
        name=name,
        description=description,
        param_spread=dict(zip(RobotParams.field_names(), spreads)),
        disturbance_bias=wheels[:2],
        disturbance_std=wheels[2:],
        disturbance_bound=bound,
        disturbance_cutoff=cutoff,
        measurement_noise_std=noise,
        initial_offset_std=offset,
    )
    assert Scenario.from_dict(tomllib.loads(_to_toml(sc))) == sc
    assert Scenario.from_dict(json.loads(json.dumps(sc.to_dict()))) == sc

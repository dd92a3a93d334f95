"""Hypothesis properties of the paper's fuzzy engine (exact path, float64 unless noted).

Monotonicity: Table I is monotone (non-increasing along rows and columns), but the
paper's min-AND / min-implication / max / centroid surface is *not* monotone: where two
neighbouring rules share a consequent (e.g. (NB, NB) and (NM, NB) are both PB), the
common set's clip level max(mu_NB(s), mu_NM(s)) dips to 1/2 between the peaks, its clipped
shape widens towards the centre and the centroid moves the "wrong" way. That is a
property of Mamdani min-max-centroid inference (checked against scikit-fuzzy below), not
of this implementation. What holds instead, and is tested:

* for s1 <= s2, u(s2, sdot) - u(s1, sdot) <= 0.031 (largest rebound found: 0.03014,
  from s = -0.833 to s = -0.712 at sdot = -0.955), the same in sdot (Table I is
  symmetric, so u(s, sdot) = u(sdot, s));
* the product variants (prod AND + prod implication, with max or sum; and min AND +
  prod implication + sum) are monotone.
"""

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from wmrjax.fuzzy import U_MAX, paper_engine  # noqa: E402

PAPER = paper_engine()
EXACT = jax.jit(PAPER.__call__)
SMOOTH = jax.jit(PAPER.smooth)
REBOUND_BOUND = 0.031

coord = st.floats(-1.5, 1.5, allow_nan=False)
# breakpoints are where bugs hide: mix them in
breaks = st.sampled_from([-1.0, -5 / 6, -2 / 3, -0.5, -1 / 3, -1 / 6, 0.0, 1 / 6, 1 / 3, 0.5,
                          2 / 3, 5 / 6, 1.0])
value = st.one_of(coord, breaks)
huge = st.floats(-1e30, 1e30, allow_nan=False, allow_infinity=False)
SETTINGS = settings(max_examples=150, deadline=None, derandomize=True)


def u(s, d, f=EXACT):
    return float(f(jnp.float64(s), jnp.float64(d)))


@SETTINGS
@given(value, value)
def test_odd_symmetry(s, d):
    assert abs(u(-s, -d) + u(s, d)) <= 1e-12


@SETTINGS
@given(value, value)
def test_bounded_by_pb_centroid(s, d):
    assert abs(u(s, d)) <= U_MAX + 1e-12


def test_origin_and_corners():
    assert abs(u(0.0, 0.0)) <= 1e-15
    # only (NB, NB) -> PB fires: the centroid of the half triangle PB, 8/9
    assert abs(u(-1.0, -1.0) - 8 / 9) <= 1e-12
    assert abs(u(-1e6, -3.0) - 8 / 9) <= 1e-12
    assert abs(u(1.0, 1.0) + 8 / 9) <= 1e-12


@SETTINGS
@given(value, value, value)
def test_rebound_in_s_is_bounded(s1, s2, d):
    s1, s2 = min(s1, s2), max(s1, s2)
    assert u(s2, d) - u(s1, d) <= REBOUND_BOUND


@SETTINGS
@given(value, value, value)
def test_rebound_in_sdot_is_bounded(d1, d2, s):
    d1, d2 = min(d1, d2), max(d1, d2)
    assert u(s, d2) - u(s, d1) <= REBOUND_BOUND


def test_paper_surface_is_not_monotone():
    """The counterexample, confirmed against the scikit-fuzzy oracle."""
    fuzz = pytest.importorskip("skfuzzy")
    lo, hi, d = -0.833, -0.7115, -0.955
    assert u(hi, d) - u(lo, d) > 0.03  # increases with s although Table I is monotone
    U = np.linspace(-1.0, 1.0, 200_001)
    peaks = np.linspace(-1.0, 1.0, 7)
    mfs = [fuzz.trimf(U, [p - 1 / 3, p, p + 1 / 3]) for p in peaks]

    def mu(x):
        return [max(0.0, 1.0 - abs(x - p) * 3.0) for p in peaks]

    def oracle(s, d):
        ms, md = mu(s), mu(d)
        agg = np.zeros_like(U)
        for i in range(7):
            for j in range(7):
                w = min(ms[i], md[j])
                if w > 0:
                    agg = np.fmax(agg, np.fmin(w, mfs[PAPER.rules[i][j]]))
        return fuzz.defuzz(U, agg, "centroid")

    assert oracle(hi, d) - oracle(lo, d) > 0.03
    assert abs(oracle(hi, d) - u(hi, d)) < 1e-6


@pytest.mark.parametrize(
    "kw",
    [
        {"and_op": "prod", "implication": "prod"},
        {"and_op": "prod", "implication": "prod", "aggregation": "sum"},
        {"implication": "prod", "aggregation": "sum"},
    ],
)
def test_product_variants_are_monotone(kw):
    f = jax.jit(paper_engine(**kw).__call__)

    @SETTINGS
    @given(value, value, value)
    def check(a, b, c):
        a, b = min(a, b), max(a, b)
        assert u(b, c, f) <= u(a, c, f) + 1e-12
        assert u(c, b, f) <= u(c, a, f) + 1e-12

    check()


@SETTINGS
@given(huge, huge)
def test_no_nan_huge_inputs_float64(s, d):
    for f in (EXACT, SMOOTH):
        out = float(f(jnp.float64(s), jnp.float64(d)))
        assert np.isfinite(out) and abs(out) <= U_MAX + 1e-12


@SETTINGS
@given(huge, huge)
def test_no_nan_huge_inputs_float32(s, d):
    for f in (EXACT, SMOOTH):
        out = f(jnp.float32(s), jnp.float32(d))
        assert out.dtype == jnp.float32
        assert np.isfinite(float(out)) and abs(float(out)) <= U_MAX + 1e-6


def test_extreme_values_both_dtypes():
    vals = [-1e30, -1e6, -1.0, 0.0, 1.0, 1e6, 1e30]
    for dt in (jnp.float32, jnp.float64):
        s, d = np.meshgrid(vals, vals)
        for f in (EXACT, SMOOTH):
            out = np.asarray(f(jnp.asarray(s, dt), jnp.asarray(d, dt)))
            assert np.all(np.isfinite(out))

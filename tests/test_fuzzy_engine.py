"""The exact engine: API, transformations, dtypes, fast path vs general path, validation."""

import jax

jax.config.update("jax_enable_x64", True)

import functools  # noqa: E402

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from wmrjax.fuzzy import (  # noqa: E402
    LABELS,
    PAPER_RULE_LABELS,
    PAPER_RULES,
    U_MAX,
    FuzzySet,
    FuzzyVariable,
    MamdaniEngine,
    paper_engine,
    paper_variable,
    trapezoid,
    triangle,
    uniform_triangles,
)

PAPER = paper_engine()
_G_POS = np.union1d(np.round(np.linspace(0, 1.2, 25), 12), [1 / 6, 1 / 3, 2 / 3, 5 / 6])
G = np.union1d(-_G_POS, _G_POS)  # mirror-symmetric grid with every breakpoint
S, D = (jnp.asarray(a) for a in np.meshgrid(G, G, indexing="ij"))


# ------------------------------------------------------------------------------ paper


def test_paper_table_and_sets():
    assert PAPER_RULE_LABELS[0] == ("PB", "PB", "PM", "PM", "PS", "PS", "Z")
    assert PAPER_RULE_LABELS[6] == ("Z", "NS", "NS", "NM", "NM", "NB", "NB")
    assert PAPER.rule_table.shape == (7, 7)
    assert np.array_equal(PAPER.rule_table, np.asarray(PAPER_RULES))
    t = PAPER.rule_table
    assert np.array_equal(t, t.T)  # symmetric in (s, sdot)
    assert np.array_equal(t[::-1, ::-1], 6 - t)  # odd
    assert np.all(np.diff(t, axis=0) <= 0) and np.all(np.diff(t, axis=1) <= 0)
    v = paper_variable("s")
    assert v.names == LABELS
    peaks = [s.b for s in v.sets]
    np.testing.assert_allclose(peaks, np.linspace(-1, 1, 7), atol=1e-15)
    assert v.sets[0].a == -4 / 3 and v.sets[-1].d == 4 / 3
    assert PAPER.structured  # the fast closed form applies
    assert (PAPER.and_op, PAPER.implication, PAPER.aggregation, PAPER.defuzzification) == (
        "min", "min", "max", "centroid")


def test_paper_known_values():
    # a single rule at full strength: the centroid of its (truncated) output set
    for i, p in enumerate(np.linspace(-1, 1, 7)):
        for j, q in enumerate(np.linspace(-1, 1, 7)):
            k = PAPER_RULES[i][j]
            want = {0: -8 / 9, 6: 8 / 9}.get(k, -1 + k / 3)
            assert abs(float(PAPER(p, q)) - want) < 1e-12
    assert abs(float(PAPER(-1.0, -1.0)) - U_MAX) < 1e-15
    # saturation: far outside equals the universe end
    assert float(PAPER(-1e9, 0.3)) == float(PAPER(-1.0, 0.3))


def test_variants_are_distinct_engines():
    e = paper_engine(implication="prod", aggregation="sum")
    assert (e.implication, e.aggregation) == ("prod", "sum")
    assert e != PAPER and hash(e) != hash(PAPER)
    assert paper_engine() is PAPER  # cached
    assert paper_engine() == MamdaniEngine(PAPER.inputs, PAPER.output, PAPER_RULE_LABELS)


# ----------------------------------------------------------------------- transformations


def test_jit_equals_eager():
    s, d = S[::6, ::6], D[::6, ::6]
    for e in (PAPER, paper_engine(implication="prod"), paper_engine(defuzzification="bisector")):
        np.testing.assert_allclose(np.asarray(jax.jit(e.__call__)(s, d)), np.asarray(e(s, d)),
                                   rtol=0, atol=1e-14)


def test_vmap_equals_loop():
    s, d = S[::10, 3], D[::10, 3]
    f = jax.jit(PAPER.__call__)
    v = jax.vmap(PAPER.__call__)(s, d)
    loop = np.asarray([float(f(a, b)) for a, b in zip(s, d)])
    np.testing.assert_allclose(np.asarray(v), loop, rtol=0, atol=1e-15)
    vs = jax.vmap(PAPER.smooth, in_axes=(0, None))(s, 0.2)
    np.testing.assert_allclose(np.asarray(vs), np.asarray(PAPER.smooth(s, 0.2)), atol=1e-15)


def test_broadcasting_and_shapes():
    assert PAPER(0.1, 0.2).shape == ()
    assert PAPER(jnp.zeros((3, 1)), jnp.zeros((4,))).shape == (3, 4)
    assert PAPER(jnp.zeros((2, 3, 5)), 0.5).shape == (2, 3, 5)
    a = PAPER(S[:, :1], D[:1, :])  # (n, 1) x (1, n) == the full grid
    np.testing.assert_allclose(np.asarray(a), np.asarray(PAPER(S, D)), atol=1e-15)
    with pytest.raises(ValueError, match="takes 2 inputs"):
        PAPER(0.1)


def test_dtypes():
    s32 = jnp.asarray(S, jnp.float32)
    d32 = jnp.asarray(D, jnp.float32)
    out32 = jax.jit(PAPER.__call__)(s32, d32)
    assert out32.dtype == jnp.float32
    assert PAPER(S, D).dtype == jnp.float64
    assert float(jnp.max(jnp.abs(out32 - PAPER(S, D)))) < 2e-6
    assert PAPER(0, 1).dtype == jnp.float64  # ints -> default float
    assert PAPER.smooth(s32, d32).dtype == jnp.float32
    assert jax.jit(PAPER.smooth)(s32, d32).dtype == jnp.float32


def test_engine_is_hashable_static_argument():
    @functools.partial(jax.jit, static_argnums=0)
    def f(engine, s, d):
        return engine(s, d)

    a = f(PAPER, 0.3, -0.2)
    b = f(paper_engine(), 0.3, -0.2)
    assert float(a) == float(b) == float(PAPER(0.3, -0.2))
    rebuilt = MamdaniEngine(PAPER.inputs, PAPER.output, PAPER.rule_table)
    assert rebuilt == PAPER and hash(rebuilt) == hash(PAPER)
    with pytest.raises(AttributeError):
        PAPER.and_op = "prod"  # frozen


def test_levels_and_aggregated_membership():
    lv = PAPER.levels(-0.8, 0.1)
    assert lv.shape == (7,)
    np.testing.assert_allclose(float(jnp.sum(lv > 0)), 2.0)
    u = jnp.linspace(-1, 1, 5)
    F = PAPER.aggregated_membership(u, 0.0, 0.0)
    np.testing.assert_allclose(np.asarray(F), [0, 0, 1, 0, 0], atol=1e-15)


# --------------------------------------------------------------- fast vs general path


@pytest.mark.parametrize(
    "kw",
    [{}, {"implication": "prod"}, {"aggregation": "sum"}, {"and_op": "prod"},
     {"implication": "prod", "aggregation": "sum"}, {"and_op": "prod", "implication": "prod"}],
)
def test_fast_path_equals_general_path(kw):
    e = paper_engine(**kw)
    assert e.structured
    fast = jax.jit(e.__call__)(S, D)
    general = jax.jit(functools.partial(e.evaluate, path="general"))(S, D)
    assert float(jnp.max(jnp.abs(fast - general))) < 1e-13


def _random_partition(rng, name, lo, hi, n, trapezoids):
    """Sorted sets with random vertices (consecutive ones may overlap a lot)."""
    c = np.sort(rng.uniform(lo, hi, n))
    c = np.maximum.accumulate(c + np.arange(n) * 1e-3)
    sets = []
    for i, ci in enumerate(c):
        wl, wr = rng.uniform(0.05, 0.6, 2) * (hi - lo) / n * 3
        core = rng.uniform(0, 0.3) * (hi - lo) / n if trapezoids else 0.0
        lo_c, hi_c = ci - core / 2, ci + core / 2
        sets.append((f"{name}{i}", lo_c - wl, lo_c, hi_c, hi_c + wr))
    # make every vertex sequence non-decreasing (sortedness requirement)
    arr = np.maximum.accumulate(np.asarray([s[1:] for s in sets]), axis=0)
    return FuzzyVariable(name, lo, hi, tuple(FuzzySet(s[0], *row) for s, row in zip(sets, arr)))


@pytest.mark.parametrize("seed", range(4))
def test_random_engines_fast_equals_general(seed):
    rng = np.random.default_rng(seed)
    x1 = _random_partition(rng, "a", -1.0, 1.0, 4, True)
    x2 = _random_partition(rng, "b", 0.0, 2.0, 3, False)
    out = _random_partition(rng, "y", -2.0, 3.0, 5, seed % 2 == 0)
    rules = rng.integers(-1, 5, size=(4, 3))
    pts = rng.uniform(-0.2, 2.2, size=(200, 2)) + np.array([-1.0, 0.0])
    for impl in ("min", "prod"):
        for agg in ("max", "sum"):
            e = MamdaniEngine((x1, x2), out, rules, implication=impl, aggregation=agg)
            general = jax.jit(functools.partial(e.evaluate, path="general"))(pts[:, 0], pts[:, 1])
            assert bool(jnp.all(jnp.isfinite(general)))
            if e.structured:
                fast = jax.jit(e.__call__)(pts[:, 0], pts[:, 1])
                assert float(jnp.max(jnp.abs(fast - general))) < 1e-12


def test_two_overlap_detection():
    assert PAPER.structured
    y = FuzzyVariable("y", 0.0, 1.0, (triangle("a", -0.5, 0.0, 0.6), triangle("b", 0.2, 0.5, 0.8),
                                      triangle("c", 0.4, 1.0, 1.5)))
    e = MamdaniEngine((paper_variable("s"),), y, [0, 0, 1, 1, 1, 2, 2])
    assert not e.structured  # a and c overlap on (0.4, 0.6)
    assert MamdaniEngine((paper_variable("s"),), y, [0, 0, 1, 1, 1, 2, 2],
                         aggregation="sum").structured
    with pytest.raises(ValueError, match="structured path needs"):
        e.evaluate(0.0, path="structured")


# ----------------------------------------------------------------- other defuzzifiers


def test_weighted_average_and_empty_aggregate():
    e = paper_engine(defuzzification="weighted_average")
    assert abs(float(e(-1.0, -1.0)) - 1.0) < 1e-15  # peak of PB
    assert abs(float(e(0.0, 0.0))) < 1e-15
    lv = np.asarray(e.levels(-0.5, 0.0))
    peaks = np.linspace(-1, 1, 7)
    assert abs(float(e(-0.5, 0.0)) - lv @ peaks / lv.sum()) < 1e-15
    # an engine where nothing fires at 0: every defuzzifier returns the midpoint; at -1
    # only "lo" fires fully: a half triangle falling from 2 to 3 on the universe [2, 4]
    x = uniform_triangles("x", -1.0, 1.0, ["n", "z", "p"])
    y = uniform_triangles("y", 2.0, 4.0, ["lo", "mid", "hi"])
    for dz in ("centroid", "bisector", "mom", "weighted_average"):
        e2 = MamdaniEngine((x,), y, [0, -1, 2], defuzzification=dz)
        assert float(e2(0.0)) == 3.0
        assert abs(float(e2(-1.0)) - {"centroid": 2 + 1 / 3, "bisector": 2 + (1 - np.sqrt(0.5)),
                                       "mom": 2.0, "weighted_average": 2.0}[dz]) < 1e-12


def test_bisector_and_mom_simple_cases():
    b = paper_engine(defuzzification="bisector")
    m = paper_engine(defuzzification="mom")
    assert abs(float(b(0.0, 0.0))) < 1e-15 and abs(float(m(0.0, 0.0))) < 1e-15
    # PB alone (half triangle on [2/3, 1]): bisector where the area splits in half
    assert abs(float(b(-1.0, -1.0)) - (2 / 3 + (1 / 3) * np.sqrt(0.5))) < 1e-12
    assert abs(float(m(-1.0, -1.0)) - 1.0) < 1e-15
    out = jax.jit(b.__call__)(S, D)
    assert bool(jnp.all(jnp.abs(out) <= 1.0))
    np.testing.assert_allclose(np.asarray(out), -np.asarray(out)[::-1, ::-1], atol=1e-12)


# --------------------------------------------------------------------------- validation


def test_validation_messages():
    with pytest.raises(ValueError, match=r"a <= b <= c <= d"):
        trapezoid("x", 0.0, 2.0, 1.0, 3.0)
    with pytest.raises(ValueError, match="positive width"):
        triangle("x", 1.0, 1.0, 1.0)
    with pytest.raises(ValueError, match="finite"):
        triangle("x", 0.0, float("nan"), 1.0)
    with pytest.raises(ValueError, match="sorted"):
        FuzzyVariable("v", 0.0, 1.0, (triangle("b", 0.3, 0.6, 0.9), triangle("a", 0.0, 0.2, 0.4)))
    with pytest.raises(ValueError, match="unique"):
        FuzzyVariable("v", 0.0, 1.0, (triangle("a", 0.0, 0.2, 0.4), triangle("a", 0.3, 0.6, 0.9)))
    with pytest.raises(ValueError, match="lo < hi"):
        FuzzyVariable("v", 1.0, 1.0, (triangle("a", 0.0, 0.2, 0.4),))
    with pytest.raises(ValueError, match="does not meet the universe"):
        FuzzyVariable("v", 0.0, 1.0, (triangle("a", 2.0, 3.0, 4.0),))
    v = paper_variable("s")
    with pytest.raises(ValueError, match=r"shape \(7, 6\).*\(7, 7\)"):
        MamdaniEngine((v, v), v, np.zeros((7, 6), int))
    with pytest.raises(ValueError, match=r"out of range: allowed are 0\.\.6"):
        MamdaniEngine((v, v), v, np.full((7, 7), 7))
    with pytest.raises(ValueError, match="not an output set name"):
        MamdaniEngine((v, v), v, np.full((7, 7), "PL"))
    with pytest.raises(ValueError, match=r"and_op must be one of \('min', 'prod'\)"):
        MamdaniEngine((v, v), v, PAPER_RULES, and_op="max")
    with pytest.raises(ValueError, match="implication must be one of"):
        paper_engine(implication="lukasiewicz")
    with pytest.raises(ValueError, match="aggregation must be one of"):
        paper_engine(aggregation="prob")
    with pytest.raises(ValueError, match="defuzzification must be one of"):
        paper_engine(defuzzification="lom")
    with pytest.raises(ValueError, match="path must be one of"):
        PAPER.evaluate(0.0, 0.0, path="fast")
    with pytest.raises(ValueError, match="temperature must be a scalar"):
        PAPER.smooth(0.0, 0.0, temperature=jnp.ones(3))


def test_rule_table_by_names_and_none():
    v = uniform_triangles("x", 0.0, 1.0, ["lo", "hi"])
    e = MamdaniEngine((v,), v, ["hi", None])
    assert e.rules == (1, -1)
    assert abs(float(e(0.0)) - (1 - 1 / 3)) < 1e-12  # half triangle "hi" on [0, 1]
    assert float(e(1.0)) == 0.5  # no rule fires

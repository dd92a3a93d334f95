"""The exact engine against a scikit-fuzzy oracle (test-only dependency).

The oracle builds the same inference with scikit-fuzzy's memberships on a fine sampled
universe: inputs through ``fuzz.interp_membership`` on a universe that contains every
set vertex (so the interpolation is exact), outputs as ``fuzz.trimf``/``fuzz.trapmf`` on
200001 points (plus the set vertices), ``np.fmin``/``np.fmax`` (or ``*``/``+``) for the
implication and aggregation, and skfuzzy's centroid formula (exact for the piecewise-
linear interpolant of the samples). ``fuzz.defuzz(x, mf, "centroid")`` is a Python loop
over the samples (~0.15 s per call), so the grid uses a vectorised copy of the very same
formula, checked here against ``fuzz.defuzz`` itself on a sample of points. The sampling
error of the oracle is O(h^2) per kink of the aggregate (h = 1e-5): ~1e-10.
"""

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

fuzz = pytest.importorskip("skfuzzy")

from wmrjax.fuzzy import (  # noqa: E402
    FuzzyVariable,
    MamdaniEngine,
    paper_engine,
    trapezoid,
    triangle,
)

N_UNIVERSE = 200_001


def _universe(var, n):
    verts = [v for s in var.sets for v in s.vertices if var.lo <= v <= var.hi]
    return np.union1d(np.linspace(var.lo, var.hi, n), verts)


def _mf(x, s):
    if s.is_triangle:
        return fuzz.trimf(x, [s.a, s.b, s.d])
    return fuzz.trapmf(x, [s.a, s.b, s.c, s.d])


class Oracle:
    """scikit-fuzzy reimplementation of an engine (see the module docstring)."""

    def __init__(self, engine, n=N_UNIVERSE):
        self.e = engine
        self.in_u = [_universe(v, 20_001) for v in engine.inputs]
        self.in_mf = [[_mf(u, s) for s in v.sets] for u, v in zip(self.in_u, engine.inputs)]
        self.U = _universe(engine.output, n)
        self.out_mf = [_mf(self.U, s) for s in engine.output.sets]
        self.rt = engine.rule_table

    def aggregate(self, point):
        e = self.e
        mus = []
        for k, (var, x) in enumerate(zip(e.inputs, point)):
            xc = float(np.clip(x, var.lo, var.hi))
            mus.append([float(fuzz.interp_membership(self.in_u[k], mf, xc))
                        for mf in self.in_mf[k]])
        agg = np.zeros_like(self.U)
        for idx in np.ndindex(self.rt.shape):
            j = self.rt[idx]
            if j < 0:
                continue
            ws = [mus[k][i] for k, i in enumerate(idx)]
            w = min(ws) if e.and_op == "min" else float(np.prod(ws))
            if w == 0.0:
                continue  # contributes nothing under either implication/aggregation
            imp = np.fmin(w, self.out_mf[j]) if e.implication == "min" else w * self.out_mf[j]
            agg = np.fmax(agg, imp) if e.aggregation == "max" else agg + imp
        return agg

    def centroid(self, points):
        out = []
        x = self.U
        for p in points:
            y = self.aggregate(p)
            out.append(sk_centroid(x, y) if y.sum() > 0 else self.e.output.midpoint)
        return np.asarray(out)


def sk_centroid(x, y):
    """Vectorised ``skfuzzy.defuzzify.centroid`` (same per-segment moment formula)."""
    L = np.diff(x)
    y1, y2 = y[:-1], y[1:]
    area = np.sum(0.5 * L * (y1 + y2))
    mom = np.sum(L * (x[:-1] * (2 * y1 + y2) + x[1:] * (y1 + 2 * y2)) / 6.0)
    return mom / area


def grid_points(var_lo=-1.2, var_hi=1.2, n=41, extra=()):
    g = np.union1d(np.linspace(var_lo, var_hi, n), np.asarray(extra, dtype=float))
    S, D = np.meshgrid(g, g, indexing="ij")
    return S.ravel(), D.ravel()


# every breakpoint of the paper's inputs (peaks, midpoints where two sets are 1/2) and
# values beyond the universe (saturation)
PAPER_BREAKS = [-5.0, -1.0, -5 / 6, -2 / 3, -0.5, -1 / 3, -1 / 6, 0.0, 1 / 6, 1 / 3,
                0.5, 2 / 3, 5 / 6, 1.0, 5.0]


def test_sk_centroid_copy_matches_fuzz_defuzz():
    e = paper_engine()
    orc = Oracle(e)
    for p in [(0.1, -0.35), (-0.9, 0.2), (0.5, 0.5), (1 / 3, -1 / 6)]:
        y = orc.aggregate(p)
        assert abs(sk_centroid(orc.U, y) - fuzz.defuzz(orc.U, y, "centroid")) < 1e-12


@pytest.mark.parametrize(
    "kw, n",
    [
        ({}, 41),  # the paper's engine: min AND, min implication, max, centroid
        ({"implication": "prod", "aggregation": "sum"}, 21),
        ({"and_op": "prod", "implication": "prod"}, 21),
        ({"aggregation": "sum"}, 21),
    ],
)
def test_paper_engine_centroid_vs_skfuzzy(kw, n):
    e = paper_engine(**kw)
    s, d = grid_points(n=n, extra=PAPER_BREAKS)
    ref = Oracle(e).centroid(zip(s, d))
    got = np.asarray(jax.jit(e.__call__)(jnp.asarray(s), jnp.asarray(d)))
    err = np.max(np.abs(got - ref))
    assert err <= 1e-6, err


def test_paper_engine_bisector_vs_skfuzzy():
    """Bisector against ``fuzz.defuzz(..., 'bisector')`` itself (a Python loop).

    Looser bound (1e-5): skfuzzy accumulates the area over 2e5 segments sequentially and
    the bisector moves by (area error) / F(z), which is large where the membership at the
    bisector is small; our value is exact for the true polygon.
    """
    e = paper_engine(defuzzification="bisector")
    orc = Oracle(e)
    rng = np.random.default_rng(0)
    pts = [(-0.45, 0.1), (0.0, 0.0), (1 / 3, -2 / 3), (-1.0, -1.0), (0.9, -0.2)]
    pts += [tuple(p) for p in rng.uniform(-1.2, 1.2, size=(10, 2))]
    ref = np.asarray([fuzz.defuzz(orc.U, orc.aggregate(p), "bisector") for p in pts])
    got = np.asarray(e(jnp.asarray([p[0] for p in pts]), jnp.asarray([p[1] for p in pts])))
    assert np.max(np.abs(got - ref)) <= 1e-5


def test_paper_engine_mom_vs_skfuzzy():
    """Mean of maxima: skfuzzy averages the grid points at the maximum, so its value is
    only known to within a grid spacing (1e-5).

    MOM jumps where two sets tie for the maximum, e.g. at (0.5, 0.5) NS and NM are both
    clipped at 1/2: the maximising set is the union of both plateaus, [-5/6, -1/6], mean
    -1/2. skfuzzy's grades there differ by one ulp, so it sees NM alone (-2/3). Ties are
    therefore checked separately, not against skfuzzy.
    """
    e = paper_engine(defuzzification="mom")
    assert abs(float(e(0.5, 0.5)) + 0.5) < 1e-12
    orc = Oracle(e)
    rng = np.random.default_rng(1)
    pts = [(-0.45, 0.1), (0.0, 0.0), (1 / 3, -2 / 3), (-1.0, -1.0), (0.55, 0.4)]
    pts += [tuple(p) for p in rng.uniform(-1.2, 1.2, size=(10, 2))]
    ref = np.asarray([fuzz.defuzz(orc.U, orc.aggregate(p), "mom") for p in pts])
    got = np.asarray(e(jnp.asarray([p[0] for p in pts]), jnp.asarray([p[1] for p in pts])))
    assert np.max(np.abs(got - ref)) <= 2e-5


# ---------------------------------------------------------------------------- general


def general_engine(implication="min", aggregation="max", and_op="min", output=None):
    """3 inputs (3, 4 and 2 sets; trapezoids, vertical edges, shoulders), 5 trapezoidal
    output sets where three overlap at a time (so the general centroid path is used),
    and a random rule table with some -1 (no rule) entries."""
    x1 = FuzzyVariable("x1", -2.0, 2.0, (
        trapezoid("L", -3.0, -2.0, -1.0, 0.0),
        triangle("M", -1.0, 0.0, 1.0),
        trapezoid("H", 0.0, 1.0, 2.0, 3.0),
    ))
    x2 = FuzzyVariable("x2", 0.0, 10.0, (
        trapezoid("A", 0.0, 0.0, 2.0, 4.0),
        triangle("B", 2.0, 4.0, 6.0),
        triangle("C", 4.0, 6.5, 8.0),
        trapezoid("D", 6.0, 8.0, 10.0, 10.0),
    ))
    x3 = FuzzyVariable("x3", -1.0, 1.0, (
        triangle("lo", -2.0, -1.0, 0.5),
        triangle("hi", -0.5, 1.0, 2.0),
    ))
    if output is None:
        output = FuzzyVariable("y", 0.0, 1.0, (
            trapezoid("y0", -0.2, 0.0, 0.1, 0.4),
            trapezoid("y1", 0.05, 0.2, 0.3, 0.6),
            triangle("y2", 0.2, 0.5, 0.8),
            trapezoid("y3", 0.4, 0.7, 0.8, 0.95),
            trapezoid("y4", 0.6, 0.9, 1.0, 1.2),
        ))
    rng = np.random.default_rng(42)
    rules = rng.integers(0, len(output.sets), size=(3, 4, 2))
    rules[rng.random(rules.shape) < 0.2] = -1
    rules[1, 1, :] = -1  # (M, B, *): no rule -> empty aggregate near x1=0, x2=4
    return MamdaniEngine((x1, x2, x3), output, rules, and_op=and_op,
                         implication=implication, aggregation=aggregation)


def _general_points():
    rng = np.random.default_rng(7)
    pts = np.stack([rng.uniform(-2.5, 2.5, 60), rng.uniform(-1, 11, 60),
                    rng.uniform(-1.2, 1.2, 60)], axis=-1)
    fixed = np.array([[0.0, 4.0, 0.0], [-1.0, 2.0, -0.5], [1.0, 6.5, 0.5],
                      [2.0, 10.0, 1.0], [-2.0, 0.0, -1.0], [0.5, 3.0, 0.25]])
    return np.concatenate([pts, fixed])


@pytest.mark.parametrize(
    "implication, aggregation, and_op",
    [("min", "max", "min"), ("prod", "sum", "prod"), ("min", "sum", "min"),
     ("prod", "max", "min")],
)
def test_general_rule_base_vs_skfuzzy(implication, aggregation, and_op):
    e = general_engine(implication, aggregation, and_op)
    assert e.structured == (aggregation == "sum")  # three output sets overlap
    pts = _general_points()
    ref = Oracle(e).centroid(pts)
    got = np.asarray(e(*(jnp.asarray(pts[:, k]) for k in range(3))))
    assert np.max(np.abs(got - ref)) <= 1e-6
    # the (M, B, *) cell has no rule: at x1=0, x2=4 nothing fires -> universe midpoint
    assert float(e(0.0, 4.0, 0.0)) == 0.5


def two_overlap_trapezoids():
    """Trapezoids overlapping plateau-on-ramp (not a Ruspini partition), two at a time."""
    return FuzzyVariable("y", 0.0, 1.0, (
        trapezoid("a", 0.0, 0.0, 0.3, 0.5),
        trapezoid("b", 0.2, 0.4, 0.6, 0.8),
        trapezoid("c", 0.6, 0.7, 0.8, 0.9),
        trapezoid("d", 0.8, 0.95, 1.0, 1.0),
    ))


@pytest.mark.parametrize("implication", ["min", "prod"])
def test_structured_trapezoid_output_vs_skfuzzy(implication):
    e = general_engine(implication, "max", output=two_overlap_trapezoids())
    assert e.structured
    pts = _general_points()
    ref = Oracle(e).centroid(pts)
    xs = [jnp.asarray(pts[:, k]) for k in range(3)]
    got = np.asarray(e(*xs))
    assert np.max(np.abs(got - ref)) <= 1e-6
    assert np.max(np.abs(got - np.asarray(e.evaluate(*xs, path="general")))) <= 1e-12

"""The smooth variant: convergence to the exact surface, documented bounds, gradients."""

import functools
import itertools

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from wmrjax.fuzzy import (  # noqa: E402
    DEFAULT_TEMPERATURE,
    DOCUMENTED_DEVIATION,
    FuzzyVariable,
    MamdaniEngine,
    _smooth,
    paper_engine,
    trapezoid,
    triangle,
)

PAPER = paper_engine()
BREAKS = [-1.0, -5 / 6, -2 / 3, -0.5, -1 / 3, -1 / 6, 0.0, 1 / 6, 1 / 3, 0.5, 2 / 3, 5 / 6, 1.0]
GRID = np.union1d(np.linspace(-1.2, 1.2, 241), BREAKS)
S, D = (jnp.asarray(a) for a in np.meshgrid(GRID, GRID, indexing="ij"))


def _smooth_fn(engine):
    return jax.jit(lambda s, d, t: engine.smooth(s, d, temperature=t))


def max_dev(engine, taus, s=S, d=D):
    exact = jax.jit(engine.__call__)(s, d)
    f = _smooth_fn(engine)
    return [float(jnp.max(jnp.abs(f(s, d, t) - exact))) for t in taus]


def test_documented_deviation_bounds():
    assert DEFAULT_TEMPERATURE in DOCUMENTED_DEVIATION
    taus = sorted(DOCUMENTED_DEVIATION)
    for tau, dev in zip(taus, max_dev(PAPER, taus)):
        assert dev <= DOCUMENTED_DEVIATION[tau], (tau, dev)


def test_default_temperature_is_used():
    a = PAPER.smooth(S[::10, ::10], D[::10, ::10])
    b = PAPER.smooth(S[::10, ::10], D[::10, ::10], temperature=DEFAULT_TEMPERATURE)
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


@pytest.mark.parametrize(
    "kw",
    [{}, {"implication": "prod"}, {"aggregation": "sum"}, {"and_op": "prod"},
     {"defuzzification": "weighted_average"}],
)
def test_converges_to_exact(kw):
    taus = [0.1, 0.03, 0.01, 0.003, 1e-3, 1e-4]
    devs = max_dev(paper_engine(**kw), taus, S[::3, ::3], D[::3, ::3])
    assert all(b < a for a, b in itertools.pairwise(devs)), devs
    assert devs[-1] < 5e-4, devs


def test_float32_smooth_matches_float64():
    f = _smooth_fn(PAPER)
    a = f(S.astype(jnp.float32), D.astype(jnp.float32), jnp.float32(0.05))
    assert a.dtype == jnp.float32
    assert float(jnp.max(jnp.abs(a - f(S, D, 0.05)))) < 1e-5


_GRAD_PAPER = jax.jit(jax.vmap(
    jax.grad(lambda a, b, t: PAPER.smooth(a, b, temperature=t), argnums=(0, 1, 2)),
    in_axes=(0, 0, None)))
_GRAD_EXACT = jax.jit(jax.vmap(jax.grad(PAPER.__call__, argnums=(0, 1))))


def _grads(engine, s, d, tau):
    assert engine is PAPER
    return _GRAD_PAPER(s, d, tau)


@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float64])
def test_gradients_finite_everywhere(dtype):
    pts = np.array([*BREAKS, -1000000.0, 1000000.0, -1e+30, 1e+30, -1.2, 1.2, 0.25])
    s, d = (jnp.asarray(a.ravel(), dtype) for a in np.meshgrid(pts, pts))
    for tau in [0.5, 0.05, 1e-3, 1e-6]:
        for g in _grads(PAPER, s, d, jnp.asarray(tau, dtype)):
            assert g.dtype == dtype
            assert bool(jnp.all(jnp.isfinite(g))), tau
    # the exact engine's (piecewise) gradient is finite too
    ge = _GRAD_EXACT(s, d)
    assert all(bool(jnp.all(jnp.isfinite(g))) for g in ge)


def test_gradient_matches_central_differences():
    rng = np.random.default_rng(3)
    pts = np.concatenate([rng.uniform(-1.3, 1.3, (40, 2)),
                          np.array([[b, c] for b in BREAKS[::3] for c in BREAKS[1::3]])])
    s, d = jnp.asarray(pts[:, 0]), jnp.asarray(pts[:, 1])
    f = _smooth_fn(PAPER)
    for tau in [0.1, 0.02]:
        gs, gd, gt = _grads(PAPER, s, d, tau)
        f = _smooth_fn(PAPER)
        # C^1 with piecewise-continuous second derivative: the central difference is
        # O(h^2) accurate except within h of a band edge, where it is O(h / tau)
        h = 1e-7
        fs = (f(s + h, d, tau) - f(s - h, d, tau)) / (2 * h)
        fd = (f(s, d + h, tau) - f(s, d - h, tau)) / (2 * h)
        ft = (f(s, d, tau + h) - f(s, d, tau - h)) / (2 * h)
        for a, b in [(gs, fs), (gd, fd), (gt, ft)]:
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-6, atol=1e-6)


def test_gradient_under_vmap_equals_per_point_gradients():
    """The custom batching rule of the smooth engine's partials (the batch folded into the
    point axis) gives the same derivatives as differentiating point by point, in reverse
    and forward mode, with the temperature shared, per member, or not differentiated."""
    rng = np.random.default_rng(11)
    pts = rng.uniform(-1.3, 1.3, (24, 2))
    s, d = jnp.asarray(pts[:, 0]), jnp.asarray(pts[:, 1])

    def scalar(si, di, t):
        return PAPER.smooth(si, di, temperature=t)

    # Point by point: one jitted (unbatched) gradient called in a Python loop.
    one = jax.jit(jax.grad(scalar, argnums=(0, 1, 2)))
    loop = np.array([[float(g) for g in one(a, b, 0.05)] for a, b in zip(s, d)])
    # Jitted, as used (eagerly, each op of the engine would be dispatched on its own).
    rev = jax.jit(jax.vmap(jax.grad(scalar, argnums=(0, 1, 2)), in_axes=(0, 0, None)))(
        s, d, 0.05)
    fwd = jax.jit(jax.vmap(jax.jacfwd(scalar, argnums=(0, 1, 2)), in_axes=(0, 0, None)))(
        s, d, 0.05)
    per_member_tau = jax.jit(jax.vmap(jax.grad(scalar, argnums=(0, 1, 2))))(
        s, d, jnp.full(24, 0.05))
    xy_only = jax.jit(jax.vmap(jax.grad(scalar, argnums=(0, 1)), in_axes=(0, 0, None)))(
        s, d, 0.05)
    for got in (rev, fwd, per_member_tau):
        np.testing.assert_allclose(np.stack(got, -1), loop, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(np.stack(xy_only, -1), loop[:, :2], rtol=1e-12, atol=1e-12)
    # nested vmap (e.g. an ensemble inside a population) folds both batch axes
    nested = jax.jit(jax.vmap(jax.vmap(jax.grad(scalar, argnums=(0, 1)), in_axes=(0, 0, None)),
                              in_axes=(0, 0, None)))(s.reshape(4, 6), d.reshape(4, 6), 0.05)
    np.testing.assert_allclose(np.stack(nested, -1).reshape(24, 2), loop[:, :2], rtol=1e-12,
                               atol=1e-12)


def test_traced_temperature_does_not_recompile():
    traces = []

    @jax.jit
    def f(s, d, t):
        traces.append(1)  # runs only while tracing
        return PAPER.smooth(s, d, temperature=t)

    for t in [0.2, 0.05, 0.01, 1e-3]:
        f(S[:5, 0], D[:5, 0], jnp.float64(t)).block_until_ready()
    assert len(traces) == 1
    # and it is differentiable in the temperature under jit
    g = jax.jit(jax.grad(lambda t: jnp.sum(PAPER.smooth(S[::20, 0], D[::20, 0], temperature=t))))
    assert np.isfinite(float(g(0.05)))


def test_smooth_shapes_broadcast():
    out = PAPER.smooth(jnp.zeros((3, 1)), jnp.zeros((4,)))
    assert out.shape == (3, 4)
    assert PAPER.smooth(0.1, 0.2).shape == ()


def test_quadrature_fallback_converges():
    """Three overlapping output sets: no closed form, composite Gauss quadrature."""
    x = FuzzyVariable("x", -1.0, 1.0, (
        trapezoid("n", -2.0, -1.0, -0.5, 0.0), triangle("z", -0.5, 0.0, 0.5),
        trapezoid("p", 0.0, 0.5, 1.0, 2.0)))
    y = FuzzyVariable("y", 0.0, 1.0, (
        trapezoid("y0", -0.2, 0.0, 0.1, 0.5), triangle("y1", 0.1, 0.4, 0.8),
        triangle("y2", 0.3, 0.6, 0.9), trapezoid("y3", 0.5, 0.8, 1.0, 1.2)))
    rules = [[0, 1, 2], [1, 2, 3], [2, 3, 3]]
    for impl in ["min", "prod"]:
        e = MamdaniEngine((x, x), y, rules, implication=impl)
        assert not e.structured
        g = np.linspace(-1.1, 1.1, 23)
        a, b = (jnp.asarray(v) for v in np.meshgrid(g, g))
        exact = jax.jit(e.__call__)(a, b)
        f = _smooth_fn(e)
        devs = [float(jnp.max(jnp.abs(f(a, b, t) - exact))) for t in [0.1, 0.01, 1e-3, 1e-5]]
        assert all(q < p for p, q in itertools.pairwise(devs)), devs
        assert devs[-1] < 1e-4, devs
        gr = jax.jit(jax.vmap(jax.grad(functools.partial(e.smooth, temperature=0.01))))(
            a.ravel(), b.ravel())
        assert bool(jnp.all(jnp.isfinite(gr)))


@pytest.mark.parametrize(
    "kw", [{}, {"implication": "prod"}, {"aggregation": "sum"}, {"and_op": "prod"},
           {"defuzzification": "weighted_average"}],
)
def test_unrolled_and_stacked_forms_agree(kw):
    """The value comes from the unrolled code, derivatives from the stacked form."""
    from wmrjax.fuzzy._stacked import stacked_output
    from wmrjax.fuzzy.ops import EXACT, SmoothOps

    e = paper_engine(**kw)
    s, d = S[::4, ::4].ravel(), D[::4, ::4].ravel()
    unrolled = jax.jit(lambda a, b, t: _smooth.smooth_unrolled(e, [a, b], t))
    stacked = jax.jit(lambda a, b, t: stacked_output(e, [a, b], SmoothOps(t, a.dtype)))
    for tau in [0.2, 0.05, 1e-3]:
        dev = jnp.max(jnp.abs(unrolled(s, d, tau) - stacked(s, d, tau)))
        assert float(dev) < 1e-13
    # with the exact ops the stacked form is the exact engine
    c = jax.jit(lambda a, b: stacked_output(e, [a, b], EXACT))(s, d)
    assert float(jnp.max(jnp.abs(c - jax.jit(e.__call__)(s, d)))) < 1e-13


def test_forward_mode_and_reverse_mode_agree():
    s, d = S[::30, ::30].ravel(), D[::30, ::30].ravel()

    def f(a):
        return PAPER.smooth(a, d, temperature=0.03)

    _, jv = jax.jit(lambda a: jax.jvp(f, (a,), (jnp.ones_like(a),)))(s)
    gr = jax.jit(jax.grad(lambda a: jnp.sum(f(a))))(s)
    np.testing.assert_allclose(np.asarray(jv), np.asarray(gr), rtol=1e-12, atol=1e-14)


def test_smooth_rejects_unsupported_defuzzification():
    with pytest.raises(ValueError, match="smooth variant supports"):
        paper_engine(defuzzification="bisector").smooth(0.0, 0.0)


@pytest.mark.parametrize("and_op", ["min", "prod"])
def test_stacked_form_with_three_inputs_and_missing_rules(and_op):
    """The stacked form spreads each input's grades to the rule slots by one-hot products
    and conjoins them left to right: with three inputs of different sizes, trapezoids and
    ``-1`` (no rule) entries it equals the exact engine (exact ops) and the unrolled
    smooth code (smooth ops)."""
    from wmrjax.fuzzy._stacked import stacked_output
    from wmrjax.fuzzy.ops import EXACT, SmoothOps

    x1 = FuzzyVariable("x1", -2.0, 2.0, (trapezoid("L", -3.0, -2.0, -1.0, 0.0),
                                         triangle("M", -1.0, 0.0, 1.0),
                                         trapezoid("H", 0.0, 1.0, 2.0, 3.0)))
    x2 = FuzzyVariable("x2", 0.0, 10.0, (trapezoid("A", 0.0, 0.0, 2.0, 4.0),
                                         triangle("B", 2.0, 4.0, 6.0),
                                         triangle("C", 4.0, 6.5, 8.0),
                                         trapezoid("D", 6.0, 8.0, 10.0, 10.0)))
    x3 = FuzzyVariable("x3", -1.0, 1.0, (triangle("lo", -2.0, -1.0, 0.5),
                                         triangle("hi", -0.5, 1.0, 2.0)))
    out = PAPER.output  # seven triangles, two overlapping at a time: closed form
    rng = np.random.default_rng(5)
    rules = rng.integers(0, len(out.sets), size=(3, 4, 2))
    rules[rng.random(rules.shape) < 0.25] = -1
    e = MamdaniEngine((x1, x2, x3), out, rules, and_op=and_op)
    assert _smooth.has_smooth_closed_form(e)
    pts = [jnp.asarray(rng.uniform(lo - 0.5, hi + 0.5, 300))
           for lo, hi in ((-2, 2), (0, 10), (-1, 1))]
    exact = jax.jit(lambda *x: stacked_output(e, list(x), EXACT))(*pts)
    np.testing.assert_allclose(exact, jax.jit(e.__call__)(*pts), rtol=0, atol=1e-13)
    # Where no rule fires the smooth output is 0/0 (both forms give the midpoint only if
    # every strength cancels to exactly 0, which jit's rewriting need not preserve), so
    # the smooth forms are compared where some rule clearly fires.
    fires = np.asarray(jnp.max(e.levels(*pts), axis=-1)) > 0.1
    assert 100 < fires.sum() < 300
    for tau in (0.2, 0.02):
        st = jax.jit(lambda *x, t=tau: stacked_output(e, list(x), SmoothOps(t, x[0].dtype)))
        un = jax.jit(lambda *x, t=tau: _smooth.smooth_unrolled(e, list(x), jnp.asarray(t)))
        np.testing.assert_allclose(np.asarray(st(*pts))[fires], np.asarray(un(*pts))[fires],
                                   rtol=0, atol=1e-13)


def test_few_points_are_evaluated_point_by_point_with_the_same_values_and_derivatives():
    """A call on 2-4 points (a controller's one per axis) takes its value point by point
    and its partials from one stacked evaluation: value, gradient and forward-mode
    derivatives equal those of the same points inside one large call and under vmap."""
    rng = np.random.default_rng(3)
    pts = rng.uniform(-1.3, 1.3, (16, 3, 2))  # 16 members, 3 points each
    s, d = jnp.asarray(pts[..., 0]), jnp.asarray(pts[..., 1])
    flat = PAPER.smooth(s.ravel(), d.ravel(), temperature=0.05).reshape(16, 3)

    def few(si, di, t=0.05):  # (3,) points: the point-by-point path
        return PAPER.smooth(si, di, temperature=t)

    np.testing.assert_allclose(jax.jit(jax.vmap(few))(s, d), flat, rtol=0, atol=1e-14)
    np.testing.assert_allclose(few(s[0], d[0]), flat[0], rtol=0, atol=1e-14)

    def weighted(f):
        w = jnp.asarray([1.0, -2.0, 0.5])
        return lambda si, di: jnp.sum(w * f(si, di))

    big = jax.vmap(jax.grad(weighted(lambda a, b: PAPER.smooth(a, b, temperature=0.05)),
                            argnums=(0, 1)))(s, d)
    rev = jax.jit(jax.vmap(jax.grad(weighted(few), argnums=(0, 1))))(s, d)
    fwd = jax.jit(jax.vmap(jax.jacfwd(weighted(few), argnums=(0, 1))))(s, d)
    for got in (rev, fwd):
        for a, b in zip(got, big):
            np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-13)


@pytest.mark.parametrize(
    "kw", [{}, {"implication": "prod"}, {"aggregation": "sum"}, {"and_op": "prod"},
           {"defuzzification": "weighted_average"}],
)
def test_complex_step_partials_equal_the_stacked_forward_mode(kw):
    """The input partials come from the complex step on the unrolled code; forward-mode
    autodiff of the stacked form (an independent formulation) gives the same numbers, on
    a grid with every breakpoint, outside the universe, and at several temperatures."""
    from wmrjax.fuzzy._stacked import stacked_output
    from wmrjax.fuzzy.ops import SmoothOps

    e = paper_engine(**kw)
    assert _smooth.has_smooth_closed_form(e)
    s, d = S[::3, ::3].ravel(), D[::3, ::3].ravel()
    cs = jax.jit(lambda t, a, b: _smooth.partials_fn(e, 64, False)(t, a, b)[1:])

    @jax.jit
    def stacked(t, a, b):
        f = lambda a, b: stacked_output(e, [a, b], SmoothOps(t, a.dtype))  # noqa: E731
        return (jax.jvp(f, (a, b), (jnp.ones_like(a), jnp.zeros_like(b)))[1],
                jax.jvp(f, (a, b), (jnp.zeros_like(a), jnp.ones_like(b)))[1])

    for tau in (0.2, 0.05, 1e-3):
        for got, want in zip(cs(tau, s, d), stacked(tau, s, d)):
            np.testing.assert_allclose(got, want, rtol=1e-11, atol=1e-11)
    # a NaN temperature gives NaN partials (the conditional's other branch), not garbage
    assert np.isnan(np.asarray(cs(jnp.nan, s[:3], d[:3]))).all()

"""The smooth (differentiable-everywhere) variant of the engine: its definition, its value
and its derivatives. Private to :mod:`wmrjax.fuzzy`; users call
``engine.smooth(x_1, ..., x_m, temperature=tau)``
(:meth:`wmrjax.fuzzy.engine.MamdaniEngine.smooth`).

Scheme
------
The exact engine is a composition of smooth pieces and a handful of non-smooth
primitives: the input clip, the min of a set's two ramps and the clip of a grade to
``[0, 1]``, the AND (min), the aggregation (max) and, inside the closed-form centroid,
``min(h_j, h_{j+1})`` and the clipping of a level to an edge's grade range. The smooth
variant runs the same formulas with those primitives replaced by the temperature-``tau``
versions of :class:`wmrjax.fuzzy.ops.SmoothOps`: piecewise-quadratic rounding of each
corner over a band of width ``tau`` (exact outside it), with zero-preserving min/max on
grades, so rules whose premises are 0 fire exactly 0 and unreached output sets stay empty.
Hence:

* every primitive is C^1 (continuously differentiable) in its arguments and in ``tau``,
  with slopes in ``[0, 1]``; the centroid's denominator stays away from 0 wherever a rule
  fires, so the output is C^1 in the inputs and in ``tau``, with finite gradients
  everywhere -- at breakpoints (no ``|x|``-type kink survives: each one is cancelled
  inside the primitive, with branch-consistent formulas so autodiff gets the right
  one-sided value) and far outside the universe (the saturation never squares the input;
  the gradient there is exactly 0, as for a saturated input);
* each primitive is within ``tau / 4`` of the exact one, so the output converges to the
  exact surface as ``tau -> 0``, uniformly, at rate O(tau);
* C^1 rather than C-infinity on purpose: ``sqrt``/``exp``-based smoothing makes XLA split
  the gradient into many kernels (see :mod:`wmrjax.fuzzy.ops`); piecewise quadratics
  need only add/mul/compare/select.

``tau`` is in units of membership grade (for the input saturation and vertical edges: of
the shortest ramp length of the variable's sets). It may be a traced JAX scalar: annealing
it never recompiles. Values ``<= 0`` are clamped to a tiny positive number.

Accuracy (paper engine, max |smooth - exact| over a 241 x 241 grid on ``[-1.2, 1.2]^2``
plus every breakpoint; float64, float32 agrees to ~1e-6; asserted by
``tests/test_fuzzy_smooth.py`` against :data:`DOCUMENTED_DEVIATION`):

    ===========  ============  ==============
    tau          deviation     asserted bound
    ===========  ============  ==============
    0.1          0.0402        0.042
    0.05         0.0214        0.0225         <- DEFAULT_TEMPERATURE
    0.02         0.0089        0.0094
    0.01         0.00451       0.0047
    0.001        0.00046       0.00048
    ===========  ============  ==============

i.e. about ``0.43 tau`` (the mean deviation is ~0.04 tau); the worst points are on the
universe edge (s = -1, sdot = -2/3 and symmetric). Variants, max deviation at tau = 0.05 /
0.01: prod implication 0.0125 / 0.0026, sum aggregation 0.029 / 0.0070, prod AND 0.020 /
0.0042, prod AND + prod implication 0.0091 / 0.0018, weighted average 0.012 / 0.0026.

Where no rule fires (only possible with ``-1`` rules or sets that leave gaps) the exact
engine returns the universe midpoint and is discontinuous at the edge of that region;
the smooth variant stays smooth there and so does not converge to the midpoint.
Structures without a smooth closed form use the quadrature of
:mod:`wmrjax.fuzzy._quadrature` (C^1 too, its deviation floored by the quadrature error).

Evaluation
----------
Value: the unrolled code (:func:`smooth_unrolled`, one array per set and per rule, the
exact engine's code with the smooth ops), which XLA fuses into one loop. Derivatives
(``grad``, ``jvp``, ``vmap`` of either) go through a ``jax.custom_jvp``
(:func:`smooth_flat`) as per-point partials times tangents (:func:`partials_fn`): the input
partials by complex step on the same unrolled code, the temperature's and those of
structures without a closed form through the same function in stacked form
(:mod:`wmrjax.fuzzy._stacked`), because XLA compiles autodiff of the unrolled graph into
many kernels with heavy recomputation. The forms agree to 1e-15 (value) and 1e-11
(partials; tested).
"""

from __future__ import annotations

import functools
from typing import Any

import jax
import jax.numpy as jnp

from wmrjax.fuzzy._stacked import slots, stacked_output
from wmrjax.fuzzy.centroid import safe_ratio, structured_centroid, structured_plan, weighted_average
from wmrjax.fuzzy.membership import input_memberships
from wmrjax.fuzzy.ops import SmoothOps
from wmrjax.fuzzy.rules import aggregate_levels, rule_groups, rule_strengths

__all__ = ["DEFAULT_TEMPERATURE", "DOCUMENTED_DEVIATION", "has_smooth_closed_form",
           "partials_fn", "smooth_flat", "smooth_unrolled"]

Array = Any

DEFAULT_TEMPERATURE = 0.05

#: Max |smooth - exact| of the paper engine per temperature (see the module docstring).
DOCUMENTED_DEVIATION: dict[float, float] = {
    0.1: 0.042,
    0.05: 0.0225,
    0.02: 0.0094,
    0.01: 0.0047,
    0.001: 0.00048,
}

#: Largest point count the smooth value is evaluated point by point for (see smooth_flat).
POINTWISE_MAX = 4

#: Imaginary step of the complex-step partials: far below any rounding of the inputs
#: (so O(h^2) vanishes) and far above underflow once multiplied by the engine's slopes.
COMPLEX_STEP = 1e-20


def has_smooth_closed_form(engine: Any) -> bool:
    """Whether the smooth value has a closed form (weighted average, or a structured
    centroid that is smooth in the levels): then it comes from :func:`smooth_unrolled`
    and its input partials from the complex step; otherwise from the stacked quadrature."""
    if engine.defuzzification == "weighted_average":
        return True
    plan = structured_plan(engine.output, engine.implication, engine.aggregation)
    return plan is not None and plan.smooth_ok


def smooth_unrolled(engine: Any, xs: list[Array], tau: Array) -> Array:
    """Smooth value by the unrolled code (one fused loop); the same math as the stacked
    form. Complex ``xs`` give the complex step (see :func:`partials_fn`). Needs
    :func:`has_smooth_closed_form`."""
    ops = SmoothOps(tau, jnp.finfo(xs[0].dtype).dtype)  # the real dtype
    width = slots(engine.rules, tuple(len(v.sets) for v in engine.inputs),
                  len(engine.output.sets))[1]
    mus = [input_memberships(v, x, ops) for v, x in zip(engine.inputs, xs)]
    groups = rule_groups(engine.rules, len(engine.output.sets))
    strengths = rule_strengths(mus, groups, engine.and_op, ops)
    levels = aggregate_levels(strengths, engine.aggregation, ops, like=xs[0], width=width)
    mid = engine.output.midpoint
    if engine.defuzzification == "weighted_average":
        return weighted_average(levels, engine.output)
    plan = structured_plan(engine.output, engine.implication, engine.aggregation)
    assert plan is not None  # callers check has_smooth_closed_form()
    num, den = structured_centroid(plan, levels, strengths, ops)
    return safe_ratio(num, den, mid)


@functools.partial(jax.custom_jvp, nondiff_argnums=(0, 1))
def smooth_flat(engine: Any, quad_cells: int, tau: Array, *xs: Array) -> Array:
    """Smooth output for flat inputs ``xs`` (each ``(N,)``) at temperature ``tau``.

    Value: the unrolled code (a single fused loop) when the smooth closed form applies,
    else the stacked code (the same function: same formulas and pairing; tested to 1e-12).
    Derivatives (forward or reverse mode): per-point partials times tangents, the partials
    from :func:`partials_fn` (complex step or the stacked code's forward mode).
    """
    if has_smooth_closed_form(engine):
        n = xs[0].shape[0]
        if 1 < n <= POINTWISE_MAX:
            # A few points, as a controller's one per axis: evaluated point by point so
            # that under vmap each evaluation works on a (batch,) vector, which XLA
            # vectorises; a (batch, n) array with a minor dimension of 2 it does not.
            # The partials of all the points still come from one evaluation
            # (_smooth_flat_jvp, partials_fn).
            return jnp.stack([smooth_unrolled(engine, [x[i] for x in xs], tau)
                              for i in range(n)])
        return smooth_unrolled(engine, list(xs), tau)
    return stacked_output(engine, list(xs), SmoothOps(tau, xs[0].dtype), quad_cells)


def _smooth_flat_jvp(engine: Any, quad_cells: int, primals: tuple, tangents: tuple):
    from jax.custom_derivatives import SymbolicZero

    out = smooth_flat(engine, quad_cells, *primals)
    # The engine is pointwise, so its JVP is the per-point partial derivatives times the
    # tangents: the partials depend on the primals only (computed once, whatever the
    # number of tangent directions jacfwd pushes through), and the tangent map is a
    # plain linear combination that reverse mode transposes for free.
    with_tau = not isinstance(tangents[0], SymbolicZero)  # temperature not differentiated
    partials = partials_fn(engine, quad_cells, with_tau)(*primals)
    dout = jnp.zeros_like(out)
    for p, t in zip(partials, tangents):
        if p is not None and not isinstance(t, SymbolicZero):
            dout = dout + p * t
    return out, dout


smooth_flat.defjvp(_smooth_flat_jvp, symbolic_zeros=True)


@functools.lru_cache(maxsize=64)
def partials_fn(engine: Any, quad_cells: int, with_tau: bool) -> Any:
    """``(tau, *xs) -> (du/dtau or None, du/dx_1, ...)``, each of the points' shape ``(N,)``.

    The input partials, where the smooth closed form applies (the paper's engine): by
    complex step on the unrolled code. The points are tiled once per input and copy ``k``
    is evaluated at ``x_k + i h``: ``du/dx_k = Im u / h`` (``h`` = :data:`COMPLEX_STEP`;
    exact to rounding, the truncation error is ``O(h^2)``). The value's graph is kept
    (complex elements instead of real ones), so XLA fuses it into a few loops, as it does
    the value; the stacked form's JVP is a graph of many small kernels per step. Forward-mode
    autodiff of the unrolled code is no alternative: its tangent graph shares every primal
    value, and XLA either splits it into a great many kernels or, fused, recomputes.

    Otherwise (quadrature structures) and for ``du/dtau`` (a shared scalar, only when the
    temperature is differentiated): forward mode through the stacked form. Forward mode
    through the unrolled code would take very long to compile inside a rollout.

    Under ``vmap`` (an ensemble of rollouts, each evaluating the engine on a few points)
    the default batching rule would give arrays ``(batch, rows, N)`` whose small minor
    dimensions XLA-CPU cannot vectorise; the custom rule folds the batch into the point
    axis instead, ``(rows, batch * N)``, valid because the engine is pointwise.
    """
    complex_step = has_smooth_closed_form(engine)

    def stacked(tau: Array, *xs: Array) -> Array:
        return stacked_output(engine, list(xs), SmoothOps(tau, xs[0].dtype), quad_cells)

    def partials(tau: Array, *xs: Array) -> tuple[Any, ...]:
        m, n = len(xs), xs[0].shape[-1]
        tiled = tuple(jnp.tile(x, m) for x in xs)
        eye = jnp.repeat(jnp.eye(m, dtype=xs[0].dtype), n, axis=1)  # (m, m * n)
        if complex_step:
            cdt = jnp.result_type(xs[0].dtype, jnp.complex64)
            h = COMPLEX_STEP

            def step(tiled: tuple) -> Array:
                shifted = [(x + (1j * h) * e).astype(cdt) for x, e in zip(tiled, eye)]
                return jnp.imag(smooth_unrolled(engine, shifted, tau)) * (1.0 / h)

            # Behind a conditional, a boundary XLA does not fuse across: otherwise it fuses
            # the large loop into its consumer, which in forward mode broadcasts the
            # partials over the tangent directions, and recomputes it for each one.
            # The predicate is runtime but always true unless tau is NaN, where ``step``
            # gives NaN too: the same function.
            d = jax.lax.cond(tau == tau, step, lambda t: jnp.full_like(t[0], jnp.nan), tiled)
        else:
            _, d = jax.jvp(lambda *v: stacked(tau, *v), tiled, tuple(eye))
        d_xs = tuple(d.reshape(m, n))
        d_tau = None
        if with_tau:
            _, d_tau = jax.jvp(lambda t: stacked(t, *xs), (tau,), (jnp.ones_like(tau),))
        return (d_tau, *d_xs)

    fn = jax.custom_batching.custom_vmap(partials)

    @fn.def_vmap
    def _fold_batch(axis_size: int, in_batched: list, tau: Array, *xs: Array) -> tuple:
        n_out = (True if with_tau else None, *([True] * len(xs)))
        if in_batched[0]:  # a temperature per batch member: the stacked code needs a scalar
            return jax.vmap(partials)(tau, *xs), n_out  # default batching (rare; slower)
        n = xs[0].shape[-1]
        flat = [x.reshape(-1) if b else jnp.broadcast_to(x, (axis_size, n)).reshape(-1)
                for x, b in zip(xs, in_batched[1:])]
        outs = fn(tau, *flat)
        return tuple(None if o is None else o.reshape(axis_size, n) for o in outs), n_out

    return fn

"""The smooth (differentiable-everywhere) variant of the engine.

``engine.smooth(x_1, ..., x_m, temperature=tau)``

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
  the gradient into ~1000 kernels (see :mod:`wmrjax.fuzzy.ops`); piecewise quadratics
  need only add/mul/compare/select.

Evaluation: the value comes from the unrolled code (one fused loop, 5e7 evaluations/s in
float32 on 2 CPU cores); derivatives (``grad``, ``jvp``, ``vmap`` of either) go through a
``jax.custom_jvp`` as per-point partials times tangents: the input partials by complex step
on the same unrolled code (complex elements, the value's graph, a few fused loops), the
temperature's and those of structures without a closed form through the same function
written in stacked form (:mod:`wmrjax.fuzzy._stacked`), because XLA compiles autodiff of the
unrolled graph badly (reverse: 25-80 ms per 1024-point gradient, 20-60 s to compile;
forward: ~1500 kernels). The forms agree to 1e-15 (value) and 1e-11 (partials; tested).
See :func:`wmrjax.fuzzy.engine._partials_fn`.

``tau`` is in units of membership grade (for the input saturation and vertical edges: of
the shortest ramp length of the variable's sets). It may be a traced JAX scalar: annealing
it never recompiles. Values ``<= 0`` are clamped to a tiny positive number.

Measured accuracy (paper engine, max |smooth - exact| over a 241 x 241 grid on
``[-1.2, 1.2]^2`` plus every breakpoint; float64, float32 agrees to ~1e-6; asserted by
``tests/test_fuzzy_smooth.py`` against ``DOCUMENTED_DEVIATION``):

    ===========  ============  ==============
    tau          measured      asserted bound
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

Structures without a smooth closed form (max aggregation with more than two output sets
overlapping; product implication whose overlapping cells are not of the "one falls to 0
while the other rises from 0" kind) use :func:`quadrature_stacked`: the aggregate is
evaluated at fixed Gauss nodes (``quad_cells`` cells between consecutive set vertices,
2 nodes each) with the smooth min/max. It is C^1 too, but its deviation from the exact
surface is floored by the quadrature error, O(cell width^2): ~5e-7 at the default 64
cells (1e-5 at 16) on the test rule bases, where tau = 0.01 gives ~6e-3.
"""

from __future__ import annotations

import itertools
from typing import Any

import jax.numpy as jnp
import numpy as np

from wmrjax.fuzzy.sets import FuzzyVariable

__all__ = ["DEFAULT_TEMPERATURE", "DOCUMENTED_DEVIATION", "quadrature_stacked"]

Array = Any

DEFAULT_TEMPERATURE = 0.05

#: Measured max |smooth - exact| of the paper engine (see the module docstring).
DOCUMENTED_DEVIATION: dict[float, float] = {
    0.1: 0.042,
    0.05: 0.0225,
    0.02: 0.0094,
    0.01: 0.0047,
    0.001: 0.00048,
}


def _quadrature_nodes(output: FuzzyVariable, cells: int) -> tuple[np.ndarray, np.ndarray]:
    lo, hi = output.lo, output.hi
    xs = sorted({lo, hi} | {v for s in output.sets for v in s.vertices if lo < v < hi})
    g = 0.5 / np.sqrt(3.0)
    nodes, weights = [], []
    for a, b in itertools.pairwise(xs):
        edges = np.linspace(a, b, cells + 1)
        mid = 0.5 * (edges[:-1] + edges[1:])
        L = np.diff(edges)
        nodes += [mid - g * L, mid + g * L]
        weights += [0.5 * L, 0.5 * L]
    return np.concatenate(nodes), np.concatenate(weights)


def quadrature_stacked(
    engine: Any, w: Array, levels: Array, ops: Any, cells: int
) -> tuple[Array, Array]:
    """``(int u F, int F)`` of the (smoothed) aggregate by fixed composite Gauss quadrature.

    ``w``: rule strengths by slot ``(n_out, G, N)``; ``levels``: ``(n_out, N)``. The output
    grades at the static nodes are exact constants; only the implication and the
    aggregation act on the traced strengths.
    """
    from wmrjax.fuzzy._stacked import halving_reduce

    out = engine.output
    u, wq = _quadrature_nodes(out, cells)
    mu = np.stack([s.membership_np(u) for s in out.sets], axis=0)  # (n_out, K)
    dt = levels.dtype
    n_out, g2 = w.shape[0], w.shape[1]
    if engine.aggregation == "sum" and engine.implication == "min":
        # every rule slot implies its own clipped copy of its set
        mu_p = np.repeat(mu, g2, axis=0)  # (n_out*G, K)
        h = w.reshape(n_out * g2, -1)
    else:
        mu_p, h = mu, levels
    mu_j = jnp.asarray(mu_p[:, :, None], dt)  # (P, K, 1)
    hp = h[:, None, :]  # (P, 1, N)
    imp = ops.min_nn(mu_j, hp) if engine.implication == "min" else mu_j * hp  # (P, K, N)
    if engine.aggregation == "max":
        p = imp.shape[0]
        p2 = 1 << (p - 1).bit_length()
        if p2 > p:
            imp = jnp.concatenate([imp, jnp.zeros((p2 - p, *imp.shape[1:]), dt)], axis=0)
        F = halving_reduce(imp, ops.max_nn, axis=0)  # (K, N)
    else:
        F = jnp.sum(imp, axis=0)
    den = jnp.asarray(wq, dt) @ F
    num = jnp.asarray(wq * u, dt) @ F
    return num, den

"""The smooth (differentiable-everywhere) variant of the engine.

``engine.smooth(x_1, ..., x_m, temperature=tau)``

Scheme
------
The exact engine is a composition of smooth pieces and a handful of non-smooth
primitives: the input clip, the min of a set's two ramps and the clip of a grade to
``[0, 1]``, the AND (min), the aggregation (max) and, inside the closed-form centroid,
``min(h_j, h_{j+1})`` and the clipping of a level to an edge's grade range. The smooth
variant runs *the same code* with those primitives replaced by their temperature-``tau``
versions of :class:`wmrjax.fuzzy.ops.SmoothOps` (square-root "hyperbolic" smoothing; the
grade-level min/max are zero-preserving, so rules whose premises are 0 stay at 0). Hence:

* every primitive is C-infinity in its arguments and in ``tau`` and has slopes in
  ``[0, 1]``; the centroid's denominator is bounded away from 0 (at least one rule fires
  with strength about 1/2 for a covering partition), so the output is C-infinity in the
  inputs and in ``tau``, with finite gradients everywhere -- at breakpoints, and far
  outside the universe (the input saturation uses an overflow-safe form; the gradient
  there is ~0, as it should be for a saturated input);
* each primitive is within ``tau / 2`` of the exact one, so the output converges to the
  exact surface as ``tau -> 0`` (uniformly, at rate O(tau));
* the cost is one ``sqrt`` (plus one ``rsqrt`` for the zero-preserving ones) per
  primitive, no ``exp``/``log``/sort/gather, and the whole evaluation fuses into one
  XLA loop (no division with several users, which XLA refuses to fuse).

``tau`` is in units of membership grade (and, for the input saturation, of the shortest
ramp length of the variable's sets). It may be a traced JAX scalar: annealing it never
recompiles.
Values ``<= 0`` are clamped to a tiny positive number (the exact surface, numerically).

Measured accuracy (paper engine, max |smooth - exact| over a 241 x 241 grid on
``[-1.2, 1.2]^2`` plus every breakpoint; float64, float32 agrees to 2e-6; asserted by
``tests/test_fuzzy_smooth.py`` against the bounds in ``DOCUMENTED_DEVIATION``):

    ===========  ============  ==============
    tau          measured      asserted bound
    ===========  ============  ==============
    0.1          0.0907        0.095
    0.05         0.0436        0.046          <- DEFAULT_TEMPERATURE
    0.02         0.0168        0.0176
    0.01         0.00825       0.0087
    0.001        0.00081       0.00085
    ===========  ============  ==============

i.e. about ``0.85 tau`` (the mean deviation is ~0.16 tau). The worst point is on the
universe edge (s = 1, sdot = 2/3), where the smoothed saturation pulls the input in by
``tau/2`` of a ramp length. Variants at tau = 0.05 / 0.01: prod implication 0.029 /
0.0055, sum aggregation 0.062 / 0.015, prod AND 0.036 / 0.0075, prod AND + prod
implication 0.018 / 0.0033, weighted average 0.028 / 0.0055.

Where no rule fires (only possible with ``-1`` rules or sets that leave gaps) the exact
engine returns the universe midpoint and is discontinuous at the edge of that region;
the smooth variant stays smooth there and so does not converge to the midpoint.

Structures without a smooth closed form (max aggregation with more than two output sets
overlapping; product implication whose overlapping cells are not of the "one falls to 0
while the other rises from 0" kind) use :func:`quadrature_centroid`: the aggregate is
evaluated at fixed Gauss nodes (``quad_cells`` cells between every pair of consecutive set
vertices, 2 nodes each) with the smooth min/max; it is smooth, but its deviation from the
exact surface is floored by the quadrature error (O(cell width^2): about 1e-6 at the
default 64 cells on the test rule bases).
"""

from __future__ import annotations

from typing import Any

import jax.numpy as jnp
import numpy as np

from wmrjax.fuzzy.rules import tree_reduce
from wmrjax.fuzzy.sets import FuzzyVariable

__all__ = ["DEFAULT_TEMPERATURE", "DOCUMENTED_DEVIATION", "quadrature_centroid"]

Array = Any

DEFAULT_TEMPERATURE = 0.05

#: Measured max |smooth - exact| of the paper engine (see the module docstring).
DOCUMENTED_DEVIATION: dict[float, float] = {
    0.1: 0.095,
    0.05: 0.046,
    0.02: 0.0176,
    0.01: 0.0087,
    0.001: 0.00085,
}


def _quadrature_nodes(output: FuzzyVariable, cells: int) -> tuple[np.ndarray, np.ndarray]:
    lo, hi = output.lo, output.hi
    xs = sorted({lo, hi} | {v for s in output.sets for v in s.vertices if lo < v < hi})
    g = 0.5 / np.sqrt(3.0)
    nodes, weights = [], []
    for a, b in zip(xs[:-1], xs[1:]):
        edges = np.linspace(a, b, cells + 1)
        mid = 0.5 * (edges[:-1] + edges[1:])
        L = np.diff(edges)
        nodes += [mid - g * L, mid + g * L]
        weights += [0.5 * L, 0.5 * L]
    return np.concatenate(nodes), np.concatenate(weights)


def quadrature_centroid(
    output: FuzzyVariable,
    set_idx: tuple[int, ...],
    h: Array,
    implication: str,
    aggregation: str,
    ops: Any,
    cells: int,
) -> tuple[Array, Array]:
    """``(int u F, int F)`` of the smoothed aggregate by fixed composite Gauss quadrature.

    ``set_idx``/``h`` as in :func:`wmrjax.fuzzy.centroid.general_defuzz`. The output
    grades at the static nodes are exact constants; only the (smooth) implication and
    aggregation act on the traced levels.
    """
    u, w = _quadrature_nodes(output, cells)
    mu = np.stack([output.sets[i].membership_np(u) for i in set_idx], axis=0)  # (P, K)
    dtype = h.dtype
    implied = []
    for p in range(len(set_idx)):
        hp = h[..., p, None]
        mup = jnp.asarray(mu[p], dtype)
        implied.append(ops.min_nn(mup, hp) if implication == "min" else mup * hp)
    if aggregation == "max":
        F = tree_reduce(implied, ops.max_nn)
    else:
        F = tree_reduce(implied, lambda a, b: a + b)
    den = F @ jnp.asarray(w, dtype)
    num = F @ jnp.asarray(w * u, dtype)
    return num, den

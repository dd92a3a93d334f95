"""The quadrature fallback of the smooth engine (private to :mod:`wmrjax.fuzzy`).

Structures without a smooth closed form (max aggregation with more than two output sets
overlapping; product implication whose overlapping cells are not of the "one falls to 0
while the other rises from 0" kind) take the smooth centroid by quadrature
(:func:`quadrature_stacked`): the aggregate is evaluated at fixed Gauss nodes
(``quad_cells`` cells between consecutive set vertices, 2 nodes each) with the smooth
min/max. It is C^1 too, but its deviation from the exact surface is floored by the
quadrature error, O(cell width^2): ~5e-7 at the default 64 cells (1e-5 at 16) on the test
rule bases, where tau = 0.01 gives ~6e-3. The smooth variant itself is described in
:mod:`wmrjax.fuzzy._smooth`.
"""

from __future__ import annotations

import itertools
from typing import Any

import jax.numpy as jnp
import numpy as np

from wmrjax.fuzzy.rules import halving_reduce
from wmrjax.fuzzy.sets import FuzzyVariable

__all__ = ["quadrature_stacked"]

Array = Any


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

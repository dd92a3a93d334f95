"""Exact defuzzification of piecewise-linear aggregated memberships (no sampling).

Notation
--------
Output universe ``[lo, hi]``, output sets ``B_1..B_n`` (trapezoids, truncated to the
universe). Under min implication a rule of strength ``w`` contributes ``min(B_j(u), w)``,
under product implication ``w * B_j(u)``; max aggregation takes the pointwise max over
rules, sum aggregation the sum. For max aggregation only the largest strength per set
matters, its *clip level* ``h_j``. The aggregate ``F(u)`` is piecewise linear, and

    centroid = int u F(u) du / int F(u) du    over [lo, hi].

If ``F`` is identically 0 (no rule fires: possible with ``-1`` entries or sets that do
not cover the input universe) every defuzzifier returns the universe midpoint.

Two exact methods
-----------------
**Structured (fast) path** -- ``structured_plan`` / ``structured_centroid``. Applies to
sum aggregation (any sets) and to max aggregation when *at most two output sets overlap at
any point* (``B_i`` and ``B_k`` have disjoint supports inside the universe whenever
``k >= i + 2``), e.g. the paper's uniform triangles. Then, pointwise,
``max_j f_j = sum_j f_j - sum_j min(f_j, f_{j+1})`` and

* ``min(min(B_j, h_j), min(B_{j+1}, h_{j+1})) = min(O_j, min(h_j, h_{j+1}))`` with the
  static overlap shape ``O_j = min(B_j, B_{j+1})``;
* ``int min(P(u), h) du`` for a static polyline ``P`` is a sum over its edges of a closed
  form with one candidate breakpoint per edge (where the edge crosses ``h``);
* under product implication ``int min(h_j B_j, h_{j+1} B_{j+1})`` is a closed form per
  static cell of the overlap (one crossing per cell).

So the centroid costs a fixed number of elementwise operations, no sort, no gather and no
loop over points; everything fuses into one kernel under ``jit``. The operations take an
``ops`` object (exact or smooth, see :mod:`wmrjax.fuzzy.ops`): the smooth variant is the
same closed form with its few min/max replaced.

**General path** -- ``general_defuzz``. For anything else (and to cross-check): collect
every candidate kink of ``F`` -- the static set vertices and universe ends, the points
where an edge meets its clip level, and (max aggregation) the pairwise intersections of
all edges and plateaus of different implied sets -- sort them, and integrate segment by
segment with the 2-point Gauss-Legendre rule, which is exact for ``F`` and ``u F`` on a
segment where ``F`` is linear. Extra candidates never hurt (they only split a linear
segment); the nodes are interior, so jumps at vertical edges need no care. Also provides
the bisector (closed-form root inside the segment holding half the area) and the mean of
maxima. Cost ``O(K log K)`` per point with ``K = O(n^2)`` candidates.
"""

from __future__ import annotations

import functools
import itertools
from dataclasses import dataclass
from typing import Any

import jax.numpy as jnp
import numpy as np

from wmrjax.fuzzy.membership import output_memberships
from wmrjax.fuzzy.sets import FuzzyVariable, Polyline, poly_eval, polyline_min, set_polyline

__all__ = [
    "StructuredPlan",
    "aggregate_at",
    "general_defuzz",
    "safe_ratio",
    "set_peaks",
    "structured_centroid",
    "structured_plan",
    "two_overlap",
    "weighted_average",
]

Array = Any
Edge = tuple[float, float, float, float]  # (x0, x1, y0, y1) with x1 > x0


def _edges(poly: Polyline) -> tuple[Edge, ...]:
    """Non-degenerate edges of a polyline (zero length or identically zero dropped)."""
    out = []
    for (x0, y0), (x1, y1) in itertools.pairwise(poly):
        if x1 > x0 and not (y0 == 0.0 and y1 == 0.0):
            out.append((float(x0), float(x1), float(y0), float(y1)))
    return tuple(out)


def two_overlap(var: FuzzyVariable) -> bool:
    """True when, inside the universe, sets ``i`` and ``k >= i + 2`` never overlap."""
    sets = var.sets
    for i in range(len(sets)):
        for k in range(i + 2, len(sets)):
            left = max(sets[i].a, sets[k].a, var.lo)
            right = min(sets[i].d, sets[k].d, var.hi)
            if left < right:
                return False
    return True


def _static_area_moment(edges: tuple[Edge, ...]) -> tuple[float, float]:
    area = mom = 0.0
    for x0, x1, y0, y1 in edges:
        L = x1 - x0
        area += L * (y0 + y1) / 2.0
        mom += L * (x0 * (2 * y0 + y1) + x1 * (y0 + 2 * y1)) / 6.0
    return area, mom


# ----------------------------------------------------------------------------------------
# Structured path
# ----------------------------------------------------------------------------------------

Cell = tuple[float, float, float, float, float, float]  # x0, x1, f0, f1, g0, g1


@dataclass(frozen=True)
class StructuredPlan:
    """Static data of the structured closed form (built once per engine, cached)."""

    implication: str
    aggregation: str
    set_edges: tuple[tuple[Edge, ...], ...]
    set_area_moment: tuple[tuple[float, float], ...]
    # max + min: edges of O_j = min(B_j, B_{j+1}) (empty tuple if they do not overlap)
    overlap_edges: tuple[tuple[Edge, ...], ...]
    # max + prod: cells of the overlap of B_j and B_{j+1} (both linear on each cell)
    overlap_cells: tuple[tuple[Cell, ...], ...]
    smooth_ok: bool  # the closed form is smooth in the levels (for the smooth variant)


@functools.lru_cache(maxsize=256)
def structured_plan(
    output: FuzzyVariable, implication: str, aggregation: str
) -> StructuredPlan | None:
    """The structured plan, or ``None`` when the structure does not allow it."""
    lo, hi = output.lo, output.hi
    polys = [set_polyline(s, lo, hi) for s in output.sets]
    set_edges = tuple(_edges(p) for p in polys)
    area_mom = tuple(_static_area_moment(e) for e in set_edges)
    if aggregation == "sum":
        return StructuredPlan(implication, aggregation, set_edges, area_mom, (), (), True)
    if not two_overlap(output):
        return None
    n = len(polys)
    overlap_edges: list[tuple[Edge, ...]] = []
    overlap_cells: list[tuple[Cell, ...]] = []
    smooth_ok = True
    for j in range(n - 1):
        p, q = polys[j], polys[j + 1]
        overlap_edges.append(_edges(polyline_min(p, q)))
        xs = sorted({x for x, _ in p} | {x for x, _ in q})
        cells = []
        for x0, x1 in itertools.pairwise(xs):
            if not x1 > x0:
                continue
            f0, f1 = poly_eval(p, x0, +1), poly_eval(p, x1, -1)
            g0, g1 = poly_eval(q, x0, +1), poly_eval(q, x1, -1)
            if (f0 == 0.0 and f1 == 0.0) or (g0 == 0.0 and g1 == 0.0):
                continue
            cells.append((float(x0), float(x1), float(f0), float(f1), float(g0), float(g1)))
            crossing = (f1 == 0.0 and g0 == 0.0) or (f0 == 0.0 and g1 == 0.0)
            if implication == "prod" and not crossing:
                smooth_ok = False
        overlap_cells.append(tuple(cells))
    return StructuredPlan(
        implication, aggregation, set_edges, area_mom, tuple(overlap_edges),
        tuple(overlap_cells), smooth_ok,
    )


def _edge_clip(e: Edge, h: Array, ops: Any) -> tuple[Array, Array]:
    """``int min(edge(u), h) du`` and ``int u min(edge(u), h) du`` over the edge.

    ``h`` is a level in ``[0, 1]`` (traced). In the local coordinate ``t`` from the
    edge's low end the part below ``h`` is ``t in [0, phi]``, ``phi`` the (clipped)
    fraction where the edge crosses ``h`` -- the one candidate breakpoint of the edge.
    """
    x0, x1, y0, y1 = e
    L = x1 - x0
    if y0 == y1:  # flat edge (a core at grade 1, or a flat top of an overlap shape)
        lev = h if y0 >= 1.0 else ops.min_nn(h, y0)
        area = L * lev
        return area, area * (0.5 * (x0 + x1))
    rising = y1 > y0
    ylo, yhi = (y0, y1) if rising else (y1, y0)
    if ylo == 0.0 and yhi == 1.0:
        # the common case (a full ramp of a set): phi = h; specialised to save operations
        area_t = h - 0.5 * h * h
        mom_t = h * (0.5 - (1.0 / 6.0) * h * h)
    else:
        hc = h
        if ylo > 0.0:
            hc = ops.max_nn(hc, ylo)
        if yhi < 1.0:  # levels never exceed 1, so an edge reaching 1 needs no upper clip
            hc = ops.min_nn(hc, yhi)
        phi = (hc - ylo) * (1.0 / (yhi - ylo))
        area_t = phi * (0.5 * (ylo + hc)) + (1.0 - phi) * h
        mom_t = phi * phi * (0.5 * ylo + (1.0 / 3.0) * (hc - ylo)) + 0.5 * h * (1.0 - phi * phi)
    area = L * area_t
    mom = L * (x0 * area_t + L * mom_t) if rising else L * (x1 * area_t - L * mom_t)
    return area, mom


def _poly_clip(edges: tuple[Edge, ...], h: Array, ops: Any) -> tuple[list, list]:
    areas, moms = [], []
    for e in edges:
        a, m = _edge_clip(e, h, ops)
        areas.append(a)
        moms.append(m)
    return areas, moms


def _cell_min_scaled(c: Cell, hf: Array, hg: Array) -> tuple[Array, Array]:
    """``int min(hf f, hg g)`` and its first moment over a cell (f, g linear)."""
    x0, x1, f0, f1, g0, g1 = c
    L = x1 - x0
    if (f1 == 0.0 and g0 == 0.0) or (f0 == 0.0 and g1 == 0.0):
        # one line falls to 0, the other rises from 0: they always cross inside,
        # at t* = alpha / (alpha + beta); closed form, smooth in the levels
        if f1 == 0.0 and g0 == 0.0:
            alpha, beta = hf * f0, hg * g1  # falling from alpha (t=0), rising to beta
        else:
            alpha, beta = hg * g0, hf * f1
        s = alpha + beta
        s_safe = jnp.where(s > 0, s, jnp.ones_like(s))
        area_t = alpha * beta / (2.0 * s_safe)
        ts = alpha / s_safe
        ts2 = ts * ts
        mom_t = beta * ts2 * ts / 3.0 + alpha * (1.0 / 6.0 - 0.5 * ts2 + ts2 * ts / 3.0)
    else:
        # general: min = (f + g - |f - g|) / 2 with |d| of a linear d integrated exactly
        F0, F1, G0, G1 = hf * f0, hf * f1, hg * g0, hg * g1
        d0, d1 = F0 - G0, F1 - G1
        same = d0 * d1 >= 0
        delta = d1 - d0
        dsafe = jnp.where(same, jnp.ones_like(delta), delta)
        abs_int = jnp.where(
            same, jnp.abs(d0 + d1) / 2.0, (d0 * d0 + d1 * d1) / (2.0 * jnp.abs(dsafe))
        )
        tabs_int = jnp.where(
            same,
            jnp.abs(d0 + 2.0 * d1) / 6.0,
            jnp.sign(d1) * ((d0 + 2.0 * d1) / 6.0 - d0 * d0 * d0 / (3.0 * dsafe * dsafe)),
        )
        area_t = 0.5 * ((F0 + F1 + G0 + G1) / 2.0 - abs_int)
        mom_t = 0.5 * ((F0 + G0) / 6.0 + (F1 + G1) / 3.0 - tabs_int)
    return L * area_t, L * (x0 * area_t + L * mom_t)


def safe_ratio(num: Array, den: Array, default: float) -> Array:
    """``num / den`` where ``den > 0``, else ``default`` (NaN-free gradients both ways)."""
    ok = jnp.real(den) > 0  # jnp.real: a no-op on real arrays (complex step: see ops)
    return jnp.where(ok, num / jnp.where(ok, den, jnp.ones_like(den)), default)


@functools.lru_cache(maxsize=256)
def set_peaks(output: FuzzyVariable) -> tuple[float, ...]:
    """Per output set, the midpoint of its core inside the universe (e.g. 1 for the
    paper's PB): the point the weighted-average defuzzification gives it."""
    lo, hi = output.lo, output.hi
    return tuple(
        float(np.clip(0.5 * (max(s.b, lo) + min(s.c, hi)), lo, hi)) for s in output.sets
    )


def weighted_average(levels: list[Array], output: FuzzyVariable) -> Array:
    """``sum_j h_j c_j / sum_j h_j`` with ``h_j`` the aggregated strength of output set
    ``j`` and ``c_j`` its peak (:func:`set_peaks`); the universe midpoint where no rule
    fires."""
    zero = jnp.zeros_like(levels[0])
    num = sum((lv * p for lv, p in zip(levels, set_peaks(output)) if p != 0.0), zero)
    den = sum(levels, zero)
    return safe_ratio(num, den, output.midpoint)


def structured_centroid(
    plan: StructuredPlan,
    levels: list[Array],
    strengths: list[list[Array]] | None,
    ops: Any,
) -> tuple[Array, Array]:
    """``(int u F du, int F du)`` by the closed form (see the module docstring).

    ``levels[j]``: clip level (max aggregation) or summed strength (sum) of set ``j``;
    ``strengths[j]``: the individual rule strengths (only used for sum + min).
    """
    areas: list[Array] = []
    moms: list[Array] = []
    neg_areas: list[Array] = []
    neg_moms: list[Array] = []
    n = len(plan.set_edges)
    if plan.implication == "prod":
        # F = sum_j h_j B_j (sum) or that minus the pairwise overlaps (max): linear in h
        for j in range(n):
            a, m = plan.set_area_moment[j]
            if a > 0.0:
                areas.append(levels[j] * a)
                moms.append(levels[j] * m)
        if plan.aggregation == "max":
            for j, cells in enumerate(plan.overlap_cells):
                for c in cells:
                    a, m = _cell_min_scaled(c, levels[j], levels[j + 1])
                    neg_areas.append(a)
                    neg_moms.append(m)
    elif plan.aggregation == "sum":
        assert strengths is not None
        for j in range(n):
            for w in strengths[j]:
                pa, pm = _poly_clip(plan.set_edges[j], w, ops)
                areas += pa
                moms += pm
    else:  # max + min
        for j in range(n):
            pa, pm = _poly_clip(plan.set_edges[j], levels[j], ops)
            areas += pa
            moms += pm
        for j, edges in enumerate(plan.overlap_edges):
            if edges:
                c = ops.min_nn(levels[j], levels[j + 1])
                pa, pm = _poly_clip(edges, c, ops)
                neg_areas += pa
                neg_moms += pm
    zero = jnp.zeros_like(levels[0])
    den = sum(areas, zero) - sum(neg_areas, zero)
    num = sum(moms, zero) - sum(neg_moms, zero)
    return num, den


# ----------------------------------------------------------------------------------------
# General path
# ----------------------------------------------------------------------------------------

_GAUSS = 0.5 / np.sqrt(3.0)  # nodes at mid +- L / (2 sqrt 3): exact for cubics


def aggregate_at(
    output: FuzzyVariable, set_idx: tuple[int, ...], h: Array, u: Array,
    implication: str, aggregation: str,
) -> Array:
    """``F(u)`` for pieces (set ``set_idx[p]`` at level ``h[..., p]``); ``u``: (..., K)."""
    mu = output_memberships(output, u)  # (..., K, n_out)
    mu = mu[..., np.asarray(set_idx, dtype=int)]  # (..., K, P) static gather
    hh = h[..., None, :]
    imp = jnp.minimum(mu, hh) if implication == "min" else mu * hh
    return jnp.max(imp, axis=-1) if aggregation == "max" else jnp.sum(imp, axis=-1)


def _candidates(
    output: FuzzyVariable, set_idx: tuple[int, ...], h: Array,
    implication: str, aggregation: str,
) -> Array:
    """Sorted candidate kinks of ``F``, shape ``h.shape[:-1] + (K,)``."""
    lo, hi = output.lo, output.hi
    batch = h.shape[:-1]
    sets = [output.sets[i] for i in set_idx]
    static = sorted({lo, hi} | {v for s in output.sets for v in s.vertices if lo < v < hi})
    cands = [jnp.broadcast_to(jnp.asarray(static, h.dtype), (*batch, len(static)))]
    if implication == "min":
        for p, s in enumerate(sets):
            if s.b > s.a:
                cands.append((s.a + h[..., p] * (s.b - s.a))[..., None])
            if s.d > s.c:
                cands.append((s.d - h[..., p] * (s.d - s.c))[..., None])
    if aggregation == "max" and len(sets) > 1:
        # every edge / plateau of every implied set as a line y = alpha + beta u
        alphas, betas, owner, flat = [], [], [], []
        for p, s in enumerate(sets):
            hp = h[..., p]
            if s.b > s.a:
                sl = (1.0 / (s.b - s.a)) * (hp if implication == "prod" else 1.0)
                alphas.append(-s.a * sl * jnp.ones_like(hp))
                betas.append(sl * jnp.ones_like(hp))
                owner.append(p)
                flat.append(False)
            if s.d > s.c:
                sl = (1.0 / (s.d - s.c)) * (hp if implication == "prod" else 1.0)
                alphas.append(s.d * sl * jnp.ones_like(hp))
                betas.append(-sl * jnp.ones_like(hp))
                owner.append(p)
                flat.append(False)
            alphas.append(hp)
            betas.append(jnp.zeros_like(hp))
            owner.append(p)
            flat.append(True)
        al = jnp.stack(alphas, axis=-1)
        be = jnp.stack(betas, axis=-1)
        pairs = [
            (i, k)
            for i in range(len(owner))
            for k in range(i + 1, len(owner))
            if owner[i] != owner[k] and not (flat[i] and flat[k])
        ]
        ii = np.asarray([p[0] for p in pairs], dtype=int)
        kk = np.asarray([p[1] for p in pairs], dtype=int)
        num = al[..., kk] - al[..., ii]
        den = be[..., ii] - be[..., kk]
        ok = den != 0
        x = jnp.where(ok, num / jnp.where(ok, den, jnp.ones_like(den)), lo)
        cands.append(jnp.clip(x, lo, hi))
    allc = jnp.concatenate(cands, axis=-1)
    return jnp.sort(jnp.clip(allc, lo, hi), axis=-1)


def general_defuzz(
    output: FuzzyVariable,
    set_idx: tuple[int, ...],
    h: Array,
    implication: str,
    aggregation: str,
    method: str,
) -> Array:
    """Exact ``centroid`` / ``bisector`` / ``mom`` of ``F`` by sorted breakpoints.

    ``set_idx``: the output set of each *piece* (an implied set); ``h``: their levels,
    shape ``(..., P)``. For max aggregation pass one piece per output set (its clip
    level); for sum aggregation with min implication one piece per rule.
    """
    x = _candidates(output, set_idx, h, implication, aggregation)  # (..., K)
    x0, x1 = x[..., :-1], x[..., 1:]
    L = x1 - x0
    mid = 0.5 * (x0 + x1)
    um, up = mid - _GAUSS * L, mid + _GAUSS * L
    nodes = jnp.concatenate([um, up], axis=-1)
    F = aggregate_at(output, set_idx, h, nodes, implication, aggregation)
    nseg = L.shape[-1]
    Fm, Fp = F[..., :nseg], F[..., nseg:]
    seg_area = 0.5 * L * (Fm + Fp)
    total = jnp.sum(seg_area, axis=-1)
    midpoint = output.midpoint
    if method == "centroid":
        mom = jnp.sum(0.5 * L * (um * Fm + up * Fp), axis=-1)
        return safe_ratio(mom, total, midpoint)
    if method == "bisector":
        cum = jnp.cumsum(seg_area, axis=-1)
        half = 0.5 * total
        k = jnp.sum(cum < half[..., None], axis=-1)
        k = jnp.minimum(k, nseg - 1)[..., None]
        take = functools.partial(jnp.take_along_axis, indices=k, axis=-1)
        a_k, L_k = take(seg_area)[..., 0], take(L)[..., 0]
        Fm_k, Fp_k, x_k = take(Fm)[..., 0], take(Fp)[..., 0], take(x0)[..., 0]
        r = half - (take(cum)[..., 0] - a_k)  # area still needed inside segment k
        r = jnp.clip(r, 0.0, a_k)
        # F = f0 + g t on the segment (from the two Gauss values); solve f0 t + g t^2/2 = r
        Ls = jnp.where(L_k > 0, L_k, jnp.ones_like(L_k))
        g = jnp.where(L_k > 0, (Fp_k - Fm_k) / (2.0 * _GAUSS * Ls), 0.0)
        f0 = jnp.maximum(0.5 * (Fm_k + Fp_k) - 0.5 * g * L_k, 0.0)
        disc = jnp.sqrt(jnp.maximum(f0 * f0 + 2.0 * g * r, 0.0))
        den = f0 + disc
        t = jnp.where(den > 0, 2.0 * r / jnp.where(den > 0, den, 1.0), 0.0)
        z = x_k + jnp.clip(t, 0.0, L_k)
        return jnp.where(total > 0, z, midpoint)
    if method == "mom":
        Fx = aggregate_at(output, set_idx, h, x, implication, aggregation)
        Fmid = aggregate_at(output, set_idx, h, mid, implication, aggregation)
        M = jnp.max(Fx, axis=-1, keepdims=True)
        tol = M * (1e3 * jnp.finfo(h.dtype).eps)
        flat = (Fmid >= M - tol) & (L > 0)
        flen = jnp.sum(jnp.where(flat, L, 0.0), axis=-1)
        fmom = jnp.sum(jnp.where(flat, L * mid, 0.0), axis=-1)
        first = jnp.concatenate(
            [jnp.ones_like(x[..., :1], dtype=bool), x[..., 1:] > x[..., :-1]], axis=-1
        )
        pts = (Fx >= M - tol) & first
        npts = jnp.sum(pts, axis=-1)
        ptmean = jnp.sum(jnp.where(pts, x, 0.0), axis=-1) / jnp.maximum(npts, 1)
        val = jnp.where(flen > 0, fmom / jnp.where(flen > 0, flen, 1.0), ptmean)
        return jnp.where(total > 0, val, midpoint)
    raise ValueError(f"unknown method {method!r}")

"""The engine in "stacked" form: one array op per stage, sets/rules on a leading axis.

Notation
--------
Inputs are broadcast and flattened to ``(N,)``. Grades of an input with ``n`` sets are an
``(n, N)`` array; rule strengths are an ``(n_out, G, N)`` array, slot ``[k, g]`` holding
the ``g``-th rule concluding output set ``k`` (``G`` a power of two, empty slots fire 0);
output levels are ``(n_out, N)``. Static per-set/per-edge constants are ``(rows, 1)``
columns, so every stage is a handful of elementwise ops on whole stacks.

Why a second formulation: the unrolled code of :mod:`~wmrjax.fuzzy.engine` (one array per
set and per rule) fuses into a single loop for the forward pass, but its reverse pass has
thousands of nodes with heavy reuse, which XLA-CPU splits into hundreds of kernels and
partly recomputes. Here the graph has a few dozen nodes whatever the rule count, so its
derivatives compile and run quickly. Its forward pass is slower than the unrolled one
(XLA-CPU handles the (rows, 1) constant columns poorly), so the smooth engine takes its
value from the unrolled code, its input partials from the complex step on that code where
the closed form applies, and the rest of its derivatives from here
(:func:`wmrjax.fuzzy._smooth.partials_fn`; timings in docs/performance.md). Here is also
the independent formulation the complex step is tested against. With the exact ops it
reproduces the exact engine (tested).

``stacked_output(engine, xs, ops, quad_cells) -> Array`` (shape ``(N,)``)
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from wmrjax.fuzzy._quadrature import quadrature_stacked
from wmrjax.fuzzy.centroid import safe_ratio, set_peaks, structured_plan
from wmrjax.fuzzy.membership import ramp_scale
from wmrjax.fuzzy.rules import halving_reduce
from wmrjax.fuzzy.sets import FuzzyVariable

__all__ = ["stacked_output"]

Array = Any


def _col(v: Any) -> np.ndarray:
    return np.asarray(v, dtype=float).reshape(-1, 1)


def _bcol(v: Any) -> np.ndarray:
    return np.asarray(v, dtype=bool).reshape(-1, 1)


@dataclass(frozen=True)
class _VarSpec:
    """Static columns describing the grade formula of every set of an input."""

    a: np.ndarray
    d: np.ndarray
    il: np.ndarray  # 1/(b-a) (0 where vertical or dropped)
    ir: np.ndarray
    has_l: np.ndarray  # left ramp kept (b > lo)
    has_r: np.ndarray
    vert_l: np.ndarray  # kept and vertical (a == b)
    vert_r: np.ndarray
    relu: np.ndarray  # lower clip needed
    clip1: np.ndarray  # upper clip needed
    ones: np.ndarray  # no ramp at all: grade 1
    scale: float


def _var_spec(var: FuzzyVariable, smooth: bool) -> _VarSpec:
    lo, hi = var.lo, var.hi
    rows: dict[str, list] = {k: [] for k in (
        "a", "d", "il", "ir", "has_l", "has_r", "vert_l", "vert_r", "relu", "clip1", "ones")}
    for s in var.sets:
        has_l, has_r = s.b > lo, s.c < hi
        vert_l, vert_r = has_l and not s.b > s.a, has_r and not s.d > s.c
        # the same static decisions as membership._set_grade
        pts = [lo, hi] + [v for v in (s.b, s.c) if lo < v < hi]
        vals = []
        for p in pts:
            r = []
            if has_l:
                r.append((p - s.a) / (s.b - s.a) if s.b > s.a else (1.0 if p >= s.a else 0.0))
            if has_r:
                r.append((s.d - p) / (s.d - s.c) if s.d > s.c else (1.0 if p <= s.d else 0.0))
            vals.append(min(r) if r else 1.0)
        ones = not (has_l or has_r)
        rows["a"].append(s.a)
        rows["d"].append(s.d)
        rows["il"].append(1.0 / (s.b - s.a) if s.b > s.a else 0.0)
        rows["ir"].append(1.0 / (s.d - s.c) if s.d > s.c else 0.0)
        rows["has_l"].append(has_l)
        rows["has_r"].append(has_r)
        rows["vert_l"].append(vert_l)
        rows["vert_r"].append(vert_r)
        rows["relu"].append(not ones and (smooth or min(vals[:2]) <= 0.0))
        rows["clip1"].append(not ones and (max(vals) > 1.0 or (smooth and (vert_l or vert_r))))
        rows["ones"].append(ones)
    f = {k: _col(v) for k, v in rows.items() if k in ("a", "d", "il", "ir")}
    b = {k: _bcol(v) for k, v in rows.items() if k not in ("a", "d", "il", "ir")}
    return _VarSpec(scale=ramp_scale(var), **f, **b)


def _grades(var: FuzzyVariable, x: Array, ops: Any) -> Array:
    """``(n, N)`` grades of all sets of ``var`` at ``x`` (``(N,)``)."""
    sp = _cached_var_spec(var, ops.smooth)
    xs = ops.saturate(x, var.lo, var.hi, sp.scale)[None, :]
    dt = xs.dtype
    a, d = jnp.asarray(sp.a, dt), jnp.asarray(sp.d, dt)
    r = (xs - a) * jnp.asarray(sp.il, dt)
    f = (d - xs) * jnp.asarray(sp.ir, dt)
    if sp.vert_l.any():
        r = jnp.where(sp.vert_l, ops.vertical_ramp(xs, a, True, sp.scale), r)
    if sp.vert_r.any():
        f = jnp.where(sp.vert_r, ops.vertical_ramp(xs, d, False, sp.scale), f)
    both = sp.has_l & sp.has_r
    m = jnp.where(both, ops.min(r, f), jnp.where(sp.has_l, r, f))
    if sp.relu.any():
        m = jnp.where(sp.relu, ops.relu(m), m)
    if sp.clip1.any():
        m = jnp.where(sp.clip1, ops.min_nn(m, 1.0), m)
    if sp.ones.any():
        m = jnp.where(sp.ones, jnp.ones_like(m), m)
    return m


@functools.lru_cache(maxsize=256)
def _cached_var_spec(var: FuzzyVariable, smooth: bool) -> _VarSpec:
    return _var_spec(var, smooth)


@functools.lru_cache(maxsize=256)
def slots(rules: tuple, sizes: tuple[int, ...], n_out: int) -> tuple[np.ndarray, int]:
    """Flat rule index (into the full grid, ``R`` = empty) of every slot, ``(n_out*G,)``."""
    arr = np.asarray(rules, dtype=int).reshape(sizes)
    flat = arr.reshape(-1)
    groups = [np.nonzero(flat == k)[0] for k in range(n_out)]
    g = max(1, max(len(x) for x in groups))
    g2 = 1 << (g - 1).bit_length()
    idx = np.full((n_out, g2), flat.size, dtype=int)
    for k, x in enumerate(groups):
        idx[k, : len(x)] = x
    return idx.reshape(-1), g2


def take_rows(x: Array, idx: Any, axis: int = 0) -> Array:
    """``x[idx]`` along ``axis`` for static indices.

    A plain ``jnp.take`` (an XLA gather): faster here, forward and reverse, than a one-hot
    matmul or static slices + concatenate (whose transposes are pads). That holds for the
    rows of the levels (a few per output set); for the grades, which feed many slots, see
    :func:`_strengths`.
    """
    return jnp.take(x, np.asarray(idx, dtype=int).reshape(-1), axis=axis)


def _strengths(engine: Any, xs: list[Array], ops: Any) -> tuple[Array, int]:
    """Rule strengths by slot, ``(n_out, G, N)``.

    Each input's grades ``(n_k, N)`` are first spread to the slots by a one-hot matrix
    product (:func:`_premise_selectors`, ``(n_out*G, n_k)``), then the slots' premises are
    conjoined elementwise. A gather from the full grid of premises would do the same, but
    XLA fuses the grade formulas into the gather and recomputes them for every slot that
    reads them, element by element. The product needs its operand in memory, so the
    grades are computed once. Empty slots have zero rows: both premises are 0 and the
    zero-preserving conjunction fires exactly 0.
    """
    mus = [_grades(v, x, ops) for v, x in zip(engine.inputs, xs)]
    conj = ops.min_nn if engine.and_op == "min" else (lambda p, q: p * q)
    sizes = tuple(len(v.sets) for v in engine.inputs)
    n_out = len(engine.output.sets)
    g2 = slots(engine.rules, sizes, n_out)[1]
    w = None
    for m, sel in zip(mus, _premise_selectors(engine.rules, sizes, n_out)):
        # a selection: exact in any precision (one product by 1.0 per entry)
        g = jnp.dot(jnp.asarray(sel, m.dtype), m, precision=jax.lax.Precision.HIGHEST)
        # left fold over the inputs, as the unrolled engine's memoised prefixes
        w = g if w is None else conj(w, g)
    assert w is not None  # an engine has at least one input
    return w.reshape(n_out, g2, -1), g2


@functools.lru_cache(maxsize=256)
def _premise_selectors(rules: tuple, sizes: tuple[int, ...], n_out: int) -> list[np.ndarray]:
    """Per input ``k``, the ``(n_out*G, n_k)`` one-hot matrix: slot -> its premise set."""
    idx, _ = slots(rules, sizes, n_out)
    total = int(np.prod(sizes))
    out = [np.zeros((idx.size, n)) for n in sizes]
    for slot, flat in enumerate(idx):
        if flat < total:  # else an empty slot: zero rows
            for k, i in enumerate(np.unravel_index(int(flat), sizes)):
                out[k][slot, i] = 1.0
    return out


# ------------------------------------------------------------------ structured centroid


@functools.lru_cache(maxsize=256)
def _edge_table(edges_by_row: tuple) -> dict[str, np.ndarray]:
    """Columns for a list of ``(row, (x0, x1, y0, y1))`` edges (non-flat ones)."""
    cols: dict[str, list] = {k: [] for k in ("row", "x0", "x1", "L", "ylo", "inv", "rising",
                                            "clip_lo", "clip_hi", "yhi")}
    for row, (x0, x1, y0, y1) in edges_by_row:
        rising = y1 > y0
        ylo, yhi = (y0, y1) if rising else (y1, y0)
        cols["row"].append(row)
        cols["x0"].append(x0)
        cols["x1"].append(x1)
        cols["L"].append(x1 - x0)
        cols["ylo"].append(ylo)
        cols["yhi"].append(yhi)
        cols["inv"].append(1.0 / (yhi - ylo))
        cols["rising"].append(rising)
        cols["clip_lo"].append(ylo > 0.0)
        cols["clip_hi"].append(yhi < 1.0)
    out = {k: _col(v) for k, v in cols.items() if k not in ("row", "rising", "clip_lo", "clip_hi")}
    out.update({k: _bcol(cols[k]) for k in ("rising", "clip_lo", "clip_hi")})
    out["row"] = np.asarray(cols["row"], dtype=int)
    return out


def _clip_integrals(edges_by_row: tuple, h: Array, ops: Any) -> tuple[Array, Array]:
    """Sum over edges of ``int min(edge, h[row])`` and its moment; ``h``: ``(rows, N)``."""
    flat = tuple(e for e in edges_by_row if e[1][2] == e[1][3])
    ramp = tuple(e for e in edges_by_row if e[1][2] != e[1][3])
    dt = h.dtype
    area = jnp.zeros(h.shape[1:], dt)
    mom = jnp.zeros(h.shape[1:], dt)
    if ramp:
        t = _edge_table(ramp)
        c = {k: (jnp.asarray(v, dt) if v.dtype != bool else v) for k, v in t.items()
             if k != "row"}
        hh = take_rows(h, t["row"])
        hc = jnp.where(t["clip_lo"], ops.max_nn(hh, c["ylo"]), hh)
        hc = jnp.where(t["clip_hi"], ops.min_nn(hc, c["yhi"]), hc)
        phi = (hc - c["ylo"]) * c["inv"]
        area_t = phi * (0.5 * (c["ylo"] + hc)) + (1.0 - phi) * hh
        mom_t = phi * phi * (0.5 * c["ylo"] + (1.0 / 3.0) * (hc - c["ylo"])) \
            + 0.5 * hh * (1.0 - phi * phi)
        L = c["L"]
        a = L * area_t
        m = L * jnp.where(t["rising"], c["x0"] * area_t + L * mom_t, c["x1"] * area_t - L * mom_t)
        area = area + jnp.sum(a, axis=0)
        mom = mom + jnp.sum(m, axis=0)
    if flat:
        rows = np.asarray([r for r, _ in flat], dtype=int)
        L = _col([e[1] - e[0] for _, e in flat])
        y = _col([e[2] for _, e in flat])
        mid = _col([0.5 * (e[0] + e[1]) for _, e in flat])
        hh = take_rows(h, rows)
        lev = jnp.where(y >= 1.0, hh, ops.min_nn(hh, jnp.asarray(y, dt)))
        a = jnp.asarray(L, dt) * lev
        area = area + jnp.sum(a, axis=0)
        mom = mom + jnp.sum(a * jnp.asarray(mid, dt), axis=0)
    return area, mom


def _structured(engine: Any, plan: Any, w: Array, levels: Array, ops: Any) -> tuple:
    n_out, g2 = w.shape[0], w.shape[1]
    dt = levels.dtype
    if plan.implication == "prod":
        am = np.asarray(plan.set_area_moment, dtype=float)
        den = jnp.sum(levels * jnp.asarray(am[:, :1], dt), axis=0)
        num = jnp.sum(levels * jnp.asarray(am[:, 1:], dt), axis=0)
        if plan.aggregation == "max":
            cells = [(j, c) for j, cs in enumerate(plan.overlap_cells) for c in cs]
            if cells:
                a_, m_ = _crossing_cells(cells, levels)
                den, num = den - a_, num - m_
        return num, den
    if plan.aggregation == "sum":
        # every rule slot clips its own copy of its set: rows = slots
        edges = tuple((k * g2 + g, e) for k in range(n_out) for g in range(g2)
                      for e in plan.set_edges[k])
        den, num = _clip_integrals(edges, w.reshape(n_out * g2, -1), ops)
        return num, den
    edges = tuple((k, e) for k in range(n_out) for e in plan.set_edges[k])
    den, num = _clip_integrals(edges, levels, ops)
    ov = tuple((j, e) for j, es in enumerate(plan.overlap_edges) for e in es)
    if ov:
        cmin = ops.min_nn(levels[:-1], levels[1:])
        a_, m_ = _clip_integrals(ov, cmin, ops)
        den, num = den - a_, num - m_
    return num, den


def _crossing_cells(cells: list, levels: Array) -> tuple[Array, Array]:
    """Vectorised crossing-type cells of the prod + max closed form (smooth in levels)."""
    dt = levels.dtype
    jf, jg, x0, L, cf, cg = [], [], [], [], [], []
    for j, (a0, a1, f0, f1, g0, g1) in cells:
        x0.append(a0)
        L.append(a1 - a0)
        if f1 == 0.0 and g0 == 0.0:  # set j falls from f0, set j+1 rises to g1
            jf.append(j)
            cf.append(f0)
            jg.append(j + 1)
            cg.append(g1)
        else:  # set j+1 falls from g0, set j rises to f1
            jf.append(j + 1)
            cf.append(g0)
            jg.append(j)
            cg.append(f1)
    alpha = take_rows(levels, jf) * jnp.asarray(_col(cf), dt)
    beta = take_rows(levels, jg) * jnp.asarray(_col(cg), dt)
    s = alpha + beta
    s_safe = jnp.where(s > 0, s, jnp.ones_like(s))
    area_t = alpha * beta / (2.0 * s_safe)
    ts = alpha / s_safe
    ts2 = ts * ts
    mom_t = beta * ts2 * ts / 3.0 + alpha * (1.0 / 6.0 - 0.5 * ts2 + ts2 * ts / 3.0)
    Lc, x0c = jnp.asarray(_col(L), dt), jnp.asarray(_col(x0), dt)
    return jnp.sum(Lc * area_t, axis=0), jnp.sum(Lc * (x0c * area_t + Lc * mom_t), axis=0)


def stacked_output(engine: Any, xs: list[Array], ops: Any, quad_cells: int = 64) -> Array:
    """Engine output for flat inputs ``xs`` (each ``(N,)``) with ``ops`` (see module doc)."""
    w, _g2 = _strengths(engine, xs, ops)
    agg = ops.max_nn if engine.aggregation == "max" else (lambda p, q: p + q)
    levels = halving_reduce(w, agg, axis=1)  # (n_out, N)
    mid = engine.output.midpoint
    if engine.defuzzification == "weighted_average":
        peaks = jnp.asarray(_col(set_peaks(engine.output)), levels.dtype)
        return safe_ratio(jnp.sum(levels * peaks, axis=0), jnp.sum(levels, axis=0), mid)
    if engine.defuzzification != "centroid":
        raise ValueError(
            "the stacked/smooth evaluation supports defuzzification 'centroid' or "
            f"'weighted_average', not {engine.defuzzification!r}"
        )
    plan = structured_plan(engine.output, engine.implication, engine.aggregation)
    if plan is not None and plan.smooth_ok:
        num, den = _structured(engine, plan, w, levels, ops)
    else:
        num, den = quadrature_stacked(engine, w, levels, ops, quad_cells)
    return safe_ratio(num, den, mid)

"""Membership grades of crisp inputs (JAX, any shape).

``input_memberships(var, x, ops) -> list[Array]``
    ``x``: crisp values, any shape ``S``. Returns one array of shape ``S`` per set of
    ``var`` (in order): the grades ``mu_i(clip(x, lo, hi))`` in ``[0, 1]``. With
    ``ops = SmoothOps(tau)`` the clip, the min of the two ramps and the clipping of the
    grade to ``[0, 1]`` are the smooth versions.

``output_memberships_np(var, u) -> np.ndarray``
    Exact grades of the output sets at static points ``u`` (NumPy, no saturation), shape
    ``u.shape + (n_sets,)``.

``output_memberships(var, u) -> Array``
    The same in JAX for traced points (used by the general exact centroid).

The code is specialised at trace time on the static set geometry: a ramp that can never
limit the grade inside the universe (e.g. the left ramp of a left shoulder) is dropped and
clips that can never act are skipped. That keeps the paper's 7-set input at 2 fused
multiply-adds, one min and one max per interior set.
"""

from __future__ import annotations

from typing import Any

import jax.numpy as jnp
import numpy as np

from wmrjax.fuzzy.sets import FuzzySet, FuzzyVariable

__all__ = ["input_memberships", "output_memberships", "output_memberships_np", "ramp_scale"]

Array = Any


def _set_grade(
    s: FuzzySet, x: Array, lo: float, hi: float, ops: Any, scale: float
) -> Array:
    ramps = []
    vertical = False
    # left ramp: irrelevant when the whole universe is right of the core start (b <= lo)
    if s.b > lo:
        if s.b > s.a:
            ramps.append((x - s.a) * (1.0 / (s.b - s.a)))
        else:
            ramps.append(ops.vertical_ramp(x, s.a, True, scale))
            vertical = True
    # right ramp: irrelevant when the whole universe is left of the core end (c >= hi)
    if s.c < hi:
        if s.d > s.c:
            ramps.append((s.d - x) * (1.0 / (s.d - s.c)))
        else:
            ramps.append(ops.vertical_ramp(x, s.d, False, scale))
            vertical = True
    if not ramps:
        return jnp.ones_like(x)
    m = ramps[0] if len(ramps) == 1 else ops.min(ramps[0], ramps[1])
    # static range of the (exact) min of the ramps over [lo, hi]: it is concave, so its
    # minimum is at an end of the universe and its maximum at a universe end or a vertex
    pts = [lo, hi] + [v for v in (s.b, s.c) if lo < v < hi]
    vals = []
    for p in pts:
        r = []
        if s.b > lo:
            r.append((p - s.a) / (s.b - s.a) if s.b > s.a else (1.0 if p >= s.a else 0.0))
        if s.c < hi:
            r.append((s.d - p) / (s.d - s.c) if s.d > s.c else (1.0 if p <= s.d else 0.0))
        vals.append(min(r))
    if ops.smooth or min(vals[:2]) <= 0.0:
        # smooth: always keep the grade non-negative (the saturated input may overshoot
        # the universe by O(tau^2), and the zero-preserving ops need grades >= 0)
        m = ops.relu(m)
    # the smooth stand-in of a vertical edge is a steep ramp that exceeds 1: clip it too
    if max(vals) > 1.0 or (ops.smooth and vertical):
        m = ops.min_nn(m, 1.0)
    return m


def input_memberships(var: FuzzyVariable, x: Array, ops: Any) -> list[Array]:
    """Grades of every set of ``var`` at the saturated inputs ``x`` (see module doc)."""
    scale = ramp_scale(var)
    xs = ops.saturate(x, var.lo, var.hi, scale)
    return [_set_grade(s, xs, var.lo, var.hi, ops, scale) for s in var.sets]


def ramp_scale(var: FuzzyVariable) -> float:
    """Shortest non-vertical ramp of the variable's sets (the smooth variant's length
    unit: smoothing the input by ``tau`` times this moves grades by about ``tau``)."""
    lengths = [e for s in var.sets for e in (s.b - s.a, s.d - s.c) if e > 0]
    return min(lengths) if lengths else 0.5 * (var.hi - var.lo)


def output_memberships_np(var: FuzzyVariable, u: np.ndarray) -> np.ndarray:
    u = np.asarray(u, dtype=float)
    return np.stack([s.membership_np(u) for s in var.sets], axis=-1)


def output_memberships(var: FuzzyVariable, u: Array) -> Array:
    """Exact grades (JAX) of the output sets at traced points ``u``; shape ``u.shape+(n,)``.

    Closed at vertical edges, like :meth:`FuzzySet.membership_np`.
    """
    cols = []
    for s in var.sets:
        one = jnp.ones_like(u)
        left = (
            jnp.where(u >= s.b, one, (u - s.a) * (1.0 / (s.b - s.a)))
            if s.b > s.a
            else jnp.where(u >= s.a, one, 0.0 * one)
        )
        right = (
            jnp.where(u <= s.c, one, (s.d - u) * (1.0 / (s.d - s.c)))
            if s.d > s.c
            else jnp.where(u <= s.d, one, 0.0 * one)
        )
        cols.append(jnp.clip(jnp.minimum(left, right), 0.0, 1.0))
    return jnp.stack(cols, axis=-1)

"""Fuzzy sets and linguistic variables (static, hashable descriptions).

Notation
--------
A *set* is a trapezoid given by its four vertices ``a <= b <= c <= d`` with ``a < d``:
membership 0 left of ``a``, rising linearly to 1 at ``b``, 1 on the *core* ``[b, c]``,
falling linearly to 0 at ``d``. A triangle is the trapezoid with ``b == c``. A vertical
edge (``a == b`` or ``c == d``) is allowed; the set is then taken as closed (membership 1
at the vertical edge), as :func:`skfuzzy.trapmf` does.

A *variable* is a universe ``[lo, hi]`` with an ordered tuple of sets. The meaning of the
parts of a set outside the universe depends on the variable's role:

* as an **input**, a crisp value is first clipped to ``[lo, hi]`` (saturation), so an end
  set whose core reaches the universe end acts as a *shoulder* (membership 1 for every
  input beyond that end);
* as an **output**, every set is truncated to the universe: the aggregated membership is
  integrated over ``[lo, hi]`` only. A triangle with its peak at ``hi`` is then a half
  triangle (the paper's PB: peak 1 on ``[-1, 1]``, centroid ``8/9``).

Everything here is plain Python/NumPy on Python floats: these objects are frozen
dataclasses (hashable, comparable) so an engine built from them can be a static argument
of ``jax.jit``. The geometry helpers (:func:`set_polyline`, :func:`polyline_min`) compute,
once per engine at trace time, the piecewise-linear shapes the exact centroid integrates.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = [
    "FuzzySet",
    "FuzzyVariable",
    "polyline_min",
    "set_polyline",
    "trapezoid",
    "triangle",
    "uniform_triangles",
]


def _as_float(value: object, what: str) -> float:
    try:
        out = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{what} must be a real number, got {value!r}") from exc
    if not math.isfinite(out):
        raise ValueError(f"{what} must be finite, got {out!r}")
    return out


@dataclass(frozen=True)
class FuzzySet:
    """A trapezoidal fuzzy set ``(a, b, c, d)``; a triangle when ``b == c``.

    Build it with :func:`triangle` or :func:`trapezoid` (they validate); the fields are
    Python floats so the object is hashable.
    """

    name: str
    a: float
    b: float
    c: float
    d: float

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"a fuzzy set needs a non-empty string name, got {self.name!r}")
        vals = [
            _as_float(v, f"vertex {k} of set {self.name!r}")
            for k, v in zip("abcd", (self.a, self.b, self.c, self.d))
        ]
        for k, v in zip("abcd", vals):
            object.__setattr__(self, k, v)
        a, b, c, d = vals
        if not (a <= b <= c <= d):
            raise ValueError(
                f"set {self.name!r}: vertices must satisfy a <= b <= c <= d, "
                f"got (a, b, c, d) = ({a!r}, {b!r}, {c!r}, {d!r})"
            )
        if not a < d:
            raise ValueError(
                f"set {self.name!r}: its support must have positive width (a < d), "
                f"got a = d = {a!r}"
            )

    @property
    def vertices(self) -> tuple[float, float, float, float]:
        return (self.a, self.b, self.c, self.d)

    @property
    def is_triangle(self) -> bool:
        return self.b == self.c

    @property
    def center(self) -> float:
        """Midpoint of the core ``(b + c) / 2`` (the peak of a triangle)."""
        return 0.5 * (self.b + self.c)

    def membership_np(self, x: np.ndarray) -> np.ndarray:
        """Reference membership (NumPy, no saturation), closed at vertical edges."""
        x = np.asarray(x, dtype=float)
        a, b, c, d = self.vertices
        with np.errstate(divide="ignore", invalid="ignore"):
            left = np.where(x >= b, 1.0, (x - a) / (b - a) if b > a else 0.0)
            right = np.where(x <= c, 1.0, (d - x) / (d - c) if d > c else 0.0)
        return np.clip(np.minimum(left, right), 0.0, 1.0)


def triangle(name: str, a: float, b: float, c: float) -> FuzzySet:
    """Triangular set with feet ``a``, ``c`` and peak ``b`` (``a <= b <= c``, ``a < c``)."""
    return FuzzySet(name, a, b, b, c)


def trapezoid(name: str, a: float, b: float, c: float, d: float) -> FuzzySet:
    """Trapezoidal set with feet ``a``, ``d`` and core ``[b, c]``."""
    return FuzzySet(name, a, b, c, d)


@dataclass(frozen=True)
class FuzzyVariable:
    """A linguistic variable: universe ``[lo, hi]`` and ordered sets.

    Validation (``ValueError`` with the reason): ``lo < hi`` finite; at least one set;
    set names unique; sets *sorted*: each of the vertex sequences ``a``, ``b``, ``c``, ``d``
    non-decreasing along the tuple and the core centres strictly increasing; every set's
    support meets the open universe (``d > lo`` and ``a < hi``).
    """

    name: str
    lo: float
    hi: float
    sets: tuple[FuzzySet, ...]

    def __post_init__(self) -> None:
        lo = _as_float(self.lo, f"lo of variable {self.name!r}")
        hi = _as_float(self.hi, f"hi of variable {self.name!r}")
        object.__setattr__(self, "lo", lo)
        object.__setattr__(self, "hi", hi)
        if not lo < hi:
            raise ValueError(
                f"variable {self.name!r}: universe needs lo < hi, got [{lo!r}, {hi!r}]"
            )
        sets = tuple(self.sets)
        object.__setattr__(self, "sets", sets)
        if not sets:
            raise ValueError(f"variable {self.name!r}: needs at least one fuzzy set")
        for s in sets:
            if not isinstance(s, FuzzySet):
                raise ValueError(
                    f"variable {self.name!r}: sets must be FuzzySet (use triangle() or "
                    f"trapezoid()), got {type(s).__name__}"
                )
        names = [s.name for s in sets]
        if len(set(names)) != len(names):
            raise ValueError(f"variable {self.name!r}: set names must be unique, got {names}")
        for s in sets:
            if not (s.d > lo and s.a < hi):
                raise ValueError(
                    f"variable {self.name!r}: set {s.name!r} with support [{s.a}, {s.d}] "
                    f"does not meet the universe [{lo}, {hi}]"
                )
        for prev, nxt in itertools.pairwise(sets):
            for k in "abcd":
                if getattr(nxt, k) < getattr(prev, k):
                    raise ValueError(
                        f"variable {self.name!r}: sets must be sorted left to right; vertex "
                        f"{k} of {nxt.name!r} ({getattr(nxt, k)}) is left of vertex {k} of "
                        f"{prev.name!r} ({getattr(prev, k)})"
                    )
            if not nxt.center > prev.center:
                raise ValueError(
                    f"variable {self.name!r}: sets must be sorted with strictly increasing "
                    f"core centres; {nxt.name!r} (centre {nxt.center}) does not come after "
                    f"{prev.name!r} (centre {prev.center})"
                )

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.sets)

    @property
    def midpoint(self) -> float:
        return 0.5 * (self.lo + self.hi)

    def index(self, label: str) -> int:
        try:
            return self.names.index(label)
        except ValueError:
            raise ValueError(
                f"variable {self.name!r} has no set named {label!r}; allowed: {self.names}"
            ) from None


def uniform_triangles(
    name: str, lo: float, hi: float, labels: Sequence[str]
) -> FuzzyVariable:
    """``n = len(labels)`` triangles with peaks evenly spaced on ``[lo, hi]`` (ends included).

    Each triangle has half-width ``w = (hi - lo) / (n - 1)`` (neighbouring memberships sum
    to 1); the end triangles extend ``w`` beyond the universe, so they are shoulders for an
    input and half triangles for an output.
    """
    n = len(labels)
    if n < 2:
        raise ValueError(f"uniform_triangles needs at least 2 labels, got {n}")
    lo_f, hi_f = _as_float(lo, "lo"), _as_float(hi, "hi")
    if not lo_f < hi_f:
        raise ValueError(f"uniform_triangles needs lo < hi, got [{lo_f}, {hi_f}]")
    # (lo (n-1-i) + hi i) / (n-1): mirror-symmetric rounding on a symmetric universe
    peaks = [(lo_f * (n - 1 - i) + hi_f * i) / (n - 1) for i in range(n)]
    w = (hi_f - lo_f) / (n - 1)
    # feet are the neighbours' peaks exactly (not p -+ w, which rounds differently), so
    # the partition is exactly Ruspini and sets i, i+2 touch but do not overlap
    feet = [peaks[0] - w, *peaks, peaks[-1] + w]
    sets = tuple(
        triangle(str(lab), feet[i], feet[i + 1], feet[i + 2]) for i, lab in enumerate(labels)
    )
    return FuzzyVariable(name, lo_f, hi_f, sets)


# ----------------------------------------------------------------------------------------
# Static geometry (NumPy, trace time): sets as polylines truncated to the universe.
# ----------------------------------------------------------------------------------------

Polyline = tuple[tuple[float, float], ...]  # ((x0, y0), (x1, y1), ...), x non-decreasing


def set_polyline(s: FuzzySet, lo: float, hi: float) -> Polyline:
    """The membership of ``s`` restricted to ``[lo, hi]`` as a polyline.

    Vertices are the set's vertices inside the universe plus the two universe ends (with
    the membership value there). Zero-length steps (vertical edges) appear as two vertices
    with the same x; integrating over an edge of zero length contributes nothing, so they
    need no special case downstream.
    """
    xs = [lo, *sorted({v for v in s.vertices if lo < v < hi}), hi]
    pts: list[tuple[float, float]] = []
    for x in xs:
        # at a vertical edge emit both the bottom and the top vertex, in order
        if s.a == s.b == x:
            pts += [(x, 0.0), (x, 1.0)] if x > lo else [(x, 1.0)]
            continue
        if s.c == s.d == x:
            pts += [(x, 1.0), (x, 0.0)] if x < hi else [(x, 1.0)]
            continue
        pts.append((x, float(s.membership_np(np.array([x]))[0])))
    return tuple(pts)


def poly_eval(poly: Polyline, x: float, side: int) -> float:
    """Value of a polyline at x; at a vertical step take the left (-1) or right (+1) limit."""
    pts = poly
    if side < 0:
        for (x0, y0), (x1, y1) in itertools.pairwise(pts):
            if x0 < x <= x1:
                return y0 + (y1 - y0) * (x - x0) / (x1 - x0)
        return pts[0][1]
    for (x0, y0), (x1, y1) in itertools.pairwise(pts):
        if x0 <= x < x1:
            return y0 + (y1 - y0) * (x - x0) / (x1 - x0)
    return pts[-1][1]


def polyline_min(p: Polyline, q: Polyline) -> Polyline:
    """Pointwise minimum of two polylines over the same ``[lo, hi]`` (with crossings)."""
    xs = sorted({x for x, _ in p} | {x for x, _ in q})
    # add crossing points inside every elementary interval
    extra = []
    for x0, x1 in itertools.pairwise(xs):
        if x1 <= x0:
            continue
        d0 = poly_eval(p, x0, +1) - poly_eval(q, x0, +1)
        d1 = poly_eval(p, x1, -1) - poly_eval(q, x1, -1)
        if d0 * d1 < 0:
            extra.append(x0 + (x1 - x0) * d0 / (d0 - d1))
    xs = sorted(set(xs) | set(extra))
    out: list[tuple[float, float]] = []
    for x in xs:
        left = min(poly_eval(p, x, -1), poly_eval(q, x, -1))
        right = min(poly_eval(p, x, +1), poly_eval(q, x, +1))
        if x == xs[0]:
            out.append((x, right))
        elif x == xs[-1]:
            out.append((x, left))
        elif left == right:
            out.append((x, left))
        else:
            out += [(x, left), (x, right)]
    return tuple(out)

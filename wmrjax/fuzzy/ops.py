"""The min/max algebra the engine is written against: exact or smooth.

Every non-smooth primitive the engine uses (min, max, clipping, saturation of the inputs)
goes through one of two small objects, so the exact engine and its smooth variant share
all the code (memberships, rule firing, the closed-form centroid):

``EXACT``
    ``jnp.minimum`` / ``jnp.maximum`` / ``jnp.clip``.
``SmoothOps(tau)``
    C^1 replacements with temperature ``tau > 0`` (a traced scalar is fine), each equal
    to the exact primitive outside a band of width ``tau`` around its kink:

    * ``min(a, b) = min(a, b) - (tau - |a - b|)_+^2 / (4 tau)`` (``max`` with ``+``):
      piecewise quadratic, error at most ``tau / 4`` (at ``a == b``), slopes in
      ``[0, 1]``; ``relu(x) = max(x, 0)``.
    * ``min_nn(a, b) = min(a, b) + (tau - (a + b))_+^2 / (4 tau)`` for grades
      ``a, b >= 0``: *zero-preserving* (``min_nn(0, x) == 0``: then ``a + b = |a - b|``
      and the two corrections cancel), non-negative, still within ``tau / 4`` and C^1.
      ``max_nn(a, b) = a + b - min_nn(a, b)`` (the identity ``max = a + b - min``), also
      zero-preserving. So a rule whose premise has grade 0 fires exactly 0 and an output
      set no rule reaches stays exactly empty -- no O(tau) bias from the ~45 inactive
      rules of the paper's table (a sqrt-based smooth min without this loses a factor
      ~10 in accuracy).
    * ``saturate(x, lo, hi)`` (input clipping) is the smooth max/min with the band
      ``tau * l`` (``l`` the shortest ramp of the variable's sets, so the grade error it
      causes is about ``tau`` too). It never squares ``x``: exact, with zero gradient,
      for inputs as large as ``1e30`` in float32.

    Why piecewise quadratics and not ``sqrt``/``exp`` smoothing (C-infinity): XLA does
    not fuse "expensive" ops (sqrt, rsqrt, divide, exp, log) that have several users. A
    sqrt-smoothed engine needed a division-free rewrite just to fuse its forward pass,
    and its reverse pass still split into a great many kernels (docs/performance.md).
    Only add/mul/compare/select here.

Complex step: the smooth primitives also take complex arguments, branching on the real
part, so the engine evaluated at ``x + i h`` (``h`` tiny) carries its exact derivative
along in the imaginary part: ``Im f(x + i h) / h = f'(x)`` up to ``O(h^2)``, with no
cancellation (Squire & Trapp 1998). Unlike autodiff, which doubles the graph and shares
every primal value with its tangent, this keeps the graph of the value, which XLA fuses
into a few loops; see :func:`wmrjax.fuzzy._smooth.partials_fn`.

The temperature is in units of membership grade (and of the shortest ramp length for the
saturation and for vertical edges), so one value suits any universe.
"""

from __future__ import annotations

from typing import Any

import jax.numpy as jnp
import numpy as np

__all__ = ["EXACT", "ExactOps", "SmoothOps"]

Array = Any


class ExactOps:
    """Exact primitives (see the module docstring)."""

    smooth = False

    @staticmethod
    def min(a: Array, b: Array) -> Array:
        return jnp.minimum(a, b)

    @staticmethod
    def max(a: Array, b: Array) -> Array:
        return jnp.maximum(a, b)

    min_nn = min
    max_nn = max

    @staticmethod
    def relu(x: Array) -> Array:
        return jnp.maximum(x, 0.0)

    @staticmethod
    def saturate(x: Array, lo: float, hi: float, scale: float) -> Array:
        return jnp.clip(x, lo, hi)

    @staticmethod
    def vertical_ramp(x: Array, at: float, rising: bool, scale: float) -> Array:
        """Grade of a vertical edge at ``at``: a closed step (1 at the edge itself)."""
        one, zero = jnp.ones_like(x), jnp.zeros_like(x)
        return jnp.where(x >= at, one, zero) if rising else jnp.where(x <= at, one, zero)


EXACT = ExactOps()


def smallest_temperature(dtype: Any) -> float:
    """Lower clamp for ``tau``: ``0.25 / tau`` and ``tau**2`` stay finite and normal."""
    return float(np.sqrt(np.finfo(dtype).tiny)) * 16.0


class SmoothOps:
    """Smooth primitives at temperature ``tau`` (see the module docstring)."""

    smooth = True

    def __init__(self, tau: Array, dtype: Any) -> None:
        tau = jnp.asarray(tau, dtype)
        if tau.ndim:
            raise ValueError(f"temperature must be a scalar, got shape {tau.shape}")
        # tau <= 0 would divide by 0 in 1/(4 tau); clamp it to a tiny positive value
        self.tau = jnp.maximum(tau, smallest_temperature(dtype))
        self.inv4 = 0.25 / self.tau  # scalar: the array ops stay division-free

    def _corner(self, t: Array, c: Array, inv4: Array) -> Array:
        # (t - c)_+^2 / (4 t): the quadratic that rounds a corner over a band of width t
        g = t - c
        if jnp.iscomplexobj(g):  # complex step: the branch by the real part
            return jnp.where(jnp.real(g) > 0, g * g * inv4, jnp.zeros_like(g))
        g = jnp.maximum(g, 0.0)
        return g * g * inv4

    def _minmax(self, a: Array, b: Array, upper: bool, t: Array, inv4: Array) -> Array:
        # min(a, b) - (t - |a - b|)_+^2 / (4 t) (max: + ...). The selected operand and
        # |a - b| come from the *same* branch (a >= b), so autodiff sees the kink of the
        # min and of |a - b| cancel exactly (derivative 1/2 each at a tie); jnp.minimum
        # and jnp.abs use unrelated tie conventions and would not.
        d = a - b
        pos = jnp.real(d) >= 0  # jnp.real: a no-op on real arrays (complex step: below)
        ad = jnp.where(pos, d, -d)
        corr = self._corner(t, ad, inv4)
        return jnp.where(pos, a, b) + corr if upper else jnp.where(pos, b, a) - corr

    def min(self, a: Array, b: Array) -> Array:
        return self._minmax(a, b, False, self.tau, self.inv4)

    def max(self, a: Array, b: Array) -> Array:
        return self._minmax(a, b, True, self.tau, self.inv4)

    def relu(self, x: Array) -> Array:
        return self.max(x, jnp.zeros_like(x))

    def _nn(self, a: Array, b: Array, upper: bool) -> Array:
        # Zero-preserving smooth min / max of grades a, b >= 0, written through
        # sigma = a + b and |d| = |a - b| only:
        #   min_nn = (sigma - |d|)/2 - c(|d|) + c(sigma),  max_nn = sigma - min_nn,
        # with c(x) = (tau - x)_+^2 / (4 tau). At a = 0, sigma = |d| = b and everything
        # cancels exactly. Each operand is used twice (not four times as in
        # "a + b - min(a, b)"): in a tree of smooth maxima XLA duplicates shared operands
        # across kernels in the reverse pass, and that reuse factor compounds per level of
        # the tree.
        # The kink of |d| at 0 cancels against c(|d|) whatever the sign convention of
        # d|x|/dx at 0, so jnp.abs is safe here.
        sigma = a + b
        d = a - b
        ad = jnp.where(jnp.real(d) >= 0, d, -d) if jnp.iscomplexobj(d) else jnp.abs(d)
        half = 0.5 * ad
        corr = self._corner(self.tau, ad, self.inv4) - self._corner(self.tau, sigma, self.inv4)
        if upper:
            return 0.5 * sigma + half + corr
        return 0.5 * sigma - half - corr

    def min_nn(self, a: Array, b: Array) -> Array:
        return self._nn(a, b, False)

    def max_nn(self, a: Array, b: Array) -> Array:
        return self._nn(a, b, True)

    def saturate(self, x: Array, lo: float, hi: float, scale: float) -> Array:
        t = self.tau * scale
        inv4 = 0.25 / t
        lo_a = jnp.full_like(x, lo)
        hi_a = jnp.full_like(x, hi)
        return self._minmax(self._minmax(x, lo_a, True, t, inv4), hi_a, False, t, inv4)

    def vertical_ramp(self, x: Array, at: float, rising: bool, scale: float) -> Array:
        """A vertical edge becomes a ramp of width ``tau * scale`` ending at ``at``
        (grade 1 at the edge, as in the exact closed step); clipping happens later."""
        inv = 1.0 / (self.tau * scale)  # scalar; keeps the array ops division-free
        return (x - at) * inv + 1.0 if rising else (at - x) * inv + 1.0

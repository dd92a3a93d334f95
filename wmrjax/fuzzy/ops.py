"""The min/max algebra the engine is written against: exact or smooth.

Every non-smooth primitive the engine uses (min, max, clipping, saturation of the inputs)
goes through one of two small objects, so the exact engine and its smooth variant share
all the code (memberships, rule firing, the closed-form centroid):

``EXACT``
    ``jnp.minimum`` / ``jnp.maximum`` / ``jnp.clip``.
``SmoothOps(tau)``
    C-infinity replacements with temperature ``tau > 0`` (a traced scalar is fine):

    * ``max(a, b) = (a + b + sqrt((a - b)^2 + tau^2)) / 2`` ("hyperbolic" smoothing;
      ``min`` with the minus sign). Error at most ``tau / 2`` (at ``a == b``), slopes in
      ``[0, 1]``. Costs one ``sqrt``, no ``exp``/``log`` -- it runs inside long rollouts.
    * ``min_nn(a, b) = a * b / max(a, b)`` for non-negative grades: zero-preserving
      (``min_nn(0, x) == 0``), so a rule whose premise has grade 0 fires exactly 0 and
      inactive output sets stay (almost) empty instead of being lifted to ``O(tau)``; the
      error is still at most ``tau / 2``. ``max_nn(a, b) = a + b - min_nn(a, b)``
      (the identity ``max = a + b - min``), also zero-preserving.
    * ``saturate(x, lo, hi)`` (the input clipping) uses the numerically stable form
      ``max(a, b) + tau'^2 / (2 (sqrt(d^2 + tau'^2) + |d|))`` with ``d = a - b`` and
      ``tau' = tau * (hi - lo) / 2``, which stays exact and has finite (zero) gradients
      for inputs as large as ``1e30`` in float32 (``d^2`` overflows to ``inf``, the
      correction term goes to 0 and no ``inf - inf`` appears).

The temperature is in units of membership grade (and of half the universe width for the
saturation), so one value suits any universe.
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
    def saturate(x: Array, lo: float, hi: float) -> Array:
        return jnp.clip(x, lo, hi)

    @staticmethod
    def vertical_ramp(x: Array, at: float, rising: bool, half_width: float) -> Array:
        """Grade of a vertical edge at ``at``: a closed step (1 at the edge itself)."""
        one, zero = jnp.ones_like(x), jnp.zeros_like(x)
        return jnp.where(x >= at, one, zero) if rising else jnp.where(x <= at, one, zero)


EXACT = ExactOps()


def smallest_temperature(dtype: Any) -> float:
    """Lower clamp for ``tau``: ``tau**2`` must stay a normal number (no FTZ to 0)."""
    return float(np.sqrt(np.finfo(dtype).tiny)) * 16.0


class SmoothOps:
    """Smooth primitives at temperature ``tau`` (see the module docstring)."""

    smooth = True

    def __init__(self, tau: Array, dtype: Any) -> None:
        tau = jnp.asarray(tau, dtype)
        # a tau of 0 (or below) would put sqrt at 0 and give NaN gradients; clamp it to
        # the smallest value whose square is still a normal float
        self.tau = jnp.maximum(tau, smallest_temperature(dtype))
        self.tau2 = self.tau * self.tau

    def _hyp(self, d: Array) -> Array:
        return jnp.sqrt(d * d + self.tau2)

    def min(self, a: Array, b: Array) -> Array:
        return 0.5 * (a + b - self._hyp(a - b))

    def max(self, a: Array, b: Array) -> Array:
        return 0.5 * (a + b + self._hyp(a - b))

    def relu(self, x: Array) -> Array:
        return 0.5 * (x + self._hyp(x))

    def min_nn(self, a: Array, b: Array) -> Array:
        # a, b >= 0: a b / max_tau(a, b); max_tau >= tau / 2 > 0, so no division by 0
        return a * b / self.max(a, b)

    def max_nn(self, a: Array, b: Array) -> Array:
        return a + b - self.min_nn(a, b)

    def _stable_max(self, a: Array, b: Array, t2: Array) -> Array:
        d = a - b
        ad = jnp.abs(d)
        return jnp.maximum(a, b) + t2 / (2.0 * (jnp.sqrt(d * d + t2) + ad))

    def _stable_min(self, a: Array, b: Array, t2: Array) -> Array:
        d = a - b
        ad = jnp.abs(d)
        return jnp.minimum(a, b) - t2 / (2.0 * (jnp.sqrt(d * d + t2) + ad))

    def saturate(self, x: Array, lo: float, hi: float) -> Array:
        t = self.tau * (0.5 * (hi - lo))
        t2 = t * t
        return self._stable_min(self._stable_max(x, lo, t2), hi, t2)

    def vertical_ramp(self, x: Array, at: float, rising: bool, half_width: float) -> Array:
        """A vertical edge becomes a ramp of width ``tau * half_width`` ending at ``at``
        (grade 1 at the edge, as in the exact closed step); clipping happens later."""
        eps = self.tau * half_width
        return (x - at) / eps + 1.0 if rising else (at - x) / eps + 1.0

"""Angles, in radians: the one wrapping convention of the package.

A heading error ``wrap(ψ - θ)`` lies in ``(-π, π]``: ``π`` stays ``π`` and ``-π`` maps to
``π``. The in-loop cost terms (:mod:`wmrjax.sim.running`) and the recorded metrics
(:mod:`wmrjax.analysis.metrics`, which re-exports :func:`wrap_angle`) both use it.
"""

from __future__ import annotations

from typing import Any

import jax.numpy as jnp

__all__ = ["wrap_angle"]

Array = Any


def wrap_angle(angle: Array) -> Array:
    """Wrap angles (rad) to (-π, π]: ``π`` stays ``π`` and ``-π`` maps to ``π``.

    The gradient is 1 everywhere (away from the jump at the boundary).
    """
    angle = jnp.asarray(angle)
    return jnp.pi - jnp.mod(jnp.pi - angle, 2.0 * jnp.pi)

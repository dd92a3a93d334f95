"""Switching laws ``psi(s)`` of the sliding-mode reaching term ``w = rho psi(s)``.

``sign``: the ideal discontinuous law (chatters at the sample rate).
``saturation``: ``clip(s/phi, -1, 1)``, a boundary layer of half-width ``phi``.
``tanh``: ``tanh(s/phi)``, smooth everywhere.

``phi`` has the units of ``s``. The law is static structure (a string in the controller),
``phi`` a traced gain.
"""

from __future__ import annotations

from typing import Any

import jax.numpy as jnp

__all__ = ["SWITCHING_LAWS", "switching_law"]

Array = Any

SWITCHING_LAWS = ("sign", "saturation", "tanh")


def switching_law(name: str, s: Array, phi: Array) -> Array:
    """Evaluate the switching law ``name`` at ``s`` with width ``phi`` (ignored by sign)."""
    if name == "sign":
        return jnp.sign(s)
    if name == "saturation":
        return jnp.clip(s / phi, -1.0, 1.0)
    if name == "tanh":
        return jnp.tanh(s / phi)
    raise ValueError(f"unknown switching law {name!r}; allowed: {', '.join(SWITCHING_LAWS)}")

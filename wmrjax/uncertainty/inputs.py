"""How a run's measurement noise and torque disturbance reach the time loop.

Two choices, each a small frozen (hashable) object passed as ``inputs=`` to
:func:`wmrjax.montecarlo.ensemble.run_one_terms` and
:func:`~wmrjax.montecarlo.ensemble.ensemble_terms`:

``Drawn()``
    drawn before the loop as ``(N, 5)`` and ``(N, 2)`` arrays
    (:meth:`wmrjax.uncertainty.scenarios.Scenario.sample`) that the loop reads: ``O(N)``
    memory per run. Works with every PRNG key; the only choice for a recorded rollout.
``Streamed()``
    made inside the loop, a segment at a time, from the same random numbers
    (:meth:`wmrjax.uncertainty.scenarios.Scenario.stream`, :mod:`wmrjax.uncertainty.streams`):
    nothing of length ``N`` exists, so memory does not depend on the horizon. The noise
    is bit-identical to the drawn one, the disturbance equal to rounding. Needs Threefry
    keys under ``jax_threefry_partitionable`` (JAX's default); any other key is a
    ``ValueError`` (never a silent switch to the arrays).
"""

from __future__ import annotations

import dataclasses
from typing import Any

__all__ = ["INPUTS", "Drawn", "Streamed", "check_inputs"]


@dataclasses.dataclass(frozen=True)
class Drawn:
    """Noise and disturbance drawn before the loop as ``(N, ...)`` arrays (the default)."""


@dataclasses.dataclass(frozen=True)
class Streamed:
    """Noise and disturbance made inside the loop, a segment at a time (see the module
    docstring: Threefry keys only)."""


#: The allowed ``inputs=`` choices.
INPUTS = (Drawn, Streamed)


def check_inputs(inputs: Any, allowed: tuple[type, ...] = INPUTS, where: str = "inputs") -> Any:
    """``inputs`` if it is an instance of one of ``allowed`` (a subset of :data:`INPUTS`).

    Raises:
        TypeError: ``inputs`` is not a :class:`Drawn` or :class:`Streamed` instance (a bool,
            a string, the class itself...).
        ValueError: it is one, but not one ``allowed`` here (``Streamed()`` for a rollout
            that records the trajectory).
    """
    names = " or ".join(f"wmrjax.uncertainty.{c.__name__}()" for c in allowed)
    if not isinstance(inputs, INPUTS):
        hint = ""
        if isinstance(inputs, type) and issubclass(inputs, INPUTS):
            hint = f" (an instance, {inputs.__name__}(), not the class)"
        raise TypeError(f"{where}={inputs!r} is not allowed; allowed: {names}{hint}")
    if not isinstance(inputs, allowed):
        raise ValueError(f"{where}={inputs!r} is not allowed here; allowed: {names}")
    return inputs

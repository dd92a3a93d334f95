"""Bounded log parametrisation of controller gains, for gradient-based tuning.

Each tuned gain ``g`` (a per-axis array) is written through an unconstrained ``z``::

    g = exp(log lo + (log hi - log lo) * sigmoid(z))

so every value of ``z`` gives a positive gain inside ``[lo, hi]``, steps in ``z`` are
relative changes of ``g`` (gains of different units and scales get comparable steps),
and gradients never push a gain through zero. The bounds default to ``[d / 20, 20 d]``
around the controller's documented default ``d``. Gains not tuned (e.g. the smooth
variants' ``temperature``) are taken from a template and never touched.

The tuned set per controller (:data:`TUNED`) follows the paper: FL ``kp, kd``; SMC
``kp, ki, kd, rho`` (and ``phi`` for the saturation and tanh laws); FSMC
``kp, ki, kd, kf, g_s, g_ds``.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["TUNED", "GainSpace", "gain_space_for"]

Array = Any

TUNED: dict[str, tuple[str, ...]] = {
    "fl": ("kp", "kd"),
    "smc": ("kp", "ki", "kd", "rho"),
    "fsmc": ("kp", "ki", "kd", "kf", "g_s", "g_ds"),
}


@dataclasses.dataclass(frozen=True)
class GainSpace:
    """Maps an unconstrained dict ``z`` of per-axis arrays to a gains pytree and back.

    Attributes:
        names: tuned gain names.
        lower, upper: per name, the bounds (tuples of 2 floats, per axis).
    """

    names: tuple[str, ...]
    lower: tuple[tuple[float, ...], ...]
    upper: tuple[tuple[float, ...], ...]

    def __post_init__(self) -> None:
        for n, lo, hi in zip(self.names, self.lower, self.upper):
            if not all(0 < a < b < np.inf for a, b in zip(lo, hi)):
                raise ValueError(f"gain bounds for {n!r}: need 0 < lower < upper, got "
                                 f"{lo} and {hi}")

    def to_gains(self, z: dict[str, Array], template: Any) -> Any:
        """``z`` -> gains: the tuned fields from ``z``, the others from ``template``."""
        changes = {}
        for n, lo, hi in zip(self.names, self.lower, self.upper):
            llo, lhi = jnp.log(jnp.asarray(lo)), jnp.log(jnp.asarray(hi))
            changes[n] = jnp.exp(llo + (lhi - llo) * jax.nn.sigmoid(z[n]))
        leaves = {f.name: getattr(template, f.name) for f in dataclasses.fields(template)}
        leaves.update(changes)
        return jax.tree_util.tree_unflatten(jax.tree_util.tree_structure(template),
                                            [leaves[f.name] for f in dataclasses.fields(template)])

    def from_gains(self, gains: Any) -> dict[str, Array]:
        """gains -> ``z``; raises ``ValueError`` for a gain outside its bounds."""
        z = {}
        for n, lo, hi in zip(self.names, self.lower, self.upper):
            g = np.broadcast_to(np.asarray(getattr(gains, n), dtype=float), (len(lo),))
            if np.any(g <= np.asarray(lo)) or np.any(g >= np.asarray(hi)):
                raise ValueError(f"initial gain {n}={g.tolist()} is outside the tuning bounds "
                                 f"({list(lo)}, {list(hi)}); allowed: strictly inside")
            u = (np.log(g) - np.log(lo)) / (np.log(hi) - np.log(lo))
            z[n] = jnp.asarray(np.log(u) - np.log1p(-u))
        return z


def gain_space_for(ctrl: str, controller: Any, factor: float = 20.0,
                   names: tuple[str, ...] | None = None) -> GainSpace:
    """The default gain space of a registered controller: bounds ``[d/factor, d*factor]``."""
    if names is None:
        if ctrl not in TUNED:
            raise ValueError(f"no tuned gain set for controller {ctrl!r}; allowed: "
                             f"{', '.join(TUNED)}")
        names = TUNED[ctrl]
        if ctrl == "smc" and getattr(controller, "switch", "sign") != "sign":
            names = (*names, "phi")
    d = controller.default_gains()
    lower, upper = [], []
    for n in names:
        v = np.broadcast_to(np.asarray(getattr(d, n), dtype=float), (2,))
        lower.append(tuple(float(x) / factor for x in v))
        upper.append(tuple(float(x) * factor for x in v))
    return GainSpace(tuple(names), tuple(lower), tuple(upper))

"""The Mamdani inference engine.

``MamdaniEngine(inputs, output, rules, and_op="min", implication="min",
aggregation="max", defuzzification="centroid")``

* ``inputs``: tuple of :class:`~wmrjax.fuzzy.sets.FuzzyVariable`, one per input
  (``m >= 1``); crisp inputs are clipped to each universe first (end sets = shoulders).
* ``output``: the output :class:`~wmrjax.fuzzy.sets.FuzzyVariable`; its sets are truncated
  to its universe.
* ``rules``: full-grid rule table, array-like of shape ``(n_1, ..., n_m)``; entry
  ``[i_1, ..., i_m]`` is the consequent's output-set index (or name), ``-1``/``None`` for
  no rule. Stored as nested tuples.
* ``and_op``: ``"min"`` or ``"prod"`` (premise conjunction).
* ``implication``: ``"min"`` (clip) or ``"prod"`` (scale).
* ``aggregation``: ``"max"`` or ``"sum"`` (sum adds the implied set of *every* rule, so two
  rules with the same consequent count twice, as in MATLAB's ``sum``).
* ``defuzzification``: ``"centroid"`` (exact, closed form), ``"bisector"`` (exact),
  ``"mom"`` (mean of the maximising points of the aggregate, exact) or
  ``"weighted_average"`` (firing-weighted average of the output sets' peaks,
  ``sum_j h_j c_j / sum_j h_j`` with ``h_j`` the aggregated strength of set ``j`` and
  ``c_j`` the midpoint of its core inside the universe, e.g. 1 for the paper's PB).

When no rule fires (the aggregate is identically 0) every defuzzifier returns the output
universe midpoint.

Calling
-------
``engine(x_1, ..., x_m)`` evaluates the exact output for arrays of any broadcastable
shapes (the result has the broadcast shape and the inputs' floating dtype; ints become
the default float). Works under ``jit``, ``vmap`` and ``grad`` (the exact output is
piecewise smooth; use the smooth variant for gradients),
in float32 and float64. The engine is a frozen dataclass of tuples: hashable, so it can
be a static argument of ``jax.jit`` or a static field of a controller.

``engine.smooth(x_1, ..., x_m, temperature=DEFAULT_TEMPERATURE)`` is the differentiable
(C^1) surrogate: the same formulas with every min/max/clip rounded over a band of width
``temperature`` (a grade; it may be traced), within about ``0.43 temperature`` of the exact
output for the paper's engine (``DOCUMENTED_DEVIATION``). How its value and derivatives
are computed is private to the package (:mod:`wmrjax.fuzzy._smooth`).

``engine.evaluate(..., path="auto" | "structured" | "general")`` forces a centroid
method: the *structured* closed form (chosen automatically when the output partition
allows it, see :mod:`wmrjax.fuzzy.centroid`) or the *general* breakpoint method.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import jax.numpy as jnp
import numpy as np

from wmrjax.fuzzy._smooth import DEFAULT_TEMPERATURE, smooth_flat
from wmrjax.fuzzy.centroid import (
    aggregate_at,
    general_defuzz,
    safe_ratio,
    structured_centroid,
    structured_plan,
    weighted_average,
)
from wmrjax.fuzzy.membership import input_memberships
from wmrjax.fuzzy.ops import EXACT
from wmrjax.fuzzy.rules import aggregate_levels, normalize_rules, rule_groups, rule_strengths
from wmrjax.fuzzy.sets import FuzzyVariable

__all__ = ["AGGREGATIONS", "AND_OPS", "DEFUZZIFICATIONS", "IMPLICATIONS", "MamdaniEngine"]

Array = Any

AND_OPS = ("min", "prod")
IMPLICATIONS = ("min", "prod")
AGGREGATIONS = ("max", "sum")
DEFUZZIFICATIONS = ("centroid", "bisector", "mom", "weighted_average")


def _check_choice(value: Any, allowed: tuple[str, ...], what: str) -> str:
    if not isinstance(value, str) or value not in allowed:
        raise ValueError(f"{what} must be one of {allowed}, got {value!r}")
    return value


@dataclass(frozen=True)
class MamdaniEngine:
    """Mamdani fuzzy inference system (see the module docstring)."""

    inputs: tuple[FuzzyVariable, ...]
    output: FuzzyVariable
    rules: tuple
    and_op: str = "min"
    implication: str = "min"
    aggregation: str = "max"
    defuzzification: str = "centroid"

    def __post_init__(self) -> None:
        inputs = self.inputs
        if isinstance(inputs, FuzzyVariable):
            inputs = (inputs,)
        inputs = tuple(inputs)
        if not inputs:
            raise ValueError("MamdaniEngine needs at least one input variable")
        for v in (*inputs, self.output):
            if not isinstance(v, FuzzyVariable):
                raise ValueError(
                    f"inputs and output must be FuzzyVariable, got {type(v).__name__}"
                )
        object.__setattr__(self, "inputs", inputs)
        _check_choice(self.and_op, AND_OPS, "and_op")
        _check_choice(self.implication, IMPLICATIONS, "implication")
        _check_choice(self.aggregation, AGGREGATIONS, "aggregation")
        _check_choice(self.defuzzification, DEFUZZIFICATIONS, "defuzzification")
        sizes = tuple(len(v.sets) for v in inputs)
        rules = normalize_rules(self.rules, sizes, self.output.names)
        object.__setattr__(self, "rules", rules)

    # ------------------------------------------------------------------ static helpers
    @property
    def n_inputs(self) -> int:
        return len(self.inputs)

    @property
    def rule_table(self) -> np.ndarray:
        """The rule table as an int array of shape ``(n_1, ..., n_m)`` (-1 = no rule)."""
        return np.asarray(self.rules, dtype=int).reshape(tuple(len(v.sets) for v in self.inputs))

    @property
    def structured(self) -> bool:
        """Whether the exact centroid uses the structured closed form (fast path)."""
        return structured_plan(self.output, self.implication, self.aggregation) is not None

    def replace(self, **changes: Any) -> MamdaniEngine:
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    # ------------------------------------------------------------------ evaluation
    def _prepare(self, xs: tuple[Any, ...]) -> list[Array]:
        if len(xs) != self.n_inputs:
            raise ValueError(
                f"this engine takes {self.n_inputs} inputs "
                f"({', '.join(v.name for v in self.inputs)}), got {len(xs)}"
            )
        arrs = [jnp.asarray(x) for x in xs]
        dtype = jnp.result_type(*arrs)
        if not jnp.issubdtype(dtype, jnp.floating):
            dtype = jnp.result_type(float)
        arrs = [a.astype(dtype) for a in arrs]
        return list(jnp.broadcast_arrays(*arrs))

    def _fire(self, xs: list[Array], ops: Any) -> tuple[list[list[Array]], list[Array]]:
        mus = [input_memberships(v, x, ops) for v, x in zip(self.inputs, xs)]
        strengths = rule_strengths(mus, rule_groups(self.rules, len(self.output.sets)),
                                   self.and_op, ops)
        levels = aggregate_levels(strengths, self.aggregation, ops, like=xs[0])
        return strengths, levels

    def levels(self, *xs: Any) -> Array:
        """Aggregated strength of every output set, shape ``broadcast + (n_out,)``."""
        x = self._prepare(xs)
        return jnp.stack(self._fire(x, EXACT)[1], axis=-1)

    def __call__(self, *xs: Any) -> Array:
        return self.evaluate(*xs)

    def evaluate(self, *xs: Any, path: str = "auto") -> Array:
        """Exact output; ``path`` selects the centroid method (see the module docstring)."""
        _check_choice(path, ("auto", "structured", "general"), "path")
        x = self._prepare(xs)
        strengths, levels = self._fire(x, EXACT)
        mid = self.output.midpoint
        if self.defuzzification == "weighted_average":
            return weighted_average(levels, self.output)
        plan = structured_plan(self.output, self.implication, self.aggregation)
        if self.defuzzification == "centroid" and path != "general" and plan is not None:
            num, den = structured_centroid(plan, levels, strengths, EXACT)
            return safe_ratio(num, den, mid)
        if path == "structured":
            raise ValueError(
                "the structured path needs defuzzification='centroid' and either sum "
                "aggregation or an output partition where at most two sets overlap"
            )
        set_idx, h = self._pieces(strengths, levels)
        if not set_idx:
            return jnp.full_like(x[0], mid)
        return general_defuzz(
            self.output, set_idx, h, self.implication, self.aggregation, self.defuzzification
        )

    def _pieces(
        self, strengths: list[list[Array]], levels: list[Array]
    ) -> tuple[tuple[int, ...], Array | None]:
        """Implied sets for the general path: per output set, or per rule (sum + min)."""
        if self.aggregation == "sum" and self.implication == "min":
            idx = tuple(j for j, g in enumerate(strengths) for _ in g)
            flat = [w for g in strengths for w in g]
            return idx, (jnp.stack(flat, axis=-1) if flat else None)
        return tuple(range(len(levels))), jnp.stack(levels, axis=-1)

    def aggregated_membership(self, u: Any, *xs: Any) -> Array:
        """Exact aggregate ``F(u)`` at output points ``u`` (broadcast with the inputs)."""
        x = self._prepare(xs)
        strengths, levels = self._fire(x, EXACT)
        set_idx, h = self._pieces(strengths, levels)
        u = jnp.asarray(u, x[0].dtype)
        shape = jnp.broadcast_shapes(u.shape, x[0].shape)
        if not set_idx or h is None:
            return jnp.zeros(shape, x[0].dtype)
        h = jnp.broadcast_to(h, (*shape, h.shape[-1]))
        u = jnp.broadcast_to(u, shape)[..., None]
        return aggregate_at(
            self.output, set_idx, h, u, self.implication, self.aggregation
        )[..., 0]

    def smooth(
        self, *xs: Any, temperature: Any = DEFAULT_TEMPERATURE, quad_cells: int = 64
    ) -> Array:
        """Smooth (C^1) surrogate of the output (see the module docstring).

        ``temperature``: ``tau > 0``, in units of membership grade (may be a traced
        scalar: annealing it never recompiles; values <= 0 are clamped to a tiny positive
        one). ``quad_cells``: only for structures whose smooth centroid has no closed
        form, which take it by Gauss quadrature on that many cells between consecutive
        set vertices.
        """
        if self.defuzzification not in ("centroid", "weighted_average"):
            raise ValueError(
                "the smooth variant supports defuzzification 'centroid' or "
                f"'weighted_average', not {self.defuzzification!r}"
            )
        x = self._prepare(xs)
        shape = x[0].shape
        flat = [v.reshape(-1) for v in x]
        tau = jnp.asarray(temperature, flat[0].dtype)
        return smooth_flat(self, quad_cells, tau, *flat).reshape(shape)

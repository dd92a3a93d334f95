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
(C^1) surrogate of :mod:`wmrjax.fuzzy._quadrature`; ``temperature`` may be traced. Its value
comes from the same unrolled code as the exact engine; its derivatives (a
``jax.custom_jvp``) from the complex step on that code or the stacked form of
:mod:`wmrjax.fuzzy._stacked` (see :func:`_partials_fn`), because XLA compiles autodiff of
the unrolled graph very badly.

``engine.evaluate(..., path="auto" | "structured" | "general")`` forces a centroid
method: the *structured* closed form (chosen automatically when the output partition
allows it, see :mod:`wmrjax.fuzzy.centroid`) or the *general* breakpoint method.
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from wmrjax.fuzzy._quadrature import DEFAULT_TEMPERATURE
from wmrjax.fuzzy._stacked import slots, stacked_output
from wmrjax.fuzzy.centroid import general_defuzz, safe_ratio, structured_centroid, structured_plan
from wmrjax.fuzzy.membership import input_memberships
from wmrjax.fuzzy.ops import EXACT, SmoothOps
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

    def _groups(self) -> tuple:
        return _cached_groups(self.rules, len(self.output.sets))

    def _peaks(self) -> tuple[float, ...]:
        lo, hi = self.output.lo, self.output.hi
        return tuple(
            float(np.clip(0.5 * (max(s.b, lo) + min(s.c, hi)), lo, hi)) for s in self.output.sets
        )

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
        strengths = rule_strengths(mus, self._groups(), self.and_op, ops)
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
            return _weighted_average(levels, self._peaks(), mid)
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
        from wmrjax.fuzzy.centroid import aggregate_at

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
        """Smooth surrogate of the output (see :mod:`wmrjax.fuzzy._quadrature`).

        ``temperature``: ``tau > 0`` (may be a traced scalar; clamped below at a tiny
        positive value). ``quad_cells``: only for structures without a smooth closed form
        (see :func:`wmrjax.fuzzy._quadrature.quadrature_stacked`).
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
        return _smooth_flat(self, quad_cells, tau, *flat).reshape(shape)

    def _smooth_unrolled(self, xs: list[Array], tau: Array) -> Array:
        """Smooth value by the unrolled code (one fused loop); same math as stacked.
        Complex ``xs`` give the complex step (see :func:`_partials_fn`)."""
        ops = SmoothOps(tau, jnp.finfo(xs[0].dtype).dtype)  # the real dtype
        width = slots(self.rules, tuple(len(v.sets) for v in self.inputs),
                       len(self.output.sets))[1]
        mus = [input_memberships(v, x, ops) for v, x in zip(self.inputs, xs)]
        strengths = rule_strengths(mus, self._groups(), self.and_op, ops)
        levels = aggregate_levels(strengths, self.aggregation, ops, like=xs[0], width=width)
        mid = self.output.midpoint
        if self.defuzzification == "weighted_average":
            return _weighted_average(levels, self._peaks(), mid)
        plan = structured_plan(self.output, self.implication, self.aggregation)
        assert plan is not None  # callers check _smooth_has_closed_form()
        num, den = structured_centroid(plan, levels, strengths, ops)
        return safe_ratio(num, den, mid)

    def _smooth_has_closed_form(self) -> bool:
        if self.defuzzification == "weighted_average":
            return True
        plan = structured_plan(self.output, self.implication, self.aggregation)
        return plan is not None and plan.smooth_ok


#: Largest point count the smooth value is evaluated point by point for (see _smooth_flat).
_POINTWISE_MAX = 4


@functools.partial(jax.custom_jvp, nondiff_argnums=(0, 1))
def _smooth_flat(engine: MamdaniEngine, quad_cells: int, tau: Array, *xs: Array) -> Array:
    """Smooth output for flat inputs.

    Value: the unrolled code (a single fused loop, fastest) when the smooth closed form
    applies, else the stacked code (the same function: same formulas and pairing; tested to
    1e-12). Derivatives (forward or reverse mode): per-point partials times tangents, the
    partials from :func:`_partials_fn` (complex step or the stacked code's forward mode).
    """
    if engine._smooth_has_closed_form():
        n = xs[0].shape[0]
        if 1 < n <= _POINTWISE_MAX:
            # A few points, as a controller's one per axis: evaluated point by point so
            # that under vmap each evaluation works on a (batch,) vector, which XLA
            # vectorises; a (batch, n) array with a minor dimension of 2 it does not
            # (~15x slower per evaluation inside a rollout). The partials of all the
            # points still come from one evaluation (_smooth_flat_jvp, _partials_fn).
            return jnp.stack([engine._smooth_unrolled([x[i] for x in xs], tau)
                              for i in range(n)])
        return engine._smooth_unrolled(list(xs), tau)
    return stacked_output(engine, list(xs), SmoothOps(tau, xs[0].dtype), quad_cells)


def _smooth_flat_jvp(engine: MamdaniEngine, quad_cells: int, primals: tuple, tangents: tuple):
    from jax.custom_derivatives import SymbolicZero

    out = _smooth_flat(engine, quad_cells, *primals)
    # The engine is pointwise, so its JVP is the per-point partial derivatives times the
    # tangents: the partials depend on the primals only (computed once, whatever the
    # number of tangent directions jacfwd pushes through), and the tangent map is a
    # plain linear combination that reverse mode transposes for free.
    with_tau = not isinstance(tangents[0], SymbolicZero)  # temperature not differentiated
    partials = _partials_fn(engine, quad_cells, with_tau)(*primals)
    dout = jnp.zeros_like(out)
    for p, t in zip(partials, tangents):
        if p is not None and not isinstance(t, SymbolicZero):
            dout = dout + p * t
    return out, dout


_smooth_flat.defjvp(_smooth_flat_jvp, symbolic_zeros=True)


#: Imaginary step of the complex-step partials: far below any rounding of the inputs
#: (so O(h^2) vanishes) and far above underflow once multiplied by the engine's slopes.
_COMPLEX_STEP = 1e-20


@functools.lru_cache(maxsize=64)
def _partials_fn(engine: MamdaniEngine, quad_cells: int, with_tau: bool) -> Any:
    """``(tau, *xs) -> (du/dtau or None, du/dx_1, ...)``, each of the points' shape ``(N,)``.

    The input partials, where the smooth closed form applies (the paper's engine): by
    complex step on the unrolled code. The points are tiled once per input and copy ``k``
    is evaluated at ``x_k + i h``: ``du/dx_k = Im u / h`` (``h = 1e-20``; exact to
    rounding, the truncation error is ``O(h^2)``). The value's graph is kept (complex
    elements instead of real ones), so XLA fuses it into a few loops, as it does the value:
    inside a rollout's gradient at batch 16 this replaced ~100 kernels per step of the
    stacked JVP (7 fusions against 46 for 2 x 32 points, ~5x faster alone). Forward-mode
    autodiff of the unrolled code is no alternative: its tangent graph shares every primal
    value, and XLA either splits it into ~1500 kernels or, fused, recomputes (20 ms for 32
    points).

    Otherwise (quadrature structures) and for ``du/dtau`` (a shared scalar, only when the
    temperature is differentiated): forward mode through the stacked form. Forward mode
    through the unrolled code would take minutes to compile inside a rollout.

    Under ``vmap`` (an ensemble of rollouts, each evaluating the engine on a few points)
    the default batching rule would give arrays ``(batch, rows, N)`` whose small minor
    dimensions XLA-CPU cannot vectorise; the custom rule folds the batch into the point
    axis instead, ``(rows, batch * N)``, valid because the engine is pointwise.
    """
    complex_step = engine._smooth_has_closed_form()

    def stacked(tau: Array, *xs: Array) -> Array:
        return stacked_output(engine, list(xs), SmoothOps(tau, xs[0].dtype), quad_cells)

    def partials(tau: Array, *xs: Array) -> tuple[Any, ...]:
        m, n = len(xs), xs[0].shape[-1]
        tiled = tuple(jnp.tile(x, m) for x in xs)
        eye = jnp.repeat(jnp.eye(m, dtype=xs[0].dtype), n, axis=1)  # (m, m * n)
        if complex_step:
            cdt = jnp.result_type(xs[0].dtype, jnp.complex64)
            h = _COMPLEX_STEP

            def step(tiled: tuple) -> Array:
                shifted = [(x + (1j * h) * e).astype(cdt) for x, e in zip(tiled, eye)]
                return jnp.imag(engine._smooth_unrolled(shifted, tau)) * (1.0 / h)

            # Behind a conditional, a boundary XLA does not fuse across: otherwise it fuses
            # the ~4000-instruction loop into its consumer, which in forward mode
            # broadcasts the partials over the tangent directions, and recomputes it for
            # each one (FSMC forward-mode gradient, batch 16, 10 s: 8.0 s against 0.83 s).
            # The predicate is runtime but always true unless tau is NaN, where ``step``
            # gives NaN too: the same function.
            d = jax.lax.cond(tau == tau, step, lambda t: jnp.full_like(t[0], jnp.nan), tiled)
        else:
            _, d = jax.jvp(lambda *v: stacked(tau, *v), tiled, tuple(eye))
        d_xs = tuple(d.reshape(m, n))
        d_tau = None
        if with_tau:
            _, d_tau = jax.jvp(lambda t: stacked(t, *xs), (tau,), (jnp.ones_like(tau),))
        return (d_tau, *d_xs)

    fn = jax.custom_batching.custom_vmap(partials)

    @fn.def_vmap
    def _fold_batch(axis_size: int, in_batched: list, tau: Array, *xs: Array) -> tuple:
        n_out = (True if with_tau else None, *([True] * len(xs)))
        if in_batched[0]:  # a temperature per batch member: the stacked code needs a scalar
            return jax.vmap(partials)(tau, *xs), n_out  # default batching (rare; slower)
        n = xs[0].shape[-1]
        flat = [x.reshape(-1) if b else jnp.broadcast_to(x, (axis_size, n)).reshape(-1)
                for x, b in zip(xs, in_batched[1:])]
        outs = fn(tau, *flat)
        return tuple(None if o is None else o.reshape(axis_size, n) for o in outs), n_out

    return fn


@functools.lru_cache(maxsize=256)
def _cached_groups(rules: tuple, n_out: int) -> tuple:
    return rule_groups(rules, n_out)


def _weighted_average(levels: list[Array], peaks: tuple[float, ...], mid: float) -> Array:
    zero = jnp.zeros_like(levels[0])
    num = sum((lv * p for lv, p in zip(levels, peaks) if p != 0.0), zero)
    den = sum(levels, zero)
    return safe_ratio(num, den, mid)

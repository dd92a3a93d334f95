"""Rule tables and rule firing.

Notation
--------
``m`` inputs with ``n_1, ..., n_m`` sets; an output with ``n_out`` sets. The rule table is
a full grid: an integer array of shape ``(n_1, ..., n_m)`` whose entry at
``(i_1, ..., i_m)`` is the index of the output set of the rule
"IF x_1 is A_{i_1} AND ... AND x_m is A_{i_m} THEN y is B_k", or ``-1`` for "no rule".
It is stored as nested tuples (hashable).

``rule_strengths(mus, groups, and_op, ops) -> list[list[Array]]``
    ``mus[k][i]``: grade of set ``i`` of input ``k`` (arrays of one broadcast shape ``S``).
    Returns, for every output set ``j``, the firing strengths (shape ``S``) of the rules
    whose consequent is ``j`` (``and_op`` = ``"min"`` or ``"prod"`` over the premises).

``aggregate_levels(strengths, aggregation, ops, like) -> list[Array]``
    Per output set, the ``"max"`` or the ``"sum"`` of its rules' strengths (0 if it has
    no rule): the clip level of that set under max aggregation, its total weight in the
    weighted-average defuzzification.

The firing is unrolled (one fused elementwise kernel under ``jit``); premises shared by
several rules (prefixes of the index tuple) are computed once, so the traced graph grows
with the number of rules (fine up to a few thousand). Reductions are trees: fewer
dependent steps, and for the smooth ops the error of a k-fold smooth max grows like
``log2(k)`` instead of ``k``; the smooth engine uses the "halving" pairing of
:func:`halving_reduce_list`, the one its stacked form uses.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

__all__ = [
    "aggregate_levels",
    "halving_reduce",
    "halving_reduce_list",
    "normalize_rules",
    "rule_groups",
    "rule_strengths",
    "tree_reduce",
]

Array = Any


def normalize_rules(
    rules: Any, in_sizes: Sequence[int], out_names: Sequence[str]
) -> tuple:
    """Validate a rule table and return it as nested tuples of ints (``-1`` = no rule).

    Entries may be output-set indices, output-set names, or ``None``/``-1`` (no rule).
    """
    in_sizes = tuple(int(n) for n in in_sizes)
    n_out = len(out_names)

    def conv(v: Any) -> int:
        if v is None:
            return -1
        if isinstance(v, str):
            if v not in out_names:
                raise ValueError(
                    f"rule table entry {v!r} is not an output set name; allowed: "
                    f"{tuple(out_names)} (or -1/None for no rule)"
                )
            return list(out_names).index(v)
        if isinstance(v, (bool, np.bool_)):
            raise ValueError(f"rule table entries must be integers or names, got {v!r}")
        try:
            iv = int(v)
        except (TypeError, ValueError):
            raise ValueError(
                f"rule table entries must be output-set indices, names or -1, got {v!r}"
            ) from None
        if iv != v:
            raise ValueError(f"rule table entries must be integers, got {v!r}")
        if not -1 <= iv < n_out:
            raise ValueError(
                f"rule table entry {iv} is out of range: allowed are 0..{n_out - 1} "
                f"(indices of the output sets {tuple(out_names)}) or -1 for no rule"
            )
        return iv

    arr = np.asarray(rules, dtype=object)
    if arr.shape != in_sizes:
        raise ValueError(
            f"rule table has shape {arr.shape}, but the inputs have {in_sizes} sets: it must "
            f"be a full grid of shape {in_sizes} (entry [i1, i2, ...] = output set index)"
        )
    flat = [conv(v) for v in arr.reshape(-1)]
    out = np.asarray(flat, dtype=int).reshape(in_sizes)
    return _to_tuple(out)


def _to_tuple(a: np.ndarray) -> Any:
    if a.ndim == 0:
        return int(a)
    return tuple(_to_tuple(x) for x in a)


@functools.lru_cache(maxsize=256)
def rule_groups(rules: tuple, n_out: int) -> tuple[tuple[tuple[int, ...], ...], ...]:
    """For each output set, the premise index tuples of the rules concluding it (cached:
    ``rules`` is the engine's nested-tuple table)."""
    arr = np.asarray(rules, dtype=int)
    groups: list[list[tuple[int, ...]]] = [[] for _ in range(n_out)]
    for idx in np.ndindex(arr.shape):
        k = int(arr[idx])
        if k >= 0:
            groups[k].append(tuple(int(i) for i in idx))
    return tuple(tuple(g) for g in groups)


def tree_reduce(xs: Sequence[Array], op: Callable[[Array, Array], Array]) -> Array:
    """Balanced pairwise reduction of a non-empty list."""
    xs = list(xs)
    while len(xs) > 1:
        nxt = [op(xs[i], xs[i + 1]) for i in range(0, len(xs) - 1, 2)]
        if len(xs) % 2:
            nxt.append(xs[-1])
        xs = nxt
    return xs[0]


def rule_strengths(
    mus: Sequence[Sequence[Array]], groups: Sequence[Sequence[tuple[int, ...]]],
    and_op: str, ops: Any,
) -> list[list[Array]]:
    """Firing strengths grouped by consequent (see the module docstring)."""
    if and_op == "min":
        conj = ops.min_nn
    elif and_op == "prod":
        def conj(a: Array, b: Array) -> Array:
            return a * b
    else:  # validated by the engine; kept for direct callers
        raise ValueError(f"and_op must be 'min' or 'prod', got {and_op!r}")
    memo: dict[tuple[int, ...], Array] = {}

    def fire(idx: tuple[int, ...]) -> Array:
        # conjunction of the first len(idx) premises, memoised on the prefix
        if idx in memo:
            return memo[idx]
        k = len(idx) - 1
        val = mus[0][idx[0]] if k == 0 else conj(fire(idx[:-1]), mus[k][idx[-1]])
        memo[idx] = val
        return val

    return [[fire(idx) for idx in g] for g in groups]


def halving_reduce(x: Array, op: Callable, axis: int = 1) -> Array:
    """Reduce a power-of-two axis of an array by pairing slot ``i`` with slot ``i + G/2``
    repeatedly (the stacked engine's rule slots, the quadrature's implied sets).

    The unrolled engine uses the same pairing (:func:`halving_reduce_list`), so both
    formulations compute the same (non-associative) smooth max.
    """
    while x.shape[axis] > 1:
        h = x.shape[axis] // 2
        lo = jax.lax.slice_in_dim(x, 0, h, axis=axis)
        hi = jax.lax.slice_in_dim(x, h, 2 * h, axis=axis)
        x = op(lo, hi)
    return jnp.squeeze(x, axis=axis)


def halving_reduce_list(xs: Sequence[Array], op: Callable, width: int) -> Array | None:
    """Reduce ``xs`` padded with empty slots to ``width`` (a power of two) by pairing
    slot ``i`` with slot ``i + width/2`` repeatedly; an empty slot is the identity.

    This is the pairing of :func:`halving_reduce` on the stacked form (whose empty slots
    hold exact zeros, and ``max_nn(x, 0) == x`` exactly), so the unrolled and the stacked
    smooth engines compute the same non-associative smooth max.
    """
    slots: list[Array | None] = [*xs, *([None] * (width - len(xs)))]
    while len(slots) > 1:
        h = len(slots) // 2
        nxt: list[Array | None] = []
        for p, q in zip(slots[:h], slots[h:]):
            nxt.append(p if q is None else q if p is None else op(p, q))
        slots = nxt
    return slots[0]


def aggregate_levels(
    strengths: Sequence[Sequence[Array]], aggregation: str, ops: Any, like: Array,
    width: int | None = None,
) -> list[Array]:
    """Per output set, max or sum of its rules' strengths (see the module docstring).

    ``width``: use the halving pairing over that many slots (see
    :func:`halving_reduce_list`) instead of a balanced tree.
    """
    zero = jnp.zeros_like(like)
    op = ops.max_nn if aggregation == "max" else (lambda a, b: a + b)
    if width is None:
        return [tree_reduce(g, op) if len(g) else zero for g in strengths]
    out = []
    for g in strengths:
        r = halving_reduce_list(g, op, width) if len(g) else None
        out.append(zero if r is None else r)
    return out

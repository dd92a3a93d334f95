"""Gaussian and uniform draws bit-identical to ``jax.random``, made by a hash XLA-CPU fuses.

Why: on the CPU backend JAX lowers the Threefry-2x32 hash with its five rounds rolled
into a loop (to keep compile times short), and XLA then makes one pass over the whole
output array per round. For the Monte-Carlo scenarios, which draw a few normals per run
and control sample (millions per chunk), that pass structure made sampling cost as much
as the closed-loop simulation itself (docs/performance.md). Here the same hash is written
out round by round in ``jax.numpy``, so XLA fuses it into one loop, and the bits are
post-processed exactly as ``jax.random`` does:

* :func:`random_bits` equals ``jax.random.bits(key, shape, uint32/uint64)``,
* :func:`uniform` equals ``jax.random.uniform(key, shape, dtype, minval, maxval)``,
* :func:`normal` equals ``jax.random.normal(key, shape, dtype)``,

bit for bit (tested), for Threefry keys (raw ``uint32[2]`` or typed ``jax.random.key``)
under JAX's default ``jax_threefry_partitionable=True``, where element ``i`` of the
flattened output hashes the counter ``i``. With any other PRNG implementation or setting,
they call ``jax.random`` itself: the numbers are then still those of ``jax.random``.

Shapes: ``shape`` is a tuple of Python ints with fewer than ``2**32`` elements; the key is
one key (no batch axes: use ``vmap``, like ``jax.random``).
"""

from __future__ import annotations

import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["normal", "normal_elements", "random_bits", "supports_elements", "uniform"]

Array = Any

_ROTATIONS = ((13, 15, 26, 6), (17, 29, 16, 24))
_PARITY = np.uint32(0x1BD11BDA)


def _rotl(x: Array, d: int) -> Array:
    return (x << np.uint32(d)) | (x >> np.uint32(32 - d))


def _threefry2x32(k0: Array, k1: Array, x0: Array, x1: Array) -> tuple[Array, Array]:
    """Threefry-2x32 with 20 rounds (Salmon et al. 2011), as JAX's ``threefry2x32_p``."""
    ks = (k0, k1, k0 ^ k1 ^ _PARITY)
    x0 = x0 + ks[0]
    x1 = x1 + ks[1]
    for i in range(5):
        for r in _ROTATIONS[i % 2]:
            x0 = x0 + x1
            x1 = _rotl(x1, r)
            x1 = x0 ^ x1
        x0 = x0 + ks[(i + 1) % 3]
        x1 = x1 + ks[(i + 2) % 3] + np.uint32(i + 1)
    return x0, x1


def _threefry_key_words(key: Array) -> tuple[Array, Array] | None:
    """The two key words, or ``None`` when this module cannot reproduce ``jax.random``."""
    config: Any = jax.config  # its flags are dynamic attributes (unknown to type checkers)
    if not config.jax_threefry_partitionable:
        return None
    if jnp.issubdtype(key.dtype, jax.dtypes.prng_key):
        if str(jax.random.key_impl(key)) not in ("threefry2x32", "fry"):
            return None
        data = jax.random.key_data(key)
    else:
        if config.jax_default_prng_impl != "threefry2x32":
            return None
        data = jnp.asarray(key)
    if data.shape != (2,) or data.dtype != jnp.uint32:
        return None
    return data[0], data[1]


def _check_shape(shape: Any) -> tuple[int, ...]:
    shape = tuple(int(d) for d in shape)
    if any(d < 0 for d in shape) or math.prod(shape) >= 2**32:
        raise ValueError(f"shape={shape!r} is not allowed; allowed: sizes >= 0, fewer than "
                         "2**32 elements")
    return shape


def _bits_flat(words: tuple[Array, Array], first: Array, count: Any, width: int,
               step: Any = 1) -> Array:
    """Bits of the flat elements ``first + sum_d i_d step_d`` over the index grid ``count``
    (an int, or a shape with one ``step`` per axis): an array of that shape.

    Partitionable Threefry: element ``i`` (row-major) hashes the 64-bit counter ``(0, i)``.
    """
    shape = (count,) if isinstance(count, int) else tuple(count)
    steps = (step,) if isinstance(step, int) else tuple(step)
    counter = jnp.asarray(first, jnp.uint32)
    for axis, st in enumerate(steps):
        i = jax.lax.broadcasted_iota(jnp.uint32, shape, axis)
        counter = counter + (i if st == 1 else i * jnp.uint32(st))
    hi, lo = _threefry2x32(words[0], words[1], jnp.zeros_like(counter), counter)
    if width == 32:
        return hi ^ lo
    return (hi.astype(jnp.uint64) << np.uint64(32)) | lo.astype(jnp.uint64)


def _uniform_flat(words: tuple[Array, Array], first: Array, count: Any, dtype: Any,
                  minval: Any, maxval: Any, step: Any = 1) -> Array:
    finfo = jnp.finfo(dtype)
    nbits, nmant = finfo.bits, finfo.nmant
    bits = _bits_flat(words, first, count, nbits, step)
    uint = bits.dtype
    # As jax.random: random mantissa under the exponent of 1.0, giving [1, 2), minus 1.
    one = np.array(1.0, dtype).view(uint)
    float_bits = (bits >> np.array(nbits - nmant, uint)) | one
    floats = jax.lax.bitcast_convert_type(float_bits, dtype) - jnp.array(1.0, dtype)
    lo = jnp.asarray(minval, dtype)
    hi = jnp.asarray(maxval, dtype)
    return jnp.maximum(lo, floats * (hi - lo) + lo)


def _normal_flat(words: tuple[Array, Array], first: Array, count: Any, dtype: Any,
                 step: Any = 1) -> Array:
    # jax.random.normal: sqrt(2) erfinv(u), u uniform on (nextafter(-1, 0), 1).
    lo = np.nextafter(np.array(-1.0, dtype), np.array(0.0, dtype), dtype=dtype)
    u = _uniform_flat(words, first, count, dtype, lo, np.array(1.0, dtype), step)
    return jnp.asarray(np.sqrt(2), dtype) * jax.lax.erf_inv(u)


def _float_dtype(dtype: Any) -> Any:
    dtype = jnp.dtype(jax.dtypes.canonicalize_dtype(dtype))
    if dtype not in (jnp.dtype(jnp.float32), jnp.dtype(jnp.float64)):
        raise ValueError(f"dtype={dtype} is not allowed; allowed: float32 or float64")
    return dtype


def random_bits(key: Array, shape: tuple[int, ...], width: int = 32) -> Array:
    """Uniform random bits, ``uint32`` (``width=32``) or ``uint64`` (``width=64``), equal to
    ``jax.random.bits(key, shape, dtype)``."""
    shape = _check_shape(shape)
    if width not in (32, 64):
        raise ValueError(f"width={width!r} is not allowed; allowed: 32 or 64")
    words = _threefry_key_words(key)
    if words is None:
        return jax.random.bits(key, shape, jnp.uint32 if width == 32 else jnp.uint64)
    return _bits_flat(words, 0, math.prod(shape), width).reshape(shape)


def uniform(key: Array, shape: tuple[int, ...], dtype: Any = float, minval: Any = 0.0,
            maxval: Any = 1.0) -> Array:
    """Uniform on ``[minval, maxval)``, equal to ``jax.random.uniform`` (float32 or 64)."""
    dtype = _float_dtype(dtype)
    shape = _check_shape(shape)
    words = _threefry_key_words(key)
    if words is None:
        return jax.random.uniform(key, shape, dtype, minval, maxval)
    return _uniform_flat(words, 0, math.prod(shape), dtype, minval, maxval).reshape(shape)


#: Elements per block of :func:`normal`'s loop (a multiple of every small minor dimension).
BLOCK = 2**14


def normal(key: Array, shape: tuple[int, ...], dtype: Any = float) -> Array:
    """Standard normal draws, equal to ``jax.random.normal(key, shape, dtype)``.

    More than :data:`BLOCK` elements are drawn in flat blocks of that many, one block per
    iteration of a ``lax.map``. Why: XLA fuses an elementwise producer into its consumer
    and loops over the consumer's shape; for the scenarios' ``(N, 5)`` noise (and the
    ``(N, batch, 5)`` the closed-loop scan reads under ``vmap``) that loop has a minor
    dimension of 5, which XLA-CPU does not vectorise (``optimization_barrier`` does not stop
    the fusion; a loop's output is always materialised). Counters run row-major as in
    ``jax.random``, so the blocks hold the same elements.
    """
    dtype = _float_dtype(dtype)
    shape = _check_shape(shape)
    words = _threefry_key_words(key)
    if words is None:
        return jax.random.normal(key, shape, dtype)
    size = math.prod(shape)
    if size <= BLOCK:
        return _normal_flat(words, 0, size, dtype).reshape(shape)
    n_blocks = -(-size // BLOCK)
    firsts = jnp.arange(n_blocks, dtype=jnp.uint32) * np.uint32(BLOCK)
    blocks = jax.lax.map(lambda first: _normal_flat(words, first, BLOCK, dtype), firsts)
    return blocks.reshape(-1)[:size].reshape(shape)


def supports_elements(key: Array) -> bool:
    """Whether :func:`normal_elements` can draw from ``key`` (a Threefry key under JAX's
    default ``jax_threefry_partitionable=True``)."""
    return _threefry_key_words(key) is not None


def normal_elements(key: Array, first: Array, count: int | tuple[int, ...],
                    dtype: Any = float, step: int | tuple[int, ...] = 1) -> Array:
    """Elements ``first .. first + count - 1`` (row-major) of ``normal(key, shape, dtype)``
    for any ``shape`` holding them: shape ``(count,)``, bit-identical to those elements.

    More generally, with ``count`` a shape and ``step`` one positive stride per axis,
    element ``[i_0, i_1, ..]`` of the result is flat element ``first + sum_d i_d step_d``:
    e.g. ``count=(2, n), step=(1, 2)`` gives both columns of ``n`` rows of an ``(m, 2)``
    draw, column-major. A strided draw fuses into one vectorised loop, where slicing or
    transposing a flat one makes XLA-CPU emit the hash element by element.

    ``first`` may be traced (e.g. a loop counter), so a loop can draw its sample ``k``
    where it needs it instead of reading a pre-drawn array. Raises ``ValueError`` for keys
    this module cannot reproduce (see :func:`supports_elements`).
    """
    shape = tuple(count) if isinstance(count, tuple | list) else (count,)
    steps = tuple(step) if isinstance(step, tuple | list) else (step,)
    if len(steps) != len(shape) or not all(
            isinstance(v, int | np.integer) and v >= 1 for v in steps):
        raise ValueError(f"step must be one positive int per axis of count={count!r}, "
                         f"got {step!r}")
    shape, steps = tuple(int(v) for v in shape), tuple(int(v) for v in steps)
    dtype = _float_dtype(dtype)
    words = _threefry_key_words(key)
    if words is None:
        raise ValueError("normal_elements needs a Threefry key with "
                         "jax_threefry_partitionable=True (JAX's default); got "
                         f"{getattr(key, 'dtype', type(key))}")
    return _normal_flat(words, first, shape, dtype, steps)

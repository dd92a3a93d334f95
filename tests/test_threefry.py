"""wmrjax.uncertainty._threefry reproduces jax.random bit for bit (the oracle), and calls it
for the keys it cannot reproduce."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from wmrjax.uncertainty import _threefry as TF

# (7001, 5) and (20003, 2): more than one block of normal(), the last one partial.
SHAPES = [(), (1,), (7,), (1000, 5), (13, 2), (3, 4, 5), (0,), (0, 5), (7001, 5), (20003, 2)]


def _same(a, b):
    a, b = np.asarray(a), np.asarray(b)
    assert a.shape == b.shape and a.dtype == b.dtype
    # Compare the bits: equal floats, and no nan / -0.0 ambiguity.
    assert np.array_equal(a.reshape(-1).view(np.uint8), b.reshape(-1).view(np.uint8))


@pytest.mark.parametrize("shape", SHAPES)
@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float64])
def test_normal_equals_jax_random(shape, dtype):
    key = jax.random.PRNGKey(17)
    # Both under one jit each, as used: the same XLA fusions decide FMA contraction.
    ours = jax.jit(lambda k: TF.normal(k, shape, dtype))(key)
    ref = jax.jit(lambda k: jax.random.normal(k, shape, dtype))(key)
    _same(ours, ref)


@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float64])
def test_uniform_equals_jax_random(dtype):
    key = jax.random.PRNGKey(3)
    ours = jax.jit(lambda k: TF.uniform(k, (500, 3), dtype, -2.0, 3.0))(key)
    ref = jax.jit(lambda k: jax.random.uniform(k, (500, 3), dtype, -2.0, 3.0))(key)
    _same(ours, ref)
    assert float(ours.min()) >= -2.0 and float(ours.max()) < 3.0


@pytest.mark.parametrize("width,dtype", [(32, jnp.uint32), (64, jnp.uint64)])
def test_bits_equal_jax_random(width, dtype):
    key = jax.random.PRNGKey(123)
    _same(TF.random_bits(key, (257, 3), width), jax.random.bits(key, (257, 3), dtype))


def test_vmap_over_keys_and_typed_keys():
    keys = jax.random.split(jax.random.PRNGKey(0), 9)
    ours = jax.jit(jax.vmap(lambda k: TF.normal(k, (4000, 5))))(keys)  # blocked
    ref = jax.jit(jax.vmap(lambda k: jax.random.normal(k, (4000, 5))))(keys)
    _same(ours, ref)
    typed = jax.random.key(5)
    _same(jax.jit(lambda k: TF.normal(k, (33,)))(typed),
          jax.jit(lambda k: jax.random.normal(k, (33,)))(typed))


def test_other_prng_implementation_falls_back_to_jax_random():
    key = jax.random.key(1, impl="rbg")
    _same(jax.jit(lambda k: TF.normal(k, (64,)))(key),
          jax.jit(lambda k: jax.random.normal(k, (64,)))(key))


def test_not_partitionable_falls_back_to_jax_random():
    key = jax.random.PRNGKey(8)
    with jax.threefry_partitionable(False):
        ours = jax.jit(lambda k: TF.normal(k, (50, 2)))(key)
        ref = jax.jit(lambda k: jax.random.normal(k, (50, 2)))(key)
    _same(ours, ref)


def test_draws_are_standard_normal():
    # A sanity check independent of jax.random: moments of 2e5 draws.
    z = np.asarray(TF.normal(jax.random.PRNGKey(0), (200_000,), jnp.float64))
    assert abs(z.mean()) < 5 * 1 / np.sqrt(z.size)
    assert abs(z.var() - 1) < 5 * np.sqrt(2 / z.size)


@pytest.mark.parametrize("bad", [(-1,), (2**16, 2**16)])
def test_bad_shape_is_a_clear_error(bad):
    with pytest.raises(ValueError, match="shape"):
        TF.normal(jax.random.PRNGKey(0), bad)


def test_bad_width_and_dtype():
    with pytest.raises(ValueError, match="width"):
        TF.random_bits(jax.random.PRNGKey(0), (3,), 16)
    with pytest.raises(ValueError, match="dtype"):
        TF.uniform(jax.random.PRNGKey(0), (3,), jnp.float16)


@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float64])
def test_elements_contiguous_strided_and_on_a_grid_equal_those_of_jax_random(dtype):
    """normal_elements reads any elements of a draw: a contiguous run, a column (one
    stride), and both columns of a block of rows, column-major (a grid of strides), each
    bit-identical to the same elements of jax.random.normal, with ``first`` traced."""
    key = jax.random.key(23)
    ref = np.asarray(jax.jit(lambda k: jax.random.normal(k, (400, 2), dtype))(key))
    flat = ref.reshape(-1)

    @jax.jit
    def draws(k, first):
        return (TF.normal_elements(k, first, 37, dtype),
                TF.normal_elements(k, first + 1, 50, dtype, step=2),
                TF.normal_elements(k, first, (2, 60), dtype, step=(1, 2)))

    for first in (0, 2 * 113, 2 * 339):
        run, column, block = draws(key, jnp.uint32(first))
        _same(run, flat[first:first + 37])
        _same(column, np.ascontiguousarray(flat[first + 1:first + 101:2]))
        _same(block, np.ascontiguousarray(ref[first // 2:first // 2 + 60].T))


@pytest.mark.parametrize("count, step", [(5, 0), (5, -1), (5, 1.5), ((2, 5), 2), ((2, 5), (1,))])
def test_bad_element_strides_are_a_clear_error(count, step):
    with pytest.raises(ValueError, match="step must be one positive int per axis"):
        TF.normal_elements(jax.random.key(0), 0, count, jnp.float32, step=step)

"""A realisation's inputs drawn inside the time loop, a segment at a time, instead of
before it.

:meth:`wmrjax.uncertainty.scenarios.Scenario.sample` draws a run's measurement noise ``(N, 5)`` and
torque disturbance ``(N, 2)`` as arrays, which the loop then reads: ``O(N)`` memory per
run. :meth:`wmrjax.uncertainty.scenarios.Scenario.stream` returns an :class:`InputStream` instead;
:func:`wmrjax.sim.rollout.rollout_terms` then runs its loop in segments and draws each
segment's samples first, from the same random numbers:

* the measurement noise is **bit-identical** to the array's rows (Threefry counters
  ``5 k .. 5 k + 4`` for sample ``k``, see :mod:`wmrjax.uncertainty._threefry`);
* the disturbance runs the same Butterworth filter from the same white input and initial
  state, in other blocks, so it equals the array to rounding (float64: ~1e-12; float32:
  the float32 accuracy of the filter, ~1e-3 of one standard deviation).

The rollout also samples the reference a segment at a time and carries the model
heading, so nothing of length N is left: not checkpointed, the segments have a fixed
length (:func:`wmrjax.sim.rollout.stream_segment`) and forward-mode memory does not depend on
the horizon at all; checkpointed (~sqrt(N) segments) it grows as one segment (tested).
Each segment's draws are read by index in the layouts they are drawn in
(:meth:`InputStream.draw_block`: why, there), so streaming costs about what reading the
arrays does (docs/performance.md). Callers choose it with
``inputs=wmrjax.uncertainty.Streamed()`` (:mod:`wmrjax.uncertainty.inputs`); the tuner
does by default (``--inputs stream``). Streams need Threefry keys under
``jax_threefry_partitionable`` (JAX's default): for any other key
:meth:`~wmrjax.uncertainty.scenarios.Scenario.stream` raises ``ValueError``.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

from wmrjax.pytree import pytree_dataclass, static_field
from wmrjax.uncertainty import _threefry as threefry
from wmrjax.uncertainty._filter import run_filter

__all__ = ["InputStream", "normals_at"]

Array = Any


@pytree_dataclass
class InputStream:
    """Everything needed to make sample ``k`` of a run's noise and disturbance.

    Leaves (one run; a batch adds leading axes): ``noise_key`` and ``band_key`` (typed or
    raw Threefry keys), ``noise_std`` (5,), ``bias`` (2,) N m (already drawn), ``band_std``
    (2,) N m, ``bound`` (2,) N m, the filter's output ``gain`` () and initial state ``x0``
    (wheel, state) = (2, 2). Static: which components are drawn (``noise``, ``band``,
    ``clip``), mirroring the zero components of
    :meth:`~wmrjax.uncertainty.scenarios.Scenario.sample` (nothing is drawn for a zero
    magnitude), and the filter's ``cutoff`` (Hz) and ``period`` (s).
    """

    noise_key: Array
    band_key: Array
    noise_std: Array
    bias: Array
    band_std: Array
    bound: Array
    gain: Array
    x0: Array
    noise: bool = static_field(default=False)
    band: bool = static_field(default=False)
    clip: bool = static_field(default=False)
    cutoff: float = static_field(default=1.0)
    period: float = static_field(default=1.0)

    def noise_at(self, k: Array) -> Array:
        """Measurement noise of sample ``k``, (5,): row ``k`` of the ``(N, 5)`` array."""
        dtype = self.noise_std.dtype
        if not self.noise:
            return jnp.zeros(5, dtype)
        first = jnp.asarray(k, jnp.uint32) * jnp.uint32(5)
        return self.noise_std * threefry.normal_elements(self.noise_key, first, 5, dtype)

    def start(self) -> Array:
        """The filter state before sample 0, (2, 2) (zeros when there is no filter)."""
        return self.x0

    def block(self, x: Array, b: Array, size: int) -> tuple[Array, Array, Array]:
        """Samples ``b size .. (b + 1) size - 1`` of both inputs, as arrays like
        :meth:`~wmrjax.uncertainty.scenarios.Scenario.sample`'s rows: ``(x_next, noise (size, 5),
        disturbance (size, 2))``. The loop reads :meth:`draw_block` directly instead.

        Args:
            x: filter state before the block (2, 2); b: block index (traced); size: static.
        """
        x, z, d = self.draw_block(x, b, size)
        return x, self.noise_std * z.reshape(size, 5), d.T

    def draw_block(self, x: Array, b: Array, size: int) -> tuple[Array, Array, Array]:
        """The block of :meth:`block` in the layouts the time loop reads fastest:
        ``(x_next, z, d)`` with ``z`` the noise's unit normals, flat ``(5 size,)``, and
        ``d`` the disturbance wheel-major ``(2, size)``; sample ``j`` of the block is
        :meth:`read` ``(z, d, j)``.

        Why these layouts: the draws are drawn flat and filtered a sub-block at a time, so
        they are vectorised (a loop that draws a few numbers per step runs XLA-CPU's small,
        unvectorised kernels). Row-major ``(size, 5)`` / ``(size, 2)`` blocks would make XLA
        fuse the hash into a reshape/transpose whose minor dimension is 5 or 2, emitted
        element by element; the loop instead reads each sample by index.
        """
        dtype = self.bias.dtype
        b = jnp.asarray(b, jnp.uint32)
        if self.noise:
            z = threefry.normal_elements(self.noise_key, b * jnp.uint32(5 * size), 5 * size,
                                         dtype)
        else:
            z = jnp.zeros((5 * size,), dtype)
        d = jnp.broadcast_to(self.bias[:, None], (2, size))
        if self.band:
            # Rows b size + 2 .. of the (N + 2, 2) white draw (rows 0, 1: the initial
            # state), column-major: element 2 row + wheel.
            first = (b * jnp.uint32(size) + jnp.uint32(2)) * jnp.uint32(2)
            u = threefry.normal_elements(self.band_key, first, (2, size), dtype, step=(1, 2))
            x, y = _filter(x, u, self.cutoff, self.period, dtype)
            d = d + (self.band_std * self.gain)[:, None] * y
        if self.clip:
            d = jnp.clip(d, -self.bound[:, None], self.bound[:, None])
        return x, z, d

    def read(self, z: Array, d: Array, j: Array) -> tuple[Array, Array]:
        """Sample ``j`` (traced) of a :meth:`draw_block` block: ``(noise (5,), dist (2,))``."""
        noise = self.noise_std * jax.lax.dynamic_slice_in_dim(z, 5 * j, 5)
        return noise, jax.lax.dynamic_index_in_dim(d, j, axis=1, keepdims=False)


def normals_at(key: Array, first: Array, count: int, dtype: Any) -> Array:
    """``count`` standard normals, elements ``first ..`` of ``jax.random.normal(key, ...)``
    for a Threefry key (``first`` may be traced: a loop draws its sample ``k`` where it
    needs it); for any other generator the normals of ``fold_in(key, first)`` instead
    (the same statistics, other numbers). What the sensors of :mod:`wmrjax.sensing` draw."""
    if count == 0:
        return jnp.zeros((0,), dtype)
    if threefry.supports_elements(key):
        return threefry.normal_elements(key, jnp.asarray(first, jnp.uint32), count, dtype)
    return jax.random.normal(jax.random.fold_in(key, first), (count,), dtype)


def _sub_block(size: int, largest: int = 64) -> int:
    """The largest divisor of ``size`` that is at most ``largest`` (the filter's step)."""
    return max(d for d in range(1, min(size, largest) + 1) if size % d == 0)


def _filter(x: Array, u: Array, cutoff: float, period: float, dtype: Any
            ) -> tuple[Array, Array]:
    """The Butterworth filter over ``u`` (wheel, size) from state ``x`` (wheel, state), in
    sub-blocks that divide ``size`` (:func:`wmrjax.uncertainty._filter.run_filter`): ``(x_end, y)``,
    ``y`` (wheel, size)."""

    return run_filter(x, u, cutoff, period, _sub_block(u.shape[1]), dtype, wheel_major=True)

"""A realisation's per-sample inputs drawn inside the time loop instead of before it.

:meth:`wmrjax.scenarios.Scenario.sample` draws a run's measurement noise ``(N, 5)`` and
torque disturbance ``(N, 2)`` as arrays, which the loop then reads: ``O(N)`` memory per
run. :meth:`wmrjax.scenarios.Scenario.stream` returns an :class:`InputStream` instead,
which makes sample ``k`` of both at step ``k`` from the same random numbers:

* the measurement noise is **bit-identical** to the array's row ``k`` (Threefry counters
  ``5 k .. 5 k + 4`` of the same key, see :mod:`wmrjax.threefry`);
* the disturbance runs the same Butterworth filter one sample at a time from the same
  white input and initial state (the array is filtered 64 samples at a time), so it equals
  the array's row ``k`` to rounding (float64: ~1e-12; float32: ~1e-3 of one standard
  deviation, the float32 accuracy of either recursion).

With it, :func:`wmrjax.rollout.rollout_terms` needs memory independent of the horizon
(except the reference samples, shared by all runs). Streams need Threefry keys under
``jax_threefry_partitionable`` (JAX's default); :meth:`~wmrjax.scenarios.Scenario.stream`
returns ``None`` otherwise and callers fall back to the arrays.
"""

from __future__ import annotations

from typing import Any

import jax.numpy as jnp

from wmrjax import threefry
from wmrjax.pytree import pytree_dataclass, static_field

__all__ = ["InputStream"]

Array = Any


@pytree_dataclass
class InputStream:
    """Everything needed to make sample ``k`` of a run's noise and disturbance.

    Leaves (one run; a batch adds leading axes): ``noise_key`` and ``band_key`` (typed or
    raw Threefry keys), ``noise_std`` (5,), ``bias`` (2,) N m (already drawn), ``band_std``
    (2,) N m, ``bound`` (2,) N m, the filter ``A`` (2, 2), ``B`` (2,), ``d`` (), ``gain`` ()
    and its initial state ``x0`` (wheel, state) = (2, 2). Static: which components are
    drawn (``noise``, ``band``, ``clip``), mirroring the zero components of
    :meth:`~wmrjax.scenarios.Scenario.sample` (nothing is drawn for a zero magnitude).
    """

    noise_key: Array
    band_key: Array
    noise_std: Array
    bias: Array
    band_std: Array
    bound: Array
    A: Array
    B: Array
    d: Array
    gain: Array
    x0: Array
    noise: bool = static_field(default=False)
    band: bool = static_field(default=False)
    clip: bool = static_field(default=False)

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

    def disturbance_at(self, x: Array, k: Array) -> tuple[Array, Array]:
        """``(x_next, D_k)``: the filter state after sample ``k`` and the disturbance (2,)."""
        dtype = self.bias.dtype
        out = self.bias
        if self.band:
            # Row k + 2 of the (N + 2, 2) white draw (rows 0, 1 gave the initial state).
            first = (jnp.asarray(k, jnp.uint32) + jnp.uint32(2)) * jnp.uint32(2)
            u = threefry.normal_elements(self.band_key, first, 2, dtype)
            y = x[:, 0] + self.d * u
            x = x @ self.A.T + u[:, None] * self.B[None, :]
            out = out + self.band_std * (self.gain * y)
        if self.clip:
            out = jnp.clip(out, -self.bound, self.bound)
        return x, out

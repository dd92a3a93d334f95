"""The scenarios' band-limited torque disturbance: a 2nd-order Butterworth low-pass of white
Gaussian noise, stationary from the first sample, unit variance, run a block at a time.

Private to :mod:`wmrjax.uncertainty`: the drawn arrays (:mod:`~wmrjax.uncertainty.scenarios`)
and the streams (:mod:`~wmrjax.uncertainty.streams`) share this one filter.

Notation: ``u`` white input, ``y`` filtered output, ``x`` the filter state (2,) per wheel,
``period`` the control period (s), ``cutoff`` the -3 dB frequency (Hz).
"""

from __future__ import annotations

import functools
import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from wmrjax.uncertainty import _threefry as threefry

__all__ = ["FILTER_BLOCK", "band_limited_noise", "block_filter", "butterworth2",
           "filter_design", "filter_start", "run_filter"]

_N_WHEEL = 2


# ---------------------------------------------------------------- band-limited torque
def butterworth2(cutoff: float, period: float) -> tuple[np.ndarray, np.ndarray]:
    """Digital 2nd-order Butterworth low-pass ``(b, a)``, −3 dB at ``cutoff`` Hz, float64.

    Bilinear transform with pre-warping, so the −3 dB point is exactly at ``cutoff``; the same
    coefficients as ``scipy.signal.butter(2, cutoff, fs=1/period)``.
    """
    k = math.tan(math.pi * cutoff * period)
    s2 = math.sqrt(2.0)
    norm = 1.0 + s2 * k + k * k
    b0 = k * k / norm
    b = np.array([b0, 2.0 * b0, b0])
    a = np.array([1.0, 2.0 * (k * k - 1.0) / norm, (1.0 - s2 * k + k * k) / norm])
    return b, a


@functools.lru_cache(maxsize=64)
def filter_design(cutoff: float, period: float) -> tuple[np.ndarray, ...]:
    """State space of the filter (transposed direct form II) and its stationary statistics.

    ``y_k = x_k[0] + d u_k``, ``x_{k+1} = A x_k + B u_k``. For unit-variance white ``u``:
    ``P`` solves ``P = A P Aᵀ + B Bᵀ`` (stationary state covariance), ``L Lᵀ = P`` draws the
    initial state, and ``gain = 1 / std(y)`` makes the output unit-variance.
    """
    b, a = butterworth2(cutoff, period)
    d = b[0]
    A = np.array([[-a[1], 1.0], [-a[2], 0.0]])
    B = np.array([b[1] - a[1] * d, b[2] - a[2] * d])
    # Discrete Lyapunov equation through vec(): (I − A⊗A) vec(P) = vec(B Bᵀ); 4×4, exact enough.
    P = np.linalg.solve(np.eye(4) - np.kron(A, A), np.outer(B, B).ravel()).reshape(2, 2)
    P = 0.5 * (P + P.T)
    lam, vec = np.linalg.eigh(P)
    L = vec * np.sqrt(np.clip(lam, 0.0, None))  # P = L Lᵀ without needing P > 0 strictly
    var_y = P[0, 0] + d * d
    return A, B, np.array(d), L, np.array(1.0 / math.sqrt(var_y))


FILTER_BLOCK = 64
"""Samples per block of the blocked filter recursion (:func:`block_filter`)."""


@functools.lru_cache(maxsize=64)
def block_filter(cutoff: float, period: float, block: int) -> tuple[np.ndarray, ...]:
    """The filter of :func:`filter_design` advanced ``block`` samples at a time, float64.

    For one block of inputs ``u_0 .. u_{K-1}`` starting in state ``x``:
    ``y = H u + O x`` and the next block starts in ``x' = A^K x + R u``, with ``H`` the
    lower-triangular Toeplitz matrix of the impulse response (``h_0 = d``,
    ``h_j = C A^{j-1} B``, ``C = (1, 0)``), ``O`` the rows ``C A^i`` and ``R`` the columns
    ``A^{K-1-j} B``. Returns ``(H, O, A^K, R)``.
    """
    A, B, d, _, _ = filter_design(cutoff, period)
    powers = [np.eye(2)]
    for _ in range(block):
        powers.append(A @ powers[-1])
    O = np.stack([p[0] for p in powers[:block]])  # (K, 2)
    h = np.concatenate([[float(d)], [O[j - 1] @ B for j in range(1, block)]])
    lag = np.arange(block)[:, None] - np.arange(block)[None, :]
    H = np.where(lag >= 0, h[np.clip(lag, 0, None)], 0.0)  # (K, K)
    R = np.stack([powers[block - 1 - j] @ B for j in range(block)], axis=1)  # (2, K)
    return H, O, powers[block], R


def filter_start(z: jax.Array, L: jax.Array) -> jax.Array:
    """The filters' stationary initial states (wheel, state) = ``L z`` per wheel, from the
    first two rows ``z`` (row, wheel) of the white draw."""
    return z.T @ L.T


def band_limited_noise(
    key: jax.Array, n_ctrl: int, period: float, cutoff: float, dtype: Any
) -> jax.Array:
    """``(n_ctrl, 2)`` stationary unit-variance low-pass Gaussian noise, one column per wheel.

    The filter runs a block of :data:`FILTER_BLOCK` samples per step (:func:`block_filter`):
    only the block-start states go through a sequential loop (n_ctrl / 64 steps), and the
    outputs are two matrix products. Equal to the sample-by-sample recursion up to rounding
    (tested against ``scipy.signal.lfilter``; in float32 the blocked form is the more
    accurate of the two, as its sums are shorter), and faster on CPU, where the
    sample-by-sample loop is bound by its per-step overhead.
    """
    _, _, _, L, gain = filter_design(cutoff, period)
    K = FILTER_BLOCK
    # One draw (cheaper to compile under vmap than two): the first two rows give the
    # stationary initial state of each wheel's filter, the rest is the white input.
    z = threefry.normal(key, (n_ctrl + 2, _N_WHEEL), dtype)
    x0 = filter_start(z[:2], jnp.asarray(L, dtype))
    n_blocks = -(-n_ctrl // K)
    # Zeros after the last input: the filter is causal, so they change no kept output.
    white = jnp.pad(z[2:], ((0, n_blocks * K - n_ctrl), (0, 0)))
    _, y = run_filter(x0, white, cutoff, period, K, dtype)
    return jnp.asarray(gain, dtype) * y[:n_ctrl]


def run_filter(x0: jax.Array, u: jax.Array, cutoff: float, period: float, block: int,
                dtype: Any, wheel_major: bool = False) -> tuple[jax.Array, jax.Array]:
    """The filter over ``u`` (samples, wheel), a whole number of ``block``-sample blocks,
    from the state ``x0`` (wheel, state): ``(x_end, y)`` with ``y`` (samples, wheel).
    ``wheel_major``: ``u`` and ``y`` are (wheel, samples) instead (the streams' layout).

    Only the block-start states go through a sequential loop; the outputs are two matrix
    products (:func:`block_filter`). Used by the drawn arrays and by the streams.
    """
    H, O, AK, R = (jnp.asarray(v, dtype) for v in block_filter(cutoff, period, block))
    n_blocks = u.shape[1 if wheel_major else 0] // block
    if wheel_major:
        ub = u.reshape(_N_WHEEL, n_blocks, block)
        drive = jnp.einsum("sj,wbj->bws", R, ub)  # (block, wheel, state): R u per block
    else:
        ub = u.reshape(n_blocks, block, _N_WHEEL)
        drive = jnp.einsum("sj,bjw->bws", R, ub)

    def step(x: jax.Array, w: jax.Array) -> tuple[jax.Array, jax.Array]:
        return x @ AK.T + w, x

    x_end, starts = jax.lax.scan(step, x0, drive, unroll=8)  # (block, wheel, state)
    if wheel_major:
        y = jnp.einsum("ij,wbj->wbi", H, ub) + jnp.einsum("is,bws->wbi", O, starts)
        return x_end, y.reshape(_N_WHEEL, n_blocks * block)
    y = jnp.einsum("ij,bjw->biw", H, ub) + jnp.einsum("is,bws->biw", O, starts)
    return x_end, y.reshape(n_blocks * block, _N_WHEEL)

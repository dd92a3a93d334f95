"""The PID sliding surface (paper eq. 15) and the model-based sliding-mode torque.

Per axis (X, Y), with ``e = q_d - q``::

    s = K_p e + K_i int(e) dt + K_d edot                                   (eq. 15)

The torque (MODEL.md's reading of eqs. 24-25, the paper prints ``M^-1`` by mistake)::

    T = M^ (qddot_d + K_d^-1 (K_p edot + K_i e + w)) + V^ + F^

makes ``sdot = -w`` on the nominal plant: ``w`` is the *reaching law* in s-space
(m/s^2 times ``K_d``), e.g. ``rho sign(s)`` for SMC or ``-K_f u_f`` for FSMC. Hats are the
controller's nominal model.
"""

from __future__ import annotations

from typing import Any

from wmrjax.controllers.base import computed_torque

__all__ = ["sliding_mode_torque", "sliding_surface"]

Array = Any


def sliding_surface(kp: Array, ki: Array, kd: Array, e: Array, e_int: Array,
                    edot: Array) -> Array:
    """``s = K_p e + K_i int(e) + K_d edot`` per axis, shape (2,)."""
    return kp * e + ki * e_int + kd * edot


def sliding_mode_torque(nominal: Any, meas: Array, ref: Any, kp: Array, ki: Array, kd: Array,
                        e: Array, edot: Array, w: Array) -> Array:
    """Equivalent control plus the reaching term ``w`` mapped through the model (N m)."""
    qdd_cmd = ref.qdd + (kp * edot + ki * e + w) / kd
    return computed_torque(nominal, meas, qdd_cmd)

"""Rigid-body dynamics of the differential-drive robot, in the Cartesian form of the paper.

Notation (stated once; every function here follows it)
------------------------------------------------------
* World frame, metres and radians. ``q = (X, Y)`` is the centre-of-mass (CoM) position.
* ``theta`` (the paper's psi) is the heading, counter-clockwise. The robot's forward
  direction is ``f = (-sin theta, cos theta)`` and ``n = (-cos theta, -sin theta)`` is ``f``
  turned by +90 degrees. The CoM sits ``a`` ahead of the axle midpoint, along ``f``.
* State, shape ``(5,)``: ``(X, Y, theta, Xdot, Ydot)``. The heading rate is not a state:
  the rolling constraint fixes it, ``thetadot = -(Xdot cos theta + Ydot sin theta) / a``.
* Quasi-velocities: forward speed ``v = -Xdot sin theta + Ydot cos theta`` (m/s) and
  turn rate ``omega = thetadot`` (rad/s); wheel rates ``phidot_R = (v + l omega)/R``,
  ``phidot_L = (v - l omega)/R`` (rad/s).
* Torques ``T = (T_R, T_L)`` on the right and left wheels (N m), in this order.

Equation of motion (paper eq. 4 with MODEL.md's reading of friction)::

    T = M(theta) qddot + V(theta, qdot) + F(theta, qdot) + D

``M`` is the paper's eqs. 5-8, ``V`` its eqs. 9-10 with ``thetadot`` from the constraint,
``F = c_w * (phidot_R, phidot_L)`` viscous friction on the wheels (the paper's ``C qdot``
read dissipatively, see MODEL.md), ``D`` an exogenous torque disturbance.

In the compact form of MODEL.md, with ``P = Iw/R + M R/2``,
``K = M a R/(2l) + l Iw/(a R) + R Iz/(2 l a)`` and ``G = R (Iz + 2 Iw l^2/R^2)/(2 l a)``::

    T_R = P f.qddot + K n.qddot + (Iw a/R) omega^2 - G v omega
    T_L = P f.qddot - K n.qddot + (Iw a/R) omega^2 + G v omega

so ``det M = -2 K P`` is a constant, and the 2x2 solve is written out (no LAPACK call).

All functions are pure, take the parameters first, and work under ``jit``, ``vmap`` and
``grad`` (with respect to the state, the torque and every field of :class:`RobotParams`).
"""

from __future__ import annotations

from typing import Any

import jax.numpy as jnp

from wmrjax.plant.params import RobotParams
from wmrjax.pytree import pytree_dataclass

__all__ = [
    "PlantTerms",
    "accelerations",
    "axle_lateral_velocity",
    "friction_torque",
    "heading_rate",
    "kinetic_energy",
    "mass_matrix",
    "mass_matrix_times",
    "plant_terms",
    "quasi_velocities",
    "state_derivative",
    "velocity_terms",
    "wheel_rates",
]

Array = Any


def _coefficients(p: RobotParams) -> tuple[Array, Array, Array]:
    """The constants ``(P, K, G)`` of the compact form (N m s^2 per m, see module doc)."""
    P = p.Iw / p.R + p.M * p.R / 2.0
    K = p.M * p.a * p.R / (2.0 * p.l) + p.l * p.Iw / (p.a * p.R) + p.R * p.Iz / (2.0 * p.l * p.a)
    G = p.R * (p.Iz + 2.0 * p.Iw * p.l**2 / p.R**2) / (2.0 * p.l * p.a)
    return P, K, G


def heading_rate(params: RobotParams | PlantTerms, theta: Array, qdot: Array) -> Array:
    """Heading rate ``thetadot`` (rad/s) implied by the rolling constraint. ``qdot``: (..., 2).

    ``params`` may be the precomputed :class:`PlantTerms` (then ``* (1/a)``, no division)."""
    along = qdot[..., 0] * jnp.cos(theta) + qdot[..., 1] * jnp.sin(theta)
    if isinstance(params, PlantTerms):
        return -along * params.inv_a
    return -along / params.a


def quasi_velocities(params: RobotParams, theta: Array, qdot: Array) -> tuple[Array, Array]:
    """Forward speed ``v`` (m/s) and turn rate ``omega`` (rad/s) from the CoM velocity."""
    c, s = jnp.cos(theta), jnp.sin(theta)
    v = -qdot[..., 0] * s + qdot[..., 1] * c
    omega = -(qdot[..., 0] * c + qdot[..., 1] * s) / params.a
    return v, omega


def wheel_rates(params: RobotParams, theta: Array, qdot: Array) -> Array:
    """Wheel spin rates ``(phidot_R, phidot_L)`` (rad/s), shape (..., 2)."""
    v, omega = quasi_velocities(params, theta, qdot)
    return jnp.stack([(v + params.l * omega) / params.R, (v - params.l * omega) / params.R], -1)


def friction_torque(params: RobotParams, theta: Array, qdot: Array) -> Array:
    """Viscous wheel friction ``F = c_w (phidot_R, phidot_L)`` (N m), shape (..., 2).

    It is the torque the motors spend against friction (it enters on the same side as
    ``M qddot``), so the wheels feel ``-c_w phidot``: dissipative for every ``c_w >= 0``.
    """
    return params.c_w * wheel_rates(params, theta, qdot)


def mass_matrix(params: RobotParams, theta: Array) -> Array:
    """The paper's inertia matrix ``M(theta)`` (eqs. 5-8), shape (..., 2, 2).

    Row 0 is the right wheel, row 1 the left; ``T = M qddot + ...`` in N m.
    """
    P, K, _ = _coefficients(params)
    c, s = jnp.cos(theta), jnp.sin(theta)
    row_r = jnp.stack([-K * c - P * s, -K * s + P * c], -1)
    row_l = jnp.stack([K * c - P * s, K * s + P * c], -1)
    return jnp.stack([row_r, row_l], -2)


def mass_matrix_times(params: RobotParams, theta: Array, qddot: Array) -> Array:
    """``M(theta) @ qddot`` (N m, shape (..., 2)) from the compact form, without forming M:
    ``(P f.qddot + K n.qddot, P f.qddot - K n.qddot)``.

    Elementwise on purpose: under ``vmap`` a batched 2x2 matrix-vector ``dot`` is a slow
    library call on CPU that also stops XLA from fusing the controller into one loop.
    """
    P, K, _ = _coefficients(params)
    c, s = jnp.cos(theta), jnp.sin(theta)
    a_f = -qddot[..., 0] * s + qddot[..., 1] * c
    a_n = -qddot[..., 0] * c - qddot[..., 1] * s
    return jnp.stack([P * a_f + K * a_n, P * a_f - K * a_n], -1)


def velocity_terms(params: RobotParams, theta: Array, qdot: Array) -> Array:
    """Centrifugal and Coriolis torques ``V(theta, qdot)`` (eqs. 9-10), N m, shape (..., 2).

    ``thetadot`` is taken from the constraint, as the paper's equations require.
    """
    _, _, G = _coefficients(params)
    v, omega = quasi_velocities(params, theta, qdot)
    common = params.Iw * params.a / params.R * omega**2
    gyro = G * v * omega
    return jnp.stack([common - gyro, common + gyro], -1)


@pytree_dataclass
class PlantTerms:
    """The constants of the equations of motion of one plant, computed once per rollout.

    A rollout evaluates the dynamics ``4 * substeps`` times per control sample; with a
    batch of randomised plants each of these constants is a per-run array, and XLA does
    not hoist their divisions out of the time loop, so :func:`rollout
    <wmrjax.sim.rollout.rollout>` builds them once with :func:`plant_terms` (differentiable in
    every :class:`RobotParams` field) and the loop only multiplies.

    Attributes (each of the parameters' shape):
        inv_a: ``1 / a``, 1/m.
        spin: ``Iw a / R`` (N m s^2), the wheel-spin term of ``V``, times ``omega^2``.
        G: the gyroscopic coefficient of the compact form (N m s^2 per m).
        inv_2P, inv_2K: ``1 / (2 P)``, ``1 / (2 K)`` (m per N m s^2).
        fric_v: ``c_w / R`` (N s/m), wheel friction per m/s of forward speed.
        fric_w: ``c_w l / R`` (N m s/rad), wheel friction per rad/s of turn rate.
    """

    inv_a: Any
    spin: Any
    G: Any
    inv_2P: Any
    inv_2K: Any
    fric_v: Any
    fric_w: Any


def plant_terms(params: RobotParams) -> PlantTerms:
    """:class:`PlantTerms` of ``params`` (works on batched parameters, leaf by leaf)."""
    P, K, G = _coefficients(params)
    return PlantTerms(
        inv_a=1.0 / params.a,
        spin=params.Iw * params.a / params.R,
        G=G,
        inv_2P=1.0 / (2.0 * P),
        inv_2K=1.0 / (2.0 * K),
        fric_v=params.c_w / params.R,
        fric_w=params.c_w * params.l / params.R,
    )


def accelerations(
    params: RobotParams | PlantTerms, theta: Array, qdot: Array, torque: Array,
    disturbance: Array | None = None
) -> Array:
    """CoM acceleration ``qddot = M^-1 (T - V - F - D)`` (m/s^2), shape (..., 2).

    ``M = [[-K c - P s, P c - K s], [K c - P s, P c + K s]]`` has ``det M = -2 K P``; its
    inverse is written out, which is cheaper than a batched LAPACK solve per RK stage.
    ``params`` may be the precomputed :class:`PlantTerms` (what the rollout loop passes).
    """
    k = params if isinstance(params, PlantTerms) else plant_terms(params)
    c, s = jnp.cos(theta), jnp.sin(theta)
    v = -qdot[..., 0] * s + qdot[..., 1] * c
    omega = -(qdot[..., 0] * c + qdot[..., 1] * s) * k.inv_a
    common = k.spin * omega**2
    gyro = k.G * v * omega
    fric_r = k.fric_v * v + k.fric_w * omega
    fric_l = k.fric_v * v - k.fric_w * omega
    b_r = torque[..., 0] - common + gyro - fric_r
    b_l = torque[..., 1] - common - gyro - fric_l
    if disturbance is not None:
        b_r = b_r - disturbance[..., 0]
        b_l = b_l - disturbance[..., 1]
    # f.qddot = (b_r + b_l) / (2P), n.qddot = (b_r - b_l) / (2K); qddot = (f.qddot) f + (n.qddot) n.
    a_f = (b_r + b_l) * k.inv_2P
    a_n = (b_r - b_l) * k.inv_2K
    return jnp.stack([-a_f * s - a_n * c, a_f * c - a_n * s], -1)


def state_derivative(
    params: RobotParams | PlantTerms, state: Array, torque: Array,
    disturbance: Array | None = None
) -> Array:
    """Time derivative of the state ``(X, Y, theta, Xdot, Ydot)``, shape (..., 5).

    Args:
        params: true plant parameters, or their precomputed :class:`PlantTerms`.
        state: (..., 5) state.
        torque: (..., 2) wheel torques ``(T_R, T_L)``, N m.
        disturbance: optional (..., 2) exogenous torque ``D`` (N m), opposing the motors.
    """
    theta = state[..., 2]
    qdot = state[..., 3:5]
    k = params if isinstance(params, PlantTerms) else plant_terms(params)
    qddot = accelerations(k, theta, qdot, torque, disturbance)
    thetadot = heading_rate(k, theta, qdot)
    return jnp.concatenate([qdot, thetadot[..., None], qddot], -1)


def kinetic_energy(params: RobotParams, state: Array) -> Array:
    """Kinetic energy (J): ``M|qdot|^2/2 + Iz omega^2/2 + Iw (phidot_R^2 + phidot_L^2)/2``."""
    theta, qdot = state[..., 2], state[..., 3:5]
    omega = heading_rate(params, theta, qdot)
    wr = wheel_rates(params, theta, qdot)
    return 0.5 * (
        params.M * jnp.sum(qdot**2, -1)
        + params.Iz * omega**2
        + params.Iw * jnp.sum(wr**2, -1)
    )


def axle_lateral_velocity(params: RobotParams, state: Array) -> Array:
    """Sideways velocity (m/s) of the axle midpoint ``q - a f``; the constraint makes it 0."""
    theta, qdot = state[..., 2], state[..., 3:5]
    omega = heading_rate(params, theta, qdot)
    n = jnp.stack([-jnp.cos(theta), -jnp.sin(theta)], -1)
    # d/dt (q - a f) = qdot - a omega n; its component along n is the lateral slip.
    return jnp.sum(qdot * n, -1) - params.a * omega

"""The paper's eqs. 5-10, typed independently of the library (NumPy, scalar), as an oracle.

``theta`` is the paper's psi (the paper writes both); thetadot comes from the constraint
(MODEL.md). Friction is viscous on the wheels, via the wheel rates from the kinematics.
"""

import numpy as np


def paper_M(M, Iz, I, R, l, a, th):
    k = M * a * R / (2 * l) + l / (a * R) * I + R / (2 * l * a) * Iz
    p = I / R + M * R / 2
    c, s = np.cos(th), np.sin(th)
    return np.array([
        [-k * c - p * s, -k * s + p * c],
        [k * c - p * s, k * s + p * c],
    ])


def paper_V(M, Iz, I, R, l, a, th, Xd, Yd):
    k = M * a * R / (2 * l) + l / (a * R) * I + R / (2 * l * a) * Iz
    p = I / R + M * R / 2
    c, s = np.cos(th), np.sin(th)
    thd = -(Xd * c + Yd * s) / a
    u = Xd * c + Yd * s
    w = -Xd * s + Yd * c
    v1 = (k * (Xd * thd * s - Yd * thd * c) + p * (-Xd * thd * c - Yd * thd * s)
          - R / (2 * a) * M * u**2 - R / (2 * l) * M * u * w)
    v2 = (k * (-Xd * thd * s + Yd * thd * c) + p * (-Xd * thd * c - Yd * thd * s)
          - R / (2 * a) * M * u**2 + R / (2 * l) * M * u * w)
    return np.array([v1, v2])


def wheel_friction(R, l, a, c_w, th, Xd, Yd):
    c, s = np.cos(th), np.sin(th)
    v = -Xd * s + Yd * c
    om = -(Xd * c + Yd * s) / a
    return c_w * np.array([(v + l * om) / R, (v - l * om) / R])


def rhs(params, torque_fn):
    """scipy-style right-hand side f(t, x) for state (X, Y, theta, Xdot, Ydot)."""
    M, Iz, I, R, l, a, c_w = params

    def f(t, x):
        _X, _Y, th, Xd, Yd = x
        T = np.asarray(torque_fn(t), dtype=float)
        Mm = paper_M(M, Iz, I, R, l, a, th)
        b = T - paper_V(M, Iz, I, R, l, a, th, Xd, Yd) - wheel_friction(R, l, a, c_w, th, Xd, Yd)
        qdd = np.linalg.solve(Mm, b)
        thd = -(Xd * np.cos(th) + Yd * np.sin(th)) / a
        return [Xd, Yd, thd, qdd[0], qdd[1]]

    return f

"""Peers for the benchmark, sharing nothing with the library.

* :func:`numpy_closed_loop`: the same closed loop (plant, RK4, computed-torque FL or SMC
  sign on the paper's reference) written directly in NumPy, vectorised over the batch.
* :func:`numba_smc_loop`: a compiled scalar loop of SMC (numba, optional ``bench`` extra).
* :func:`skfuzzy_paper_engine` / :func:`pyfuzzylite_paper_engine`: the paper's Mamdani
  engine in scikit-fuzzy / pyfuzzylite, for points-per-second comparisons.
"""

from __future__ import annotations

from typing import Any

import numpy as np

# Robot (MODEL.md defaults) -------------------------------------------------------------
M, IZ, IW, R, A_COM, CW = 10.0, 1.0, 0.005, 0.05, 0.1, 0.01
L = 3.9596 * R
P_ = IW / R + M * R / 2
K_ = M * A_COM * R / (2 * L) + L * IW / (A_COM * R) + R * IZ / (2 * L * A_COM)
G_ = R * (IZ + 2 * IW * L**2 / R**2) / (2 * L * A_COM)
A_REF, B_REF = 3.9596 * A_COM * R / L, 50 * R


def _ref(t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    psi = 3e-4 * t**3 - 7e-6 * t**4 + 5e-8 * t**5
    dpsi = 9e-4 * t**2 - 2.8e-5 * t**3 + 2.5e-7 * t**4
    ddpsi = 1.8e-3 * t - 8.4e-5 * t**2 + 1e-6 * t**3
    c, s = np.cos(psi), np.sin(psi)
    q = np.array([A_REF * s + B_REF * (c - 1), A_REF * (1 - c) + B_REF * s])
    dq_dpsi = np.array([A_REF * c - B_REF * s, A_REF * s + B_REF * c])
    d2q_dpsi2 = np.array([-A_REF * s - B_REF * c, A_REF * c - B_REF * s])
    return q, dq_dpsi * dpsi, d2q_dpsi2 * dpsi**2 + dq_dpsi * ddpsi


def _deriv(x: np.ndarray, T: np.ndarray) -> np.ndarray:
    th, xd, yd = x[:, 2], x[:, 3], x[:, 4]
    c, s = np.cos(th), np.sin(th)
    v = -xd * s + yd * c
    w = -(xd * c + yd * s) / A_COM
    com = IW * A_COM / R * w * w
    gy = G_ * v * w
    br = T[:, 0] - com + gy - CW * (v + L * w) / R
    bl = T[:, 1] - com - gy - CW * (v - L * w) / R
    af, an = (br + bl) / (2 * P_), (br - bl) / (2 * K_)
    return np.stack([xd, yd, w, -af * s - an * c, af * c - an * s], 1)


def _torque(x: np.ndarray, qdd: np.ndarray) -> np.ndarray:
    th, xd, yd = x[:, 2], x[:, 3], x[:, 4]
    c, s = np.cos(th), np.sin(th)
    v = -xd * s + yd * c
    w = -(xd * c + yd * s) / A_COM
    fa = -qdd[:, 0] * s + qdd[:, 1] * c
    na = -qdd[:, 0] * c - qdd[:, 1] * s
    com = IW * A_COM / R * w * w
    gy = G_ * v * w
    return np.stack([P_ * fa + K_ * na + com - gy + CW * (v + L * w) / R,
                     P_ * fa - K_ * na + com + gy + CW * (v - L * w) / R], 1)


def numpy_closed_loop(batch: int, n_steps: int, ctrl: str = "fl", dt: float = 1e-3,
                      dtype: Any = np.float32) -> np.ndarray:
    """Run ``batch`` closed loops for ``n_steps`` steps; returns the final states."""
    x = np.zeros((batch, 5), dtype)
    x[:, 0] = 0.1 + np.linspace(-0.05, 0.05, batch)
    e_int = np.zeros((batch, 2), dtype)
    for k in range(n_steps):
        q, qd, qdd = (np.asarray(a, dtype) for a in _ref(k * dt))
        e, ed = q - x[:, 0:2], qd - x[:, 3:5]
        if ctrl == "fl":
            cmd = qdd + 10.0 * ed + 25.0 * e
        else:
            s = 10.0 * e + 25.0 * e_int + ed
            cmd = qdd + (10.0 * ed + 25.0 * e + 0.5 * np.sign(s))
            e_int += e * dt
        T = _torque(x, cmd)
        k1 = _deriv(x, T)
        k2 = _deriv(x + dt / 2 * k1, T)
        k3 = _deriv(x + dt / 2 * k2, T)
        k4 = _deriv(x + dt * k3, T)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


def numba_smc_loop() -> Any:
    """A compiled scalar SMC loop ``f(n_steps) -> X_final`` or None without numba."""
    try:
        import numba
    except ImportError:
        return None

    @numba.njit(inline="always")
    def deriv(th: float, xd: float, yd: float, TR: float, TL: float):  # pragma: no cover
        cth, sth = np.cos(th), np.sin(th)
        vv = -xd * sth + yd * cth
        ww = -(xd * cth + yd * sth) / A_COM
        cm, g2 = IW * A_COM / R * ww * ww, G_ * vv * ww
        br = TR - cm + g2 - CW * (vv + L * ww) / R
        bl = TL - cm - g2 - CW * (vv - L * ww) / R
        af, an = (br + bl) / (2 * P_), (br - bl) / (2 * K_)
        return xd, yd, ww, -af * sth - an * cth, af * cth - an * sth

    @numba.njit
    def run(n_steps: int, dt: float) -> float:  # pragma: no cover - compiled
        X, Y, th, xd, yd = 0.1, 0.0, 0.0, 0.0, 0.0
        ei0, ei1 = 0.0, 0.0
        for k in range(n_steps):
            t = k * dt
            psi = t**3 * (3e-4 + t * (-7e-6 + t * 5e-8))
            dpsi = t**2 * (9e-4 + t * (-2.8e-5 + t * 2.5e-7))
            ddpsi = t * (1.8e-3 + t * (-8.4e-5 + t * 1e-6))
            c, s = np.cos(psi), np.sin(psi)
            qx, qy = A_REF * s + B_REF * (c - 1), A_REF * (1 - c) + B_REF * s
            d1x, d1y = A_REF * c - B_REF * s, A_REF * s + B_REF * c
            ax = (-A_REF * s - B_REF * c) * dpsi**2 + d1x * ddpsi
            ay = (A_REF * c - B_REF * s) * dpsi**2 + d1y * ddpsi
            e0, e1, ed0, ed1 = qx - X, qy - Y, d1x * dpsi - xd, d1y * dpsi - yd
            s0 = 10 * e0 + 25 * ei0 + ed0
            s1 = 10 * e1 + 25 * ei1 + ed1
            c0 = ax + 10 * ed0 + 25 * e0 + 0.5 * np.sign(s0)
            c1 = ay + 10 * ed1 + 25 * e1 + 0.5 * np.sign(s1)
            ei0 += e0 * dt
            ei1 += e1 * dt
            ct, st = np.cos(th), np.sin(th)
            v = -xd * st + yd * ct
            w = -(xd * ct + yd * st) / A_COM
            fa, na = -c0 * st + c1 * ct, -c0 * ct - c1 * st
            com, gy = IW * A_COM / R * w * w, G_ * v * w
            TR = P_ * fa + K_ * na + com - gy + CW * (v + L * w) / R
            TL = P_ * fa - K_ * na + com + gy + CW * (v - L * w) / R
            a1 = deriv(th, xd, yd, TR, TL)
            h = dt / 2
            a2 = deriv(th + h * a1[2], xd + h * a1[3], yd + h * a1[4], TR, TL)
            a3 = deriv(th + h * a2[2], xd + h * a2[3], yd + h * a2[4], TR, TL)
            a4 = deriv(th + dt * a3[2], xd + dt * a3[3], yd + dt * a3[4], TR, TL)
            X += dt / 6 * (a1[0] + 2 * a2[0] + 2 * a3[0] + a4[0])
            Y += dt / 6 * (a1[1] + 2 * a2[1] + 2 * a3[1] + a4[1])
            th += dt / 6 * (a1[2] + 2 * a2[2] + 2 * a3[2] + a4[2])
            xd += dt / 6 * (a1[3] + 2 * a2[3] + 2 * a3[3] + a4[3])
            yd += dt / 6 * (a1[4] + 2 * a2[4] + 2 * a3[4] + a4[4])
        return X

    return run


TABLE = [  # Table I, rows s (NB..PB), columns sdot (NB..PB), output set indices 0..6
    [6, 6, 5, 5, 4, 4, 3], [6, 5, 5, 4, 4, 3, 2], [5, 5, 4, 4, 3, 2, 2],
    [5, 4, 4, 3, 2, 2, 1], [4, 4, 3, 2, 2, 1, 1], [4, 3, 2, 2, 1, 1, 0],
    [3, 2, 2, 1, 1, 0, 0],
]
NAMES = ["NB", "NM", "NS", "Z", "PS", "PM", "PB"]


def skfuzzy_paper_engine(resolution: int = 2001) -> Any:
    """``f(s, ds) -> u`` (scalars) with scikit-fuzzy's control API, or None."""
    try:
        import skfuzzy as fuzz
        from skfuzzy import control as ctrl
    except ImportError:
        return None
    u = np.linspace(-1, 1, resolution)
    s_in, ds_in = ctrl.Antecedent(u, "s"), ctrl.Antecedent(u, "ds")
    out = ctrl.Consequent(u, "u", defuzzify_method="centroid")
    peaks = np.linspace(-1, 1, 7)
    for var in (s_in, ds_in, out):
        for i, n in enumerate(NAMES):
            lo, hi = peaks[max(i - 1, 0)], peaks[min(i + 1, 6)]
            var[n] = fuzz.trimf(u, [lo if i else -1.0, peaks[i], hi if i < 6 else 1.0])
    rules = [ctrl.Rule(s_in[NAMES[i]] & ds_in[NAMES[j]], out[NAMES[TABLE[i][j]]])
             for i in range(7) for j in range(7)]
    sim = ctrl.ControlSystemSimulation(ctrl.ControlSystem(rules))

    def f(s: float, ds: float) -> float:
        sim.input["s"] = float(np.clip(s, -1, 1))
        sim.input["ds"] = float(np.clip(ds, -1, 1))
        sim.compute()
        return float(sim.output["u"])

    return f


def pyfuzzylite_paper_engine(resolution: int = 2000) -> Any:
    """``f(s_array, ds_array) -> u_array`` with pyfuzzylite's batch mode, or None."""
    try:
        import fuzzylite as fl
    except ImportError:
        return None
    peaks = np.linspace(-1, 1, 7)

    def var(cls: Any, name: str) -> Any:
        v = cls(name=name, minimum=-1.0, maximum=1.0)
        for i, n in enumerate(NAMES):
            lo = peaks[i - 1] if i else -1.0 - 1e-9
            hi = peaks[i + 1] if i < 6 else 1.0 + 1e-9
            v.terms.append(fl.Triangle(n, lo, peaks[i], hi))
        return v

    s_in, ds_in = var(fl.InputVariable, "s"), var(fl.InputVariable, "ds")
    out = var(fl.OutputVariable, "u")
    out.defuzzifier = fl.Centroid(resolution)
    out.aggregation = fl.Maximum()
    rb = fl.RuleBlock(name="rules", conjunction=fl.Minimum(), implication=fl.Minimum(),
                      activation=fl.General(),
                      rules=[fl.Rule.create(f"if s is {NAMES[i]} and ds is {NAMES[j]} then "
                                            f"u is {NAMES[TABLE[i][j]]}")
                             for i in range(7) for j in range(7)])
    engine = fl.Engine(name="fsmc", input_variables=[s_in, ds_in], output_variables=[out],
                       rule_blocks=[rb])

    def f(s: np.ndarray, ds: np.ndarray) -> np.ndarray:
        engine.input_values = np.stack([np.clip(s, -1, 1), np.clip(ds, -1, 1)], -1)
        engine.process()
        return np.asarray(engine.output_values).ravel()

    return f

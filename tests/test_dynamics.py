"""The plant against the paper typed independently, MODEL.md's closed forms and SciPy."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from paper_equations import paper_M, paper_V, rhs
from scipy.integrate import solve_ivp

import wmrjax as W
from wmrjax.controllers import OpenLoopTorque, TorqueGains
from wmrjax.plant import dynamics as D

P0 = W.RobotParams()
PF = W.RobotParams(c_w=0.0)  # frictionless


def _tuple(p):
    return (p.M, p.Iz, p.Iw, p.R, p.l, p.a)


@pytest.fixture(scope="module")
def random_states():
    rng = np.random.default_rng(0)
    return rng.uniform(-3, 3, size=(200, 5))


def test_mass_matrix_and_velocity_terms_equal_paper(random_states):
    for x in random_states:
        M = np.asarray(D.mass_matrix(P0, x[2]))
        np.testing.assert_allclose(M, paper_M(*_tuple(P0), x[2]), rtol=0, atol=1e-10)
        V = np.asarray(D.velocity_terms(P0, x[2], jnp.asarray(x[3:5])))
        np.testing.assert_allclose(V, paper_V(*_tuple(P0), x[2], x[3], x[4]), rtol=0,
                                   atol=1e-10 * max(1.0, np.abs(V).max()))


def test_mass_matrix_times_equals_the_paper_matrix_product(random_states):
    """The elementwise product the controllers use equals the paper's M (eqs. 5-8) @ v,
    also for drawn (non-nominal) parameters and batched angles."""
    p = W.RobotParams(M=12.3, Iz=0.71, Iw=0.013, R=0.09, l=0.27, a=0.21)
    for params in (P0, p):
        th, v = random_states[:, 2], random_states[:, 3:5]
        got = np.asarray(D.mass_matrix_times(params, jnp.asarray(th), jnp.asarray(v)))
        want = np.stack([paper_M(*_tuple(params), t) @ vi for t, vi in zip(th, v)])
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)


def test_det_mass_matrix_is_constant():
    th = jnp.linspace(-4, 4, 33)
    det = jnp.linalg.det(D.mass_matrix(P0, th))
    np.testing.assert_allclose(det, -1.1109, atol=1e-4)
    np.testing.assert_allclose(det, det[0], rtol=1e-12)


def test_quasi_velocity_form(random_states):
    """(M + 2I/R^2) vdot - M a w^2 = (T_R+T_L)/R, J wdot + M a v w = l (T_R - T_L)/R."""
    p = PF
    rng = np.random.default_rng(1)
    mv = p.M + 2 * p.Iw / p.R**2
    J = p.Iz + p.M * p.a**2 + 2 * p.Iw * p.l**2 / p.R**2
    for x in random_states:
        T = rng.uniform(-1, 1, 2)
        x = jnp.asarray(x)

        def vw(state):
            return jnp.stack(D.quasi_velocities(p, state[2], state[3:5]))

        xdot = D.state_derivative(p, x, jnp.asarray(T))
        (v, w), (vdot, wdot) = jax.jvp(vw, (x,), (xdot,))
        lhs = np.array([mv * vdot - p.M * p.a * w**2, J * wdot + p.M * p.a * v * w])
        rhs_ = np.array([(T[0] + T[1]) / p.R, p.l * (T[0] - T[1]) / p.R])
        np.testing.assert_allclose(lhs, rhs_, rtol=0, atol=1e-10 * max(1, np.abs(rhs_).max()))


def test_accelerations_solve_the_equation_of_motion(random_states):
    rng = np.random.default_rng(2)
    for x in random_states[:50]:
        T, Dst = rng.normal(size=2), rng.normal(size=2)
        qdd = D.accelerations(P0, x[2], jnp.asarray(x[3:5]), jnp.asarray(T), jnp.asarray(Dst))
        back = (D.mass_matrix(P0, x[2]) @ qdd + D.velocity_terms(P0, x[2], x[3:5])
                + D.friction_torque(P0, x[2], x[3:5]) + Dst)
        np.testing.assert_allclose(back, T, atol=1e-10)


def _open_loop(params, torque, state0, t_final, dt=1e-3, fn=None):
    return W.rollout(OpenLoopTorque(torque_fn=fn), TorqueGains(torque), params,
                     W.paper_reference(), t_final=t_final, dt=dt, state0=jnp.asarray(state0))


def test_zero_torque_conserves_energy_and_converts_spin():
    state0 = [0.0, 0.0, 0.3, 0.2, -0.1]  # moving and spinning
    tr = _open_loop(PF, (0.0, 0.0), state0, 10.0)
    E = D.kinetic_energy(PF, tr.state)
    E_end = D.kinetic_energy(PF, tr.final_state)
    assert float(jnp.max(jnp.abs(E - E[0]) / E[0])) <= 1e-9
    assert abs(float(E_end - E[0]) / float(E[0])) <= 1e-9
    # Spin turns into forward motion: v -> sqrt(v0^2 + J w0^2 / m_v) (the spin decays).
    mv = PF.M + 2 * PF.Iw / PF.R**2
    J = PF.Iz + PF.M * PF.a**2 + 2 * PF.Iw * PF.l**2 / PF.R**2
    v0, w0 = D.quasi_velocities(PF, state0[2], jnp.asarray(state0[3:5]))
    long = _open_loop(PF, (0.0, 0.0), state0, 200.0, dt=1e-2)
    v_end, w_end = D.quasi_velocities(PF, long.final_state[2], long.final_state[3:5])
    assert abs(float(w_end)) < 1e-3 * abs(float(w0))
    assert float(v_end) == pytest.approx(float(jnp.sqrt(v0**2 + J * w0**2 / mv)), rel=1e-6)


def test_equal_torques_drive_a_straight_line():
    tau = 0.05
    tr = _open_loop(PF, (tau, tau), [0.0, 0.0, 0.4, 0.0, 0.0], 5.0)
    mv = PF.M + 2 * PF.Iw / PF.R**2
    v, w = D.quasi_velocities(PF, tr.state[:, 2], tr.state[:, 3:5])
    np.testing.assert_allclose(v, 2 * tau / (PF.R * mv) * tr.t, rtol=0, atol=1e-12)
    np.testing.assert_allclose(w, 0.0, atol=1e-12)
    np.testing.assert_allclose(tr.state[:, 2], 0.4, atol=1e-12)
    # On the line through the start along f(0.4).
    f = np.array([-np.sin(0.4), np.cos(0.4)])
    lateral = tr.state[:, 0:2] @ np.array([-f[1], f[0]])
    np.testing.assert_allclose(lateral, 0.0, atol=1e-12)


def test_opposite_torques_drift_forward_and_axle_never_slips():
    tau = 0.05
    tr = _open_loop(PF, (tau, -tau), [0.0, 0.0, 0.0, 0.0, 0.0], 5.0)
    v, w = D.quasi_velocities(PF, tr.state[:, 2], tr.state[:, 3:5])
    assert float(jnp.min(jnp.diff(v))) >= -1e-12  # vdot = M a w^2 / m_v >= 0
    assert float(v[-1]) > 0
    mv = PF.M + 2 * PF.Iw / PF.R**2
    xdot = jax.vmap(lambda x: D.state_derivative(PF, x, jnp.array([tau, -tau])))(tr.state)
    vdot, _ = jax.vmap(lambda x, xd: jax.jvp(
        lambda s: D.quasi_velocities(PF, s[2], s[3:5]), (x,), (xd,))[1])(tr.state, xdot)
    np.testing.assert_allclose(vdot, PF.M * PF.a * w**2 / mv, atol=1e-10)
    slip = D.axle_lateral_velocity(PF, tr.state)
    assert float(jnp.max(jnp.abs(slip))) <= 1e-9


def test_friction_dissipates():
    p = W.RobotParams(c_w=0.05)
    tr = _open_loop(p, (0.0, 0.0), [0.0, 0.0, 0.3, 0.2, -0.1], 5.0)
    E = D.kinetic_energy(p, tr.state)
    assert float(jnp.max(jnp.diff(E))) < 0


@pytest.mark.parametrize("params", [PF, W.RobotParams(c_w=0.02, a=0.15)])
def test_open_loop_matches_scipy_dop853(params):
    """40 s open loop against DOP853 (rtol 1e-10) of the paper's equations typed apart.

    The torque is a function of time held over each 0.5 s control period, so SciPy can
    integrate each period with a constant input (no discontinuity inside a solve).
    """
    tc = 0.5

    def torque_np(t):
        return np.array([0.05 * np.sin(0.5 * t) + 0.02, 0.04 * np.cos(0.3 * t)])

    state0 = [0.0, 0.0, 0.1, 0.05, 0.2]
    tr = W.rollout(OpenLoopTorque(torque_fn=lambda t: jnp.stack(
        [0.05 * jnp.sin(0.5 * t) + 0.02, 0.04 * jnp.cos(0.3 * t)])), TorqueGains((0.0, 0.0)),
        params, W.paper_reference(), t_final=40.0, dt=1e-3, control_period=tc,
        state0=jnp.asarray(state0))
    pars = (params.M, params.Iz, params.Iw, params.R, params.l, params.a, params.c_w)
    x = np.asarray(state0, dtype=float)
    worst = 0.0
    for k in range(int(40.0 / tc)):
        np.testing.assert_allclose(tr.torque[k], torque_np(k * tc), atol=1e-15)
        worst = max(worst, float(np.max(np.abs(np.asarray(tr.state[k]) - x))))
        hold = torque_np(k * tc)
        sol = solve_ivp(rhs(pars, lambda t, h=hold: h), (k * tc, (k + 1) * tc), x,
                        method="DOP853", rtol=1e-10, atol=1e-12)
        x = sol.y[:, -1]
    worst = max(worst, float(np.max(np.abs(np.asarray(tr.final_state) - x))))
    assert worst <= 1e-7, worst
    assert float(np.hypot(*x[:2])) > 0.1  # it went somewhere: the check is not vacuous


def test_plant_terms_give_the_same_derivative_as_the_parameters():
    """The rollout's precomputed PlantTerms path equals the direct one (batched plants too)."""
    p = W.RobotParams(M=jnp.array([8.0, 12.0]), Iz=jnp.array([0.9, 1.2]), c_w=0.02)
    x = jnp.array([[0.1, -0.2, 0.3, 0.4, -0.1], [1.0, 2.0, -2.5, -0.3, 0.2]])
    T = jnp.array([[0.5, -0.2], [1.0, 0.7]])
    direct = jax.vmap(lambda M, Iz, xx, tt: D.state_derivative(
        p.replace(M=M, Iz=Iz), xx, tt))(p.M, p.Iz, x, T)
    terms = D.plant_terms(p)
    via_terms = D.state_derivative(
        D.PlantTerms(*(jnp.broadcast_to(v, (2,)) for v in jax.tree_util.tree_leaves(terms))),
        x, T)
    np.testing.assert_allclose(via_terms, direct, rtol=1e-13, atol=1e-15)

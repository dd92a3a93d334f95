import jax
import jax.numpy as jnp
import numpy as np
import pytest

import wmrjax as W
from wmrjax.plant.reference import Circle, FigureEight, PaperReference, Waypoints, model_heading


def test_paper_reference_is_the_model_md_circle():
    r = W.paper_reference()
    t = jnp.linspace(0, 40, 2001)
    s = r.sample(t)
    radius = np.hypot(s.q[:, 0] + r.B, s.q[:, 1] - r.A)
    np.testing.assert_allclose(radius, 2.5020, atol=1e-4)
    np.testing.assert_allclose(s.q[0], 0.0, atol=1e-15)
    np.testing.assert_allclose(s.qd[0], 0.0, atol=1e-15)
    assert float(r.psi(39.594)) == pytest.approx(2 * np.pi, abs=1e-3)
    speed = np.hypot(s.qd[:, 0], s.qd[:, 1])
    assert np.all(np.diff(speed[1:]) > 0)  # speeds up throughout


def test_derivatives_match_eq34_velocity():
    # Eq. 34 gives Xdot, Ydot explicitly (with b = l): check the autodiff velocity.
    p = W.RobotParams()
    r = W.paper_reference(p)
    t = jnp.linspace(0, 40, 101)
    s = r.sample(t)
    psi = np.asarray(r.psi(t))
    psid = 9e-4 * t**2 - 2.8e-5 * t**3 + 2.5e-7 * t**4
    A = 3.9596 * p.a * p.R / p.l
    B = 50 * p.R
    xd = np.cos(psi) * A * psid - np.sin(psi) * B * psid
    yd = np.sin(psi) * A * psid + np.cos(psi) * B * psid
    np.testing.assert_allclose(s.qd[:, 0], xd, atol=1e-12)
    np.testing.assert_allclose(s.qd[:, 1], yd, atol=1e-12)
    # And the acceleration against central differences of that velocity.
    h = 1e-5
    acc_fd = (r.sample(t + h).qd - r.sample(t - h).qd) / (2 * h)
    np.testing.assert_allclose(s.qdd, acc_fd, atol=1e-8)


def test_model_heading_closed_form_and_offset():
    r = W.paper_reference()
    t = jnp.linspace(0, 40, 40001)
    numeric = model_heading(r, t, 0.1, 0.0)
    closed = r.model_heading_closed_form(t, 0.1)
    np.testing.assert_allclose(numeric, closed, atol=1e-10)
    assert float(closed[-1] - r.psi(40.0)) == pytest.approx(-2 * np.arctan(0.1 / 2.5), abs=1e-9)


def test_circle_and_figure_eight():
    c = Circle(radius=2.0, speed=0.4, ramp_time=3.0)
    t = jnp.linspace(0, 30, 301)
    s = c.sample(t)
    np.testing.assert_allclose(np.hypot(s.q[:, 0] + 2.0, s.q[:, 1]), 2.0, atol=1e-12)
    speed = np.hypot(s.qd[:, 0], s.qd[:, 1])
    np.testing.assert_allclose(speed[t >= 3.0], 0.4, atol=1e-12)
    assert speed[0] == 0.0
    # Tangent heading: f = (-sin th, cos th) points along the velocity.
    f = np.stack([-np.sin(s.heading), np.cos(s.heading)], -1)
    np.testing.assert_allclose(np.sum(f * s.qd, -1), speed, atol=1e-12)
    e = FigureEight(radius=1.5, period=20.0, ramp_time=2.0).sample(jnp.linspace(0, 40, 401))
    assert np.all(np.abs(e.q[:, 1]) <= 1.5 + 1e-12)
    np.testing.assert_allclose(e.q[0], 0.0, atol=1e-15)


def test_waypoints_spline_is_c2_and_interpolates():
    tk = np.array([0.0, 1.0, 2.5, 4.0, 5.0])
    xk = np.array([0.0, 1.0, 0.5, 2.0, 2.0])
    yk = np.array([0.0, 0.5, 1.5, 1.0, 0.0])
    w = Waypoints.from_samples(tk, xk, yk)
    s = w.sample(jnp.asarray(tk))
    np.testing.assert_allclose(s.q, np.stack([xk, yk], -1), atol=1e-12)
    np.testing.assert_allclose(s.qd[np.array([0, -1])], 0.0, atol=1e-12)  # clamped
    eps = 1e-7
    for knot in tk[1:-1]:
        lo, hi = w.sample(jnp.array([knot - eps])), w.sample(jnp.array([knot + eps]))
        np.testing.assert_allclose(lo.qd, hi.qd, atol=1e-5)
        np.testing.assert_allclose(lo.qdd, hi.qdd, atol=1e-5)
    # Against SciPy's clamped cubic spline.
    from scipy.interpolate import CubicSpline

    cs = CubicSpline(tk, np.stack([xk, yk], -1), bc_type="clamped")
    tt = np.linspace(0, 5, 97)
    st = w.sample(jnp.asarray(tt))
    np.testing.assert_allclose(st.q, cs(tt), atol=1e-12)
    np.testing.assert_allclose(st.qdd, cs(tt, 2), atol=1e-10)
    nat = Waypoints.from_samples(tk, xk, yk, bc="natural")
    cs = CubicSpline(tk, np.stack([xk, yk], -1), bc_type="natural")
    np.testing.assert_allclose(nat.sample(jnp.asarray(tt)).q, cs(tt), atol=1e-12)


@pytest.mark.parametrize("bad,match", [
    (dict(t=[0, 1, 1]), "strictly increasing"),
    (dict(t=[0.0]), "at least 2"),
    (dict(x=[0, 1]), "equal length"),
    (dict(bc="cyclic"), "bc='cyclic'"),
])
def test_waypoints_validation(bad, match):
    args = dict(t=[0, 1, 2], x=[0, 1, 2], y=[0, 0, 1])
    args.update(bad)
    if "t" in bad and len(args["t"]) != 3:
        args["x"], args["y"] = args["x"][: len(args["t"])], args["y"][: len(args["t"])]
    with pytest.raises(ValueError, match=match):
        Waypoints.from_samples(**args)


def test_references_are_pytrees_grad_reaches_them():
    g = jax.grad(lambda r: jnp.sum(r.sample(jnp.array([10.0])).q))(PaperReference(0.1, 2.5))
    assert np.isfinite(g.A) and np.isfinite(g.B) and g.B != 0


def test_unknown_reference_name():
    with pytest.raises(ValueError, match="allowed: paper"):
        W.get_reference("square")

"""Sliding mode control: reaching time, sliding band, boundary layer, gradients."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import wmrjax as W
from wmrjax.controllers import SlidingModeController, SMCGains
from wmrjax.controllers.switching import switching_law

P = W.RobotParams()
REF = W.paper_reference(P)
S0 = jnp.array([0.1, 0.0, 0.0, 0.0, 0.0])


def _run(switch, gains=None, t_final=6.0, **kw):
    return W.rollout(SlidingModeController(switch=switch), gains or SMCGains(), P, REF,
                     t_final=t_final, dt=1e-3, state0=S0, **kw)


@pytest.mark.parametrize("rho", [0.5, 2.0])
def test_sign_reaches_within_s0_over_rho_then_stays_in_band(rho):
    tr = _run("sign", SMCGains(rho=rho))
    s = np.asarray(tr.signals["s"])
    t = np.asarray(tr.t)
    tc = 1e-3
    s0 = np.abs(s[0])
    assert s0[0] == pytest.approx(1.0)  # kp * |e_X(0)| = 10 * 0.1
    for axis in range(2):
        crossed = np.nonzero(np.abs(s[:, axis]) <= rho * tc * 1.01)[0]
        t_reach = t[crossed[0]]
        assert t_reach <= s0[axis] / rho + tc + 1e-9
        after = np.abs(s[crossed[0]:, axis])
        # Once on the surface, |s| stays within a band of order rho * tc.
        assert after.max() <= 1.01 * rho * tc, (axis, after.max(), rho * tc)


def test_sign_reaching_is_at_rate_rho():
    """Before reaching, sdot = -rho sign(s) on the nominal plant, up to the zero-order hold:
    the deviation of the sampled rate is first order in the sample period."""
    devs = []
    for tc in (2e-3, 1e-3, 5e-4):
        tr = W.rollout(SlidingModeController(), SMCGains(rho=0.5), P, REF, t_final=1.5,
                       dt=tc, state0=S0)
        rate = np.diff(np.asarray(tr.signals["s"][:, 0])) / tc
        devs.append(np.max(np.abs(rate - 0.5)))
    assert devs[1] <= 0.03 * 0.5
    assert devs[0] / devs[1] > 1.8 and devs[1] / devs[2] > 1.8, devs


@pytest.mark.parametrize("phi", [0.05, 0.2])
def test_saturation_stays_in_boundary_layer(phi):
    tr = _run("saturation", SMCGains(phi=phi), t_final=10.0)
    s = np.asarray(tr.signals["s"])
    inside = np.nonzero(np.all(np.abs(s) <= phi, axis=1))[0][0]
    assert np.all(np.abs(s[inside:]) <= phi)
    assert tr.t[inside] <= 1.0 / 0.5 + 1e-3  # reached the layer at rate rho


def test_switching_laws():
    s = jnp.array([-2.0, -0.01, 0.0, 0.01, 2.0])
    np.testing.assert_allclose(switching_law("sign", s, 0.1), [-1, -1, 0, 1, 1])
    np.testing.assert_allclose(switching_law("saturation", s, 0.1), [-1, -0.1, 0, 0.1, 1])
    np.testing.assert_allclose(switching_law("tanh", s, 0.1), np.tanh(np.asarray(s) / 0.1))
    with pytest.raises(ValueError, match="allowed: sign, saturation, tanh"):
        SlidingModeController(switch="bang")


def test_default_gains_track_paper_reference():
    for switch in ("sign", "saturation", "tanh"):
        tr = W.rollout(SlidingModeController(switch=switch), SMCGains(), P, REF, t_final=40.0,
                       dt=1e-3)
        e = np.hypot(*np.asarray(tr.position_error).T)
        assert np.sqrt(np.mean(e[np.asarray(tr.t) >= 5.0] ** 2)) < 1e-2


GAIN_NAMES = ("kp", "ki", "kd", "rho", "phi")


def _cost(controller, gains):
    plant = P.replace(M=11.0, Iz=0.9)  # model error, so the reaching term matters
    tr = W.rollout(controller, gains, plant, REF, nominal=P, t_final=1.0, dt=1e-3,
                   control_period=2e-3, state0=S0)
    return jnp.mean(jnp.sum(tr.position_error**2, -1)) + 1e-3 * jnp.mean(tr.torque**2)


def _fd_check(controller, gains, names, rel):
    g = jax.grad(lambda gg: _cost(controller, gg))(gains)
    for name in names:
        base = np.asarray(getattr(gains, name), dtype=float)
        grad = np.asarray(getattr(g, name))
        assert np.all(np.isfinite(grad)), name
        for j in range(base.size):
            h = 1e-5 * max(1.0, abs(base.flat[j]))

            def shifted(d, name=name, j=j, base=base):
                v = base.copy()
                v.flat[j] += d
                return float(_cost(controller, gains.__class__(
                    **{**gains.__dict__, name: v})))

            fd = (shifted(h) - shifted(-h)) / (2 * h)
            assert grad.flat[j] == pytest.approx(fd, rel=rel, abs=1e-10), (name, j)


def test_grad_matches_finite_differences_tanh_law():
    gains = SMCGains(kp=(10.0, 8.0), ki=(25.0, 20.0), kd=(1.0, 1.2), rho=(0.5, 0.4),
                     phi=(0.05, 0.08))
    _fd_check(SlidingModeController(switch="tanh"), gains, GAIN_NAMES, rel=1e-4)


def test_grad_matches_finite_differences_smooth_sign():
    gains = SMCGains(rho=(0.5, 0.4), temperature=0.02)
    smooth = SlidingModeController(switch="sign").smooth()
    assert smooth.smooth_sign
    _fd_check(smooth, gains, ("kp", "ki", "kd", "rho", "temperature"), rel=1e-4)


def test_grad_finite_for_sign_and_saturation():
    for switch in ("sign", "saturation"):
        g = jax.grad(lambda gg, sw=switch: _cost(SlidingModeController(switch=sw), gg))(
            SMCGains())
        assert all(bool(jnp.all(jnp.isfinite(x))) for x in jax.tree_util.tree_leaves(g))


@pytest.mark.parametrize("field", GAIN_NAMES)
def test_gains_must_be_positive(field):
    with pytest.raises(ValueError, match=f"SMCGains.{field}"):
        SMCGains(**{field: 0.0})

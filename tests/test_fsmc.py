"""Fuzzy sliding mode control: signs, the differenced sdot, tracking, chattering, gradients."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import wmrjax as W
from wmrjax.analysis import metrics
from wmrjax.controllers import (
    FeedbackLinearization,
    FLGains,
    FSMCGains,
    FuzzySlidingModeController,
    SlidingModeController,
    SMCGains,
)

P = W.RobotParams()
REF = W.paper_reference(P)
S0 = jnp.array([0.1, 0.0, 0.0, 0.0, 0.0])


def test_reaching_term_pushes_s_towards_zero():
    tr = W.rollout(FuzzySlidingModeController(), FSMCGains(), P, REF, t_final=3.0, dt=1e-3,
                   state0=S0)
    s, u = np.asarray(tr.signals["s"]), np.asarray(tr.signals["u_f"])
    big = np.abs(s) > 0.1
    assert big.any()
    assert np.all(np.sign(u[big]) == -np.sign(s[big]))  # Table I: u_f > 0 when s < 0
    # |s| decreases while it is large: w = -K_f u_f has the sign of s, and sdot = -w.
    assert np.all(np.diff(np.abs(s[:, 0]))[big[:-1, 0]] < 0)


def test_sdot_is_the_backward_difference_and_its_filter():
    kw = dict(t_final=0.5, dt=1e-3, state0=S0)
    raw = W.rollout(FuzzySlidingModeController(filter_ds=False), FSMCGains(), P, REF, **kw)
    s, ds = np.asarray(raw.signals["s"]), np.asarray(raw.signals["ds"])
    np.testing.assert_allclose(ds[0], 0.0)
    np.testing.assert_allclose(ds[1:], np.diff(s, axis=0) / 1e-3, rtol=1e-9, atol=1e-9)
    tau = 0.02
    filt = W.rollout(FuzzySlidingModeController(), FSMCGains(tau_ds=tau), P, REF, **kw)
    s, ds = np.asarray(filt.signals["s"]), np.asarray(filt.signals["ds"])
    d_raw = np.vstack([np.zeros(2), np.diff(s, axis=0) / 1e-3])
    alpha = 1e-3 / (tau + 1e-3)
    y = np.zeros(2)
    for k in range(len(s)):
        y = y + alpha * (d_raw[k] - y)
        np.testing.assert_allclose(ds[k], y, rtol=1e-9, atol=1e-9)


def test_default_gains_track_and_fsmc_chatters_less_than_sign_smc():
    """Nominal plant, paper reference, 40 s at 1 kHz, default gains of every controller."""
    runs = {
        "fl": (FeedbackLinearization(), FLGains()),
        "smc": (SlidingModeController(switch="sign"), SMCGains()),
        "fsmc": (FuzzySlidingModeController(), FSMCGains()),
    }
    chatter = {}
    for name, (ctrl, gains) in runs.items():
        tr = W.rollout(ctrl, gains, P, REF, t_final=40.0, dt=1e-3)
        assert float(metrics.rms_position_error(tr, settle_time=5.0)) < 1e-2, name
        chatter[name] = float(metrics.chattering_index(tr))
    assert chatter["fsmc"] < chatter["smc"], chatter


def test_engine_choice_is_static_and_validated():
    assert FuzzySlidingModeController().smooth().engine == "smooth"
    with pytest.raises(ValueError, match=r"allowed: exact, smooth"):
        FuzzySlidingModeController(engine="fast")
    with pytest.raises(ValueError, match=r"FSMCGains\.kf"):
        FSMCGains(kf=-1.0)


GAINS = ("kp", "ki", "kd", "kf", "g_s", "g_ds", "tau_ds")


def _cost(controller, gains):
    plant = P.replace(M=11.0, Iz=0.9, c_w=0.012)
    tr = W.rollout(controller, gains, plant, REF, nominal=P, t_final=1.0, dt=1e-3,
                   control_period=2e-3, state0=S0)
    return jnp.mean(jnp.sum(tr.position_error**2, -1)) + 1e-3 * jnp.mean(tr.torque**2)


def _check_fd(controller, gains, names, rel, h_rel=1e-5):
    grad = jax.grad(lambda g: _cost(controller, g))(gains)
    for name in names:
        base = np.asarray(getattr(gains, name), dtype=float)
        gv = np.atleast_1d(np.asarray(getattr(grad, name)))
        assert np.all(np.isfinite(gv)), name
        for j in range(base.size):
            h = h_rel * max(1.0, abs(base.flat[j]))

            def at(d, name=name, j=j, base=base):
                v = base.copy()
                v.flat[j] += d
                return float(_cost(controller, dataclasses.replace(gains, **{name: v})))

            fd = (at(h) - at(-h)) / (2 * h)
            assert gv[j] == pytest.approx(fd, rel=rel, abs=1e-12), (name, j, gv[j], fd)


def test_grad_smooth_engine_matches_finite_differences():
    gains = FSMCGains(kp=(10.0, 8.0), kf=(0.6, 0.5), g_s=(0.05, 0.06), temperature=0.05)
    _check_fd(FuzzySlidingModeController(engine="smooth"), gains, (*GAINS, "temperature"),
              rel=1e-4)


def test_grad_exact_engine_finite_and_matches_finite_differences():
    # The exact surface is piecewise smooth: away from kinks, the gradient is the derivative.
    gains = FSMCGains(kp=(10.0, 8.0), kf=(0.6, 0.5), g_s=(0.05, 0.06))
    _check_fd(FuzzySlidingModeController(engine="exact"), gains, GAINS, rel=1e-4, h_rel=1e-6)

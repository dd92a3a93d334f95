"""The tuning cost's terms accumulated in the loop (wmrjax.sim.running, rollout_terms) against
the same terms computed from the recorded trajectory (wmrjax.tune.cost.run_terms)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import wmrjax as W
from wmrjax.controllers import get_controller
from wmrjax.montecarlo.ensemble import ensemble_rollout, ensemble_terms, run_one_terms
from wmrjax.sim import running
from wmrjax.sim.rollout import DivergenceBound, rollout, rollout_terms
from wmrjax.tune.cost import TERMS, run_terms
from wmrjax.uncertainty import Drawn, Streamed
from wmrjax.uncertainty.scenarios import get_scenario

P = W.RobotParams()
REF = W.paper_reference(P)
KEYS = jax.random.split(jax.random.PRNGKey(5), 3)
KW = dict(t_final=1.0, dt=1e-3)


def _close(a, b, rtol=1e-12):
    for k in TERMS:
        np.testing.assert_allclose(np.asarray(a[k]), np.asarray(b[k]), rtol=rtol, atol=0,
                                   err_msg=k)


@pytest.mark.parametrize("name", ["fl", "smc", "fsmc"])
def test_terms_equal_the_recorded_ones_on_the_paper_scenario(name):
    """Randomised plants, disturbances and noise; checkpointed too (same loop in segments).
    On the same input arrays (``inputs=Drawn()``, the default) the terms agree to 1e-12.
    With ``inputs=Streamed()`` the inputs are made in the loop (wmrjax.uncertainty.streams):
    the noise bit for bit, the disturbance to ~1e-12 (it is filtered in other blocks),
    which the sign law's switching amplifies to ~1e-11, hence 1e-9 there."""
    c = get_controller(name)
    g = c.default_gains()
    sc = get_scenario("paper")
    tr = ensemble_rollout(c, g, sc, KEYS, P, REF, **KW)
    for every in (None, 50):
        same_inputs = jax.vmap(lambda k, every=every: run_one_terms(
            c, g, sc, k, P, REF, checkpoint_every=every, inputs=Drawn(), **KW))(KEYS)
        _close(run_terms(tr), same_inputs.terms)
        np.testing.assert_array_equal(same_inputs.diverged, tr.diverged)
        np.testing.assert_allclose(same_inputs.final_state, tr.final_state, rtol=1e-12,
                                   atol=1e-14)
        assert set(same_inputs.terms) == set(TERMS)
        _close(same_inputs.terms, ensemble_terms(c, g, sc, KEYS, P, REF,
                                                 checkpoint_every=every, **KW).terms, rtol=0)
        rt = ensemble_terms(c, g, sc, KEYS, P, REF, checkpoint_every=every,
                            inputs=Streamed(), **KW)
        _close(run_terms(tr), rt.terms, rtol=1e-9)
        np.testing.assert_array_equal(rt.diverged, tr.diverged)


def test_terms_of_a_diverged_run_equal_the_recorded_ones():
    """After divergence the state is frozen and the torque recorded as 0: the sums see the
    same samples as the record (the jump to 0 counts in the chattering)."""
    c = get_controller("fl")
    g = c.default_gains()
    bound = DivergenceBound(position_error=0.01)
    s0 = jnp.array([0.05, 0.0, 0.0, 0.0, 0.0])  # 5 cm off: beyond the bound at once
    tr = rollout(c, g, P, REF, state0=s0, bound=bound, **KW)
    rt = rollout_terms(c, g, P, REF, state0=s0, bound=bound, **KW)
    assert bool(tr.diverged) and bool(rt.diverged)
    assert float(rt.diverged_at) == float(tr.diverged_at)
    _close(run_terms(tr), rt.terms)


def test_recorded_terms_equal_the_per_run_metrics():
    """The cost's terms, defined once in wmrjax.sim.running, are the metrics module's RMS
    position / model-heading error, chattering index and mean RMS torque of the record."""
    from wmrjax.analysis import metrics

    c = get_controller("smc")
    tr = ensemble_rollout(c, c.default_gains(), get_scenario("paper"), KEYS, P, REF, **KW)
    want = {"track": metrics.rms_position_error(tr),
            "heading": metrics.rms_heading_error(tr, heading="model"),
            "chatter": metrics.chattering_index(tr),
            "effort": jnp.mean(metrics.rms_torque(tr), -1)}
    _close(run_terms(tr), want)
    with pytest.raises(ValueError, match="N >= 2"):
        run_terms(tr.replace(t=tr.t[..., :1]))


def test_gradient_through_the_terms_equals_the_recorded_gradient():
    c = get_controller("fsmc").smooth()
    g0 = c.default_gains()
    sc = get_scenario("paper")

    def cost(kf, terms_fn):
        terms = terms_fn(g0.replace(kf=kf))
        return sum(jnp.mean(terms[k]) for k in TERMS)

    def recorded(g):
        return run_terms(ensemble_rollout(c, g, sc, KEYS[:2], P, REF, t_final=0.5, dt=1e-3))

    def accumulated(g):
        return ensemble_terms(c, g, sc, KEYS[:2], P, REF, t_final=0.5, dt=1e-3).terms

    kf = jnp.asarray(g0.kf)
    want = jax.grad(cost)(kf, recorded)
    got_rev = jax.grad(cost)(kf, accumulated)
    got_fwd = jax.jacfwd(cost)(kf, accumulated)
    np.testing.assert_allclose(got_rev, want, rtol=1e-9)
    np.testing.assert_allclose(got_fwd, want, rtol=1e-9)
    assert np.all(np.abs(want) > 0)


def test_compensated_sums_are_accurate_in_float32():
    """40 000 float32 samples: the Kahan sums stay at float32 rounding of the float64 sum,
    where the plain running float32 sum is far off (so the test can tell them apart)."""
    rng = np.random.default_rng(0)
    n = 40_000
    e = rng.normal(size=(n, 2)).astype(np.float32) * np.float32(0.3) + np.float32(1.0)
    h = rng.normal(size=n).astype(np.float32) * np.float32(0.1)
    torque = rng.normal(size=(n, 2)).astype(np.float32) + np.float32(2.0)

    def body(acc, x):
        return running.update(acc, *x), None

    acc, _ = jax.lax.scan(body, running.start(jnp.float32),
                          (jnp.asarray(e), jnp.asarray(h), jnp.asarray(torque)))
    assert acc.total.dtype == jnp.float32
    e64, h64, t64 = e.astype(np.float64), h.astype(np.float64), torque.astype(np.float64)
    exact = np.array([np.sum(e64**2), np.sum(h64**2), *np.abs(np.diff(t64, axis=0)).sum(0),
                      *np.sum(t64**2, 0)])
    rel = np.abs(np.asarray(acc.total, np.float64) - exact) / exact
    assert np.all(rel < 2e-7), rel
    naive = np.zeros(6, np.float32)
    x = np.stack([e[:, 0] ** 2 + e[:, 1] ** 2, h**2,
                  np.r_[0, np.abs(np.diff(torque[:, 0]))], np.r_[0, np.abs(np.diff(torque[:, 1]))],
                  torque[:, 0] ** 2, torque[:, 1] ** 2], axis=1).astype(np.float32)
    for row in x:
        naive += row
    assert np.max(np.abs(naive - exact) / exact) > 10 * np.max(rel)


def test_forward_mode_memory_growth_does_not_depend_on_the_tangents():
    """XLA's memory analysis of jacfwd through the accumulated terms: what grows with the
    horizon is only the loop's inputs (pre-drawn noise and disturbance, reference samples:
    no tangents), so 10 tangent directions grow exactly as 2 do; through the recorded
    trajectory every tangent direction carries its own O(N) record."""
    c = get_controller("smc").smooth()  # quicker to compile than FSMC; the loop is the same
    g0 = c.default_gains()
    sc = get_scenario("paper")

    def growth(fn, fields):
        def peak(t_final):
            def cost(z):
                g = g0.replace(**{f: z[i] for i, f in enumerate(fields)})
                return sum(jnp.mean(v) for v in fn(g, t_final).values())

            z = jnp.stack([jnp.asarray(getattr(g0, f)) for f in fields])
            ma = jax.jit(jax.jacfwd(cost)).lower(z).compile().memory_analysis()
            return ma.temp_size_in_bytes

        return peak(2.0) - peak(0.5)

    def accumulated(g, t_final):
        return ensemble_terms(c, g, sc, KEYS[:2], P, REF, t_final=t_final, dt=1e-3).terms

    def recorded(g, t_final):
        return run_terms(ensemble_rollout(c, g, sc, KEYS[:2], P, REF, t_final=t_final,
                                          dt=1e-3))

    one, six = ("kp",), ("kp", "ki", "kd", "rho", "phi")
    acc1, acc6 = growth(accumulated, one), growth(accumulated, six)
    rec1, rec6 = growth(recorded, one), growth(recorded, six)
    assert abs(acc6 - acc1) <= 0.01 * acc1, (acc1, acc6)
    assert rec6 > 2 * rec1, (rec1, rec6)
    assert acc6 < 0.25 * rec6, (acc6, rec6)

"""Rollouts and feedback linearization: closed forms, gradients, transformations."""

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import wmrjax as W
from wmrjax.controllers import FeedbackLinearization, FLGains
from wmrjax.sim.rollout import compiled_loops

P = W.RobotParams()
REF = W.paper_reference(P)
FL = FeedbackLinearization()
S0 = jnp.array([0.1, 0.0, 0.0, 0.0, 0.0])  # at rest, 0.1 m off q_d(0) = 0 along X


def _closed_form(t):
    return -0.1 * (1 + 5 * t) * np.exp(-5 * t)  # e_X(t) for kp = 25, kd = 10


def test_fl_matches_continuous_closed_form_at_1khz():
    tr = W.rollout(FL, FLGains(25.0, 10.0), P, REF, t_final=40.0, dt=1e-3, state0=S0)
    e = np.asarray(tr.position_error)
    assert np.max(np.abs(e[:, 0] - _closed_form(np.asarray(tr.t)))) <= 2e-4
    assert np.max(np.abs(e[:, 1])) <= 2e-4
    assert not bool(tr.diverged)


def test_fl_converges_to_closed_form_as_sample_period_shrinks():
    errs = []
    for tc in (4e-3, 2e-3, 1e-3, 5e-4):
        tr = W.rollout(FL, FLGains(25.0, 10.0), P, REF, t_final=4.0, dt=min(tc, 1e-3) / 2,
                       control_period=tc, state0=S0)
        errs.append(float(np.max(np.abs(np.asarray(tr.position_error[:, 0])
                                        - _closed_form(np.asarray(tr.t))))))
    assert all(b < a for a, b in itertools.pairwise(errs)), errs
    ratios = [a / b for a, b in itertools.pairwise(errs)]
    assert min(ratios) > 1.7, ratios  # first order in the sample period (ZOH)


def _cost(kp, kd, mass, t_final=2.0):
    plant = P.replace(M=mass)
    tr = W.rollout(FL, FLGains(kp=kp, kd=kd), plant, REF, nominal=P, t_final=t_final,
                   dt=1e-3, control_period=2e-3, state0=S0)
    return jnp.mean(jnp.sum(tr.position_error**2, -1)) + 1e-3 * jnp.mean(tr.torque**2)


def test_grad_matches_central_differences():
    x0 = (jnp.array([25.0, 20.0]), jnp.array([10.0, 8.0]), jnp.asarray(12.0))
    grads = jax.grad(_cost, argnums=(0, 1, 2))(*x0)
    for i in range(3):
        flat = np.atleast_1d(np.asarray(x0[i]))
        for j in range(flat.size):
            h = 1e-4 * max(1.0, abs(flat[j]))

            def shifted(delta, i=i, j=j):
                args = [np.array(a, dtype=float) for a in x0]
                a = np.atleast_1d(args[i])
                a[j] += delta
                args[i] = a.reshape(np.shape(x0[i]))
                return float(_cost(*args))

            fd = (shifted(h) - shifted(-h)) / (2 * h)
            g = float(np.atleast_1d(np.asarray(grads[i]))[j])
            assert g == pytest.approx(fd, rel=1e-5, abs=1e-12), (i, j, g, fd)


def test_jit_equals_eager():
    kw = dict(t_final=0.01, dt=1e-3, control_period=2e-3, state0=S0)
    jitted = W.rollout(FL, FLGains(), P, REF, **kw)
    with jax.disable_jit():
        eager = W.rollout(FL, FLGains(), P, REF, **kw)
    for a, b in zip(jax.tree_util.tree_leaves(jitted), jax.tree_util.tree_leaves(eager)):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-14)


def test_vmap_equals_loop():
    kps = jnp.array([[25.0, 25.0], [16.0, 36.0], [49.0, 9.0]])
    masses = jnp.array([8.0, 10.0, 12.0])

    def run(kp, m):
        return W.rollout(FL, FLGains(kp=kp, kd=jnp.array([10.0, 10.0])), P.replace(M=m), REF,
                         nominal=P, t_final=1.0, dt=1e-3, state0=S0)

    batched = jax.vmap(run)(kps, masses)
    for i in range(3):
        single = run(kps[i], masses[i])
        np.testing.assert_allclose(batched.state[i], single.state, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(batched.torque[i], single.torque, rtol=1e-12, atol=1e-14)


def test_new_gain_values_do_not_recompile():
    kw = dict(t_final=0.1, dt=1e-3, state0=S0)
    W.rollout(FL, FLGains(kp=jnp.array([1.0, 2.0]), kd=jnp.array([3.0, 4.0])), P, REF, **kw)
    before = compiled_loops()
    for k in (5.0, 7.0, 11.0):
        W.rollout(FL, FLGains(kp=jnp.array([k, k]), kd=jnp.array([k, 1.0])),
                  P.replace(M=k), REF, **kw)
    assert compiled_loops() == before


def test_default_state_starts_on_the_reference():
    tr = W.rollout(FL, FLGains(), P, REF, t_final=1.0, dt=1e-3)
    assert float(jnp.max(jnp.abs(tr.position_error))) < 1e-6


@pytest.mark.parametrize(
    "kwargs,match",
    [
        (dict(dt=0.0), "dt=0.0"),
        (dict(dt=-1e-3), "dt=-0.001"),
        (dict(t_final=0.0), "t_final=0.0"),
        (dict(t_final=1e-4), "t_final=0.0001"),
        (dict(control_period=1.5e-3), "whole multiple of dt"),
        (dict(t_final=1.0005, control_period=1e-3), "t_final=1.0005"),
        (dict(dt=float("nan")), "dt=nan"),
        (dict(state0=jnp.zeros(4)), "state0 has shape"),
        (dict(disturbance=jnp.zeros((10, 2))), "disturbance has shape"),
    ],
)
def test_bad_arguments_fail_before_compiling(kwargs, match):
    args = dict(t_final=1.0, dt=1e-3)
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        W.rollout(FL, FLGains(), P, REF, **args)


@pytest.mark.parametrize("field,value", [("kp", -1.0), ("kd", 0.0), ("kp", float("nan")),
                                         ("kd", (1.0, 2.0, 3.0))])
def test_bad_gains(field, value):
    with pytest.raises(ValueError, match=f"FLGains.{field}"):
        FLGains(**{field: value})


def test_divergence_is_flagged_and_frozen():
    # A badly wrong nominal mass and huge gains: the sampled loop goes unstable.
    tr = W.rollout(FL, FLGains(kp=4e6, kd=4e3), P, REF, nominal=P.replace(M=40.0),
                   t_final=2.0, dt=1e-3, state0=S0)
    assert bool(tr.diverged)
    assert 0.0 <= float(tr.diverged_at) < 2.0
    assert all(bool(jnp.all(jnp.isfinite(x))) for x in jax.tree_util.tree_leaves(tr))


def test_stream_segment_is_the_divisor_nearest_256_on_a_log_scale():
    from wmrjax.sim.rollout import stream_segment

    assert [stream_segment(n) for n in (40000, 80000, 500, 7, 30, 1)] == [250, 250, 250, 7,
                                                                         30, 1]
    assert stream_segment(40009) == 40009  # a prime: the whole run, not 40009 segments of 1


def test_checkpointed_rollout_and_gradient_are_identical():
    from wmrjax.sim.rollout import sqrt_segment

    assert sqrt_segment(40000) == 200 and sqrt_segment(500) == 20

    def cost(kp, seg):
        tr = W.rollout(FL, FLGains(kp=kp, kd=10.0), P, REF, nominal=P.replace(M=9.0),
                       t_final=0.5, dt=1e-3, state0=S0, checkpoint_every=seg)
        return jnp.mean(tr.position_error**2) + jnp.mean(tr.torque**2), tr

    kp = jnp.array([25.0, 30.0])
    (_, t0), g0 = jax.value_and_grad(cost, has_aux=True)(kp, None)
    (_, t1), g1 = jax.value_and_grad(cost, has_aux=True)(kp, 20)
    np.testing.assert_allclose(t0.state, t1.state, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(g0, g1, rtol=1e-12)
    with pytest.raises(ValueError, match="checkpoint_every=7"):
        cost(kp, 7)

"""Scenario inputs made inside the loop (wmrjax.uncertainty.streams) against the pre-drawn arrays of
Scenario.sample, and the memory they save."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import wmrjax as W
from wmrjax.controllers import get_controller
from wmrjax.montecarlo.ensemble import ensemble_rollout, ensemble_terms, run_one, run_one_terms
from wmrjax.sim.rollout import rollout_terms
from wmrjax.tune.cost import TERMS, run_terms
from wmrjax.uncertainty import Drawn, Streamed
from wmrjax.uncertainty.scenarios import SCENARIOS, Scenario, get_scenario

P = W.RobotParams()
REF = W.paper_reference(P)
TC = 1e-3
N = 300


def _streamed(stream, n, size=60):
    """The whole realisation from the stream, ``size`` samples per block."""
    def body(x, b):
        x, noise, dist = stream.block(x, b, size)
        return x, (noise, dist)

    _, (noise, dist) = jax.lax.scan(body, stream.start(),
                                    jnp.arange(n // size, dtype=jnp.uint32))
    return noise.reshape(n, 5), dist.reshape(n, 2)


@pytest.mark.parametrize("scenario", [*SCENARIOS, "bias_only"])
def test_stream_equals_the_drawn_realisation(scenario):
    """Noise bit for bit; disturbance to float64 rounding (the array is filtered 64 samples
    per step, the stream's blocks of 60 by 60); plant and offset bit for bit."""
    sc = Scenario(disturbance_bias=(0.02, 0.01)) if scenario == "bias_only" else \
        get_scenario(scenario)
    for key in (jax.random.key(3), jax.random.PRNGKey(4)):
        real = sc.sample(key, P, N, TC)
        plant, offset, stream = sc.stream(key, P, N, TC)
        noise, dist = jax.jit(_streamed, static_argnums=(1, 2))(stream, N, 60)
        np.testing.assert_array_equal(noise, real.measurement_noise)
        np.testing.assert_array_equal(stream.noise_at(7), real.measurement_noise[7])
        np.testing.assert_allclose(dist, real.disturbance, rtol=0, atol=1e-12)
        np.testing.assert_array_equal(offset, real.state_offset)
        for a, b in zip(jax.tree_util.tree_leaves(plant), jax.tree_util.tree_leaves(real.plant)):
            np.testing.assert_array_equal(a, b)


def test_stream_under_vmap_equals_each_run():
    sc = get_scenario("paper")
    keys = jax.random.split(jax.random.key(9), 3)
    streams = jax.vmap(lambda k: sc.stream(k, P, N, TC)[2])(keys)
    noise, dist = jax.vmap(lambda s: _streamed(s, N, 100))(streams)
    for i in range(3):
        real = sc.sample(keys[i], P, N, TC)
        np.testing.assert_array_equal(noise[i], real.measurement_noise)
        np.testing.assert_allclose(dist[i], real.disturbance, rtol=0, atol=1e-12)


def test_keys_threefry_cannot_slice_are_refused_not_drawn():
    """Streamed() with a key whose single elements cannot be drawn is a ValueError saying
    why (never a silent switch to the arrays); Drawn() takes any key."""
    sc = get_scenario("paper")
    key = jax.random.key(0, impl="rbg")
    with pytest.raises(ValueError, match=r"cannot be streamed.*Threefry"):
        sc.stream(key, P, N, TC)
    c = get_controller("fl")
    kw = dict(t_final=0.3, dt=TC)
    with pytest.raises(ValueError, match="cannot be streamed"):
        run_one_terms(c, c.default_gains(), sc, key, P, REF, inputs=Streamed(), **kw)
    with pytest.raises(ValueError, match="cannot be streamed"):
        ensemble_terms(c, c.default_gains(), sc, key[None], P, REF, inputs=Streamed(), **kw)
    got = run_one_terms(c, c.default_gains(), sc, key, P, REF, inputs=Drawn(), **kw)
    want = run_terms(ensemble_rollout(c, c.default_gains(), sc, key[None], P, REF, **kw))
    for k in TERMS:
        np.testing.assert_allclose(got.terms[k], want[k][0], rtol=1e-12)


def test_inputs_choice_is_checked():
    """inputs= takes Drawn() or Streamed() (the recorded rollouts only Drawn()); anything
    else, the old boolean included, is refused naming what is allowed."""
    c = get_controller("fl")
    sc = get_scenario("paper")
    key = jax.random.key(0)
    kw = dict(t_final=0.1, dt=TC)
    for bad in (True, "stream", Streamed, None):
        with pytest.raises(TypeError, match=r"allowed: wmrjax.uncertainty.Drawn\(\) or "
                                            r"wmrjax.uncertainty.Streamed\(\)"):
            run_one_terms(c, c.default_gains(), sc, key, P, REF, inputs=bad, **kw)
        with pytest.raises(TypeError, match="allowed"):
            ensemble_terms(c, c.default_gains(), sc, key[None], P, REF, inputs=bad, **kw)
    with pytest.raises(TypeError):
        run_one_terms(c, c.default_gains(), sc, key, P, REF, stream=True, **kw)
    for fn, k in ((run_one, key), (ensemble_rollout, key[None])):
        with pytest.raises(ValueError, match=r"not allowed here; allowed: "
                                             r"wmrjax.uncertainty.Drawn\(\)"):
            fn(c, c.default_gains(), sc, k, P, REF, inputs=Streamed(), **kw)
    assert Drawn() == Drawn() and hash(Streamed()) == hash(Streamed())


def test_inputs_and_arrays_together_are_refused():
    c = get_controller("fl")
    _, _, stream = get_scenario("paper").stream(jax.random.key(0), P, 100, TC)
    with pytest.raises(ValueError, match="either stream="):
        rollout_terms(c, c.default_gains(), P, REF, t_final=0.1, dt=TC, stream=stream,
                      disturbance=jnp.zeros((100, 2)))
    with pytest.raises(TypeError, match="InputStream"):
        rollout_terms(c, c.default_gains(), P, REF, t_final=0.1, dt=TC, stream=object())


def test_forward_mode_memory_is_flat_in_the_horizon():
    """With the inputs streamed and the reference sampled per segment, forward-mode memory
    does not depend on the horizon with the default (fixed-length) segments: the same
    bytes for 0.5 s and 4 s (8x the samples), for 2 and 4 runs. With ~sqrt(N) segments
    it grows as sqrt(N) (one segment's inputs), against N for the pre-drawn arrays."""
    c = get_controller("smc").smooth()
    g0 = c.default_gains()
    sc = get_scenario("paper")

    def peak(n_runs, t_final, **kw):
        keys = jax.random.split(jax.random.key(1), n_runs)

        def cost(kp):
            terms = ensemble_terms(c, g0.replace(kp=kp), sc, keys, P, REF,
                                   t_final=t_final, dt=TC, **kw).terms
            return sum(jnp.mean(v) for v in terms.values())

        ma = jax.jit(jax.jacfwd(cost)).lower(jnp.asarray(g0.kp)).compile()
        return ma.memory_analysis().temp_size_in_bytes

    from wmrjax.sim.rollout import stream_segment

    assert stream_segment(500) == stream_segment(4000) == 250  # the default segments
    for n_runs in (2, 4):
        assert peak(n_runs, 0.5, inputs=Streamed()) == peak(n_runs, 4.0, inputs=Streamed())
    # ~sqrt(N) segments (as checkpointed): one segment's inputs, against N for the arrays
    streamed = peak(4, 4.0, inputs=Streamed(), checkpoint_every=50) - \
        peak(4, 0.5, inputs=Streamed(), checkpoint_every=20)
    drawn = peak(4, 4.0) - peak(4, 0.5)
    assert 0 < streamed < drawn / 50, (streamed, drawn)

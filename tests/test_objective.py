"""Tuning pieces: bounded log parametrisation, cost terms, CVaR, divergence penalty."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from wmrjax.controllers import FSMCGains, FuzzySlidingModeController, SlidingModeController
from wmrjax.tune.cost import CostWeights, reduce_batch, run_cost
from wmrjax.tune.gain_space import gain_space_for


def test_gain_space_round_trip_and_bounds():
    ctrl = SlidingModeController(switch="saturation")
    space = gain_space_for("smc", ctrl)
    assert space.names == ("kp", "ki", "kd", "rho", "phi")
    g0 = ctrl.default_gains()
    z = space.from_gains(g0)
    back = space.to_gains(z, g0)
    for n in space.names:
        np.testing.assert_allclose(getattr(back, n), getattr(g0, n), rtol=1e-12)
    # Any z maps inside the bounds, even huge ones; gradients stay finite.
    zz = {k: jnp.full(2, 1e3) for k in z}
    g = space.to_gains(zz, g0)
    for n, hi in zip(space.names, space.upper):
        assert np.all(np.asarray(getattr(g, n)) <= np.asarray(hi) * (1 + 1e-12))
    grad = jax.grad(lambda z: jnp.sum(space.to_gains(z, g0).kp))(z)
    assert all(bool(jnp.all(jnp.isfinite(v))) for v in grad.values())
    with pytest.raises(ValueError, match="outside the tuning bounds"):
        space.from_gains(g0.__class__(kp=1e6))


def test_fsmc_gain_space_keeps_untuned_fields():
    ctrl = FuzzySlidingModeController()
    space = gain_space_for("fsmc", ctrl)
    g0 = FSMCGains(tau_ds=0.02, temperature=0.07)
    g = space.to_gains(space.from_gains(g0), g0)
    assert float(g.tau_ds) == 0.02 and float(g.temperature) == 0.07


def test_cvar_is_mean_of_worst_share():
    costs = jnp.arange(10.0)
    assert float(reduce_batch(costs, "mean")) == 4.5
    assert float(reduce_batch(costs, "cvar", 0.9)) == 9.0
    assert float(reduce_batch(costs, "cvar", 0.8)) == 8.5
    assert float(reduce_batch(costs, "cvar", 0.0)) == 4.5
    g = jax.grad(lambda c: reduce_batch(c, "cvar", 0.8))(costs)
    np.testing.assert_allclose(g, [0] * 8 + [0.5, 0.5])
    with pytest.raises(ValueError, match="allowed: mean, cvar"):
        reduce_batch(costs, "median")


def test_diverged_runs_cost_a_finite_penalty_without_gradient():
    w = CostWeights(track=1.0, heading=0.0, chatter=0.0, effort=0.0, penalty=50.0)
    norms = {"track": 2.0, "heading": 1.0, "chatter": 1.0, "effort": 1.0}

    def f(x):
        terms = {"track": x, "heading": x, "chatter": x, "effort": x}
        return run_cost(terms, jnp.array([False, True]), w, norms)

    x = jnp.array([1.0, jnp.nan])
    np.testing.assert_allclose(f(x), [0.5, 50.0])
    g = jax.jacrev(lambda x: jnp.sum(f(x)))(x)
    np.testing.assert_allclose(g, [0.5, 0.0])


@pytest.mark.parametrize("kw", [dict(track=-1.0), dict(chatter=float("nan")),
                                dict(track=0.0, heading=0.0, chatter=0.0, effort=0.0)])
def test_bad_weights(kw):
    with pytest.raises(ValueError, match="cost weight"):
        CostWeights(**kw)

"""tuning/rk4_layouts.py times the same integration in every layout: each variant but the
``no_trig`` ablation reproduces the library's RK4 (float64), and the ablation does not."""

import jax.numpy as jnp
import numpy as np

from tuning.rk4_layouts import main, rollouts


def _case():
    x0 = jnp.stack([jnp.linspace(-0.1, 0.2, 6), jnp.linspace(0.3, -0.2, 6),
                    jnp.linspace(-2.0, 3.0, 6), jnp.linspace(0.4, -0.5, 6),
                    jnp.linspace(-0.3, 0.6, 6)], -1)
    torque = jnp.stack([jnp.linspace(-1.0, 2.0, 6), jnp.linspace(1.5, -0.5, 6)], -1)
    return x0, torque


def test_every_layout_integrates_the_library_rk4():
    x0, torque = _case()
    out = {n: np.asarray(f(x0)) for n, f in rollouts(x0, torque, 300).items()}
    ref = out.pop("library")
    assert np.abs(ref - np.asarray(x0)).max() > 0.05  # the state really moved
    for name in ("rows", "components"):  # the same arithmetic, rearranged
        np.testing.assert_allclose(out[name], ref, rtol=0, atol=1e-12, err_msg=name)
    # another RK4 (of the ODE with cos/sin as states): O(dt^4) apart, not rounding
    np.testing.assert_allclose(out["cos_sin_states"], ref, rtol=0, atol=1e-9)
    assert np.abs(out["no_trig"] - ref).max() > 1e-3  # the ablation is another ODE


def test_program_runs(capsys):
    main(["--batch", "4", "--steps", "10", "--repeat", "1"])
    text = capsys.readouterr().out
    for name in ("library", "rows", "components", "cos_sin_states", "no_trig"):
        assert name in text

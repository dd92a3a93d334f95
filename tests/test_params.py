import jax
import jax.numpy as jnp
import numpy as np
import pytest

from wmrjax import RobotParams


def test_defaults_match_model_md():
    p = RobotParams()
    assert (p.M, p.Iz, p.Iw, p.R, p.a) == (10.0, 1.0, 0.005, 0.05, 0.1)
    assert p.l == pytest.approx(3.9596 * 0.05)


@pytest.mark.parametrize(
    "field,value,allowed",
    [
        ("M", 0.0, "> 0"), ("M", -1.0, "> 0"), ("Iz", 0.0, "> 0"), ("Iw", -0.1, "> 0"),
        ("R", 0.0, "> 0"), ("l", -0.2, "> 0"), ("a", 0.0, "!= 0"), ("c_w", -0.01, ">= 0"),
        ("M", float("nan"), "not finite"), ("a", float("inf"), "not finite"),
    ],
)
def test_bad_values_raise_naming_field(field, value, allowed):
    with pytest.raises(ValueError) as err:
        RobotParams(**{field: value})
    assert f"RobotParams.{field}=" in str(err.value)
    assert allowed in str(err.value)


def test_negative_a_is_a_valid_robot():
    assert RobotParams(a=-0.1).a == -0.1


def test_pytree_vmap_and_grad_reach_every_field():
    p = RobotParams()
    leaves = jax.tree_util.tree_leaves(p)
    assert len(leaves) == 7
    batch = jax.vmap(lambda m: RobotParams(M=m))(jnp.linspace(5.0, 15.0, 4))
    np.testing.assert_allclose(batch.M, np.linspace(5.0, 15.0, 4))
    g = jax.grad(lambda q: sum(jax.tree_util.tree_leaves(q)))(p)
    assert all(float(x) == 1.0 for x in jax.tree_util.tree_leaves(g))


@pytest.mark.parametrize("name", ["fl", "smc", "fsmc"])
def test_gains_replace_changes_one_field_validates_and_traces(name):
    """Every pytree dataclass has ``replace``: gains included (so ``g.replace(kf=...)``
    works under ``jit`` and ``grad``), with the constructor's validation."""
    import dataclasses

    from wmrjax.controllers import get_controller

    g = get_controller(name).default_gains()
    field = dataclasses.fields(g)[0].name  # kp for all three
    g2 = g.replace(**{field: 2.0 * np.asarray(getattr(g, field))})
    np.testing.assert_array_equal(getattr(g2, field), 2.0 * np.asarray(getattr(g, field)))
    for f in dataclasses.fields(g)[1:]:
        assert getattr(g2, f.name) is getattr(g, f.name)
    with pytest.raises(ValueError, match=f"{field}"):
        g.replace(**{field: -1.0})  # validated like the constructor
    with pytest.raises(ValueError, match="unknown field.*'nope'.*allowed: " + field):
        g.replace(nope=1.0)
    traced = jax.jit(lambda v: getattr(g.replace(**{field: v}), field) * 3.0)
    assert float(traced(2.0)) == 6.0
    assert float(jax.grad(lambda v: jnp.sum(getattr(g.replace(**{field: v}), field)))(2.0)) \
        == 1.0

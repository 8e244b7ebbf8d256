"""Parameter pytrees: derived quantities, presets, validation errors, pytree behaviour."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxtissue import KineticParams, ParameterError, preset


def test_derived_quantities_of_fig3_caption():
    p = preset("fig3")
    # Caption: k_d = 200, k_{-i} = 1000, k_{1,2} = 100 -> delta = 0.2, eps = sigma = 0.1.
    assert math.isclose(p.delta, 0.2) and math.isclose(p.eps, 0.1) and math.isclose(p.sigma, 0.1)
    assert math.isclose(p.K, 0.02)
    assert math.isclose(p.c, p.delta)
    assert math.isclose(p.replace(prefactor="paper").c, p.eps)


def test_replace_accepts_derived_names_and_keeps_reverse_rates():
    p = KineticParams().replace(eps=0.3, delta=0.05, sigma=2.0)
    assert math.isclose(p.eps, 0.3) and math.isclose(p.delta, 0.05) and math.isclose(p.sigma, 2.0)
    assert p.km1 == 1000.0 and p.kmd == 1000.0 and p.km2 == 1000.0


@pytest.mark.parametrize(
    "field, value, fragment",
    [
        ("A", -1.0, "A must be >= 0"),
        ("kp2", -0.5, "kp2 must be >= 0"),
        ("tau", 0.0, "tau must be > 0"),
        ("tau", -2.0, "tau must be > 0"),
        ("B", float("nan"), "B must be finite"),
        ("N", -1, "N must be >= 0"),
        ("N", 1.5, "N must be a non-negative integer"),
        ("omega", 0.0, "omega must be > 0"),
        ("prefactor", "eps", "prefactor must be one of"),
        ("propensity", "pairs", "propensity must be one of"),
    ],
)
def test_bad_values_name_field_and_value(field, value, fragment):
    with pytest.raises(ParameterError) as info:
        KineticParams(**{field: value})
    assert fragment in str(info.value)
    assert repr(value) in str(info.value)


def test_unknown_name_and_preset_are_errors():
    with pytest.raises(ParameterError, match="unknown parameter 'Q'"):
        KineticParams().replace(Q=1)
    with pytest.raises(ParameterError, match="preset must be one of"):
        preset("fig9")


def test_is_a_pytree_under_jit_vmap_grad():
    p = preset("fig4")
    leaves = jax.tree_util.tree_leaves(p)
    assert len(leaves) == 14  # numeric fields only; options are static

    @jax.jit
    def f(q):
        return q.A * q.K / q.B

    assert np.isclose(f(p), 20 * 0.02 / 5)
    scales = jnp.array([1.0, 2.0, 3.0])
    stacked = jax.vmap(lambda k: p.replace(A=p.A * k))(scales)
    np.testing.assert_allclose(jax.vmap(f)(stacked), 20 * 0.02 / 5 * np.asarray(scales), rtol=1e-6)
    g = jax.grad(lambda a: f(p.replace(A=a)))(20.0)
    assert np.isclose(g, 0.02 / 5)
